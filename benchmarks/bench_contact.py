"""The contact check (issue 32): the culled and refined path of ``detect_contacts`` against the
dense one it replaced (every sample of every candidate pair, both ways), in one process, on the
same samples.

    .venv/bin/python benchmarks/bench_contact.py [PRESET ...]

Per preset: the first call (compile included) and the best of three warm calls of
``detect_contacts`` (culled + refined, and culled only), the warm dense path, the number of
signed distances each measures, and the checks: the culled report equals the dense one (pairs,
least distances), the refined least distance is never above the sampled one, and agrees with a
denser sampling (10x the samples: 304 x 104 per yarn) to 1e-4 while never shallower (to the
refinement's own tolerance, ``contact.REFINE_TOLERANCE``: touching pairs sit at 1e-12).
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import jaxweave as jw
from jaxweave._cache import enable_compilation_cache
from jaxweave.contact import REFINE_TOLERANCE, _SurfaceSamples, candidate_pairs, detect_contacts, pair_distances


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, min(times)


def dense(rve, tol):
    """The previous path: every sample of every candidate pair (margin 2 tol), both ways."""
    cand = candidate_pairs(rve, margin=2 * tol)
    n = len(cand)
    d, _ = pair_distances(rve, np.concatenate([cand, cand[:, ::-1]]))
    return cand, np.minimum(d.min(axis=1)[:n], d.min(axis=1)[n:]), d.size


def main(names):
    enable_compilation_cache()
    print(f"# bench_contact: {jax.devices()[0].platform}, {jw.__version__}")
    for name in names:
        w = jw.preset(name)
        rve = jw.build_rve(w)
        t = time.perf_counter()
        rep = detect_contacts(rve, w)
        first = time.perf_counter() - t
        rep, warm = best_of(lambda: detect_contacts(rve, w))
        raw, warm_raw = best_of(lambda: detect_contacts(rve, w, refine=False))
        dense(rve, rep.tolerance)  # compile
        (cand, min_d, n_dense), warm_dense = best_of(lambda: dense(rve, rep.tolerance), repeat=1)
        keep = min_d <= rep.tolerance
        same = np.array_equal(cand[keep], raw.pairs) and np.allclose(min_d[keep], raw.min_distance, rtol=0, atol=1e-12)
        n_culled = len(_SurfaceSamples.grid(rve, 96, 32).measure(4 * rep.tolerance).distance)
        fine = detect_contacts(rve, w, n_u=304, n_v=104, refine=False)
        ok_fine = np.array_equal(fine.pairs, rep.pairs)
        gap_fine = np.abs(rep.min_distance - fine.min_distance).max() if ok_fine else np.nan
        print(f"{name}: {rve.n_yarns} yarns, {len(cand)} candidate pairs, {len(rep.pairs)} in contact")
        print(f"  detect_contacts first call {first:.2f} s; warm {warm:.3f} s (refined), {warm_raw:.3f} s (sampled only)")
        print(f"  dense path warm {warm_dense:.3f} s: {warm_dense / warm:.1f}x the refined, {warm_dense / warm_raw:.1f}x"
              f" the sampled; signed distances {n_dense:,} dense, {n_culled:,} culled")
        print(f"  culled report equals the dense one: {same}")
        print(f"  refined never above sampled: {bool(np.all(rep.min_distance <= raw.min_distance))};"
              f" min_gap {raw.min_gap:.3e} sampled -> {rep.min_gap:.3e} refined")
        print(f"  10x denser sampling: same pairs {ok_fine}, max |refined - dense| {gap_fine:.2e},"
              f" refined never shallower (to the refinement's {REFINE_TOLERANCE:g}):"
              f" {bool(np.all(rep.min_distance <= fine.min_distance + REFINE_TOLERANCE))}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["plain", "orthogonal", "layer-to-layer", "layer-to-layer-32"])
