"""Where inflate-until-contact spends its time, and how much work it does (compile apart).

The plain n x n weaves of ``bench_inflate.py``; the second call is timed per compiled stage
(the near-station/near-ray counts, the stop rule per pair batch, the node scales), and the
work is counted from the stop rule's own counters: near spine stations, near rays (the rays
whose box meets the neighbour), rays that meet it at a probe level, and the buffer slots that
the compiled calls evaluate (pairs x buffer sizes: what the meeting function is evaluated on,
one full evaluation per near slot, at full size; per meeting slot two more (the lower probe levels)
and the root's Illinois steps and Newton step on warm-started projections, each about a quarter of
a full evaluation where the neighbour's spine is curved).
Run: ``python benchmarks/profile_inflate.py [N ...]`` (N total yarn counts; default 32)."""

import functools
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
import jaxweave.inflate as inf  # noqa: E402
from bench_inflate import plain  # noqa: E402


def main(sizes):
    stages = {"near_counts": "_batch_near_counts", "stop_rule": "_batch_scales", "node_scales": "_node_scales"}
    originals = {name: getattr(inf, attr) for name, attr in stages.items()}
    seconds, calls = {}, []

    def timed(name, fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            t = time.perf_counter()
            out = jax.block_until_ready(fn(*args, **kwargs))
            seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t
            if name == "stop_rule":
                calls.append((args[3][4], [np.asarray(c) for c in out[3]], len(args[2])))
            return out

        return run

    for name, attr in stages.items():
        setattr(inf, attr, timed(name, originals[name]))
    try:
        for total in sizes:
            n = max(2, total // 2 + (total // 2) % 2)
            rve = jw.build_rve(plain(n), path="spline")
            inf.inflate_until_contact(rve)  # compiles
            seconds.clear()
            calls.clear()
            t0 = time.perf_counter()
            res = jax.block_until_ready(inf.inflate_until_contact(rve))
            wall = time.perf_counter() - t0
            counts = [sum(int(c[1][i].sum()) for c in calls) for i in range(6)]
            slots = [sum(c[2] * c[0][i] for c in calls) for i in range(6)]
            print(f"{rve.n_yarns} yarns, {len(res.pairs)} candidate pairs: {wall:.2f} s timed; "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items()))
            print(f"  pass 1: near node stations {counts[0]:,}, node rays that meet {counts[1]:,}; "
                  f"pass 2: near refined stations {counts[2]:,}, near rays {counts[3]:,}, violations "
                  f"{counts[4]:,}, fallbacks {counts[5]:,} ({len(calls)} calls)")
            n_theta = res.grid.n_theta
            full = slots[0] * n_theta + 2 * slots[1] + 3 * slots[5]
            print(f"  buffer slots: node rays {slots[0] * n_theta:,}, meeting node rays {slots[1]:,}, near rays "
                  f"{slots[3]:,}, violations {slots[4]:,}, fallbacks {slots[5]:,}: {full:,} full evaluations, "
                  f"{slots[3] + slots[4]:,} warm ones, and the roots' warm steps")
    finally:
        for name, attr in stages.items():
            setattr(inf, attr, originals[name])


if __name__ == "__main__":
    main([int(x) for x in sys.argv[1:]] or [32])
