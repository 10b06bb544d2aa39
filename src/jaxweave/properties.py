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
    "volume_fractions",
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
    return volume_fractions(rve)[0]


def fibre_volume_fraction(rve: RVE):
    """Sum of (packing fraction x yarn volume) over the box volume."""
    return volume_fractions(rve)[1]


@cached_jit
def volume_fractions(rve: RVE):
    """``(yarn, fibre)`` volume fractions from one computation of the yarn volumes (the batch's
    table has both)."""
    volumes = yarn_volumes(rve)
    packing = _per_yarn(rve, lambda g: g.packing)
    return jnp.sum(volumes) / rve.box_volume(), jnp.sum(packing * volumes) / rve.box_volume()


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


#: Newton steps of :func:`jaxweave.projection.project_near` from a batch's foot guesses
#: (:func:`gap_samples` ``with_feet``): from a guess within a few percent of a knot interval,
#: quadratic convergence reaches rounding in three; one more for margin.
NEAR_STEPS = 4


def _sample_measures(y_src, y_dst, r, uv, axis, period, near=None):
    """The source's surface points at ``uv`` (C, 2), wrapped to the target's nearest image, their
    feet on the target's spine (Eq. 4) and their radial measure (Eq. 5) against the target.

    ``near`` (C, 3), where given, holds each sample's foot guess and the bracket it stays in
    (``u0, lower, upper``): the feet then come from :data:`NEAR_STEPS` Newton steps
    (:func:`jaxweave.projection.project_near`), not the full search of
    :func:`jaxweave.projection.project`."""
    pts = jax.vmap(y_src.surface)(uv[:, 0], uv[:, 1])
    pts = jax.vmap(lambda p: _proj.wrap_transverse(p, r, axis, period))(pts)
    if near is None:
        feet = jax.vmap(lambda p: _proj.project(y_dst, p)[0])(pts)
    else:
        feet = jax.vmap(lambda p, g: _proj.project_near(y_dst, p, g[0], g[1], g[2], NEAR_STEPS))(pts, near)
    return pts, feet, jax.vmap(lambda p, u: _proj.radial_measure_at(y_dst, p, u))(pts, feet)


@partial(jax.jit, static_argnums=(4,))
def _pair_measures(ys, yd, ref, period, axis: int, uv):
    """The feet and radial measures of every sample ``uv`` (rows, C, 2) of each source against
    its target."""
    return jax.vmap(lambda a, b, r, w: _sample_measures(a, b, r, w, axis, period)[1:])(ys, yd, ref, uv)


@partial(jax.jit, static_argnums=(4, 7))
def _pair_min_distance(ys, yd, ref, period, axis: int, uv, valid, n_refine: int, near=None):
    """For each pair (batched source yarn, batched target yarn), the minimum signed distance of
    the source's surface samples ``uv`` (rows, C, 2; those with ``valid`` False left out) to the
    target (nearest periodic image).

    Every sample gets the cheap radial measure of Eq. 5; the true distance (in the section plane
    of the same foot) is computed for the ``n_refine`` samples with the smallest measure, where
    the minimum lies. ``near`` (rows, C, 3): foot guesses and brackets (see
    :func:`_sample_measures`)."""

    def one_pair(y_src, y_dst, r, uv_row, ok, near_row):
        pts, feet, rho = _sample_measures(y_src, y_dst, r, uv_row, axis, period, near_row)
        _, best = jax.lax.top_k(-jnp.where(ok, rho, jnp.inf), n_refine)
        d = jax.vmap(lambda p, u: _proj.signed_distance_at(y_dst, p, u))(pts[best], feet[best])
        return jnp.min(jnp.where(ok[best], d, jnp.inf))

    if near is None:
        return jax.vmap(lambda *a: one_pair(*a, None))(ys, yd, ref, uv, valid)
    return jax.vmap(one_pair)(ys, yd, ref, uv, valid, near)


def _batch_rows(samples, rows, n_batch):
    """``samples`` rows of a :class:`PairBatch` (``rows``), padded with its first row's to the
    batch's ``n_batch`` (as :func:`jaxweave.rve.pair_chunks` pads its yarns)."""
    idx = samples[rows]
    return np.concatenate([idx, np.repeat(idx[:1], n_batch - len(rows), axis=0)])


def _sample_rows(rve: RVE, pairs, n_u: int, n_v: int, samples=None, feet=None):
    """The ordered pair rows of :func:`min_gap` (each pair, then each pair reversed) as
    :class:`jaxweave.rve.PairBatch` es with the (u, v) of each row's samples, their mask and
    their rows of ``feet`` (``None`` where not given)."""
    both = np.concatenate([pairs, pairs[:, ::-1]])
    grid = _grid(n_u, n_v)
    if samples is None:
        samples = np.broadcast_to(np.arange(n_u * n_v), (len(both), n_u * n_v))
    for batch in pair_chunks(rve, both, samples.shape[1]):
        n_batch = jax.tree.leaves(batch.sources)[0].shape[0]
        idx = _batch_rows(samples, batch.rows, n_batch)
        near = None if feet is None else jax.device_put(_batch_rows(feet, batch.rows, n_batch))
        yield batch, jax.device_put(grid[np.maximum(idx, 0)]), jax.device_put(idx >= 0), near


def min_gap(rve: RVE, pairs: np.ndarray | None = None, n_u: int = 96, n_v: int = 32, n_refine: int = 64,
            samples: np.ndarray | None = None, feet: np.ndarray | None = None):
    """Smallest gap between yarn surfaces: the minimum, over sampled surface points of each yarn
    of every candidate pair, of the signed distance to the other yarn (negative = overlap).

    The distance is measured in the other yarn's section plane (Eq. 5's plane), a sampled
    estimate of the true 3D gap. ``samples`` (from :func:`gap_samples`) limits each pair to the
    samples of the n_u x n_v grid that can hold its least distance; ``None`` measures them all.
    ``feet`` (with ``samples``, from :func:`gap_samples` ``with_feet``): each sample's foot guess
    and bracket on the other yarn's spine, so that its foot takes a few Newton steps, not the
    projection's search. Returns ``(gap, per_pair (n_pairs,))``."""
    if pairs is None:
        from .contact import candidate_pairs

        pairs = candidate_pairs(rve, margin=0.25 * float(jnp.min(rve.lengths[:2])))
    if len(pairs) == 0:
        return jnp.inf, jnp.zeros(0)
    pairs = np.asarray(pairs)
    if feet is not None and (samples is None or np.shape(feet) != np.shape(samples) + (3,)):
        raise ValueError(f"feet: shape {np.shape(feet)} is not that of samples plus (3,) (gap_samples with_feet "
                         "gives both)")
    per_row = jnp.full(2 * len(pairs), jnp.inf)
    for (rows, ys, yd, ref, axis, period), uv, valid, near in _sample_rows(rve, pairs, n_u, n_v, samples, feet):
        d = _pair_min_distance(ys, yd, ref, period, axis, uv, valid, min(n_refine, uv.shape[1]), near)
        per_row = per_row.at[rows].set(d[: len(rows)])
    per_pair = jnp.minimum(per_row[: len(pairs)], per_row[len(pairs) :])
    return jnp.min(per_pair), per_pair


def gap_samples(rves, pairs: np.ndarray, n_u: int = 96, n_v: int = 32, n_refine: int = 64,
                grow: int = 1, with_feet: bool = False):
    """The samples :func:`min_gap` needs for a family of similar RVEs (a batch's samples).

    For every row of :func:`min_gap` (each pair, then each pair reversed), the union over
    ``rves`` (states that span the family) of the ``n_refine`` samples of least radial measure,
    grown by ``grow`` grid steps in u and v (both periodic): where the least distance lies in any
    state between them. Returns indices into the n_u x n_v grid, shape (2 n_pairs, C), padded
    with -1. :func:`min_gap` with them equals the full grid's wherever each state's
    ``n_refine`` least measures fall inside the union (the batch's test checks it on samples
    drawn apart from the states).

    With ``with_feet``, also each kept sample's foot on the other yarn's spine (Eq. 4) for
    :func:`min_gap`'s ``feet``, shape (2 n_pairs, C, 3): the mean of its feet over the states,
    and a bracket that holds them all, widened by half its width and :data:`FOOT_MARGIN` either
    side (a state between the given ones has its foot in between)."""
    pairs = np.asarray(pairs)
    keep = np.zeros((2 * len(pairs), n_u, n_v), dtype=bool)
    feet = np.zeros((len(rves), 2 * len(pairs), n_u * n_v))
    for s, rve in enumerate(rves):
        for (rows, ys, yd, ref, axis, period), uv, _, _ in _sample_rows(rve, pairs, n_u, n_v):
            foot, rho = (np.asarray(x)[: len(rows)] for x in _pair_measures(ys, yd, ref, period, axis, uv))
            feet[s, rows] = foot
            near = np.argsort(rho, axis=1, kind="stable")[:, :n_refine]
            k = keep[rows].reshape(len(rows), -1)
            np.put_along_axis(k, near, True, axis=1)
            keep[rows] = k.reshape(len(rows), n_u, n_v)
    for _ in range(grow):
        keep = keep | np.roll(keep, 1, 1) | np.roll(keep, -1, 1)
        keep = keep | np.roll(keep, 1, 2) | np.roll(keep, -1, 2)
    idx = padded_indices(keep.reshape(len(keep), -1))
    if not with_feet:
        return idx
    # The spine parameter is a real number (a period per unit): the feet of the states unwrapped
    # to the first state's period before they are compared.
    feet = feet[0] + (feet - feet[0] - np.round(feet - feet[0]))
    at = np.take_along_axis(feet, np.maximum(idx, 0)[None], axis=2)  # (n_states, rows, C)
    lo, hi = at.min(axis=0), at.max(axis=0)
    widen = 0.5 * (hi - lo) + FOOT_MARGIN
    return idx, np.stack([at.mean(axis=0), lo - widen, hi + widen], axis=-1)


#: Added either side of a batch's foot brackets (:func:`gap_samples`), in spine parameter (one
#: period per unit).
FOOT_MARGIN = 1e-3


def summary(rve: RVE, weave=None) -> dict:
    """Plain-Python summary: yarns, families, box, volume fractions, crimp, minimum gap and the
    contact report (:func:`jaxweave.contact.detect_contacts`, whose surface samples also give the
    minimum gap: one compiled distance kernel, not two)."""
    from .contact import detect_contacts

    vf, ff = (float(x) for x in volume_fractions(rve))  # one compiled program for both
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
