"""Where the time of one Eq. 4-5 query near a curved spine goes (issue 32's query profile).

Times, per point, prefixes of :func:`jaxweave.projection.project` on the points of a weft of the
layer-to-layer preset perturbed off its surface (every one near the spine: no far-point skip),
each prefix jitted and vmapped over the points and reduced to a small result so that its own
output does not dominate; XLA's own flop count of each compiled prefix (``cost_analysis``) gives
the rate reached, against the machine's nominal double-precision peak (cores x clock x 16, two
256-bit FMA units per core, from /proc/cpuinfo). XLA counts a while loop's body once, so the
flops of the two stages with Newton solves are a lower bound and their rate too.

    .venv/bin/python benchmarks/profile_query.py [N_POINTS]
"""

import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave import projection as P  # noqa: E402

N = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
rve = jw.build_rve(jw.preset("layer-to-layer"))
yarn = jax.tree.map(lambda x: x[0], rve.groups[1].yarns)
rng = np.random.default_rng(0)
pts = jax.vmap(yarn.surface)(jnp.asarray(rng.random(N)), jnp.asarray(rng.random(N)))
pts = pts + 0.02 * jnp.asarray(rng.normal(size=(N, 3)))
r_max = float(max(jnp.max(yarn.section.a), jnp.max(yarn.section.b)))
REACH = 3.0 * r_max


def coarse(y, p):
    sp = y.spine
    n, lo, hi = sp.knot_range(p[sp.axis] - REACH, p[sp.axis] + REACH)
    return n, P._samples(sp, p, n, lo.astype(p.dtype), hi.astype(p.dtype), P.N_SAMPLES)


def picks(est):
    out = []
    for _ in range(P.N_CANDIDATES):
        i = jnp.argmin(est)
        out.append(i)
        est = jnp.where(jnp.abs(jnp.arange(P.N_SAMPLES) - i) <= 1, jnp.inf, est)
    return jnp.clip(jnp.stack(out), 1, P.N_SAMPLES - 2)


def stage_knot_range(y, p):
    sp = y.spine
    return sp.knot_range(p[sp.axis] - REACH, p[sp.axis] + REACH)[1]


def stage_coarse_points(y, p):
    return jnp.argmin(coarse(y, p)[1][3])  # the squared distances only


def stage_coarse(y, p):
    return jnp.argmin(coarse(y, p)[1][4])  # with the per-interval dips


def stage_picks(y, p):
    return picks(coarse(y, p)[1][4])


def stage_fine(y, p):
    n, (s, _, _, _, est) = coarse(y, p)
    i = picks(est)
    fine = jax.vmap(lambda a, b: P._samples(y.spine, p, n, a, b, P.N_FINE))(s[i - 1], s[i + 2])
    # Every fine array kept alive (XLA drops what the result does not use).
    _, u, g, d2, est = (x.reshape(-1) for x in fine)
    return jnp.argmin(est), jnp.argmin(u), jnp.argmin(g), jnp.argmin(d2)


STAGES = [
    ("knot range (searchsorted)", stage_knot_range),
    ("+ coarse spine samples (49)", stage_coarse_points),
    ("+ their interval dips", stage_coarse),
    ("+ three candidate picks", stage_picks),
    ("+ fine samples (3 x 13) and dips", stage_fine),
    ("+ bracket choice: distance_bracket", lambda y, p: P.distance_bracket(y.spine, p, REACH)[0]),
    ("+ two bracketed Newton solves: project", lambda y, p: P.project(y, p)[0]),
    ("+ section measure: radial_measure", lambda y, p: P.radial_measure(y, p)),
]


def nominal_peak() -> float:
    with open("/proc/cpuinfo") as f:
        mhz = [float(line.split(":")[1]) for line in f if line.startswith("cpu MHz")]
    return (os.cpu_count() or 1) * (mhz[0] if mhz else 0.0) * 1e6 * 16


peak = nominal_peak()
print(f"{N} points near a weft spine of layer-to-layer ({yarn.spine.n_segments} segments); "
      f"jax {jax.__version__}, {os.cpu_count()} cores, nominal peak {peak / 1e9:.0f} GFlop/s")
print(f"{'stage (cumulative)':42s} {'us/point':>9s} {'XLA flops/pt':>13s} {'GFlop/s':>8s} {'of peak':>8s}")
for name, fn in STAGES:
    f = jax.jit(jax.vmap(fn, in_axes=(None, 0)))
    compiled = f.lower(yarn, pts).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    flops = float(cost.get("flops", float("nan"))) if cost else float("nan")
    jax.block_until_ready(compiled(yarn, pts))
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(compiled(yarn, pts))
        best = min(best, time.perf_counter() - t)
    rate = flops / best
    print(f"{name:42s} {1e6 * best / N:9.2f} {flops / N:13.0f} {rate / 1e9:8.2f} {rate / peak:8.1%}")
