"""Inflate-until-contact time against the number of yarns (compile apart).

Plain weaves of n x n yarns (n warps, n wefts) with spline weft paths through the crossings
(the TexGen-style input, which interpenetrates), so every crossing needs the full
shrink / grow / mid-surface treatment. Each size is run twice in the same process: the first
call compiles, the second is timed. Run: ``python benchmarks/bench_inflate.py [N ...]`` (N the
total yarn counts; default 10 30 100 300)."""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxweave as jw  # noqa: E402
from jaxweave.inflate import inflate_until_contact  # noqa: E402
from jaxweave.weave import _FABRIC, Weave  # noqa: E402


def plain(n: int) -> Weave:
    rows = [["0+" if (i + j) % 2 == 0 else "0-" for j in range(n)] for i in range(n)]
    return Weave(**_FABRIC, coding=rows, name=f"plain-{n}x{n}", description="benchmark plain weave")


def main(sizes):
    print(f"{'yarns':>6} {'pairs':>6} {'nodes':>8} {'first call s':>13} {'timed s':>8} {'threshold':>9}")
    for total in sizes:
        n = max(2, total // 2 + (total // 2) % 2)
        rve = jw.build_rve(plain(n), path="spline")
        t0 = time.perf_counter()
        inflate_until_contact(rve)
        t1 = time.perf_counter()
        res = inflate_until_contact(rve)
        jax.block_until_ready(res.rve)
        t2 = time.perf_counter()
        nodes = sum(g.n * nu for g, nu in zip(rve.groups, res.grid.n_u)) * res.grid.n_theta
        print(f"{rve.n_yarns:>6} {len(res.pairs):>6} {nodes:>8} {t1 - t0:>13.2f} {t2 - t1:>8.3f} {res.threshold:>9.2f}")


if __name__ == "__main__":
    main([int(x) for x in sys.argv[1:]] or [10, 30, 100, 300])
