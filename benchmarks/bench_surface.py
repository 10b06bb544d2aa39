"""Surface stage timings (issue 4): time against ns and against the number of yarns.

    python benchmarks/bench_surface.py                 # ns sweep on plain + the preset sweep
    python benchmarks/bench_surface.py plain twill     # only these presets

Each preset is made contact-free first (not timed here; see bench_inflate.py). The surface stage
is then run twice: the first call includes JAX compilation, the second is the warm time. Both
are printed, with the warm time split into adaptation (quadtree + contact tests), trimming (+ the
per-triangle contact test) and box faces.
"""

from __future__ import annotations

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces, check_surface  # noqa: E402

PRESETS = ["plain", "twill", "satin", "layer-to-layer", "angle-interlock", "layer-to-layer-32"]


def run(rve, **kw):
    t0 = time.perf_counter()
    build_surfaces(rve, **kw)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = build_surfaces(rve, **kw)
    warm = time.perf_counter() - t0
    check_surface(s)
    return s, cold, warm


def row(name, n_yarns, ns, levels, s, cold, warm):
    t = s.info["timings_s"]
    print(
        f"{name:<18} {n_yarns:>5} {ns:>3} {levels:>3} {len(s.triangles):>10,} {cold:>8.1f} {warm:>8.1f}"
        f" {t['adapt']:>7.1f} {t['trim']:>7.1f} {t['faces']:>7.1f}",
        flush=True,
    )


def main(argv=None) -> None:
    names = (argv if argv is not None else sys.argv[1:]) or PRESETS
    print(f"jax {jax.__version__}, devices {jax.devices()}")
    print(f"{'preset':<18} {'yarns':>5} {'ns':>3} {'lev':>3} {'triangles':>10} {'cold s':>8} {'warm s':>8}"
          f" {'adapt':>7} {'trim':>7} {'faces':>7}")
    cache = {}
    for name in names:
        cache[name] = jw.inflate_until_contact(jw.build_rve(jw.preset(name))).rve
    if "plain" in cache:
        for ns in (3, 4, 5):
            s, cold, warm = run(cache["plain"], ns=ns, levels=2)
            row("plain", 4, ns, 2, s, cold, warm)
    for name in names:
        rve = cache[name]
        s, cold, warm = run(rve)
        row(name, rve.n_yarns, 4, 2, s, cold, warm)


if __name__ == "__main__":
    main()
