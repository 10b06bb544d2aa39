"""Where the surface stage (``build_surfaces``, 2.3-2.4.1) spends its time: cProfile of the warm
call (the first call, compilation included, runs before and is timed apart), the jaxweave
functions by cumulative time, with the stage split of ``info["timings_s"]``.

Run: ``python benchmarks/profile_surface.py [PRESET] [N]`` (default layer-to-layer-32, the 25
heaviest). The preset is made contact-free first (not profiled). cProfile's own overhead
inflates the Python-heavy parts (the interface loop) by about a third; ``bench_surface.py``
gives the times without it."""

import cProfile
import pstats
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxweave as jw  # noqa: E402
from jaxweave.mesh.surface import build_surfaces  # noqa: E402


def main(name: str, top: int) -> None:
    rve = jw.inflate_until_contact(jw.build_rve(jw.preset(name))).rve
    t0 = time.perf_counter()
    build_surfaces(rve)
    print(f"{name}: first call {time.perf_counter() - t0:.1f} s (compilation included)")
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.enable()
    surf = build_surfaces(rve)
    profile.disable()
    print(f"warm call under cProfile {time.perf_counter() - t0:.1f} s, stages "
          + ", ".join(f"{k} {v:.1f} s" for k, v in surf.info["timings_s"].items()))
    stats = pstats.Stats(profile)
    rows = [(ct, nc, f"{fn.split('src/')[-1]}:{line}({func})")
            for (fn, line, func), (_, nc, _, ct, _) in stats.stats.items() if "jaxweave" in fn]
    print(f"{'cumulative s':>12} {'calls':>8}  function")
    for ct, nc, where in sorted(rows, reverse=True)[:top]:
        print(f"{ct:>12.2f} {nc:>8}  {where}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(args[0] if args else "layer-to-layer-32", int(args[1]) if len(args) > 1 else 25)
