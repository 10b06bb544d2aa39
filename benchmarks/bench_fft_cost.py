"""The cost of one FFT homogenisation of a preset and of its gradient with respect to two weave
parameters, warm (each compiled once first, then timed ``--repeat`` times; minimum and median),
in one process: the figure of issue 36 (layer-to-layer-32 at 128 x 64 x 32 voxels).

The function is ``x -> (E1, E3)`` of ``homogenise_fft(build_rve(weave, params(x)))`` with ``x``
the multipliers of the warp height and the weft spacing (the as-built geometry, in the mesher's
box); the gradient is ``jax.jacfwd`` (two tangents). Conjugate gradients to ``--rtol``.

Run: ``python benchmarks/bench_fft_cost.py PRESET --grid N1,N2,N3 [--rtol R] [--repeat K]``."""

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.materials import read_materials  # noqa: E402
from jaxweave.mesh.volume.tetwild import mesh_box  # noqa: E402
from jaxweave.spectral import homogenise_fft  # noqa: E402


def timed(fn, x, repeat):
    t = time.perf_counter()
    jax.block_until_ready(fn(x))
    first = time.perf_counter() - t
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn(x))
        runs.append(time.perf_counter() - t)
    return first, min(runs), statistics.median(runs)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("preset")
    ap.add_argument("--materials", default="docs/examples/carbon-epoxy.toml")
    ap.add_argument("--grid", default="128,64,32")
    ap.add_argument("--rtol", type=float, default=1e-10)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-gradient", action="store_true")
    args = ap.parse_args(argv)
    shape = tuple(int(n) for n in args.grid.split(","))
    materials = read_materials(args.materials)
    weave = jw.preset(args.preset)
    p0 = jw.default_params(weave)
    nominal = jw.build_rve(weave)
    margin = jnp.asarray([0.0, 0.0, float(mesh_box(nominal)[1][2] - nominal.hi[2])])

    def moduli(x):
        p = eqx.tree_at(lambda q: (q.warp_b, q.weft_spacing), p0, (p0.warp_b * x[0], p0.weft_spacing * x[1]))
        rve = jw.build_rve(weave, p)
        s = jnp.linalg.inv(homogenise_fft(rve, materials, shape, rve.lo - margin, rve.hi + margin, rtol=args.rtol))
        return jnp.stack([1 / s[0, 0], 1 / s[2, 2]])

    x0 = jnp.ones(2)
    print(f"# {args.preset} at {args.grid} ({int(np.prod(shape))} voxels), rtol {args.rtol:g}, "
          f"{jax.device_count()} {jax.devices()[0].platform} device(s)")
    first, best, median = timed(jax.jit(moduli), x0, args.repeat)
    print(f"value     first {first:7.1f} s   warm min {best:7.1f} s   median {median:7.1f} s", flush=True)
    if not args.no_gradient:
        g_first, g_best, g_median = timed(jax.jit(jax.jacfwd(moduli)), x0, args.repeat)
        print(f"jacfwd    first {g_first:7.1f} s   warm min {g_best:7.1f} s   median {g_median:7.1f} s   "
              f"(x{g_best / best:.1f} the value)", flush=True)


if __name__ == "__main__":
    main()
