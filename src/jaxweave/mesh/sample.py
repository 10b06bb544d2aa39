"""The JAX-to-NumPy bridge of the surface stage: yarn surface points in the parameter space
(U, V) of 2.4.1 and the contact test on the offset geometry (2.2).

``U = L^s u`` and ``V = L^c v`` are arc lengths: along the spine (one period) and around the
section contour. Callers pass fractions ``U / L^s`` (any real: the spine is periodic) and
``V / L^c`` in [0, 1]; this module inverts both arc lengths numerically (tables of ``n_table``
samples, linear inversion), so equal steps in (U, V) are equal lengths on the yarn, and a quarter
of a section split into equal V steps has segments of equal length, as the paper asks.

Every function returns NumPy arrays; inputs go through in chunks padded to one of two lengths
(and, in :func:`surface_points`, their distinct U values to one of two), so that JAX compiles a
few times per yarn shape at most, not once per call.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import projection as _proj
from ..buffers import padded_size
from ..neighbours import measure_candidates, point_candidates
from ..section import EllipseSection

__all__ = ["surface_points", "contact_measure", "surface_feet", "perimeter", "enlarged"]

_N_SPINE = 2048
_N_THETA = 256


_SIZES = (2048, 16384)  # the padded lengths: few shapes, so few compilations


def _spine_table(yarn):
    """Normalised arc length ``s(u)`` of the spine on a uniform u grid over one period."""
    u = jnp.linspace(0.0, 1.0, _N_SPINE + 1)
    p = jax.vmap(yarn.spine.evaluate)(u)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(jnp.linalg.norm(jnp.diff(p, axis=0), axis=1))])
    return u, s / s[-1]


def _contour_table(yarn, u, row):
    """The contour's normalised arc length from theta = 0 at the angles ``_theta_grid()`` of the
    section at ``u`` (``row``: its scale field's row, :meth:`EllipseSection.scale_row`): inverted
    by interpolation, it gives the angle at an arc-length fraction."""
    th = _theta_grid()
    a, b = yarn.section.radii(u)
    r = yarn.section.scale_on_row(row, th) if yarn.section.deformed else jnp.ones_like(th)
    c = r[:, None] * jnp.stack([a * jnp.cos(th), b * jnp.sin(th)], axis=1)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(jnp.linalg.norm(jnp.diff(c, axis=0), axis=1))])
    return s / s[-1]


def _theta_grid():
    return jnp.linspace(0.0, 2 * jnp.pi, _N_THETA + 1)


@eqx.filter_jit
def _stations(yarn, uf):
    """What depends on the spine alone, at the arc-length fractions ``uf``: the spine parameter,
    point and frame, the radii, the scale field's row and the contour's arc-length table."""
    us, ss = _spine_table(yarn)
    whole = jnp.floor(uf)
    u = whole + jnp.interp(uf - whole, ss, us)
    sec = yarn.section

    def station(uu):
        e1, _, e3 = yarn.spine.frame(uu)
        a, b = sec.radii(uu)
        row = sec.scale_row(uu) if sec.deformed else jnp.ones(1)
        return yarn.spine.evaluate(uu), e1, e3, a, b, row, _contour_table(yarn, uu, row)

    return jax.vmap(station)(u) + (u,)


@eqx.filter_jit
def _points(yarn, stations, which, vf):
    """The surface points at station ``which`` and contour arc-length fraction ``vf``: the sum of
    :meth:`jaxweave.yarn.Yarn.surface`, the station's parts looked up."""
    centre, e1, e3, a, b, row, table, u = stations
    sec = yarn.section
    grid = _theta_grid()

    def one(k, vv):
        th = jnp.interp(vv, table[k], grid)
        t = 2 * jnp.pi * (th / (2 * jnp.pi))  # as Yarn.surface(u, th / 2 pi) has it
        r = sec.scale_on_row(row[k], t) if sec.deformed else jnp.ones_like(t)
        x = centre[k] + r * (a[k] * jnp.cos(t) * e1[k] + b[k] * jnp.sin(t) * e3[k])
        return x, th, centre[k], u[k]

    return jax.vmap(one)(which, vf)


def surface_points(yarn, u_frac, v_frac):
    """Points ``S(u, theta)`` of ``yarn`` at arc-length fractions (U / L^s, V / L^c).

    What depends on U alone (spine point, frame, radii, the contour's arc-length table) is
    computed once per distinct U (the points of a parameter-space lattice share a few hundred
    columns), then looked up per point.

    Args:
        yarn: one (unbatched) :class:`jaxweave.yarn.Yarn`.
        u_frac, v_frac: arrays of one length n.

    Returns:
        ``(points (n, 3), u (n,), theta (n,), centre (n, 3))``: the points, the spine parameters
        and ellipse angles they map to, and the spine points ``M(u)``.
    """
    u_frac = np.asarray(u_frac, dtype=np.float64).ravel()
    v_frac = np.asarray(v_frac, dtype=np.float64).ravel()
    n = len(u_frac)
    out = [np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.zeros((n, 3))]
    if not n:
        return tuple(out)
    chunk = _SIZES[-1]
    uniq, which = np.unique(u_frac, return_inverse=True)
    which = which.ravel()
    for s0 in range(0, len(uniq), chunk):  # blocks of distinct U, then their points in chunks
        block = uniq[s0 : s0 + chunk]
        uf = np.zeros(padded_size(len(block), _SIZES))
        uf[: len(block)] = block
        stations = _stations(yarn, jnp.asarray(uf))
        mine = np.flatnonzero((which >= s0) & (which < s0 + chunk))
        for start in range(0, len(mine), chunk):
            rows = mine[start : start + chunk]
            m = padded_size(len(rows), _SIZES)
            idx, vf = np.zeros(m, dtype=np.int32), np.zeros(m)
            idx[: len(rows)], vf[: len(rows)] = which[rows] - s0, v_frac[rows]
            x, th, centre, u = _points(yarn, stations, jnp.asarray(idx), jnp.asarray(vf))
            for dst, src in zip(out, (x, u, th, centre)):
                dst[rows] = np.asarray(src)[: len(rows)]
    return tuple(out)


def perimeter(yarn) -> float:
    """Mean section perimeter over the stations (Ramanujan's formula, times the mean scale)."""
    a = np.asarray(yarn.section.a, dtype=float)
    b = np.asarray(yarn.section.b, dtype=float)
    h = ((a - b) / (a + b)) ** 2
    per = np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))
    return float(np.mean(per) * np.mean(np.asarray(yarn.section.scale)))


def enlarged(rve, offset: float):
    """The offset geometry of 2.2: every section's radii grown by ``offset`` (scale fields kept)."""

    def grow(g):
        sec = g.yarns.section
        big = EllipseSection(sec.stations, sec.a + offset, sec.b + offset, sec.scale_stations, sec.scale)
        return eqx.tree_at(lambda gg: gg.yarns.section, g, big)

    return eqx.tree_at(lambda r: r.groups, rve, tuple(grow(g) for g in rve.groups))


def contact_measure(rve, points, own):
    """The smallest Eq. 5 radial measure of each point with respect to every yarn but its own.

    ``rve`` is the geometry to test against (pass :func:`enlarged` for the offset geometry);
    ``own`` the 0-based yarn index of each point. A value <= 1 means inside or in contact.
    Returns ``(measure (n,), other (n,))``: the measure and the yarn that attains it; ``inf``
    (and yarn 0) where no other yarn's box holds the point.

    Only the (point, yarn) pairs of the broad phase (:func:`jaxweave.neighbours.point_candidates`:
    the point in one of the yarn's spine-chunk boxes) are measured, per group in blocks of one
    yarn's points (few compiled shapes, bounded memory): the cost follows the contacts, not the
    number of yarns."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    own = np.asarray(own, dtype=np.int64).ravel()
    n = len(points)
    measure, other = np.full(n, np.inf), np.zeros(n, dtype=np.int64)
    # A safety margin over the knots' boxes: a spine segment bows out of its knots' box a little.
    margin = 0.05 * max(float(np.max(np.asarray(g.yarns.section.a))) for g in rve.groups)
    pi, yi, shift = point_candidates(rve, points, exclude=own, margin=margin)
    if not len(pi):
        return measure, other
    lift = np.array([0.0, 0.0, float(rve.lengths[2])])
    rho = measure_candidates(rve, points[pi] + shift[:, None] * lift, yi, "radial")
    # Per point, the least measure and its yarn: sorted by (point, measure), the first of each point.
    order = np.lexsort((rho, pi))
    first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
    measure[pi[first]] = rho[first]
    other[pi[first]] = yi[first]
    return measure, other


@eqx.filter_jit
def _feet(yarns, refs, axis, period, points):
    def one(yarn, ref, p):
        q = _proj.wrap_transverse(p, ref, axis, period)
        u, _ = _proj.project(yarn, q, far=None)
        e1, _, e3 = yarn.spine.frame(u)
        centre = yarn.spine.evaluate(u)
        x = jnp.stack([jnp.dot(q - centre, e1), jnp.dot(q - centre, e3)])
        dist, grad = jax.value_and_grad(lambda xx: yarn.section.signed_distance(u, xx[0], xx[1]))(x)
        # The foot point: back along the distance's gradient (the contour normal) by the distance.
        foot = x - dist * grad
        return centre + foot[0] * e1 + foot[1] * e3 + (p - q), dist

    return jax.vmap(one)(yarns, refs, points)


def surface_feet(rve, points, yarn):
    """The nearest point of each point's yarn surface in the section plane through the point
    (the foot point of Eq. 5's section-plane distance).

    Args:
        rve: the RVE.
        points: (n, 3).
        yarn: (n,) 0-based global yarn index of each point; the nearest periodic image of that
            yarn is used (in a box periodic in x3, the copy the point is in or on).

    Returns ``(feet (n, 3), distance (n,))``: the foot points and the signed distances to them
    (negative inside)."""
    yarn = np.asarray(yarn, dtype=np.int64).ravel()
    move = rve.x3_moves(points, yarn)  # (a box periodic in x3: to the yarn's copy at the point)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3) + move
    feet, dist = points.copy(), np.zeros(len(points))
    chunk = _SIZES[0]
    group_of, local = rve.yarn_slots()
    for gi, g in enumerate(rve.groups):
        sel = np.flatnonzero(group_of[yarn] == gi)
        period = rve.lengths[g.transverse_axis]
        refs = g.transverse_reference()
        for start in range(0, len(sel), chunk):
            rows = sel[start : start + chunk]
            idx = np.full(chunk, local[yarn[rows[0]]])
            idx[: len(rows)] = local[yarn[rows]]
            pts = np.repeat(points[rows[:1]], chunk, axis=0)
            pts[: len(rows)] = points[rows]
            ys = jax.tree.map(lambda x, idx=idx: x[idx], g.yarns)
            f, d = _feet(ys, refs[idx], g.transverse_axis, period, jnp.asarray(pts))
            feet[rows] = np.asarray(f)[: len(rows)]
            dist[rows] = np.asarray(d)[: len(rows)]
    return feet - move, dist
