"""Where inflate-until-contact spends its time, and how much work it does (compile apart).

The weaves of ``bench_inflate.py`` (plain n x n by default, or the layered family); the second
call is timed per compiled stage (the near-station/near-ray counts, the stop rule per pair batch, the node scales), and the
work is counted from the stop rule's own counters (``jaxweave.inflate.stop_rule.pair_scales``): in
pass 1 the near node stations and their rays that meet the neighbour; in pass 2 the near
refined stations, their near rays (whose box meets the neighbour), the candidate violations
(past the meeting point at the bilinear value) and the fallbacks (pairs then solved again from
scratch, outside these calls); and the buffer slots that the compiled calls evaluate (pairs x
buffer sizes): one full evaluation of the meeting function per node ray slot, at full size,
two more per meeting node ray slot (the lower probe levels); one warm evaluation per near ray
slot, three more per violation slot (at full size, at the bracket's lower end and the root's
Newton step), and the roots' Illinois steps, also warm (a warm evaluation costs about a
quarter of a full one where the neighbour's spine is curved).
Run: ``python benchmarks/profile_inflate.py [layered|plain] [N ...]`` (N total yarn counts;
default plain 32)."""

import functools
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
import jaxweave.inflate as inf  # noqa: E402
from bench_inflate import weave  # noqa: E402
from jaxweave.inflate import driver, grid  # noqa: E402


def main(family, sizes):
    # The compiled calls, patched where their callers look them up.
    stages = {"near_stations": (driver, "batch_near_stations"), "near_rays": (driver, "batch_near_rays"),
              "stop_rule": (driver, "batch_scales"), "node_scales": (grid, "node_scales")}
    originals = {name: getattr(mod, attr) for name, (mod, attr) in stages.items()}
    seconds, calls = {}, []

    def timed(name, fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            t = time.perf_counter()
            out = jax.block_until_ready(fn(*args, **kwargs))
            seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t
            if name == "stop_rule":
                calls.append((kwargs["caps"], [np.asarray(c) for c in out[3]], len(args[2]), np.asarray(out[4])))
            return out

        return run

    for name, (mod, attr) in stages.items():
        setattr(mod, attr, timed(name, originals[name]))
    try:
        for total in sizes:
            rve = jw.build_rve(weave(family, total), path="spline")
            inf.inflate_until_contact(rve)  # compiles
            seconds.clear()
            calls.clear()
            t0 = time.perf_counter()
            res = jax.block_until_ready(inf.inflate_until_contact(rve))
            wall = time.perf_counter() - t0
            counts = [sum(int(c[1][i].sum()) for c in calls) for i in range(5)]
            counts.append(sum(int(c[3].sum()) for c in calls))
            slots = [sum(c[2] * c[0][i] for c in calls) for i in range(5)]
            print(f"{rve.n_yarns} yarns, {len(res.pairs)} candidate pairs: {wall:.2f} s timed; "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items()))
            print(f"  pass 1: near node stations {counts[0]:,}, node rays that meet {counts[1]:,}; "
                  f"pass 2: near refined stations {counts[2]:,}, near rays {counts[3]:,}, violations "
                  f"{counts[4]:,} (candidates), fallbacks {counts[5]:,} ({len(calls)} calls)")
            n_theta = res.grid.n_theta
            full = slots[0] * n_theta + 2 * slots[1]
            print(f"  buffer slots: node rays {slots[0] * n_theta:,}, meeting node rays {slots[1]:,}, near rays "
                  f"{slots[3]:,}, violations {slots[4]:,}: {full:,} full evaluations, "
                  f"{slots[3] + 3 * slots[4]:,} warm ones, and the roots' warm steps")
    finally:
        for name, (mod, attr) in stages.items():
            setattr(mod, attr, originals[name])


if __name__ == "__main__":
    args = sys.argv[1:]
    family = args.pop(0) if args and args[0] in ("layered", "plain") else "plain"
    main(family, [int(x) for x in args] or [32])
