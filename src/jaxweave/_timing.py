"""Where a stage's seconds go: JAX tracing, lowering, XLA compilation, and the rest (running).

JAX reports the duration of each trace, lowering and backend compile through
:mod:`jax.monitoring`, when it ends; a listener registered once collects them, from every thread
(inflate runs its batches in threads), into the stages open at the time. A jitted function traced
inside another one reports its own trace within its caller's, so each part counts the union of
its intervals, not their sum. A compile served by the persistent cache is reported as a (short)
compile too, and as a cache hit.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

__all__ = ["StageTimes"]

#: jax.monitoring duration events, by the part of a stage they belong to.
_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
}
_CACHE_HIT = "/jax/compilation_cache/cache_hits"

_lock = threading.Lock()
_open: list[dict] = []  # the totals of every stage being timed now (nested stages count in both)
_registered = False


def _on_duration(event: str, duration: float, **_) -> None:
    part = _EVENTS.get(event)
    if part is None:
        return
    end = time.perf_counter()
    with _lock:
        for totals in _open:
            totals[part].append((end - duration, end))
            if part == "trace":
                totals["traces"] += 1


def _on_event(event: str, **_) -> None:
    if event == _CACHE_HIT:
        with _lock:
            for totals in _open:
                totals["cache_hits"] += 1


def _register() -> None:
    global _registered
    with _lock:
        if _registered:
            return
        _registered = True
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.monitoring.register_event_listener(_on_event)


def _union(intervals) -> float:
    """The length of the union of ``(start, end)`` intervals."""
    total, reach = 0.0, -float("inf")
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


class StageTimes:
    """Per stage: wall seconds, and of them JAX's trace, lower and compile seconds; ``run`` is the
    rest (the compiled code, NumPy, the meshers). ``traces`` counts the functions traced (cache
    misses of jit's in-memory cache), ``cache_hits`` the compiles served by the persistent cache.

    >>> times = StageTimes()
    >>> with times.stage("inflate"):
    ...     pass
    >>> sorted(times.to_dict()["inflate"])
    ['cache_hits', 'compile', 'lower', 'run', 'trace', 'traces', 'wall']
    """

    def __init__(self):
        _register()
        self._stages: dict[str, dict] = {}

    @contextmanager
    def stage(self, name: str):
        totals = {"trace": [], "lower": [], "compile": [], "traces": 0, "cache_hits": 0}
        with _lock:
            _open.append(totals)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            wall = time.perf_counter() - t0
            with _lock:
                _open[:] = [x for x in _open if x is not totals]  # by identity: equal dicts are other stages
            totals["wall"] = wall
            for part in _EVENTS.values():
                totals[part] = _union(totals[part])
            self._stages[name] = totals

    def to_dict(self) -> dict:
        """``{stage: {wall, trace, lower, compile, run, traces, cache_hits}}``, seconds to the
        millisecond."""
        out = {}
        for name, t in self._stages.items():
            jax_s = t["trace"] + t["lower"] + t["compile"]
            out[name] = {
                "wall": round(t["wall"], 3),
                "trace": round(t["trace"], 3),
                "lower": round(t["lower"], 3),
                "compile": round(t["compile"], 3),
                "run": round(max(0.0, t["wall"] - jax_s), 3),
                "traces": t["traces"],
                "cache_hits": t["cache_hits"],
            }
        return out
