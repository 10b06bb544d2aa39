"""Differentiable properties of an RVE: yarn and fibre volume fractions, crimp, minimum gap.

All are ``jax.grad``-able with respect to :class:`jaxweave.rve.WeaveParams` (and anything else
the RVE's arrays are built from)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import projection as _proj
from ._numerics import padded_indices
from ._programs import cached_jit
from .rve import RVE, pair_chunks

__all__ = [
    "yarn_volumes",
    "yarn_volume_fraction",
    "fibre_volume_fraction",
    "crimp",
    "min_gap",
    "gap_samples",
    "summary",
]


def _per_yarn(rve: RVE, fn):
    """``fn(group)`` -> (n_g,) per group, reassembled in global yarn order."""
    outs = [fn(g) for g in rve.groups]
    order = np.argsort(np.concatenate([np.asarray(g.index) for g in rve.groups]))
    return jnp.concatenate(outs)[order]


@cached_jit
def yarn_volumes(rve: RVE):
    """Volume of every yarn in the cell (one period of it, between the trim planes if the box is
    trimmed in x3, whole if the box is also periodic in x3), shape (n_yarns,)."""
    z_range = (rve.lo[2], rve.hi[2]) if rve.trimmed and not rve.periodic_x3 else None
    return _per_yarn(rve, lambda g: jax.vmap(lambda y: y.volume(z_range=z_range))(g.yarns))


def yarn_volume_fraction(rve: RVE):
    """Sum of the yarn volumes over the box volume."""
    return jnp.sum(yarn_volumes(rve)) / rve.box_volume()


def fibre_volume_fraction(rve: RVE):
    """Sum of (packing fraction x yarn volume) over the box volume."""
    packing = _per_yarn(rve, lambda g: g.packing)
    return jnp.sum(packing * yarn_volumes(rve)) / rve.box_volume()


@cached_jit
def crimp(rve: RVE):
    """Crimp of every yarn: (spine length - straight length) / straight length, per period."""

    def group_crimp(g):
        def one(y):
            straight = jnp.abs(y.spine.period[y.spine.axis])
            return y.spine.length() / straight - 1.0

        return jax.vmap(one)(g.yarns)

    return _per_yarn(rve, group_crimp)


def _grid(n_u: int, n_v: int) -> np.ndarray:
    """The (u, v) of the surface sample grid, shape (n_u n_v, 2): sample ``iu n_v + iv`` sits at
    ``u = (iu + 1/2) / n_u``, ``v = iv / n_v``."""
    uu, vv = np.meshgrid((np.arange(n_u) + 0.5) / n_u, np.arange(n_v) / n_v, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=-1)


def _sample_measures(y_src, y_dst, r, uv, axis, period):
    """The source's surface points at ``uv`` (C, 2), wrapped to the target's nearest image, their
    feet on the target's spine (Eq. 4) and their radial measure (Eq. 5) against the target."""
    pts = jax.vmap(y_src.surface)(uv[:, 0], uv[:, 1])
    pts = jax.vmap(lambda p: _proj.wrap_transverse(p, r, axis, period))(pts)
    feet = jax.vmap(lambda p: _proj.project(y_dst, p)[0])(pts)
    return pts, feet, jax.vmap(lambda p, u: _proj.radial_measure_at(y_dst, p, u))(pts, feet)


@partial(jax.jit, static_argnums=(4,))
def _pair_measures(ys, yd, ref, period, axis: int, uv):
    """The radial measure of every sample ``uv`` (rows, C, 2) of each source against its target."""
    return jax.vmap(lambda a, b, r, w: _sample_measures(a, b, r, w, axis, period)[2])(ys, yd, ref, uv)


@partial(jax.jit, static_argnums=(4, 7))
def _pair_min_distance(ys, yd, ref, period, axis: int, uv, valid, n_refine: int):
    """For each pair (batched source yarn, batched target yarn), the minimum signed distance of
    the source's surface samples ``uv`` (rows, C, 2; those with ``valid`` False left out) to the
    target (nearest periodic image).

    Every sample gets the cheap radial measure of Eq. 5; the true distance (in the section plane
    of the same foot) is computed for the ``n_refine`` samples with the smallest measure, where
    the minimum lies."""

    def one_pair(y_src, y_dst, r, uv_row, ok):
        pts, feet, rho = _sample_measures(y_src, y_dst, r, uv_row, axis, period)
        _, near = jax.lax.top_k(-jnp.where(ok, rho, jnp.inf), n_refine)
        d = jax.vmap(lambda p, u: _proj.signed_distance_at(y_dst, p, u))(pts[near], feet[near])
        return jnp.min(jnp.where(ok[near], d, jnp.inf))

    return jax.vmap(one_pair)(ys, yd, ref, uv, valid)


def _batch_rows(samples, rows, n_batch):
    """``samples`` rows of a :class:`PairBatch` (``rows``), padded with its first row's to the
    batch's ``n_batch`` (as :func:`jaxweave.rve.pair_chunks` pads its yarns)."""
    idx = samples[rows]
    return np.concatenate([idx, np.repeat(idx[:1], n_batch - len(rows), axis=0)])


def _sample_rows(rve: RVE, pairs, n_u: int, n_v: int, samples=None):
    """The ordered pair rows of :func:`min_gap` (each pair, then each pair reversed) as
    :class:`jaxweave.rve.PairBatch` es with the (u, v) of each row's samples and their mask."""
    both = np.concatenate([pairs, pairs[:, ::-1]])
    grid = _grid(n_u, n_v)
    if samples is None:
        samples = np.broadcast_to(np.arange(n_u * n_v), (len(both), n_u * n_v))
    for batch in pair_chunks(rve, both, samples.shape[1]):
        idx = _batch_rows(samples, batch.rows, jax.tree.leaves(batch.sources)[0].shape[0])
        yield batch, jnp.asarray(grid[np.maximum(idx, 0)]), jnp.asarray(idx >= 0)


def min_gap(rve: RVE, pairs: np.ndarray | None = None, n_u: int = 96, n_v: int = 32, n_refine: int = 64,
            samples: np.ndarray | None = None):
    """Smallest gap between yarn surfaces: the minimum, over sampled surface points of each yarn
    of every candidate pair, of the signed distance to the other yarn (negative = overlap).

    The distance is measured in the other yarn's section plane (Eq. 5's plane), a sampled
    estimate of the true 3D gap. ``samples`` (from :func:`gap_samples`) limits each pair to the
    samples of the n_u x n_v grid that can hold its least distance; ``None`` measures them all.
    Returns ``(gap, per_pair (n_pairs,))``."""
    if pairs is None:
        from .contact import candidate_pairs

        pairs = candidate_pairs(rve, margin=0.25 * float(jnp.min(rve.lengths[:2])))
    if len(pairs) == 0:
        return jnp.inf, jnp.zeros(0)
    pairs = np.asarray(pairs)
    per_row = jnp.full(2 * len(pairs), jnp.inf)
    for (rows, ys, yd, ref, axis, period), uv, valid in _sample_rows(rve, pairs, n_u, n_v, samples):
        d = _pair_min_distance(ys, yd, ref, period, axis, uv, valid, min(n_refine, uv.shape[1]))
        per_row = per_row.at[rows].set(d[: len(rows)])
    per_pair = jnp.minimum(per_row[: len(pairs)], per_row[len(pairs) :])
    return jnp.min(per_pair), per_pair


def gap_samples(rves, pairs: np.ndarray, n_u: int = 96, n_v: int = 32, n_refine: int = 64,
                grow: int = 1) -> np.ndarray:
    """The samples :func:`min_gap` needs for a family of similar RVEs (a batch's samples).

    For every row of :func:`min_gap` (each pair, then each pair reversed), the union over
    ``rves`` (states that span the family) of the ``n_refine`` samples of least radial measure,
    grown by ``grow`` grid steps in u and v (both periodic): where the least distance lies in any
    state between them. Returns indices into the n_u x n_v grid, shape (2 n_pairs, C), padded
    with -1. :func:`min_gap` with them equals the full grid's wherever each state's
    ``n_refine`` least measures fall inside the union (the batch's test checks it on samples
    drawn apart from the states)."""
    pairs = np.asarray(pairs)
    keep = np.zeros((2 * len(pairs), n_u, n_v), dtype=bool)
    for rve in rves:
        for (rows, ys, yd, ref, axis, period), uv, _ in _sample_rows(rve, pairs, n_u, n_v):
            rho = np.asarray(_pair_measures(ys, yd, ref, period, axis, uv))[: len(rows)]
            near = np.argsort(rho, axis=1, kind="stable")[:, :n_refine]
            k = keep[rows].reshape(len(rows), -1)
            np.put_along_axis(k, near, True, axis=1)
            keep[rows] = k.reshape(len(rows), n_u, n_v)
    for _ in range(grow):
        keep = keep | np.roll(keep, 1, 1) | np.roll(keep, -1, 1)
        keep = keep | np.roll(keep, 1, 2) | np.roll(keep, -1, 2)
    return padded_indices(keep.reshape(len(keep), -1))


def summary(rve: RVE, weave=None) -> dict:
    """Plain-Python summary: yarns, families, box, volume fractions, crimp, minimum gap and the
    contact report (:func:`jaxweave.contact.detect_contacts`, whose surface samples also give the
    minimum gap: one compiled distance kernel, not two)."""
    from .contact import detect_contacts

    vf = float(yarn_volume_fraction(rve))
    ff = float(fibre_volume_fraction(rve))
    contacts = detect_contacts(rve, weave)  # its samples give the minimum gap too
    gap = contacts.min_gap
    cr = np.asarray(crimp(rve))
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    return {
        "name": getattr(weave, "name", "custom"),
        "n_yarns": rve.n_yarns,
        "families": rve.families(),
        "box": [[float(lo[i]), float(hi[i])] for i in range(3)],
        "yarn_volume_fraction": vf,
        "fibre_volume_fraction": ff,
        "min_gap": float(gap),
        "max_penetration": max(0.0, -float(gap), float(contacts.max_penetration.max(initial=0.0))),
        "crimp_max": float(cr.max()),
        "crimp_mean": float(cr.mean()),
        "contacts": contacts.counts,
        "contact_pairs": contacts.to_dict()["pairs"],
    }
