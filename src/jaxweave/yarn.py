"""A yarn: a spine, an elliptic section law and the surface map S(u, v) (paper 2.1, 2.4.1)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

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
        return self.spine.evaluate(u) + a * jnp.cos(th) * e1 + b * jnp.sin(th) * e3

    def volume(self, n_gauss: int = 4):
        """Volume of one period: the integral of ``pi a(u) b(u) ds`` (exact for a tube whose
        section planes do not overlap, i.e. curvature radius > section size)."""
        speed = lambda u: jnp.linalg.norm(self.spine.derivative(u))  # noqa: E731
        return integrate_over_period(
            self.spine, lambda u: self.section.area(u) * speed(u), n_gauss, self.section.stations
        )
