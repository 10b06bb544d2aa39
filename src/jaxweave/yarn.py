"""A yarn: a spine, an elliptic section law and the surface map S(u, v) (paper 2.1, 2.4.1)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._numerics import safe_norm
from .section import EllipseSection
from .spine import Spine, integrate_over_period

__all__ = ["Yarn"]


class Yarn(eqx.Module):
    """One yarn: the surface swept by the section ellipse in the planes normal to the spine.

    Attributes:
        spine: the spine ``M(u)``.
        section: radii ``a(u)`` along e1 and ``b(u)`` along e3.
    """

    spine: Spine
    section: EllipseSection

    def surface(self, u, v):
        """``S(u, v) = M(u) + a(u) cos(2 pi v) e1(u) + b(u) sin(2 pi v) e3(u)``, v = theta / 2 pi."""
        e1, _, e3 = self.spine.frame(u)
        a, b = self.section.radii(u)
        th = 2 * jnp.pi * v
        r = self.section.scale_at(u, th)
        return self.spine.evaluate(u) + r * (a * jnp.cos(th) * e1 + b * jnp.sin(th) * e3)

    def volume(self, n_gauss: int = 4, z_range=None):
        """Volume of one period, optionally only its part between the planes ``x3 = z_range[0]``
        and ``x3 = z_range[1]`` (a box trimmed in x3).

        Untrimmed, the integral of ``pi a(u) b(u) ds`` (exact for a tube whose section planes do
        not overlap, i.e. curvature radius > section size). Trimmed, the integrand is the area of
        the section between the planes minus the curvature vector dotted with that part's first
        moment: the volume element of a swept section is ``(1 - kappa . xi) dA ds``, whose
        correction vanishes for a whole (symmetric) ellipse. A deformed section's part between the
        planes comes from :meth:`EllipseSection.part_between` (its first moment included, so that
        the trimmed volume of an asymmetric contour carries the correction the untrimmed one
        leaves out)."""
        if z_range is None:
            speed = lambda u: jnp.linalg.norm(self.spine.derivative(u))  # noqa: E731
            return integrate_over_period(self.spine, lambda u: self.section.area(u) * speed(u), n_gauss,
                                         self._breaks())
        z_lo, z_hi = z_range

        def integrand(u):
            _, d1, d2 = self.spine.point_and_derivatives(u)
            speed = jnp.linalg.norm(d1)
            t = d1 / speed
            kappa = (d2 - jnp.dot(d2, t) * t) / speed**2  # curvature vector dT/ds
            e1, _, e3 = self.spine.frame(u)
            a, b = self.section.radii(u)
            mz = self.spine.evaluate(u)[2]
            # In the unit disk (x, y) = (xi1 / a, xi3 / b): x3 - mz = g . (x, y).
            g = jnp.stack([a * e1[2], b * e3[2]])
            if self.section.deformed:
                area_n, mom = self.section.part_between(u, g, z_lo - mz, z_hi - mz)
                m1, m3 = a * b * a * mom[0], a * b * b * mom[1]
                return (a * b * area_n - jnp.dot(kappa, e1) * m1 - jnp.dot(kappa, e3) * m3) * speed
            gn = safe_norm(g)
            w = g / jnp.where(gn > 0, gn, 1.0)
            gn_safe = jnp.where(gn > 0, gn, 1.0)
            d_lo = jnp.clip((z_lo - mz) / gn_safe, -1.0, 1.0)
            d_hi = jnp.clip((z_hi - mz) / gn_safe, -1.0, 1.0)
            area_n = _disk_below(d_hi) - _disk_below(d_lo)
            moment_n = _disk_moment_below(d_hi) - _disk_moment_below(d_lo)
            # A horizontal section plane (vertical tangent): all of it, or nothing.
            flat_in = ((z_lo <= mz) & (mz <= z_hi)).astype(a.dtype)
            area_n = jnp.where(gn > 0, area_n, jnp.pi * flat_in)
            moment_n = jnp.where(gn > 0, moment_n, 0.0)
            m1, m3 = a * b * a * w[0] * moment_n, a * b * b * w[1] * moment_n
            return (a * b * area_n - jnp.dot(kappa, e1) * m1 - jnp.dot(kappa, e3) * m3) * speed

        return integrate_over_period(self.spine, integrand, n_gauss, self._breaks())

    def _breaks(self):
        """The section's area is piecewise smooth between its stations and, for a deformed
        section, between the scale field's stations too: both are quadrature breakpoints."""
        if self.section.deformed:
            return jnp.concatenate([self.section.stations, self.section.scale_stations])
        return self.section.stations


def _sqrt_1m(d):
    s = 1.0 - d * d
    ok = s > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)


def _disk_below(d):
    """Area of the unit disk where the coordinate along a unit direction is <= d (|d| <= 1)."""
    interior = jnp.abs(d) < 1
    asin = jnp.where(interior, jnp.arcsin(jnp.where(interior, d, 0.0)), jnp.sign(d) * jnp.pi / 2)
    return d * _sqrt_1m(d) + asin + jnp.pi / 2


def _disk_moment_below(d):
    """First moment, along that direction, of the same part of the unit disk."""
    return -(2.0 / 3.0) * _sqrt_1m(d) ** 3
