"""Where the test suite's seconds go (issue 31): ``make test``'s fast profile, run as the Makefile
runs it (two pytest-xdist workers, one file each at a time), each test's wall seconds split into
JAX tracing, lowering, XLA compilation and the rest, summed per file and over the suite.

    python benchmarks/profile_tests.py                # fast profile, empty compilation cache (as CI)
    python benchmarks/profile_tests.py --warm         # with the cache of this user (a second run)
    python benchmarks/profile_tests.py -- tests/test_spectral.py   # other pytest arguments

By default the compilation cache is a new empty folder, as on CI's fresh clone. The split comes
from :mod:`jax.monitoring` (:mod:`jaxweave._timing`) through the plugin ``benchmarks/_suite_times.py``;
a module fixture's seconds count in the first test that asks for it.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FAST = ["-m", "not slow and not contract", "-n", "2", "--dist", "loadgroup", "--no-loadscope-reorder"]
PARTS = ("trace", "lower", "compile", "run")


def run_suite(pytest_args, warm: bool):
    """Runs pytest with the plugin; returns (wall seconds, pytest's exit code, rows of every test)."""
    with tempfile.TemporaryDirectory() as out, tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, JAXWEAVE_SUITE_TIMES=out,
                   PYTHONPATH=os.pathsep.join([HERE, os.environ.get("PYTHONPATH", "")]))
        if not warm:
            env["JAXWEAVE_CACHE_DIR"] = cache
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "_suite_times", *pytest_args],
                               cwd=ROOT, env=env)
        wall = time.perf_counter() - t0
        rows = []
        for name in sorted(os.listdir(out)):
            with open(os.path.join(out, name)) as f:
                rows += [dict(r, worker=name[:-5]) for r in json.load(f)]
    return wall, code, rows


def report(wall: float, rows, top: int) -> None:
    total = collections.Counter()
    files = collections.defaultdict(collections.Counter)
    for r in rows:
        f = files[r["test"].split("::")[0]]
        for k in ("wall", *PARTS):
            total[k] += r[k]
            f[k] += r[k]
        f["tests"] += 1
    print(f"{len(rows)} tests, {wall:.0f} s wall; summed over the workers: {total['wall']:.0f} s, of which "
          + ", ".join(f"{k} {total[k]:.0f} s ({100 * total[k] / max(total['wall'], 1e-9):.0f}%)" for k in PARTS))
    print(f"\n{'file':<40} {'tests':>5} {'wall s':>7} " + " ".join(f"{k:>7}" for k in PARTS))
    for name, f in sorted(files.items(), key=lambda kv: -kv[1]["wall"]):
        print(f"{name:<40} {f['tests']:>5} {f['wall']:>7.1f} " + " ".join(f"{f[k]:>7.1f}" for k in PARTS))
    print(f"\nthe {top} slowest tests (a module fixture counts in its first test):")
    for r in sorted(rows, key=lambda r: -r["wall"])[:top]:
        print(f"{r['wall']:7.1f} s  compile {r['compile']:6.1f}  trace {r['trace']:5.1f}  {r['test']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm", action="store_true", help="use this user's compilation cache, not an empty one")
    ap.add_argument("--top", type=int, default=25, help="how many of the slowest tests to list")
    ap.add_argument("pytest_args", nargs="*", help="pytest arguments (default: make test's fast profile)")
    args = ap.parse_args(argv)
    print(f"# jaxweave profile_tests: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()},"
          f" {'warm' if args.warm else 'empty'} compilation cache", flush=True)
    wall, code, rows = run_suite(args.pytest_args or FAST, args.warm)
    report(wall, rows, args.top)
    return code


if __name__ == "__main__":
    sys.exit(main())
