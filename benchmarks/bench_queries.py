"""Throughput of the Eq. 4 projection + Eq. 5 inside test against every yarn of
``layer-to-layer-32`` (32 yarns, periodic images), for 1e4, 1e5 and 1e6 random points in the box.

A query is one (point, yarn) pair. Compile time is reported apart. The baseline, run in the same
process on the same points, is a naive vmapped optimistix Newton on g(u) = (P - M(u)).M'(u) from
the nearest spine knot, with no bracket and no far-point shortcut.

    python benchmarks/bench_queries.py [--sizes 10000 100000 1000000] [--baseline-max 100000]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import optimistix as optx  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave import projection as proj  # noqa: E402


def naive_inside(yarn, p):
    spine = yarn.spine
    n = jnp.floor((p[spine.axis] - spine.points[0, spine.axis]) / spine.period[spine.axis])
    q = p - n * spine.period
    u0 = n + spine.knots[jnp.argmin(jnp.sum((spine.points[:-1] - q) ** 2, axis=-1))]

    def g(u, _):
        return jnp.dot(p - spine.evaluate(u), spine.derivative(u))

    sol = optx.root_find(g, optx.Newton(rtol=1e-11, atol=1e-11), u0, max_steps=32, throw=False)
    x1, x3, a, b = proj.local_coordinates(yarn, p, sol.value)
    return (x1 / a) ** 2 + (x3 / b) ** 2 <= 1.0


def timed(fn, *args):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, first - (time.perf_counter() - t), time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--baseline-max", type=int, default=100_000)
    args = ap.parse_args(argv)
    weave = jw.preset("layer-to-layer-32")
    rve = jw.build_rve(weave)
    ny = rve.n_yarns
    print(f"# jaxweave bench_queries: {weave.name}, {ny} yarns; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, jax {jax.__version__} on {jax.default_backend()}")
    fast = jax.jit(lambda r, p: r.inside(p))
    slow = jax.jit(lambda r, p: r.query(p, naive_inside))
    print(f"{'points':>9} {'compile s':>10} {'run s':>8} {'queries/s':>11} {'baseline q/s':>13} {'speed-up':>9} {'differ':>6}")
    for n in args.sizes:
        pts = jax.random.uniform(jax.random.PRNGKey(n), (n, 3)) * rve.lengths + rve.lo
        ins, comp, run = timed(fast, rve, pts)
        rate = n * ny / run
        if n <= args.baseline_max:
            ref, _, run_b = timed(slow, rve, pts)
            rate_b = n * ny / run_b
            agree = f"{int(jnp.sum(ins != ref))}"
            print(f"{n:>9} {comp:>10.2f} {run:>8.3f} {rate:>11.3g} {rate_b:>13.3g} {rate / rate_b:>9.2f} {agree:>6}")
        else:
            print(f"{n:>9} {comp:>10.2f} {run:>8.3f} {rate:>11.3g} {'-':>13} {'-':>9} {'-':>6}")


if __name__ == "__main__":
    main()
