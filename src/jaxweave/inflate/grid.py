"""The node grid of the scale fields: its stations, their rays, and node fields from limits.

A yarn's deformed section is a radial scale field on ``n_u`` stations along the spine times
``n_theta`` angles; the stop rule evaluates it on that grid refined ``refine`` times in each
direction. This module gives the stations' frames and rays on both grids, and turns the limits
found on the refined grid into node fields whose bilinear interpolant stays within every limit
(the conforming step), then into the deformed RVE.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._programs import cached_jit
from ..rve import RVE
from ..section import EllipseSection

__all__ = [
    "NodeGrid",
    "group_lengths",
    "node_grid",
    "station_frames",
    "station_rays",
    "grid_rays",
    "enlarged",
    "node_scales",
    "assemble_limits",
    "nominal_field",
    "node_fields",
    "deformed_rve",
]


@dataclass(frozen=True)
class NodeGrid:
    """Node counts of the scale fields: ``n_u[g]`` stations along the spine for group ``g`` and
    ``n_theta`` angles around every section."""

    n_u: tuple
    n_theta: int


def node_grid(rve: RVE, n_theta: int = 24, cell: float | None = None) -> NodeGrid:
    """Square-ish cells: ``n_theta`` angles, and stations along each group's longest spine
    spaced by ``cell`` (default, per group: its smallest section's perimeter over ``n_theta``)."""
    if n_theta < 8:
        raise ValueError(f"n_theta: need at least 8 angles around a section, got {n_theta}")
    if cell is not None and not cell > 0:
        raise ValueError(f"cell: must be > 0, got {cell}")
    n_u = []
    for g, lengths in zip(rve.groups, group_lengths(rve)):
        if cell is None:
            a = float(np.asarray(g.yarns.section.a).min())
            b = float(np.asarray(g.yarns.section.b).min())
            step = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b))) / n_theta  # Ramanujan
        else:
            step = cell
        n_u.append(int(max(8, np.ceil(float(np.max(np.asarray(lengths))) / step))))
    return NodeGrid(tuple(n_u), int(n_theta))


@cached_jit
def group_lengths(rve: RVE):
    """Per yarn group, the arc length of one period of each of its spines (one compiled call)."""
    return [jax.vmap(lambda y: y.spine.length())(g.yarns) for g in rve.groups]


def station_frames(yarn, n_u, refine: int = 1):
    """Per spine station of the node grid refined ``refine`` times: its parameter and
    ``(M, e1, e3, a, b)`` (spine point, section axes, radii), shapes (S,) and (S, 3) x 3, (S,) x 2."""
    u = jnp.arange(n_u * refine) / (n_u * refine)

    def one(ui):
        e1, _, e3 = yarn.spine.frame(ui)
        a, b = yarn.section.radii(ui)
        return yarn.spine.evaluate(ui), e1, e3, a, b

    return u, jax.vmap(one)(u)


def station_rays(yarn, u, frames, n_angles: int):
    """Spine points and nominal radial vectors of the stations ``u`` (with their ``frames`` from
    :func:`station_frames`) at ``n_angles`` uniform angles, (S, T, 3) each, and the nominal scale
    field there (S, T) (1 on an ellipse; a nominal section deformed already, e.g. a power
    ellipse, otherwise: the vectors include it)."""
    m, e1, e3, a, b = frames
    th = 2 * jnp.pi * jnp.arange(n_angles) / n_angles
    r0 = jax.vmap(lambda ui: yarn.section.scale_at(ui, th))(u)
    d = r0[:, :, None] * (
        (a[:, None] * jnp.cos(th)[None, :])[:, :, None] * e1[:, None, :]
        + (b[:, None] * jnp.sin(th)[None, :])[:, :, None] * e3[:, None, :]
    )
    return jnp.broadcast_to(m[:, None, :], d.shape), d, r0


def grid_rays(yarn, n_u, n_theta, refine: int = 1):
    """Spine points, nominal radial vectors and nominal scales on the node grid refined
    ``refine`` times in each direction: (n_u * refine, n_theta * refine, 3) x 2 and (.., ..)."""
    u, frames = station_frames(yarn, n_u, refine)
    return station_rays(yarn, u, frames, n_theta * refine)


def _upsample(scale, refine: int):
    """Bilinear, periodic values of node fields (n, n_u, n_t) on the refined grid."""
    w = jnp.arange(refine) / refine
    nxt_u = jnp.roll(scale, -1, axis=1)
    su = scale[:, :, None, :] * (1 - w)[None, None, :, None] + nxt_u[:, :, None, :] * w[None, None, :, None]
    su = su.reshape(scale.shape[0], -1, scale.shape[2])  # (n, n_u R, n_t)
    nxt_t = jnp.roll(su, -1, axis=2)
    st = su[:, :, :, None] * (1 - w) + nxt_t[:, :, :, None] * w
    return st.reshape(scale.shape[0], su.shape[1], -1)


def _corner_min(lam, refine: int):
    """Each node's smallest factor over the refined samples it carries weight for: lam
    (n, n_u R, n_t R) -> (n, n_u, n_t)."""
    n, nu_r, nt_r = lam.shape
    x = lam.reshape(n, nu_r // refine, refine, nt_r // refine, refine)
    out = x.min(axis=(2, 4))  # the lower-left corner weighs every sample of its cell
    if refine > 1:
        out = jnp.minimum(out, jnp.roll(x[:, :, 1:, :, :].min(axis=(2, 4)), 1, axis=1))
        out = jnp.minimum(out, jnp.roll(x[:, :, :, :, 1:].min(axis=(2, 4)), 1, axis=2))
        out = jnp.minimum(out, jnp.roll(x[:, :, 1:, :, 1:].min(axis=(2, 4)), (1, 1), axis=(1, 2)))
    return out


def enlarged(yarns, offset):
    """The nominal sections of ``yarns`` grown by ``offset`` in both radii (a nominal scale
    field, if any, kept)."""
    return eqx.tree_at(lambda y: (y.section.a, y.section.b), yarns,
                       (yarns.section.a + offset, yarns.section.b + offset))


@cached_jit(static_argnums=(1, 2, 3))
def node_scales(fine_limit, n_u, n_theta, refine):
    """Node scales (n, n_u n_t) from the limits on the refined grid (n, n_u n_t R^2): the limits
    at the nodes, lowered so that the bilinear field stays within every refined limit."""
    n = fine_limit.shape[0]
    fine = fine_limit.reshape(n, n_u * refine, n_theta * refine)
    scale = fine[:, ::refine, ::refine]
    lam = jnp.minimum(1.0, fine / _upsample(scale, refine))
    return (scale * _corner_min(lam, refine)).reshape(n, -1)


@cached_jit
def _scatter_min(field, li, ist, vals):
    """``field`` (n, S, T) lowered to ``vals`` (B, S', T) at the yarns ``li`` (B,) and stations
    ``ist`` (B, S'): repeated yarns combine, stations past the end (padding) are dropped."""
    return field.at[li[:, None], ist].min(vals, mode="drop")


def assemble_limits(rve: RVE, grid: NodeGrid, ordered, per_pair_scale, refine: int):
    """Per group, the limits on the (refined) grid: the minimum over the pairs (1 where none).
    ``per_pair_scale`` yields ``(rows, (ist, vals))`` per batch: the pairs' station indices
    (B, S') (an index past the last station is padding) and their limits (B, S', T)."""
    locate = {k: (gi, li) for gi, g in enumerate(rve.groups) for li, k in enumerate(g.index)}
    scales = [jnp.ones((g.n, grid.n_u[gi] * refine, grid.n_theta * refine)) for gi, g in enumerate(rve.groups)]
    for rows, (ist, vals) in per_pair_scale:  # one batch: sources from a single group
        gi = locate[int(ordered[rows[0], 0])][0]
        li = np.array([locate[int(ordered[r, 0])][1] for r in rows])
        scales[gi] = _scatter_min(scales[gi], li, ist, vals)
    return [x.reshape(x.shape[0], -1) for x in scales]


def nominal_field(yarns, n_u: int, n_theta: int, refine: int = 1):
    """The nominal scale field (a section deformed already, e.g. TexGen's power ellipse) on the
    node grid refined ``refine`` times, shape (n, n_u R * n_t R) in the rays' order; ``None``
    for elliptic sections."""
    if not yarns.section.deformed:
        return None
    u = jnp.arange(n_u * refine) / (n_u * refine)
    th = 2 * jnp.pi * jnp.arange(n_theta * refine) / (n_theta * refine)
    field = jax.vmap(lambda y: jax.vmap(lambda ui: y.section.scale_at(ui, th))(u))(yarns)
    return field.reshape(field.shape[0], -1)


def node_fields(rve: RVE, grid: NodeGrid, fine, refine: int):
    """Per group, the node fields of the deformed sections from the limits on the refined grid
    (factors on the nominal section): the limits times the nominal field, then the conforming
    step (:func:`node_scales`) on that product, which is what the surface interpolates."""
    out = []
    for gi, (g, limit) in enumerate(zip(rve.groups, fine)):
        nominal = nominal_field(g.yarns, grid.n_u[gi], grid.n_theta, refine)
        out.append(node_scales(limit if nominal is None else limit * nominal, grid.n_u[gi], grid.n_theta, refine))
    return out


def deformed_rve(rve: RVE, grid: NodeGrid, fields) -> RVE:
    """The RVE with every section's scale field replaced by ``fields`` on the node grid."""
    groups = []
    for gi, g in enumerate(rve.groups):
        n_u = grid.n_u[gi]
        sec = g.yarns.section
        stations = jnp.broadcast_to(jnp.arange(n_u) / n_u, (g.n, n_u))
        new = EllipseSection(sec.stations, sec.a, sec.b, stations, fields[gi].reshape(g.n, n_u, grid.n_theta))
        groups.append(eqx.tree_at(lambda gg: gg.yarns.section, g, new))
    return rve.with_groups(groups)
