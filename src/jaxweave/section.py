"""Elliptic cross-sections with radii varying linearly between stations (paper 2.1, Fig. 7),
the inside test of Eq. 5 and the true point-to-ellipse distance in the section plane."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._numerics import periodic_linear, safe_norm

__all__ = ["EllipseSection", "ellipse_signed_distance"]


class EllipseSection(eqx.Module):
    """Ellipse radii ``a(u)`` (along e1, the width) and ``b(u)`` (along e3, the height), optionally
    deformed by a radial scale field ``r(u, theta)`` (the paper's "deformed sections", 2.2/2.6).

    The section contour at ``u`` is ``r(u, theta) (a(u) cos theta, b(u) sin theta)``: a
    star-shaped curve, an ellipse where ``r = 1`` (the default). ``theta`` is the angle of Eq. 5.

    Attributes:
        stations: sorted spine parameters in [0, 1), shape (n,); one station = constant section.
        a, b: radii at the stations, shape (n,), periodic linear interpolation between them.
        scale_stations: sorted spine parameters of the scale field, shape (m,).
        scale: ``r`` at ``scale_stations`` x ``n_theta`` uniform angles in [0, 2 pi), shape
            (m, n_theta); bilinear and periodic in both. Shape (1, 1) of ones: a plain ellipse.
    """

    stations: Float[Array, " n"]
    a: Float[Array, " n"]
    b: Float[Array, " n"]
    scale_stations: Float[Array, " m"] = eqx.field(default_factory=lambda: jnp.zeros(1))
    scale: Float[Array, "m t"] = eqx.field(default_factory=lambda: jnp.ones((1, 1)))

    def __check_init__(self):
        # A leading batch axis is allowed (a YarnGroup stacks sections).
        if not (self.stations.shape == self.a.shape == self.b.shape) or self.stations.ndim < 1:
            raise ValueError(
                "section: stations, a and b must have one shape (n,), got shapes "
                f"{self.stations.shape}, {self.a.shape}, {self.b.shape}"
            )
        if self.scale.shape[:-1] != self.scale_stations.shape:
            raise ValueError(
                f"section.scale: expected shape (m, n_theta) with m = {self.scale_stations.shape[-1]} "
                f"scale stations, got {self.scale.shape}"
            )

    @property
    def deformed(self) -> bool:
        """Whether a scale field is present (static: from the array shapes)."""
        return self.scale.shape[-1] > 1 or self.scale.shape[-2] > 1

    def radii(self, u) -> tuple[Array, Array]:
        """``(a(u), b(u))`` at the spine parameter ``u``."""
        return periodic_linear(u, self.stations, self.a), periodic_linear(u, self.stations, self.b)

    def scale_at(self, u, theta):
        """``r(u, theta)``: bilinear, periodic in ``u`` (period 1) and ``theta`` (period 2 pi)."""
        if not self.deformed:
            return jnp.ones_like(jnp.asarray(theta, dtype=float))
        return self.scale_on_row(self.scale_row(u), theta)

    def scale_row(self, u):
        """The scale field's row at ``u``: ``r(u, .)`` at its ``n_theta`` uniform angles (linear in u)."""
        return periodic_linear(u, self.scale_stations, self.scale)

    def scale_on_row(self, col, theta):
        """``r`` at ``theta`` on a row of :meth:`scale_row` (linear and periodic in theta)."""
        # Uniform angles: the bracketing pair by index, no search.
        n_t = self.scale.shape[-1]
        x = jnp.asarray(theta, dtype=float) * (n_t / (2 * jnp.pi))
        x = x - n_t * jnp.floor(x / n_t)
        j = jnp.clip(jnp.floor(x).astype(int), 0, n_t - 1)
        w = x - j
        return col[j] * (1.0 - w) + col[(j + 1) % n_t] * w

    def area(self, u):
        """Section area: ``a b / 2`` times the integral of ``r^2`` over theta (exact for ``r``
        linear between the grid angles)."""
        a, b = self.radii(u)
        if not self.deformed:
            return jnp.pi * a * b
        col = periodic_linear(u, self.scale_stations, self.scale)
        nxt = jnp.roll(col, -1)
        d_theta = 2 * jnp.pi / col.shape[0]
        return 0.5 * a * b * jnp.sum(d_theta * (col * col + col * nxt + nxt * nxt) / 3)

    def part_between(self, u, g, dz_lo, dz_hi, refine: int = 8):
        """The part of the deformed section at ``u`` where ``dz_lo <= g . (x, y) <= dz_hi``, in
        unit-disk coordinates ``(x, y) = (xi1 / a, xi3 / b)``, where the contour is the polar curve
        ``rho = r(theta)``: ``(area, first moment (2,))``.

        The contour is the polygon through ``refine * n_theta`` of its points plus, per edge, the
        thin lens between the chord and the curve (its exact area, centred on the arc's
        midpoint). The whole section minus the parts beyond each plane: the polygon parts are
        clipped exactly, a lens counts with the fraction of its chord beyond the plane. Exact for
        the whole section and for nothing, continuous (and differentiable) in between."""
        p, q, lens, centre = self._contour_pieces(u, refine)
        tri = 0.5 * _cross(p, q)
        whole = jnp.sum(tri + lens), jnp.sum(tri[:, None] * (p + q), axis=0) / 3 + jnp.sum(lens[:, None] * centre, 0)
        hi_a, hi_m = _beyond(p, q, lens, centre, g, dz_hi, whole)
        lo_a, lo_m = _beyond(p, q, lens, centre, -g, -dz_lo, whole)
        return whole[0] - hi_a - lo_a, whole[1] - hi_m - lo_m

    def _contour_pieces(self, u, refine: int):
        """The contour's polygon edges ``p -> q`` (unit-disk coordinates), the area between each
        chord and the curve (exact for ``r`` linear in theta) and the arc midpoints."""
        n = refine * self.scale.shape[-1]
        d_theta = 2 * np.pi / n
        th = jnp.asarray(d_theta * np.arange(n))
        r = self.scale_at(u, th)
        r1 = jnp.roll(r, -1)
        p = r[:, None] * jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1)
        q = jnp.roll(p, -1, axis=0)
        lens = d_theta * (r * r + r * r1 + r1 * r1) / 6 - 0.5 * _cross(p, q)
        mid = th + d_theta / 2
        centre = ((r + r1) / 2)[:, None] * jnp.stack([jnp.cos(mid), jnp.sin(mid)], axis=-1)
        return p, q, lens, centre

    def measure(self, u, x1, x3):
        """Eq. 5 as a ratio: ``|PM| / |EM|`` with ``E`` the radial projection on the contour;
        ``<= 1`` inside."""
        a, b = self.radii(u)
        rho = safe_norm(jnp.stack([x1 / a, x3 / b], axis=-1))  # finite gradient on the spine
        if not self.deformed:
            return rho
        return rho / self.scale_at(u, jnp.arctan2(x3 / b, x1 / a))

    def signed_distance(self, u, x1, x3, refine: int | None = None):
        """Shortest distance from ``(x1, x3)`` to the section contour in its plane, negative
        inside: closed form for the ellipse, the nearest of ``refine * n_theta`` polyline
        segments of the deformed contour otherwise (default: at least 192 segments, 8 per
        interval of a 24-angle field, 3 of a 72-angle one)."""
        a, b = self.radii(u)
        if not self.deformed:
            return ellipse_signed_distance(x1, x3, a, b)
        if refine is None:
            refine = max(1, -(-192 // self.scale.shape[-1]))
        n = refine * self.scale.shape[-1]
        th = 2 * jnp.pi * jnp.arange(n) / n
        r = self.scale_at(u, th)
        c = jnp.stack([r * a * jnp.cos(th), r * b * jnp.sin(th)], axis=-1)
        d = jnp.roll(c, -1, axis=0) - c
        q = jnp.stack([x1, x3])
        t = jnp.clip(jnp.sum((q - c) * d, axis=-1) / jnp.sum(d * d, axis=-1), 0.0, 1.0)
        dist = jnp.min(safe_norm(q - (c + t[:, None] * d)))
        return jnp.where(self.measure(u, x1, x3) <= 1.0, -dist, dist)


def constant_section(a, b) -> EllipseSection:
    """A constant elliptic section, validated."""
    for name, v in (("a", a), ("b", b)):
        if not isinstance(v, jax.core.Tracer):
            vv = float(v)
            if not np.isfinite(vv) or vv <= 0:
                raise ValueError(f"section.{name}: radius must be a finite number > 0, got {vv}")
    one = lambda x: jnp.reshape(jnp.asarray(x, float), (1,))  # noqa: E731
    return EllipseSection(jnp.zeros(1), one(a), one(b))


def ellipse_signed_distance(x, y, a, b, n_iter: int = 40):
    """Signed Euclidean distance from ``(x, y)`` to the ellipse ``(x/a)^2 + (y/b)^2 = 1``.

    Negative inside. This is the true shortest distance (not the radial one): the foot point is
    ``(a^2 x / (t + a^2), b^2 y / (t + b^2))`` with ``t`` the root of
    ``F(t) = (a x / (t + a^2))^2 + (b y / (t + b^2))^2 - 1`` above ``-min(a, b)^2``. ``F`` is
    convex and decreasing there, so Newton from the lower bound ``max(-b^2 + b|y|, -a^2 + a|x|)``
    converges monotonically: it stops once no iterate moves (by more than a few ulps of ``a^2``),
    after at most ``n_iter`` steps. The inside points on the medial axis (where that bound is not
    admissible) are handled in closed form.
    """
    x = jnp.abs(x)
    y = jnp.abs(y)
    swap = a < b  # work with a >= b
    x, y = jnp.where(swap, y, x), jnp.where(swap, x, y)
    a, b = jnp.where(swap, b, a), jnp.where(swap, a, b)
    inside = (x / a) ** 2 + (y / b) ** 2 < 1.0

    a2, b2 = a * a, b * b
    lo = jnp.maximum(-b2 + b * y, -a2 + a * x)
    lo = jnp.maximum(lo, -b2 + 1e-300)

    def newton(t, a, b, x, y):
        a2, b2 = a * a, b * b
        ta, tb = t + a2, t + b2
        fa, fb = a * x / ta, b * y / tb
        f = fa * fa + fb * fb - 1.0
        df = -2.0 * (fa * fa / ta + fb * fb / tb)
        return f, t - f / jnp.where(df < 0, df, -1.0)

    # Iterate without gradients (on stopped inputs: the loop carries no tangents), until no
    # iterate moves by more than a few ulps of the scale a^2 (Newton from below is monotone:
    # under vmap the loop ends with the slowest lane, typically after 6-10 steps, where a fixed
    # count had to allow for the worst case), at most ``n_iter`` steps; then one differentiable
    # Newton step at the root: its derivative is the implicit-function derivative of t.
    fixed = [jax.lax.stop_gradient(v) for v in (a, b, x, y)]
    scale = 8 * jnp.finfo(jnp.result_type(x)).eps * fixed[0] ** 2

    def body(carry):
        i, t, _ = carry
        f, tn = newton(t, *fixed)
        t_new = jnp.where(f > 0, tn, t)
        return i + 1, t_new, jnp.any(jnp.abs(t_new - t) > scale)

    _, t, _ = jax.lax.while_loop(lambda c: (c[0] < n_iter) & c[2], body,
                                 (0, jax.lax.stop_gradient(lo), jnp.asarray(True)))
    t = newton(t, a, b, x, y)[1]
    fx = a2 * x / (t + a2)
    fy = b2 * y / (t + b2)
    d = safe_norm(jnp.stack([x - fx, y - fy], axis=-1))
    # Medial-axis case: y = 0 and |x| < (a^2 - b^2)/a, nearest point off the axis.
    on_axis = (y <= 1e-300) & (x < (a2 - b2) / a)
    arg = 1.0 - x * x / jnp.where(a2 > b2, a2 - b2, 1.0)
    arg = jnp.where(on_axis & (arg > 0), arg, 1.0)  # double where: finite gradients off the axis
    d = jnp.where(on_axis, b * jnp.sqrt(arg), d)
    return jnp.where(inside, -d, d)


def _cross(p, q):
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


def _beyond(p, q, lens, centre, g, c, whole):
    """Area and first moment of the part of the contour pieces where ``g . x >= c``: the polygon
    clipped exactly (shoelace about a point of the line, so the cut itself adds nothing) and each
    lens by the fraction of its chord beyond the line. ``g = 0``: all of it (``c <= 0``) or none."""
    gn = safe_norm(g)
    ok = gn > 0
    n = g / jnp.where(ok, gn, 1.0)
    p0 = (c / jnp.where(ok, gn, 1.0)) * n
    hp, hq = (p - p0) @ n, (q - p0) @ n
    in_p, in_q = hp >= 0, hq >= 0
    cut = in_p != in_q
    t = jnp.where(cut, hp / jnp.where(cut, hp - hq, 1.0), 0.0)
    x = p + t[:, None] * (q - p)
    a = jnp.where(in_p[:, None], p, x) - p0
    b = jnp.where(in_q[:, None], q, x) - p0
    cr = jnp.where(in_p | in_q, _cross(a, b), 0.0)
    area_poly = 0.5 * jnp.sum(cr)
    frac = jnp.where(in_p & in_q, 1.0, jnp.where(in_p, t, jnp.where(in_q, 1.0 - t, 0.0)))
    area = area_poly + jnp.sum(frac * lens)
    moment = jnp.sum(cr[:, None] * (a + b), axis=0) / 6 + area_poly * p0 + jnp.sum((frac * lens)[:, None] * centre, 0)
    all_or_none = (c <= 0).astype(area.dtype)
    return jnp.where(ok, area, all_or_none * whole[0]), jnp.where(ok, moment, all_or_none * whole[1])
