"""Batched RVE generation for optimisation data (the batch study, ``jaxweave batch``).

Sample ``N`` parameter sets of one weave (Latin hypercube over documented ranges, relative to the
preset's nominal values), evaluate the geometry of every sample with ``jax.vmap`` in chunks, and
write a table; optionally mesh every sample, on local processes or on a Dask cluster.

Ranges (multipliers of the nominal value, uniform): ``warp_spacing``, ``weft_spacing`` 0.95-1.2;
``layer_spacing`` 1.0-1.25; ``warp_a``, ``weft_a`` (all wefts together) 0.8-1.0; ``warp_b``,
``weft_b`` 0.8-1.0: the presets' nominal dimensions are tight already, so the ranges loosen them.
Samples that :class:`jaxweave.Weave` refuses (yarns wider than their spacing, a yarn that no
longer fits between two layers, ...) are recorded as failed with its message, not evaluated.

Columns per sample: the multipliers, ``ok``, ``error``, ``yarn_volume_fraction``,
``fibre_volume_fraction``, ``crimp_mean``, ``crimp_max``, ``min_gap``, ``max_penetration``,
``n_contacts`` (candidate pairs closer than ``contact_tol``), ``weft_clearance`` (smallest
distance of a weft path from the warp yarns, less the weft's half-height). The gap and the
clearance are measured on the samples that hold their least values in a set of probe states
spanning the ranges (:class:`Evaluator`): equal to the whole sample grid's, at a few percent of
its cost. Written as
``samples.npz`` (and ``samples.csv``) in the output folder, chunk by chunk (``chunks/NNNN.npz``,
each written atomically): a rerun skips the chunks that exist.

Meshing (``--mesh``): each sample's RVE made contact-free and meshed in its own process
(``concurrent.futures`` on this machine by default, ``dask.distributed`` when a scheduler
address is given), into ``meshes/NNNNN/`` (the output contract of ``jaxweave mesh``); a sample
that fails gets ``meshes/NNNNN.error.json`` and does not stop the batch; finished samples are
skipped on a rerun.

Run ``jaxweave batch PRESET --n 1000 --out DIR`` or ``python studies/batch_dataset.py``. Needs
the ``studies`` extra (scipy for the Latin hypercube, dask for a cluster).
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import properties as props
from ._numerics import padded_indices
from .clearance import weft_warp_clearance
from .export import atomic_path
from .mesh.volume import TetWild
from .rve import WeaveParams, build_rve, default_params
from .weave import Weave, preset

__all__ = ["RANGES", "COLUMNS", "latin_hypercube", "sample_params", "sample_weave", "check_sample",
           "probe_multipliers", "clearance_samples", "Evaluator", "evaluate_batch", "mesh_sample", "mesh_batch",
           "weave_mesh_options", "HOMOGENISED",
           "add_homogenised_columns", "FFT_SHAPE", "add_fft_columns", "run_batch"]

#: name -> (low, high) multiplier of the nominal value.
RANGES = {
    "warp_spacing": (0.95, 1.2),
    "weft_spacing": (0.95, 1.2),
    "layer_spacing": (1.0, 1.25),
    "warp_a": (0.8, 1.0),
    "weft_a": (0.8, 1.0),
    "warp_b": (0.8, 1.0),
    "weft_b": (0.8, 1.0),
}
COLUMNS = ("yarn_volume_fraction", "fibre_volume_fraction", "crimp_mean", "crimp_max", "min_gap",
           "max_penetration", "n_contacts", "weft_clearance")


def latin_hypercube(n: int, seed: int = 0) -> np.ndarray:
    """(n, len(RANGES)) multipliers, a Latin hypercube (scipy.stats.qmc) scaled to RANGES."""
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d=len(RANGES), seed=seed).random(n)
    lo = np.array([r[0] for r in RANGES.values()])
    hi = np.array([r[1] for r in RANGES.values()])
    return lo + unit * (hi - lo)


def sample_params(p0: WeaveParams, m):
    """The parameters of one sample (``m``: multipliers in RANGES order); traceable."""
    return eqx.tree_at(
        lambda q: tuple(getattr(q, k) for k in RANGES), p0, tuple(getattr(p0, k) * m[i] for i, k in enumerate(RANGES))
    )


def sample_weave(weave: Weave, m) -> Weave:
    """The :class:`Weave` of one sample (its dimensions scaled by the multipliers ``m``); raises
    the ``ValueError`` that :class:`Weave` raises for an impossible sample."""
    d = dict(zip(RANGES, (float(x) for x in m)))
    return replace(
        weave,
        warp_spacing=weave.warp_spacing * d["warp_spacing"],
        weft_spacing=weave.weft_spacing * d["weft_spacing"],
        layer_spacing=weave.layer_spacing * d["layer_spacing"],
        warp_width=weave.warp_width * d["warp_a"],
        weft_width=np.asarray(weave.weft_width) * d["weft_a"],
        warp_height=weave.warp_height * d["warp_b"],
        weft_height=np.asarray(weave.weft_height) * d["weft_b"],
    )


def check_sample(weave: Weave, m) -> str:
    """Why a sample is not a valid weave ('' when it is): the message of :class:`Weave`'s checks
    (yarns wider than their spacing, a yarn that cannot pass between two layers, ...)."""
    try:
        sample_weave(weave, m)
    except ValueError as err:
        return str(err)
    return ""


def probe_multipliers(n_random: int = 5, seed: int = 7) -> np.ndarray:
    """States that span RANGES: the densest corner (every multiplier at the end of its range
    that brings yarns closest), the loosest one, the middle, and a Latin hypercube of
    ``n_random`` (its own seed, apart from the samples')."""
    lo = np.array([r[0] for r in RANGES.values()])
    hi = np.array([r[1] for r in RANGES.values()])
    spacing = np.array(["spacing" in k for k in RANGES])
    close = np.where(spacing, lo, hi)
    loose = np.where(spacing, hi, lo)
    return np.concatenate([np.stack([close, loose, (lo + hi) / 2]), latin_hypercube(n_random, seed=seed)])


def clearance_samples(rves, n_samples: int = 2048, margin: float = 0.25) -> np.ndarray:
    """For :func:`jaxweave.clearance.weft_warp_clearance` over a family of similar RVEs: for every
    (weft, warp), the weft's spine samples that come within its height plus ``margin`` (times
    the smallest radius) of the warp's bounding box, in x2 (nearest image) and in x3, in any of
    ``rves``. Elsewhere the distance to the ellipse exceeds the weft's half-height by more than
    the margin, and a weft's clearance is never above zero by more than that (it touches a warp at
    every passage point): its least value lies in these samples. Shape (n_weft, n_warp, L),
    padded with -1."""
    keep = None
    for rve in rves:
        warp, weft = rve.groups
        u = jnp.arange(n_samples) / n_samples
        pts = np.asarray(jax.vmap(lambda y: jax.vmap(y.spine.evaluate)(u))(weft.yarns))[..., 1:]
        centre = np.asarray(warp.yarns.spine.points[:, 0, 1:])
        grow = np.asarray(weft.yarns.section.b).max(axis=1)[:, None, None] + margin * float(rve.min_radius())
        half = np.stack([np.asarray(warp.yarns.section.a).max(axis=1), np.asarray(warp.yarns.section.b).max(axis=1)],
                        axis=-1)
        d = pts[:, None, :, :] - centre[None, :, None, :]
        l2 = float(rve.lengths[1])
        d[..., 0] -= l2 * np.round(d[..., 0] / l2)
        near = np.all(np.abs(d) <= half[None, :, None, :] + grow[..., None], axis=-1)
        keep = near if keep is None else keep | near
    return padded_indices(keep)


class Evaluator:
    """The geometry of many samples of one weave: one jitted, vmapped function per chunk size.

    Candidate pairs for the gap are those of the densest state (every multiplier at the end of
    its range that brings yarns closest), grown by a margin, so that they hold for every sample.
    Each pair's gap is measured on the surface samples that hold its least distance in any of
    :func:`probe_multipliers`' states (:func:`jaxweave.properties.gap_samples`), a few percent of
    the grid, each sample's foot on the other spine found by a few Newton steps from its feet in
    those states (not the projection's whole search: 66 -> 8 ms a sample on layer-to-layer);
    ``dense=True`` measures the whole grid with the full projection (the reference). The weft paths' clearance
    of the warp yarns (:func:`jaxweave.clearance.weft_warp_clearance`, the check ``build_rve`` skips
    under ``vmap``) is evaluated too: a sample whose path goes through a warp yarn is recorded as
    failed."""

    def __init__(self, weave: Weave, contact_tol: float = 1e-3, n_u: int = 48, n_v: int = 16,
                 n_refine: int = 16, dense: bool = False):
        from .contact import candidate_pairs

        if weave.crimp == "both":
            raise ValueError(
                "crimp: batch samples the nominal geometry of the 2.1 construction (weft round straight warp"
                " yarns); a weave with crimp = 'both' needs inflate for every sample, which batch does not run"
            )
        self.weave = weave
        self.p0 = default_params(weave)
        # Jitted: build_rve's clearance check (concrete parameters only) is for single weaves.
        build = jax.jit(lambda m: build_rve(weave, sample_params(self.p0, m)))
        probes = probe_multipliers()
        closest = build(jnp.asarray(probes[0]))
        self.pairs = candidate_pairs(closest, margin=0.25 * closest.min_radius())
        self.contact_tol = contact_tol * float(closest.min_radius())
        self.n_u, self.n_v, self.n_refine = n_u, n_v, n_refine
        self.samples = self.feet = self.clearance = None
        if not dense:
            rves = [build(jnp.asarray(m)) for m in probes]
            self.clearance = clearance_samples(rves)
            if len(self.pairs):
                self.samples, self.feet = props.gap_samples(rves, self.pairs, n_u, n_v, n_refine, with_feet=True)
        self._one = jax.jit(self._evaluate)
        self._many = jax.jit(jax.vmap(self._evaluate))

    def _evaluate(self, m):
        rve = build_rve(self.weave, sample_params(self.p0, m))
        clearance, _ = weft_warp_clearance(rve, samples=self.clearance)
        cr = props.crimp(rve)
        gap, per_pair = props.min_gap(rve, self.pairs, n_u=self.n_u, n_v=self.n_v, n_refine=self.n_refine,
                                      samples=self.samples, feet=self.feet)
        yarn_vf, fibre_vf = props.volume_fractions(rve)
        return jnp.stack([
            yarn_vf,
            fibre_vf,
            jnp.mean(cr),
            jnp.max(cr),
            gap,
            jnp.maximum(0.0, -gap),
            jnp.sum(per_pair < self.contact_tol).astype(float),
            jnp.min(clearance),
        ])

    def one(self, m) -> np.ndarray:
        """One sample through the jitted single-sample function."""
        return np.asarray(self._one(jnp.asarray(m, dtype=float)))

    def many(self, ms) -> np.ndarray:
        """A chunk of samples through one vmapped call."""
        return np.asarray(self._many(jnp.asarray(ms, dtype=float)))


def evaluate_batch(weave: Weave, multipliers: np.ndarray, out_dir: str, chunk: int = 100,
                   progress=print) -> dict:
    """Evaluate every sample (resumable by chunk) and write ``samples.npz`` and ``samples.csv``."""
    os.makedirs(os.path.join(out_dir, "chunks"), exist_ok=True)
    n = len(multipliers)
    errors = [check_sample(weave, m) for m in multipliers]
    ok = np.array([not e for e in errors])
    values = np.full((n, len(COLUMNS)), np.nan)
    evaluator = None
    done = skipped = 0
    t0 = time.perf_counter()
    for start in range(0, n, chunk):
        path = os.path.join(out_dir, "chunks", f"{start // chunk:04d}.npz")
        idx = np.arange(start, min(n, start + chunk))
        done_before = _read_chunk(path, idx, multipliers[idx])
        if done_before is not None:
            values[idx] = done_before
            skipped += len(idx)
            continue
        if evaluator is None:
            evaluator = Evaluator(weave)
        sel = idx[ok[idx]]
        if len(sel):
            batch = multipliers[sel]
            pad = np.concatenate([batch, np.repeat(batch[:1], chunk - len(batch), axis=0)])  # one shape
            values[sel] = evaluator.many(pad)[: len(sel)]
        _write_chunk(path, idx, multipliers[idx], values[idx])
        done += len(idx)
        progress(f"samples {min(n, start + chunk)}/{n}")
    bad_eval = ok & ~np.all(np.isfinite(values), axis=1)
    for i in np.flatnonzero(bad_eval):
        errors[i] = "geometry: non-finite result"
    tol = 1e-7 * float(np.min(weave.weft_height))
    through = ok & ~bad_eval & (values[:, COLUMNS.index("weft_clearance")] < -tol)
    for i in np.flatnonzero(through):
        errors[i] = "coding: a weft path goes through a warp yarn at these dimensions"
    ok &= ~(bad_eval | through)
    table = {"index": np.arange(n), "ok": ok, "error": np.array(errors), **dict(zip(RANGES, multipliers.T)),
             **dict(zip(COLUMNS, values.T))}
    with atomic_path(os.path.join(out_dir, "samples.npz")) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **table)
    _write_csv(os.path.join(out_dir, "samples.csv"), table)
    return {"n": n, "evaluated": done, "skipped": skipped, "ok": int(ok.sum()), "wall_s": time.perf_counter() - t0,
            "table": table}


def _read_chunk(path: str, index, multipliers):
    """The values of a chunk written by an earlier run for these samples, or None."""
    if not os.path.exists(path):
        return None
    with np.load(path) as z:
        if np.array_equal(z["index"], index) and np.allclose(z["multipliers"], multipliers):
            return z["values"]
    return None


def _write_chunk(path: str, index, multipliers, values) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, index=index, multipliers=multipliers, values=values)


def _write_csv(path: str, table: dict) -> None:
    keys = list(table)
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(",".join(keys) + "\n")
        for i in range(len(table["index"])):
            fh.write(",".join(_fmt(table[k][i]) for k in keys) + "\n")


def _fmt(x) -> str:
    if isinstance(x, str | np.str_):
        return '"' + str(x).replace('"', "'") + '"'
    if isinstance(x, bool | np.bool_):
        return str(int(x))
    return f"{float(x):.10g}"


# ------------------------------------------------------------------------------------------
# Meshing many samples
# ------------------------------------------------------------------------------------------
def mesh_sample(name: str, m, out_dir: str, mesh_options: dict, fail: bool = False, materials=None) -> dict:
    """Mesh one sample into ``out_dir`` (a fresh process or Dask worker calls this); with
    ``materials``, also homogenise it there (one solver thread: the samples run side by side)."""
    jax.config.update("jax_enable_x64", True)
    from .io import write_mesh_dir
    from .pipeline import mesh_weave

    if fail:
        raise RuntimeError("injected failure (--fail-sample)")
    weave = preset(name)
    out = mesh_weave(weave, sample_params(default_params(weave), jnp.asarray(m, dtype=float)), **mesh_options)
    write_mesh_dir(out_dir, out.mesh, out.quality, out.report, out.rve.n_yarns, out.periodic)
    info = {"n_tets": int(len(out.mesh.tets)), "q_min": float(out.quality.min())}
    if materials is not None:
        from .homogenise import homogenise

        res = homogenise(out_dir, materials, threads=1, picture=False)
        info["engineering_constants"] = res["engineering_constants"]
    return info


def _mesh_job(args):
    name, i, m, root, options, fail, materials = args
    target = os.path.join(root, f"{i:05d}")
    try:
        info = mesh_sample(name, m, target, options, fail, materials)
        return i, True, info
    except Exception as err:  # recorded, never fatal for the batch
        record = {"sample": i, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}
        with atomic_path(os.path.join(root, f"{i:05d}.error.json")) as tmp, open(tmp, "w") as fh:
            json.dump(record, fh, indent=2)
        return i, False, record


def mesh_batch(name: str, multipliers, indices, out_dir: str, mesh_options: dict, workers: int = 2,
               scheduler: str | None = None, fail_sample: int | None = None, progress=print,
               materials=None) -> dict:
    """Mesh the samples ``indices`` (skipping finished ones; with ``materials`` also homogenise each,
    :func:`jaxweave.homogenise.homogenise`); returns counts and per-sample results."""
    root = os.path.join(out_dir, "meshes")
    os.makedirs(root, exist_ok=True)
    todo = []
    done = "homogenised.json" if materials is not None else "report.json"
    for i in indices:
        if os.path.exists(os.path.join(root, f"{i:05d}", done)):
            continue
        err = os.path.join(root, f"{i:05d}.error.json")
        if os.path.exists(err):
            os.remove(err)  # a failed sample is retried
        todo.append((name, int(i), np.asarray(multipliers[i]).tolist(), root, mesh_options, i == fail_sample,
                     materials))
    results = []
    t0 = time.perf_counter()
    if scheduler is not None:
        from dask.distributed import Client, as_completed

        client = Client(scheduler) if isinstance(scheduler, str) else scheduler
        futures = client.map(_mesh_job, todo, pure=False)
        for fut in as_completed(futures):
            results.append(fut.result())
            progress(f"meshed {len(results)}/{len(todo)}")
        if isinstance(scheduler, str):
            client.close()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for fut in as_completed([pool.submit(_mesh_job, job) for job in todo]):
                results.append(fut.result())
                progress(f"meshed {len(results)}/{len(todo)}")
    return {
        "requested": len(indices),
        "skipped": len(indices) - len(todo),
        "meshed": sum(1 for r in results if r[1]),
        "failed": sorted(r[0] for r in results if not r[1]),
        "wall_s": time.perf_counter() - t0,
    }


#: The engineering constants ``--homogenise`` adds to the samples table, as columns of these names.
HOMOGENISED = ("E1", "E2", "E3", "G23", "G13", "G12", "nu12", "nu13", "nu23")


def add_homogenised_columns(out_dir: str) -> dict:
    """Add the engineering constants of every homogenised sample (``meshes/NNNNN/homogenised.json``)
    to ``samples.npz`` and ``samples.csv`` as columns ``E1`` ... ``nu23`` (NaN where a sample has
    none); returns the table."""
    with np.load(os.path.join(out_dir, "samples.npz")) as z:
        table = dict(z)
    cols = {k: np.full(len(table["index"]), np.nan) for k in HOMOGENISED}
    for i in table["index"]:
        path = os.path.join(out_dir, "meshes", f"{int(i):05d}", "homogenised.json")
        if os.path.exists(path):
            with open(path) as fh:
                constants = json.load(fh)["engineering_constants"]
            for k in HOMOGENISED:
                cols[k][i] = constants[k]
    table.update(cols)
    with atomic_path(os.path.join(out_dir, "samples.npz")) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **table)
    _write_csv(os.path.join(out_dir, "samples.csv"), table)
    return table


def weave_mesh_options(weave: Weave, size: float, envelope: float) -> dict:
    """Mesher options (absolute lengths) from ``size`` and ``envelope`` in smallest section radii."""
    r = build_rve(weave).min_radius()
    return {"size": size * r, "mesher": TetWild(envelope=envelope * r), "threads": 1}


#: The voxel grid of ``--homogenise fft`` (samples of one weave share it, so one compiled program).
FFT_SHAPE = (32, 32, 16)


def add_fft_columns(weave: Weave, out_dir: str, materials, shape=FFT_SHAPE, chunk: int = 4, progress=print) -> dict:
    """Add the engineering constants of every valid sample by the FFT scheme
    (:func:`jaxweave.spectral.homogenise_fft`, no mesh) to ``samples.npz`` and ``samples.csv`` as
    columns ``fft_E1`` ... ``fft_nu23`` (NaN for invalid samples), ``chunk`` samples per vmapped
    call (resumable: ``fft/NNNN.npz``). The geometry is the sample's RVE as the other columns
    describe it (not made contact-free; where yarns overlap, the voxel fractions share the overlap)
    in the box of the mesher: a resin layer of half the default mesh size (of the nominal smallest
    radius) above and below. Conjugate gradients to 1e-6 (as ``jaxweave homogenise --fft``).
    Returns the table."""
    from .materials import engineering_constants
    from .mesh.volume import DEFAULT_SIZE
    from .mesh.volume.tetwild import mesh_box
    from .spectral import homogenise_fft

    with np.load(os.path.join(out_dir, "samples.npz")) as z:
        table = dict(z)
    p0 = default_params(weave)
    size = DEFAULT_SIZE * build_rve(weave).min_radius()  # of the nominal weave: one box rule for all

    def stiffness(m):
        rve = build_rve(weave, sample_params(p0, m))
        lo, hi = mesh_box(rve, size)
        return homogenise_fft(rve, materials, shape, lo, hi, rtol=1e-6, capacity=None)  # no broad phase under vmap

    many = jax.jit(jax.vmap(stiffness))
    names = [f"fft_{k}" for k in HOMOGENISED]
    cols = np.full((len(table["index"]), len(names)), np.nan)
    valid = np.flatnonzero(table["ok"])
    os.makedirs(os.path.join(out_dir, "fft"), exist_ok=True)
    t0 = time.perf_counter()
    for start in range(0, len(valid), chunk):
        idx = valid[start : start + chunk]
        path = os.path.join(out_dir, "fft", f"{start // chunk:04d}.npz")
        ms = np.stack([table[k][idx] for k in RANGES], axis=1)
        done_before = _read_chunk(path, idx, ms)
        if done_before is not None:
            cols[idx] = done_before
            continue
        pad = np.concatenate([ms, np.repeat(ms[:1], chunk - len(ms), axis=0)])  # one shape
        c = np.asarray(many(jnp.asarray(pad)))[: len(ms)]
        cols[idx] = [[engineering_constants(ci)[k] for k in HOMOGENISED] for ci in c]
        _write_chunk(path, idx, ms, cols[idx])
        progress(f"FFT homogenised {min(len(valid), start + chunk)}/{len(valid)} "
                 f"({time.perf_counter() - t0:.0f} s)")
    table.update(dict(zip(names, cols.T)))
    with atomic_path(os.path.join(out_dir, "samples.npz")) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **table)
    _write_csv(os.path.join(out_dir, "samples.csv"), table)
    return table


def run_batch(name: str, n: int = 200, seed: int = 0, chunk: int = 100, out: str = "out/batch", mesh: int = 0,
              workers: int = 2, scheduler: str | None = None, size: float | None = None,
              envelope: float | None = None, homogenise: str | None = None, materials=None, shape=None,
              progress=print) -> int:
    """``jaxweave batch``: ``n`` Latin-hypercube samples of the preset ``name`` evaluated into
    ``out`` (:func:`evaluate_batch`), the first ``mesh`` valid ones meshed (:func:`mesh_batch`),
    and with ``homogenise`` (``"calculix"``: the meshed samples; ``"fft"``: every valid sample,
    :func:`add_fft_columns`) their engineering constants added to the rows. Prints a summary;
    returns the exit code (1 if a sample failed to mesh)."""
    from .mesh.volume import DEFAULT_ENVELOPE, DEFAULT_SIZE

    if name.lower().endswith(".tg3"):
        raise ValueError(f"preset: {name!r} is a TexGen model; batch samples a preset's weave parameters (widths, "
                         "spacings, layer spacing), which a .tg3 does not have: give a preset name")
    weave = preset(name)
    if homogenise == "calculix" and not mesh:
        raise ValueError("--homogenise: needs --mesh N (the samples to mesh) and --materials FILE")
    if homogenise is not None and materials is None:
        raise ValueError("--homogenise: needs --materials FILE")
    if shape is not None and homogenise != "fft":
        raise ValueError("--shape: the voxel grid of --homogenise fft")
    if n < 1:
        raise ValueError(f"--n: need at least one sample, got {n}")
    if chunk < 1:
        raise ValueError(f"--chunk: need at least one sample per call, got {chunk}")
    ms = latin_hypercube(n, seed)
    res = evaluate_batch(weave, ms, out, chunk, progress)
    print(f"{name}: {res['n']} samples, {res['ok']} valid, {res['evaluated']} evaluated "
          f"({res['skipped']} from an earlier run) in {res['wall_s']:.1f} s; table {out}/samples.npz")
    if homogenise == "fft":
        t0 = time.perf_counter()
        add_fft_columns(weave, out, materials, FFT_SHAPE if shape is None else shape, progress=progress)
        print(f"FFT engineering constants of the {res['ok']} valid samples in {time.perf_counter() - t0:.1f} s: "
              f"columns fft_E1 ... fft_nu23 of {out}/samples.csv")
    if not mesh:
        return 0
    options = weave_mesh_options(weave, DEFAULT_SIZE if size is None else size,
                                 DEFAULT_ENVELOPE if envelope is None else envelope)
    valid = np.flatnonzero(res["table"]["ok"])[:mesh]
    calculix = materials if homogenise == "calculix" else None
    done = mesh_batch(name, ms, valid, out, options, workers, scheduler, progress=progress, materials=calculix)
    print(f"meshes: {done['meshed']} meshed, {done['skipped']} already there, failed {done['failed']}, "
          f"{done['wall_s']:.1f} s; in {out}/meshes")
    if calculix is not None:
        add_homogenised_columns(out)
        print(f"engineering constants of the homogenised samples: columns E1 ... nu23 of {out}/samples.csv")
    return 1 if done["failed"] else 0
