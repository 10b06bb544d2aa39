"""The smooth variant of inflate-until-contact, and a smooth contact area, for gradients.

The hard stop rule is piecewise: its fields have kinks where a node starts to touch. For
gradient-based studies each node's scale instead minimises a penalised least-squares energy,
solved with optimistix from the hard solution and differentiated through the solve (implicit
adjoint), so that volume fractions and contact areas of the deformed RVE are smooth functions of
the weave parameters.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optimistix as optx

from ..rve import RVE, pair_batches
from .driver import both_ways, pair_modes, shrink_levels
from .grid import NodeGrid, assemble_limits, deformed_rve, enlarged, grid_rays, node_fields
from .stop_rule import exact_limits, meet_function

__all__ = ["smooth_contact_free", "contact_area"]


def _smooth_pair(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels, mu, width):
    """Smooth limits of one ordered pair's (refined) rays: per ray, the ``t`` minimising
    ``E(t) = (t - 1)^2 / 2 + mu (w softplus(-f(t) / w))^2 / 2`` (stay at nominal size, penalise
    meeting ``dst``), found as the root of ``E'(t)`` by optimistix Newton from the hard limit;
    differentiable through the solve (implicit adjoint)."""
    # The hard limits start the solve and carry no derivative: their loops run on inputs
    # without gradients (their chunk loops are forward-mode differentiable only).
    fixed = jax.lax.stop_gradient((src, dst, ref, period))
    hard = exact_limits(fixed[0], fixed[1], fixed[2], axis, fixed[3], mode, n_u, n_theta, refine, levels)[2][0]
    m, d, _ = grid_rays(src, n_u, n_theta, refine)
    m, d = m.reshape(-1, 3), d.reshape(-1, 3)
    f = meet_function(dst, ref, axis, period, mode == 1)
    weight = jnp.where(mode == 2, 0.0, mu)

    def stationarity(t, args):
        mi, di = args

        def energy(t):
            pen = width * jax.nn.softplus(-f(mi, di, t) / width)
            return 0.5 * (t - 1.0) ** 2 + 0.5 * weight * pen**2

        return jax.jvp(energy, (t,), (jnp.ones_like(t),))[1]

    solver = optx.Newton(rtol=1e-12, atol=1e-12)

    def one(mi, di, t0):
        sol = optx.root_find(stationarity, solver, t0, args=(mi, di), max_steps=32, throw=False)
        return jnp.clip(sol.value, 0.0, 1.0)

    return jax.vmap(one)(m, d, hard)


def smooth_contact_free(
    rve: RVE,
    pairs,
    grid: NodeGrid,
    offset: float,
    *,
    mu: float = 1e6,
    width: float = 1e-3,
    refine: int = 3,
    master: str | None = None,
    increment: float = 0.1,
    min_shrink: float = 0.1,
) -> RVE:
    """The smooth variant of :func:`inflate_until_contact`, for gradient-based studies.

    Each (refined) node's scale minimises ``(t - 1)^2 / 2 + mu (w softplus(-f(t) / w))^2 / 2``
    against each neighbour (the smallest over neighbours is kept), ``f`` being the stop rule's
    meeting function (``f < 0`` past the mid-surface of the enlarged neighbour): a smooth 1-D
    problem per node and neighbour, solved with optimistix Newton on its stationarity condition
    from the hard solution, so that the deformed RVE and everything computed
    from it (volume fractions, :func:`contact_area`, gaps) are differentiable functions of the
    nominal RVE's arrays, hence of the weave parameters, through the solve. ``pairs``, ``grid``
    and ``offset`` are static (take them from a concrete :class:`InflateResult`); the function
    is jit- and grad-able in ``rve``. The penalty leaves nodes within about ``1 / mu`` of the
    enlarged neighbour's mid-surface, i.e. still off the true surfaces by about the offset."""
    ordered = both_ways(pairs)
    modes = pair_modes(rve, ordered, master)
    levels = shrink_levels(increment, min_shrink)
    gindex = {k: gi for gi, g in enumerate(rve.groups) for k in g.index}
    per_pair = []
    for rows, src, dst, ref, axis, period in pair_batches(rve, ordered):
        gi = gindex[int(ordered[rows[0], 0])]
        big = enlarged(dst, offset)
        vals = jax.vmap(
            lambda s, d, r, m, gi=gi, axis=axis, period=period: _smooth_pair(
                s, d, r, axis, period, m, grid.n_u[gi], grid.n_theta, refine, levels, mu, width
            )
        )(src, big, ref, jnp.asarray(modes[rows]))
        n_st = grid.n_u[gi] * refine
        stations = jnp.broadcast_to(jnp.arange(n_st), (len(rows), n_st))
        per_pair.append((rows, (stations, vals.reshape(len(rows), n_st, -1))))
    fine = assemble_limits(rve, grid, ordered, per_pair, refine)
    return deformed_rve(rve, grid, node_fields(rve, grid, fine, refine))


def contact_area(rve: RVE, eps: float = 0.01):
    """Smooth estimate of the deformed (contact) surface area of every yarn of a deformed RVE:
    the integral over the surface of ``1 - exp(-((1 - r) / eps)^2)``, ``r`` the scale field, on
    the scale-field nodes (0 for an undeformed RVE). Differentiable; shape (n_yarns,). The
    nominal shape is the ellipse: a nominal scale field (an imported power ellipse) counts as
    deformation here."""

    def group(g):
        sec = g.yarns.section
        if not sec.deformed:
            return jnp.zeros(g.n)

        def one(yarn):
            n_u, n_t = yarn.section.scale.shape
            u = jnp.arange(n_u) / n_u
            v = jnp.arange(n_t) / n_t

            def node(ui, vi):
                su = jax.jvp(lambda x: yarn.surface(x, vi), (ui,), (jnp.ones_like(ui),))[1]
                sv = jax.jvp(lambda x: yarn.surface(ui, x), (vi,), (jnp.ones_like(vi),))[1]
                return jnp.linalg.norm(jnp.cross(su, sv)) / (n_u * n_t)

            da = jax.vmap(lambda ui: jax.vmap(lambda vi: node(ui, vi))(v))(u)
            w = 1.0 - jnp.exp(-(((1.0 - yarn.section.scale) / eps) ** 2))
            return jnp.sum(da * w)

        return jax.vmap(one)(g.yarns)

    return rve._reorder([group(g) for g in rve.groups])
