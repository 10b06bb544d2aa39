"""The FFT homogenisation (``jaxweave.spectral``) of a preset's contact-free geometry on a series of
grids: its yarn volume fraction, engineering constants and seconds, beside the exact yarn volume
fraction, to read off the convergence and compare with the CalculiX route on the mesh of the same
geometry (docs/homogenise.md).

The geometry is what ``jaxweave mesh PRESET`` meshes at its defaults: the contact-free RVE with
the robust route's contact gap, in the box the mesher uses (a resin layer of half the default
mesh size above and below an untrimmed RVE). Each grid is solved twice in the same process: the
first time includes compiling, the second is warm.

Run: ``python benchmarks/bench_fft.py PRESET [--materials FILE] [--grid N1,N2,N3 ...]``."""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.materials import engineering_constants, read_materials  # noqa: E402
from jaxweave.mesh.volume import MESH_OFFSET  # noqa: E402
from jaxweave.mesh.volume.tetwild import envelope_length, mesh_box  # noqa: E402
from jaxweave.properties import yarn_volume_fraction  # noqa: E402
from jaxweave.spectral import effective_stiffness, voxelise  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("preset")
    ap.add_argument("--materials", default="docs/examples/carbon-epoxy.toml")
    ap.add_argument("--grid", action="append", default=None, help="N1,N2,N3 (repeatable)")
    args = ap.parse_args(argv)
    grids = [tuple(int(n) for n in g.split(",")) for g in (args.grid or ["32,16,12", "64,32,24"])]
    materials = read_materials(args.materials)
    weave = jw.preset(args.preset)
    rve = jw.build_rve(weave)
    r_min = rve.min_radius()
    res = jw.inflate_until_contact(rve, offset=MESH_OFFSET * envelope_length(None, r_min))
    free = res.rve
    lo, hi = mesh_box(free)
    exact = float(yarn_volume_fraction(free)) * float(np.prod(free.hi - free.lo)) / float(np.prod(hi - lo))
    print(f"# {args.preset}: box {lo.round(4).tolist()} .. {hi.round(4).tolist()}, exact yarn VF {exact:.4f}, "
          f"materials {args.materials}")
    print(f"{'grid':>14} {'voxels':>8} {'VF':>7} {'E1':>8} {'E2':>8} {'E3':>8} {'G12':>7} {'G13':>7} {'G23':>7} "
          f"{'voxels s':>9} {'solve s':>8} {'warm s':>7}")
    for grid in grids:
        t0 = time.perf_counter()
        field = voxelise(free, materials, grid, lo, hi)
        field.stiffness.block_until_ready()
        t1 = time.perf_counter()
        c = np.asarray(effective_stiffness(field.stiffness, lengths=hi - lo))
        t2 = time.perf_counter()
        np.asarray(effective_stiffness(field.stiffness, lengths=hi - lo))
        t3 = time.perf_counter()
        e = engineering_constants(c)
        print(f"{'x'.join(map(str, grid)):>14} {int(np.prod(grid)):>8} {float(field.fraction.mean()):>7.4f} "
              f"{e['E1']:>8.0f} {e['E2']:>8.0f} {e['E3']:>8.0f} {e['G12']:>7.0f} {e['G13']:>7.0f} {e['G23']:>7.0f} "
              f"{t1 - t0:>9.1f} {t2 - t1:>8.1f} {t3 - t2:>7.1f}", flush=True)


if __name__ == "__main__":
    main()
