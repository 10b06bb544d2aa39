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
    """Ellipse radii ``a(u)`` (along e1, the width) and ``b(u)`` (along e3, the height).

    Attributes:
        stations: sorted spine parameters in [0, 1), shape (n,); one station = constant section.
        a, b: radii at the stations, shape (n,), periodic linear interpolation between them.
    """

    stations: Float[Array, " n"]
    a: Float[Array, " n"]
    b: Float[Array, " n"]

    def __check_init__(self):
        # A leading batch axis is allowed (a YarnGroup stacks sections).
        if not (self.stations.shape == self.a.shape == self.b.shape) or self.stations.ndim < 1:
            raise ValueError(
                "section: stations, a and b must have one shape (n,), got shapes "
                f"{self.stations.shape}, {self.a.shape}, {self.b.shape}"
            )

    def radii(self, u) -> tuple[Array, Array]:
        """``(a(u), b(u))`` at the spine parameter ``u``."""
        return periodic_linear(u, self.stations, self.a), periodic_linear(u, self.stations, self.b)

    def area(self, u):
        a, b = self.radii(u)
        return jnp.pi * a * b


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
    converges monotonically. The inside points on the medial axis (where that bound is not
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

    def newton(t):
        ta, tb = t + a2, t + b2
        fa, fb = a * x / ta, b * y / tb
        f = fa * fa + fb * fb - 1.0
        df = -2.0 * (fa * fa / ta + fb * fb / tb)
        return f, t - f / jnp.where(df < 0, df, -1.0)

    def body(_, t):
        f, tn = newton(t)
        return jnp.where(f > 0, tn, t)

    # Iterate without gradients, then one differentiable Newton step at the root: its derivative
    # is the implicit-function derivative of t.
    t = jax.lax.stop_gradient(jax.lax.fori_loop(0, n_iter, body, lo))
    t = newton(t)[1]
    fx = a2 * x / (t + a2)
    fy = b2 * y / (t + b2)
    d = safe_norm(jnp.stack([x - fx, y - fy], axis=-1))
    # Medial-axis case: y = 0 and |x| < (a^2 - b^2)/a, nearest point off the axis.
    on_axis = (y <= 1e-300) & (x < (a2 - b2) / a)
    arg = 1.0 - x * x / jnp.where(a2 > b2, a2 - b2, 1.0)
    arg = jnp.where(on_axis & (arg > 0), arg, 1.0)  # double where: finite gradients off the axis
    d = jnp.where(on_axis, b * jnp.sqrt(arg), d)
    return jnp.where(inside, -d, d)
