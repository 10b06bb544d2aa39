"""pytest plugin of :mod:`profile_tests`: per test, its wall seconds and of them JAX's trace,
lower and XLA compile seconds (:class:`jaxweave._timing.StageTimes`: each part the union of its
intervals, so a nested trace counts once), written at the end of the session to
``$JAXWEAVE_SUITE_TIMES/<worker>.json``. Loaded with ``-p _suite_times`` (``benchmarks/`` on
``PYTHONPATH``); it changes nothing in the tests."""

from __future__ import annotations

import json
import os

import pytest

_times = None
_rows: list = []


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    global _times
    if _times is None:
        from jaxweave._timing import StageTimes

        _times = StageTimes()
    with _times.stage(item.nodeid):  # setup, call and teardown: a module fixture counts in its first test
        yield
    _rows.append({"test": item.nodeid, **_times.to_dict()[item.nodeid]})


def pytest_sessionfinish(session):
    folder = os.environ.get("JAXWEAVE_SUITE_TIMES")
    if folder:
        name = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(os.path.join(folder, f"{name}.json"), "w") as f:
            json.dump(_rows, f)
