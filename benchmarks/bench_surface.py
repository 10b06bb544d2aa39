"""Surface stage timings (issue 4): time against ns and against the number of yarns.

    python benchmarks/bench_surface.py                 # ns sweep on plain + the preset sweep
    python benchmarks/bench_surface.py plain twill     # only these presets

Each preset is made contact-free first (not timed here; see bench_inflate.py). The surface stage
is then run twice: the first call includes JAX compilation, the second is the warm time. Both
are printed, with the warm time split into adaptation (quadtree + contact tests), trimming (+ the
per-triangle contact test and the conforming interfaces) and box faces, and the checks: worst
yarn volume against the core's, smallest angles (yarn surface / caps / box faces), interfaces
made conforming / left with their gap.
"""

from __future__ import annotations

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces, check_surface  # noqa: E402
from jaxweave.properties import yarn_volumes  # noqa: E402

PRESETS = ["plain", "twill", "satin", "orthogonal", "layer-to-layer", "angle-interlock", "layer-to-layer-32"]


def run(rve, **kw):
    t0 = time.perf_counter()
    build_surfaces(rve, **kw)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = build_surfaces(rve, **kw)
    warm = time.perf_counter() - t0
    stats = check_surface(s)
    err = s.region_volumes()[1:] / np.asarray(yarn_volumes(rve)) - 1
    return s, cold, warm, stats, float(err[np.argmax(np.abs(err))])


def row(name, n_yarns, ns, levels, s, cold, warm, stats, err):
    t = s.info["timings_s"]
    a = stats["min_angle_deg"]
    i = s.info["interfaces"]
    print(
        f"{name:<18} {n_yarns:>5} {ns:>3} {levels:>3} {len(s.triangles):>10,} {cold:>8.1f} {warm:>8.1f}"
        f" {t['adapt']:>7.1f} {t['trim']:>7.1f} {t['faces']:>7.1f} {100 * err:>+8.3f}%"
        f" {a['yarn']:>5.1f}/{a['cap']:>4.1f}/{a['face']:>4.1f} {i['conforming']:>5}/{i['skipped']}",
        flush=True,
    )


def main(argv=None) -> None:
    names = (argv if argv is not None else sys.argv[1:]) or PRESETS
    print(f"jax {jax.__version__}, devices {jax.devices()}")
    print(f"{'preset':<18} {'yarns':>5} {'ns':>3} {'lev':>3} {'triangles':>10} {'cold s':>8} {'warm s':>8}"
          f" {'adapt':>7} {'trim':>7} {'faces':>7} {'vol err':>9} {'min angle deg':>14} {'ifaces':>7}")
    cache = {}
    for name in names:
        cache[name] = jw.inflate_until_contact(jw.build_rve(jw.preset(name))).rve
    if "plain" in cache:
        for ns in (3, 4, 5):
            row("plain", 4, ns, 2, *run(cache["plain"], ns=ns, levels=2))
    for name in names:
        rve = cache[name]
        row(name, rve.n_yarns, 4, 2, *run(rve))


if __name__ == "__main__":
    main()
