"""Point queries against a yarn (paper 2.2, Eq. 4-5, Fig. 11).

* :func:`project`: the spine parameter ``u`` of the plane normal to the spine through ``P``,
  the root of ``g(u) = (P - M(u)) . M'(u)`` (the optimality condition of ``J(u)`` in Eq. 4),
  solved with an optimistix root finder (:class:`BracketedNewton`: Newton kept inside a
  sign-change bracket) from a closed-form initial guess and bracket.
* :func:`local_coordinates`: ``(xi1, xi3)`` of ``P`` in the section plane ``(M(u), e1, e3)``.
* :func:`inside`: the test of Eq. 5, ``|PM| <= |EM|`` with ``E`` the radial projection on the
  ellipse, i.e. ``(xi1 / a)^2 + (xi3 / b)^2 <= 1``.
* :func:`signed_distance`: the true shortest distance to the section ellipse in that plane
  (negative inside), not the radial one.

All functions take one point; ``jax.vmap`` them over points (and yarns). Derivatives flow through
the solve by the implicit function theorem (optimistix's ``ImplicitAdjoint``).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Scalar

from .yarn import Yarn

__all__ = ["DEFAULT_SOLVER", "BracketedNewton", "project", "project_near", "local_coordinates", "inside",
           "radial_measure", "radial_measure_at", "signed_distance", "wrap_transverse"]


class _BracketState(eqx.Module):
    lower: Scalar
    upper: Scalar
    f_lower: Scalar  # f at ``lower`` (its sign is the sign on the lower side of the root)
    bracketed: Bool[Array, ""]  # f changes sign over [lower, upper]
    f: Scalar  # f at the last iterate
    diff: Scalar  # the last step


class BracketedNewton(optx.AbstractRootFinder):
    """Newton's method for a scalar root, safeguarded by a bracket (the classic ``rtsafe``).

    Needs ``options=dict(lower=..., upper=...)``. Where ``f`` changes sign over ``[lower,
    upper]``, every iterate keeps a sign-change bracket: a Newton step that would leave it (or a
    zero or non-finite slope) is replaced by bisection, so the solve converges from any start,
    including one where ``f' = 0`` (a point near a spine's centre of curvature, whose plain
    Newton step flies off). Without a sign change (the root, if any, lies outside), plain
    Newton steps, kept within the interval widened by its width on either side.
    Stops when both the step and ``|f|`` are below the tolerances (optimistix's Cauchy test)."""

    rtol: float
    atol: float
    norm: ClassVar = jnp.abs

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        del aux_struct, tags
        lower = jnp.asarray(options["lower"], f_struct.dtype)
        upper = jnp.asarray(options["upper"], f_struct.dtype)
        f_lower, _ = fn(lower, args)
        f_upper, _ = fn(upper, args)
        bracketed = (f_lower > 0) != (f_upper > 0)
        inf = jnp.array(jnp.inf, f_struct.dtype)
        return _BracketState(lower, upper, f_lower, bracketed, inf, inf)

    def step(self, fn, y, args, options, state, tags):
        del options, tags
        f, df, aux = jax.jvp(lambda x: fn(x, args), (y,), (jnp.ones_like(y),), has_aux=True)
        same_as_lower = (f > 0) == (state.f_lower > 0)
        lower = jnp.where(state.bracketed & same_as_lower, y, state.lower)
        upper = jnp.where(state.bracketed & ~same_as_lower, y, state.upper)
        f_lower = jnp.where(state.bracketed & same_as_lower, f, state.f_lower)
        ok = jnp.isfinite(df) & (df != 0)
        y_newton = y - f / jnp.where(ok, df, 1.0)
        # Closed bracket: at the root the step is 0 and the iterate is its own end of the bracket.
        inside = ok & (y_newton >= jnp.minimum(lower, upper)) & (y_newton <= jnp.maximum(lower, upper))
        y_new = jnp.where(
            state.bracketed,
            jnp.where(inside, y_newton, 0.5 * (lower + upper)),
            jnp.clip(jnp.where(ok, y_newton, y), 2 * lower - upper, 2 * upper - lower),
        )
        return y_new, _BracketState(lower, upper, f_lower, state.bracketed, f, y_new - y), aux

    def terminate(self, fn, y, args, options, state, tags):
        del fn, args, options, tags
        small_step = jnp.abs(state.diff) < self.atol + self.rtol * jnp.abs(y)
        small_f = jnp.abs(state.f) < self.atol
        return small_step & small_f, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}


DEFAULT_SOLVER = BracketedNewton(rtol=1e-11, atol=1e-11)


def _residual(u, args):
    spine, p = args
    return jnp.dot(p - spine.evaluate(u), spine.derivative(u))


def project(
    yarn: Yarn,
    p,
    solver=DEFAULT_SOLVER,
    max_steps: int = 8,
    adjoint=optx.ImplicitAdjoint(),
    far: float | None = 3.0,
):
    """Parameter ``u`` of the projection of ``p`` on the spine (Eq. 4).

    Args:
        yarn: the yarn whose spine is used.
        p: the point, shape (3,).
        solver: an optimistix root finder for ``g(u) = (P - M(u)) . M'(u) = 0``.
        max_steps, adjoint: as for ``optimistix.root_find``.
        far: points farther than ``far`` times the largest radius from the spine's bounding box,
            or from the spine point of the initial guess, skip the solve and keep the guess:
            they are outside the yarn whatever the exact ``u`` (the guess is the closest of
            several spine samples, checked against brute force in the tests). Under ``vmap``
            the solve runs until its slowest lane converges, so this keeps distant points from
            setting the pace. ``None`` solves every point.

    Returns ``(u, ok)``: ``ok`` is False where the solver did not converge (the caller decides;
    nothing is raised inside jit). ``u`` is a real number; the spine is periodic, so there are no
    spine ends to clamp."""
    spine = yarn.spine
    u0, lo, hi = spine.initial_parameter(p)
    if spine.n_segments == 1:
        # A straight spine (one linear segment): the guess is the exact foot point, in closed form.
        return u0, jnp.ones((), dtype=bool)
    target = p
    if far is not None:
        pts = spine.points
        gap = jnp.maximum(jnp.maximum(pts.min(axis=0) - p, p - pts.max(axis=0)), 0.0)
        gap = gap.at[spine.axis].set(0.0)
        r_max = jnp.maximum(jnp.max(yarn.section.a), jnp.max(yarn.section.b)) * jnp.max(yarn.section.scale)
        m0 = spine.evaluate(u0)
        is_far = (jnp.sum(gap * gap) > (far * r_max) ** 2) | (jnp.sum((p - m0) ** 2) > (far * r_max) ** 2)
        # A far point is replaced by a point whose projection is u0 exactly (residual zero).
        target = jnp.where(is_far, m0, p)
    # The bracket [lo, hi] holds the foot point of any point within the yarn; the default
    # solver keeps the iterate inside it (a step from a guess on a sharp bend cannot jump to a
    # distant stationary point, nor fly off where the residual's slope vanishes).
    sol = optx.root_find(
        _residual, solver, u0, args=(spine, target), options=dict(lower=lo, upper=hi), max_steps=max_steps,
        adjoint=adjoint, throw=False,
    )
    return sol.value, sol.result == optx.RESULTS.successful


def project_near(yarn: Yarn, p, u0, lower, upper, n_steps: int = 2):
    """Parameter ``u`` of the projection of ``p`` (Eq. 4) by ``n_steps`` Newton steps from a
    guess ``u0`` already close to it (the foot of a nearby point), each iterate kept in
    ``[lower, upper]``.

    No search, no bracket set-up and no loop: several times cheaper than :func:`project` under
    ``vmap`` where the spine is curved, but only as good as the guess (the caller vouches for
    it). A step where the residual's slope is not negative (not a distance minimum) falls back to
    the Gauss-Newton slope ``-|M'|^2``. Differentiable: from a converged guess held constant, the
    derivative of the last step is the implicit-function one. A straight spine (one linear
    segment) gets the closed form."""
    spine = yarn.spine
    if spine.n_segments == 1:
        return spine.initial_parameter(p)[0]
    u = u0
    for _ in range(n_steps):
        dm = spine.derivative(u)
        r = p - spine.evaluate(u)
        g = jnp.dot(r, dm)
        slope = jnp.dot(r, spine.second_derivative(u)) - jnp.dot(dm, dm)
        slope = jnp.where(slope < 0, slope, -jnp.dot(dm, dm))
        u = jnp.clip(u - g / slope, lower, upper)
    return u


def local_coordinates(yarn: Yarn, p, u):
    """``(xi1, xi3, a, b)``: coordinates of ``p`` in the section plane at ``u`` and the radii."""
    e1, _, e3 = yarn.spine.frame(u)
    d = p - yarn.spine.evaluate(u)
    a, b = yarn.section.radii(u)
    return jnp.dot(d, e1), jnp.dot(d, e3), a, b


def _measure(yarn, p, solver, max_steps):
    u, ok = project(yarn, p, solver, max_steps)
    x1, x3, _, _ = local_coordinates(yarn, p, u)
    return u, ok, x1, x3


def inside(yarn: Yarn, p, solver=DEFAULT_SOLVER, max_steps: int = 8):
    """Eq. 5: True where ``p`` lies inside (or on) the yarn. Returns ``(inside, u, ok)``."""
    u, ok, x1, x3 = _measure(yarn, p, solver, max_steps)
    return yarn.section.measure(u, x1, x3) <= 1.0, u, ok


def radial_measure(yarn: Yarn, p, solver=DEFAULT_SOLVER, max_steps: int = 8):
    """``|PM| / |EM|`` of Eq. 5 (1 on the surface, < 1 inside): smooth, cheap."""
    return radial_measure_at(yarn, p, project(yarn, p, solver, max_steps)[0])


def radial_measure_at(yarn: Yarn, p, u):
    """:func:`radial_measure` in the section plane at a foot ``u`` already found (by
    :func:`project` or :func:`project_near`)."""
    x1, x3, _, _ = local_coordinates(yarn, p, u)
    return yarn.section.measure(u, x1, x3)


def signed_distance(yarn: Yarn, p, solver=DEFAULT_SOLVER, max_steps: int = 8):
    """Shortest distance from ``p`` to the section contour in its normal plane, negative inside."""
    u, _, x1, x3 = _measure(yarn, p, solver, max_steps)
    return yarn.section.signed_distance(u, x1, x3)


def wrap_transverse(p, reference, axis: int, period):
    """Minimum image of ``p`` across the periodic direction ``axis`` relative to ``reference``."""
    d = p[axis] - reference
    return p.at[axis].add(-period * jnp.round(d / period))
