"""Differentiable properties of an RVE: yarn and fibre volume fractions, crimp, minimum gap.

All are ``jax.grad``-able with respect to :class:`jaxweave.rve.WeaveParams` (and anything else
the RVE's arrays are built from)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import projection as _proj
from ._programs import cached_jit
from .rve import RVE, pair_chunks

__all__ = [
    "yarn_volumes",
    "yarn_volume_fraction",
    "fibre_volume_fraction",
    "crimp",
    "min_gap",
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


def _surface_samples(yarn, n_u: int, n_v: int):
    u = (jnp.arange(n_u) + 0.5) / n_u
    v = jnp.arange(n_v) / n_v
    uu, vv = jnp.meshgrid(u, v, indexing="ij")
    return jax.vmap(yarn.surface)(uu.ravel(), vv.ravel())


@partial(jax.jit, static_argnums=(4, 5, 6, 7))
def _pair_min_distance(ys, yd, ref, period, axis: int, n_u: int, n_v: int, n_refine: int):
    """For each pair (batched source yarn, batched target yarn), the minimum signed distance of
    the source's surface samples to the target (nearest periodic image).

    Every sample gets the cheap radial measure of Eq. 5; the true distance is computed for the
    ``n_refine`` samples with the smallest measure, where the minimum lies."""

    def one_pair(y_src, y_dst, r):
        pts = _surface_samples(y_src, n_u, n_v)
        pts = jax.vmap(lambda p: _proj.wrap_transverse(p, r, axis, period))(pts)
        rho = jax.vmap(lambda p: _proj.radial_measure(y_dst, p))(pts)
        _, near = jax.lax.top_k(-rho, n_refine)
        return jnp.min(jax.vmap(lambda p: _proj.signed_distance(y_dst, p))(pts[near]))

    return jax.vmap(one_pair)(ys, yd, ref)


def min_gap(rve: RVE, pairs: np.ndarray | None = None, n_u: int = 96, n_v: int = 32, n_refine: int = 64):
    """Smallest gap between yarn surfaces: the minimum, over sampled surface points of each yarn
    of every candidate pair, of the signed distance to the other yarn (negative = overlap).

    The distance is measured in the other yarn's section plane (Eq. 5's plane), a sampled
    estimate of the true 3D gap. Returns ``(gap, per_pair (n_pairs,))``."""
    if pairs is None:
        from .contact import candidate_pairs

        pairs = candidate_pairs(rve, margin=0.25 * float(jnp.min(rve.lengths[:2])))
    if len(pairs) == 0:
        return jnp.inf, jnp.zeros(0)
    pairs = np.asarray(pairs)
    both = np.concatenate([pairs, pairs[:, ::-1]])  # each side's samples against the other
    per_row = jnp.full(len(both), jnp.inf)
    for rows, ys, yd, ref, axis, period in pair_chunks(rve, both, n_u * n_v):
        d = _pair_min_distance(ys, yd, ref, period, axis, n_u, n_v, n_refine)
        per_row = per_row.at[rows].set(d[: len(rows)])
    per_pair = jnp.minimum(per_row[: len(pairs)], per_row[len(pairs) :])
    return jnp.min(per_pair), per_pair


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
