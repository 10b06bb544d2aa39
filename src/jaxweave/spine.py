"""Spine curves: periodic C1 cubic Hermite splines (paper 2.1, Eq. 2-3, and 2.6).

Every spine in jaxweave is one :class:`Spine`: a periodic cubic Hermite spline ``M(u)`` with
``M(u + 1) = M(u) + period``. The constructors build it from

* a straight warp line (:func:`straight_spine`),
* the weft path of 2.1: elliptic offset curves (Eq. 2) around the warp sections, joined by common
  tangents or cubic Hermite segments (Eq. 3), "reunified into a single spline curve with a fine
  discretization" (:func:`weft_spine`),
* control points, as an interpolating periodic C2 cubic spline (:func:`spline_spine`, 2.6).

Spines are ``equinox.Module`` pytrees: every float is a JAX array, so ``jax.grad`` flows from
any result back to radii, spacings and control points.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ._numerics import cross2, safe_norm, safe_normalise
from .frame import rotation_minimising_refs

__all__ = ["Spine", "straight_spine", "spline_spine", "weft_spine", "TRANSITION_KINDS"]


class Spine(eqx.Module):
    """Periodic C1 cubic Hermite spline in 3D.

    Attributes:
        knots: parameters ``0 = u_0 < ... < u_K = 1``, shape (K+1,).
        points: ``M(u_k)``, shape (K+1, 3); ``points[K] = points[0] + period``.
        derivs: ``dM/du(u_k)``, shape (K+1, 3); ``derivs[K] = derivs[0]``.
        period: translation after one period, shape (3,).
        frame_ref: reference vectors at the knots, shape (K+1, 3): the section's first axis
            ``e1`` is the part of the (interpolated) reference orthogonal to the tangent. For a
            planar spine every row is the plane normal (Frenet binormal, Eq. 1); for a general
            3D spine they come from a rotation-minimising frame (see :mod:`jaxweave.frame`).
        axis: running direction of the spine (0 for x1, 1 for x2); static.
        monotone: whether the running coordinate increases strictly along the spine, which
            gives the projection a closed-form initial guess; static.
    """

    knots: Float[Array, " K1"]
    points: Float[Array, "K1 3"]
    derivs: Float[Array, "K1 3"]
    period: Float[Array, " 3"]
    frame_ref: Float[Array, "K1 3"]
    axis: int = eqx.field(static=True)
    monotone: bool = eqx.field(static=True, default=True)

    @property
    def n_segments(self) -> int:
        return self.knots.shape[-1] - 1

    # -- evaluation -------------------------------------------------------------------------
    def _locate(self, u):
        n = jnp.floor(u)
        uw = u - n
        k = jnp.clip(jnp.searchsorted(self.knots, uw, side="right") - 1, 0, self.n_segments - 1)
        u0, h = _knot_and_width(self.knots, k)
        return k, (uw - u0) / h, h, n

    def _coeffs(self, k, h):
        """``(p0, p1, d0, d1)`` of segment ``k`` (``0 <= k < K``): its end points and end
        derivatives scaled by its width ``h``. Each table is read with one slice of two rows
        (indexing ``points[k]`` and ``points[k + 1]`` is an index normalisation and a gather
        each: a spine evaluation was 6 of them, the bulk of the largest kernels' programs)."""
        p = jax.lax.dynamic_slice_in_dim(self.points, k, 2)
        d = jax.lax.dynamic_slice_in_dim(self.derivs, k, 2) * h
        return p[0], p[1], d[0], d[1]

    def evaluate(self, u: Float[Array, ""]) -> Float[Array, " 3"]:
        """Point ``M(u)`` for a scalar ``u`` (any real; periodic extension)."""
        return self.point_and_derivative(u)[0]

    def derivative(self, u: Float[Array, ""]) -> Float[Array, " 3"]:
        """``dM/du`` at a scalar ``u``."""
        return self.point_and_derivative(u)[1]

    def second_derivative(self, u: Float[Array, ""]) -> Float[Array, " 3"]:
        """``d2M/du2`` at a scalar ``u`` (piecewise linear, discontinuous at knots)."""
        return self.point_and_derivatives(u)[2]

    def tangent(self, u: Float[Array, ""]) -> Float[Array, " 3"]:
        """Unit tangent ``e2(u)``."""
        return safe_normalise(self.derivative(u))

    def frame(self, u: Float[Array, ""]) -> tuple[Array, Array, Array]:
        """Moving frame ``(e1, e2, e3)`` at ``u``: e2 the tangent, e1 the section's width axis,
        ``e3 = e1 x e2`` its height axis (right-handed)."""
        return _spine_frame(self, u)

    # -- derived quantities -----------------------------------------------------------------
    def segment_point(self, j, t, n):
        """``(u, M(u), dM/du(u))`` at local parameter ``t`` in [0, 1] of segment ``j`` of period
        ``n`` (``j`` any integer: ``j < 0`` or ``j >= K`` are segments of neighbouring periods)."""
        nk = self.n_segments
        wrap = jnp.floor_divide(j, nk)
        k = j - wrap * nk
        u0, h = _knot_and_width(self.knots, k)
        m, dm = self._point_and_derivative(k, t, h)
        return n + wrap + u0 + t * h, m + (n + wrap) * self.period, dm

    def point_and_derivative(self, u):
        """``(M(u), dM/du(u))`` with one segment search."""
        return _spine_point_and_derivative(self, u)

    def point_and_derivatives(self, u):
        """``(M(u), dM/du(u), d2M/du2(u))`` with one segment search."""
        return _spine_point_and_derivatives(self, u)

    def _point_and_derivative(self, k, t, h):
        return _hermite(*self._coeffs(k, h), t, h)

    def knot_range(self, x_lo, x_hi):
        """For a monotone spine: ``(n, j_lo, j_hi)``, knot indices of period ``n`` (possibly
        outside ``[0, K]``: knots of neighbouring periods) with running coordinate at most
        ``x_lo`` and at least ``x_hi``, so that every spine point with running coordinate in
        ``[x_lo, x_hi]`` lies between them."""
        x = self.points[:, self.axis]
        length = self.period[self.axis]
        nk = self.n_segments
        n = jnp.floor((x_lo - x[0]) / length)

        def knot_below(xq):
            m = jnp.floor((xq - x[0]) / length)
            k = jnp.clip(jnp.searchsorted(x, xq - m * length, side="right") - 1, 0, nk - 1)
            return k + (m - n).astype(k.dtype) * nk

        return n, knot_below(x_lo), knot_below(x_hi) + 1

    def nearest_knot(self, p: Float[Array, " 3"], window: int = 32):
        """Initial guess for the projection of ``p`` (Eq. 4) and the knot it sits at.

        A monotone spine inverts its running coordinate (exact for a straight spine), then keeps
        the closest of that point and the ``2 window + 1`` knots around it (steep pieces of a
        path carry few knots but span a large height); other spines take the nearest knot.

        Returns ``(u0, n, kb)``: the guess, the period index ``n`` of ``p`` and the index of the
        nearest knot (or of the segment holding the guess) in period ``n``, which may lie outside
        ``[0, K)`` (a knot of a neighbouring period). Needs ``K >= 2`` segments."""
        x = self.points[:, self.axis]
        length = self.period[self.axis]
        n = jnp.floor((p[self.axis] - x[0]) / length)
        nk = self.n_segments
        if not self.monotone:
            q = p - n * self.period
            kb = jnp.argmin(jnp.sum((self.points[:-1] - q) ** 2, axis=-1))
            return n + self.knots[kb], n, kb
        r = p[self.axis] - n * length
        k = jnp.clip(jnp.searchsorted(x, r, side="right") - 1, 0, nk - 1)
        w = (r - x[k]) / (x[k + 1] - x[k])
        u_lin = n + self.knots[k] + w * (self.knots[k + 1] - self.knots[k])

        def nearest(j):
            wrap = jnp.floor_divide(j, nk)
            cand_p = self.points[j - wrap * nk] + (n + wrap)[:, None] * self.period
            d = jnp.sum((cand_p - p) ** 2, axis=-1)
            best = jnp.argmin(d)
            return j[best], d[best]

        # Coarse pass over the window (every 4th knot), then the knots around the best one.
        kc, _ = nearest(k + jnp.arange(-window, window + 1, 4))
        kb, d_best = nearest(kc + jnp.arange(-4, 5))
        use_knot = d_best < jnp.sum((self.evaluate(u_lin) - p) ** 2)
        kb = jnp.where(use_knot, kb, k)
        u0 = jnp.where(use_knot, self.segment_point(kb, 0.0, n)[0], u_lin)
        return u0, n, kb

    def initial_parameter(self, p: Float[Array, " 3"], window: int = 32):
        """``(u0, lo, hi)``: the guess of :meth:`nearest_knot` and the parameters two knots
        before the nearest knot and three after it (the projection's search window on a spine
        that is not monotone); a straight spine's closed-form foot and that foot +- 1."""
        if self.n_segments == 1:
            x = self.points[:, self.axis]
            length = self.period[self.axis]
            n = jnp.floor((p[self.axis] - x[0]) / length)
            u0 = n + (p[self.axis] - n * length - x[0]) / (x[1] - x[0])
            return u0, u0 - 1.0, u0 + 1.0
        u0, n, kb = self.nearest_knot(p, window)
        return u0, self.segment_point(kb - 2, 0.0, n)[0], self.segment_point(kb + 3, 0.0, n)[0]

    def length(self, n_gauss: int = 4) -> Float[Array, ""]:
        """Arc length of one period (Gauss-Legendre per segment)."""
        return integrate_over_period(self, lambda u: safe_norm(self.derivative(u)), n_gauss)


def integrate_over_period(spine: Spine, fn, n_gauss: int = 4, breakpoints=None):
    """Integral of the scalar ``fn(u)`` over one period, Gauss-Legendre on every spine segment
    (and every extra breakpoint, e.g. section stations, so piecewise-linear radii integrate
    exactly)."""
    xg, wg = np.polynomial.legendre.leggauss(n_gauss)
    edges = spine.knots
    if breakpoints is not None:
        edges = jnp.sort(jnp.concatenate([edges, jnp.mod(breakpoints, 1.0)]))
    a, b = edges[:-1], edges[1:]
    mid, half = (a + b) / 2, (b - a) / 2
    u = mid[:, None] + half[:, None] * jnp.asarray(xg)[None, :]
    vals = jax.vmap(jax.vmap(fn))(u)
    return jnp.sum(vals * half[:, None] * jnp.asarray(wg)[None, :])


# ------------------------------------------------------------------------------------------
# Constructors
# ------------------------------------------------------------------------------------------
def straight_spine(start, period, width_axis, axis: int = 0) -> Spine:
    """Straight periodic spine from ``start`` along ``period`` (a warp yarn).

    Args:
        start: a point on the line, shape (3,).
        period: the line's period vector, shape (3,), along the box axis ``axis``.
        width_axis: unit vector for the section's width axis ``e1`` (orthogonal to period).
        axis: the running direction (static).
    """
    start = jnp.asarray(start, dtype=float)
    period = jnp.asarray(period, dtype=float)
    points = jnp.stack([start, start + period])
    derivs = jnp.stack([period, period])
    ref = jnp.broadcast_to(jnp.asarray(width_axis, dtype=float), (2, 3))
    return Spine(jnp.array([0.0, 1.0]), points, derivs, period, ref, axis=axis, monotone=True)


def _hermite(p0, p1, d0, d1, t, h):
    """``(M, dM/du)`` at ``t`` of the cubic Hermite segment with end points ``p0``, ``p1``, end
    derivatives ``d0``, ``d1`` (already scaled by the width ``h``)."""
    t2, t3 = t * t, t * t * t
    m = (2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * d0 + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * d1
    dm = ((6 * t2 - 6 * t) * p0 + (3 * t2 - 4 * t + 1) * d0 + (-6 * t2 + 6 * t) * p1 + (3 * t2 - 2 * t) * d1) / h
    return m, dm


def _knot_and_width(knots, k):
    """``(u_k, u_{k+1} - u_k)`` of segment ``0 <= k < K`` (one slice, as :meth:`Spine._coeffs`)."""
    u = jax.lax.dynamic_slice_in_dim(knots, k, 2)
    return u[0], u[1] - u[0]


@jax.jit
def _spine_point_and_derivative(spine: Spine, u):
    """:meth:`Spine.point_and_derivative`, jitted: the kernels evaluate the spine at many places
    of their code, and inside a trace a jitted function is traced once per argument shape and then
    reused (inlined, it was traced again at every call, most of the tracing of the largest kernels)."""
    k, t, h, n = spine._locate(u)
    m, dm = spine._point_and_derivative(k, t, h)
    return m + n * spine.period, dm


@jax.jit
def _spine_point_and_derivatives(spine: Spine, u):
    """:meth:`Spine.point_and_derivatives`, jitted (as :func:`_spine_point_and_derivative`; the
    second derivative was inlined at each use, one more segment search each time)."""
    k, t, h, n = spine._locate(u)
    p0, p1, d0, d1 = coeffs = spine._coeffs(k, h)
    m, dm = _hermite(*coeffs, t, h)
    dtt = (12 * t - 6) * p0 + (6 * t - 4) * d0 + (-12 * t + 6) * p1 + (6 * t - 2) * d1
    return m + n * spine.period, dm, dtt / (h * h)


@jax.jit
def _spine_frame(spine: Spine, u):
    """:meth:`Spine.frame`, jitted (as :func:`_spine_point_and_derivative`), with one segment
    search for the tangent and the reference."""
    k, t, h, _ = spine._locate(u)
    e2 = safe_normalise(spine._point_and_derivative(k, t, h)[1])
    r = jax.lax.dynamic_slice_in_dim(spine.frame_ref, k, 2)
    ref = r[0] * (1 - t) + r[1] * t
    e1 = safe_normalise(ref - jnp.dot(ref, e2) * e2)
    e3 = jnp.cross(e1, e2)
    return e1, e2, e3


@jax.jit
def _c2_core(pts, period):
    """Knots (chord length), closed points and Hermite derivatives of the interpolating periodic
    C2 cubic spline through one period of points (K, 3); jitted (one program per K, not one per
    small operation when a spline is built eagerly)."""
    k_pts = pts.shape[0]
    closed = jnp.concatenate([pts, pts[:1] + period], axis=0)
    chords = safe_norm(jnp.diff(closed, axis=0))
    h = chords / jnp.sum(chords)
    knots = jnp.concatenate([jnp.zeros(1), jnp.cumsum(h)]).at[-1].set(1.0)
    # Periodic C2 conditions on the Hermite derivatives D_k (a cyclic tridiagonal system).
    idx = jnp.arange(k_pts)
    hp, hn = h[(idx - 1) % k_pts], h[idx]
    dp = (pts[idx] - jnp.concatenate([pts[-1:] - period, pts[:-1]])) / hp[:, None] ** 2
    dn = (closed[idx + 1] - pts[idx]) / hn[:, None] ** 2
    rhs = 3 * (dp + dn)
    mat = jnp.zeros((k_pts, k_pts))
    mat = mat.at[idx, (idx - 1) % k_pts].add(1 / hp)
    mat = mat.at[idx, idx].add(2 / hp + 2 / hn)
    mat = mat.at[idx, (idx + 1) % k_pts].add(1 / hn)
    d = jnp.linalg.solve(mat, rhs)
    return knots, closed, jnp.concatenate([d, d[:1]], axis=0)


def spline_spine(
    control_points, period, width_axis=None, axis: int | None = None, monotone: bool | None = None
) -> Spine:
    """Interpolating periodic C2 cubic spline through control points (paper 2.6).

    Args:
        control_points: one period of points, shape (K, 3), K >= 3; the curve closes onto
            ``control_points[0] + period``.
        period: period vector, shape (3,).
        width_axis: for a planar spine, the plane normal (constant ``e1``); ``None`` computes a
            rotation-minimising frame (:func:`jaxweave.frame.rotation_minimising_refs`).
        axis: running direction; defaults to the largest component of ``period`` (needs a
            concrete period; pass it under ``jit``).
        monotone: whether the running coordinate increases along the control points (enables
            the closed-form projection guess); by default read from concrete control points, and
            False under ``jit`` where they are traced.
    """

    pts = jnp.asarray(control_points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 3:
        raise ValueError(f"control_points: expected shape (K>=3, 3), got {tuple(pts.shape)}")
    period = jnp.asarray(period, dtype=float)
    if axis is None:
        axis = int(np.argmax(np.abs(np.asarray(jax.lax.stop_gradient(period)))))
    knots, closed, derivs = _c2_core(pts, period)
    if monotone is None:
        try:
            xs = np.asarray(jax.lax.stop_gradient(closed[:, axis]))
            monotone = bool(np.all(np.diff(xs) > 0))
        except jax.errors.TracerArrayConversionError:
            monotone = False
    ref = jnp.zeros_like(closed)
    spine = Spine(knots, closed, derivs, period, ref, axis=axis, monotone=monotone)
    if width_axis is not None:
        ref = jnp.broadcast_to(jnp.asarray(width_axis, dtype=float), closed.shape)
    else:
        ref = rotation_minimising_refs(spine)
    return eqx.tree_at(lambda s: s.frame_ref, spine, ref)


# ------------------------------------------------------------------------------------------
# The weft path of 2.1
# ------------------------------------------------------------------------------------------
#: Transition kinds between two warp half-sections A (left) and B (right):
#: the path wraps both offset curves (A+B- descending or A-B+ ascending: Fig. 10), only A's,
#: only B's, or neither (Eq. 3 Hermite between the two passage points).
TRANSITION_KINDS = ("wrap_both", "wrap_a", "wrap_b", "hermite")


def _offset_point(theta, a, b, offset):
    """Eq. 2 in the section's own coordinates: the ellipse point plus ``offset`` along the
    normal ``n = (b cos t, a sin t)``."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    n = jnp.stack([b * c, a * s])
    return jnp.stack([a * c, b * s]) + offset * n / jnp.sqrt(n[0] ** 2 + n[1] ** 2)


def _offset_tangent(theta, a, b, offset):
    return jax.jvp(lambda t: _offset_point(t, a, b, offset), (theta,), (jnp.ones_like(theta),))[1]


def _tangent_angle(centre, side, omega, a, b, offset):
    """Angle of the point where the line through ``omega`` touches the offset curve of the
    section at ``centre`` on ``side`` (+1 above, -1 below), on the side facing ``omega``."""
    q = omega - centre
    aa, bb = a + offset, b + offset
    qs = jnp.stack([q[0] / aa, q[1] / bb])
    r = jnp.maximum(safe_norm(qs), 1.0 + 1e-12)
    theta0 = jnp.arctan2(qs[1], qs[0]) + side * jnp.arccos(1.0 / r)  # inflated-ellipse guess

    def residual(theta, _):
        return cross2(_offset_point(theta, a, b, offset) - q, _offset_tangent(theta, a, b, offset))

    sol = optx.root_find(residual, optx.Newton(rtol=1e-13, atol=1e-14), theta0, max_steps=64, throw=False)
    return sol.value


def _transition(kind_id, o_a, o_b, side_a, side_b, a, b, offset, modulus, n_arc, n_line):
    """Sample one path between half-sections A and B (2D, in the (x2, x3) plane).

    A wrapped path (Fig. 10) is point-symmetric about its centre ``omega``: an arc of the offset
    curve (Eq. 2) of the wrapped section W from the passage point to the tangent point T, the
    common tangent from T through ``omega`` to ``2 omega - T``, and the mirrored arc. ``n_arc``
    samples go on each arc (uniform in the turning angle) and ``n_line`` on the line, so knots
    fall on the tangent points where the curvature jumps. A Hermite path (Eq. 3) gets
    ``2 n_arc + n_line`` samples uniform in its parameter.

    Returns ``(points (n, 2), unit tangents (n, 2), arc length to the next sample (n,))``,
    from A's passage point (included) to B's (excluded)."""
    c = b + offset
    a1 = o_a + jnp.stack([0.0, side_a * c])
    b1 = o_b + jnp.stack([0.0, side_b * c])
    mid_ab = (a1 + b1) / 2
    # Wrapped section W (always to the left of the symmetry centre omega, Fig. 10); for
    # "wrap B" it is B reflected through omega.
    omega = jnp.where(kind_id == 0, (o_a + o_b) / 2, mid_ab)
    centre = jnp.where(kind_id == 2, 2 * mid_ab - o_b, o_a)
    side = jnp.where(kind_id == 2, -side_b, side_a)
    # Keep the tangent solve well posed on lanes that do not use it (Hermite kind).
    wraps = kind_id != 3
    omega = jnp.where(wraps, omega, centre + jnp.stack([10 * (a + offset), 0.0]))
    theta_t = _tangent_angle(centre, side, omega, a, b, offset)
    tan_pt = centre + _offset_point(theta_t, a, b, offset)

    # Arc samples uniform in the turning angle psi of the tangent (tan psi = a/b tan theta), so
    # the flat ellipse's tips get the samples they need; knots are spaced by arc length
    # (Gauss-Legendre on the speed) and carry unit tangents: the spline is parametrised by arc
    # length up to O(h^4), which keeps its fourth derivative, and its error, small.
    def by_psi(ps):
        return _offset_point(jnp.arctan2(b * jnp.sin(ps), a * jnp.cos(ps)), a, b, offset)

    def speed(ps):
        return safe_norm(jax.jvp(by_psi, (ps,), (jnp.ones_like(ps),))[1])

    psi_0 = side * jnp.pi / 2
    psi_t = jnp.arctan2(a * jnp.sin(theta_t), b * jnp.cos(theta_t))
    w_arc = jnp.arange(n_arc + 1) / n_arc
    ps1 = psi_0 + w_arc * (psi_t - psi_0)
    ps3 = psi_t + w_arc * (psi_0 - psi_t)
    arc_steps = _gauss_lengths(speed, ps1)  # arc length of each step (the same, mirrored)
    line = 2 * (omega - tan_pt)
    line_len = safe_norm(line)
    w_line = jnp.arange(n_line) / n_line
    p_wrap = jnp.concatenate(
        [
            centre + jax.vmap(by_psi)(ps1[:-1]),
            tan_pt + w_line[:, None] * line,
            2 * omega - centre - jax.vmap(by_psi)(ps3[:-1]),
        ]
    )
    dsign = jnp.sign(psi_t - psi_0)
    d_arc = lambda ps: jax.jvp(by_psi, (ps,), (jnp.ones_like(ps),))[1]  # noqa: E731
    t_wrap = jnp.concatenate(
        [
            jax.vmap(d_arc)(ps1[:-1]) * dsign,
            jnp.broadcast_to(line, (n_line, 2)),
            jax.vmap(d_arc)(ps3[:-1]) * dsign,
        ]
    )
    s_wrap = jnp.concatenate([arc_steps, jnp.full(n_line, line_len / n_line), arc_steps[::-1]])

    # Eq. 3 with horizontal end tangents of modulus `modulus * (x2_B - x2_A)`.
    n_h = 2 * n_arc + n_line
    m = jnp.stack([modulus * (b1[0] - a1[0]), 0.0])

    def hermite(f):
        f2, f3 = f * f, f * f * f
        return (2 * f3 - 3 * f2 + 1) * a1 + (f3 - 2 * f2 + f) * m + (-2 * f3 + 3 * f2) * b1 + (f3 - f2) * m

    d_h = lambda f: jax.jvp(hermite, (f,), (jnp.ones_like(f),))[1]  # noqa: E731
    f = jnp.arange(n_h + 1) / n_h
    p_h = jax.vmap(hermite)(f[:-1])
    t_h = jax.vmap(d_h)(f[:-1])
    s_h = _gauss_lengths(lambda x: safe_norm(d_h(x)), f)
    pts = jnp.where(wraps, p_wrap, p_h)
    tans = safe_normalise(jnp.where(wraps, t_wrap, t_h))
    steps = jnp.where(wraps, s_wrap, s_h)
    return pts, tans, steps


def _gauss_lengths(speed, edges, n: int = 8):
    """Integral of ``speed`` over each interval of ``edges`` (Gauss-Legendre, n points)."""
    xg, wg = np.polynomial.legendre.leggauss(n)
    lo, hi = edges[:-1], edges[1:]
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    x = mid[:, None] + half[:, None] * jnp.asarray(xg)
    return jnp.abs(jnp.sum(jax.vmap(jax.vmap(speed))(x) * jnp.asarray(wg), axis=1) * half)


def weft_spine(
    x1,
    column_x2,
    centre_z,
    sides,
    kinds,
    warp_a,
    warp_b,
    weft_b,
    period_x2,
    n_arc: int = 48,
    n_line: int = 4,
    modulus=1.0,
) -> Spine:
    """The weft spine of 2.1 over one period, as one C1 periodic spline.

    Args:
        x1: the weft's plane ``x1 = const``.
        column_x2: x2 of the warp columns it passes, shape (nc,), increasing.
        centre_z: x3 of the centre of the warp section it passes at each column, shape (nc,).
        sides: +1 above / -1 below that section (the paper's A+ / A-), shape (nc,), static.
        kinds: indices into :data:`TRANSITION_KINDS` for each transition j -> j+1, shape (nc,),
            static (see :func:`jaxweave.weave.transition_kinds`).
        warp_a, warp_b: warp section radii (width, height).
        weft_b: the weft's half-height, the offset distance of Eq. 2.
        period_x2: the x2 period of the cell.
        n_arc, n_line: samples of the exact path on each arc and on the tangent line of a
            transition, before reunification (``2 n_arc + n_line`` per transition).
        modulus: tangent modulus factor of the Eq. 3 Hermite joins (1 = the chord).
    """
    column_x2 = jnp.asarray(column_x2, dtype=float)
    centre_z = jnp.asarray(centre_z, dtype=float)
    sides = jnp.asarray(sides, dtype=column_x2.dtype)
    kinds = jnp.asarray(kinds, dtype=jnp.int32)
    nxt_x2 = jnp.concatenate([column_x2[1:], column_x2[:1] + period_x2])
    nxt_z = jnp.roll(centre_z, -1)
    o_a = jnp.stack([column_x2, centre_z], axis=-1)
    o_b = jnp.stack([nxt_x2, nxt_z], axis=-1)
    pts, tans, steps = jax.vmap(_transition, in_axes=(0, 0, 0, 0, 0) + (None,) * 6)(
        kinds, o_a, o_b, sides, jnp.roll(sides, -1), warp_a, warp_b, weft_b, modulus, n_arc, n_line,
    )
    steps = steps.reshape(-1)
    total = jnp.sum(steps)
    knots = jnp.concatenate([jnp.zeros(1), jnp.cumsum(steps) / total]).at[-1].set(1.0)
    pts2 = pts.reshape(-1, 2)
    ders2 = tans.reshape(-1, 2) * total  # dM/du = unit tangent * ds/du, u = s / length
    zero = jnp.zeros((pts2.shape[0], 1), dtype=pts2.dtype)
    points = jnp.concatenate([zero + x1, pts2], axis=1)
    derivs = jnp.concatenate([zero, ders2], axis=1)
    period = jnp.stack([0.0, period_x2, 0.0]).astype(points.dtype)
    points = jnp.concatenate([points, points[:1] + period], axis=0)
    derivs = jnp.concatenate([derivs, derivs[:1]], axis=0)
    ref = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), points.shape)
    return Spine(knots, points, derivs, period, ref, axis=1, monotone=True)
