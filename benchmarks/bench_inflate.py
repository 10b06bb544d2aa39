"""Inflate-until-contact time against the number of yarns (compile apart).

Two families of RVEs, both with spline paths through the crossings (the TexGen-style input,
which interpenetrates, so every contact needs the full shrink / grow / mid-surface treatment):

* ``layered``: layer-to-layer interlocks of 4 columns x 4 weft stacks and L warp layers (4 L
  warps, 2 (L - 1) stuffer wefts, 2 binders: 6 L yarns; the preset ``layer-to-layer`` is L = 3).
  The yarns keep their length, so the work grows with the number of yarns: the case of the
  issue's target (a 3D woven RVE of a hundred yarns).
* ``plain``: plain weaves of n x n yarns; each yarn crosses all n of the other family, so the
  nodes and the contacts grow with the square of the number of yarns (a stress case).

Each size runs in one process: the first call compiles, the best of the next ``REPEAT`` is
timed (this 2-core machine's timings of one call spread by about a third).
Run: ``python benchmarks/bench_inflate.py [layered|plain] [N ...]`` (N the total yarn counts,
each rounded to the family's nearest; default: layered 10 30 100 300)."""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxweave as jw  # noqa: E402
from jaxweave.inflate import inflate_until_contact  # noqa: E402
from jaxweave.weave import _FABRIC, Weave, _layer_to_layer  # noqa: E402

REPEAT = 3


def plain(n: int) -> Weave:
    rows = [["0+" if (i + j) % 2 == 0 else "0-" for j in range(n)] for i in range(n)]
    return Weave(**_FABRIC, coding=rows, name=f"plain-{n}x{n}", description="benchmark plain weave")


def layered(n_layers: int) -> Weave:
    return _layer_to_layer(n_layers, 2, f"layer-to-layer-{n_layers}", "benchmark layer-to-layer interlock")


def weave(family: str, total: int) -> Weave:
    if family == "layered":
        return layered(max(3, round(total / 6)))
    n = max(2, total // 2 + (total // 2) % 2)
    return plain(n)


def main(family, sizes):
    print(f"{'yarns':>6} {'pairs':>6} {'nodes':>8} {'first call s':>13} {'timed s':>8} {'threshold':>9}  ({family}; "
          f"timed: the best of {REPEAT} calls after the first)")
    for total in sizes:
        rve = jw.build_rve(weave(family, total), path="spline")
        t0 = time.perf_counter()
        inflate_until_contact(rve)
        t1 = time.perf_counter()
        timed = []
        for _ in range(REPEAT):
            t = time.perf_counter()
            res = inflate_until_contact(rve)
            jax.block_until_ready(res.rve)
            timed.append(time.perf_counter() - t)
        nodes = sum(g.n * nu for g, nu in zip(rve.groups, res.grid.n_u)) * res.grid.n_theta
        print(f"{rve.n_yarns:>6} {len(res.pairs):>6} {nodes:>8} {t1 - t0:>13.2f} {min(timed):>8.3f} {res.threshold:>9.2f}",
              flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    family = args.pop(0) if args and args[0] in ("layered", "plain") else "layered"
    main(family, [int(x) for x in args] or [10, 30, 100, 300])
