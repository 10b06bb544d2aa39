"""The projection of Eq. 4 against brute force (hypothesis): random points in and around the
yarns, at knots, at the spines' centres of curvature (where the distance along the spine is
flat and the residual's slope vanishes), on every preset and on TexGen's spline binders.

The truth is independent of the solver: the nearest of dense spine samples over three periods,
refined by golden-section search on the squared distance. The projection must converge
(``ok``), meet its optimality condition, and be no farther from the point than that truth."""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxweave as jw

from .helpers import spine_points

DATA = Path(__file__).parent / "data" / "texgen"
CASES = tuple(jw.preset_names()) + ("texgen-orthogonal",)
#: Points per preset in the contract profile (issue 29: 10,000); the default profile draws fewer.
CONTRACT_POINTS = int(os.environ.get("JAXWEAVE_PROJECTION_POINTS", "10000"))


@cache
def _rve(name):
    if name == "texgen-orthogonal":
        from jaxweave.texgen import read_texgen

        return read_texgen(str(DATA / "orthogonal.tg3")).rve
    return jw.build_rve(jw.preset(name))


def _curved_yarns(rve):
    return [g.yarn(i) for g in rve.groups for i in range(g.n) if g.yarn(i).spine.n_segments > 1]


_project = jax.jit(jax.vmap(lambda y, p: jw.project(y, p, far=None), in_axes=(None, 0)))
_evaluate = jax.jit(jax.vmap(lambda y, u: y.spine.point_and_derivative(u), in_axes=(None, 0)))
_sq_dist = jax.jit(jax.vmap(lambda y, u, p: jnp.sum((y.spine.evaluate(u) - p) ** 2), in_axes=(None, 0, 0)))


# Jitted, the yarn an argument (run eagerly, a vmap compiles each small op for every new shape).
_frames = jax.jit(jax.vmap(lambda y, u: (y.spine.frame(u), y.section.radii(u)), in_axes=(None, 0)))
_derivatives = jax.jit(jax.vmap(lambda s, u: (s.derivative(u), s.second_derivative(u)), in_axes=(None, 0)))


def sample_points(y, rng, n):
    """``n`` points near the yarn ``y``: a third in or around its sections (up to twice its
    radii), a third the same at its knots (foot points where the spine's pieces join), a third
    at centres of curvature (nudged by up to 2% of the radius, some exactly on them)."""
    sp = y.spine
    knots = np.asarray(sp.knots[:-1])
    kind = rng.integers(0, 3, n)
    u = np.where(kind == 0, rng.uniform(0, 1, n), knots[rng.integers(0, len(knots), n)])
    m = spine_points(sp, u)
    d1, d2 = (np.asarray(x) for x in _derivatives(sp, jnp.asarray(u)))
    (e1, _, e3), (a, b) = (tuple(np.asarray(x) for x in f) for f in _frames(y, jnp.asarray(u)))
    theta, rho = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2.0, n)
    in_section = m + (rho * a * np.cos(theta))[:, None] * e1 + (rho * b * np.sin(theta))[:, None] * e3
    speed2 = np.sum(d1 * d1, axis=1)
    normal = d2 - (np.sum(d2 * d1, axis=1) / speed2)[:, None] * d1
    kappa = np.linalg.norm(normal, axis=1) / speed2
    r_max = float(max(np.max(y.section.a), np.max(y.section.b)) * np.max(y.section.scale))
    curved = kappa > 1e-9
    radius = np.where(curved, 1.0 / np.where(curved, kappa, 1.0), 0.0)
    centre = m + (radius / np.where(curved, kappa * speed2, 1.0))[:, None] * normal
    nudge = rng.normal(0.0, 0.02 * r_max, (n, 3)) * (rng.uniform(size=n) < 0.7)[:, None]
    use_centre = (kind == 2) & curved & (radius < 3 * r_max)
    return np.where(use_centre[:, None], centre + nudge, in_section), r_max


def brute_force(y, pts, per_segment=32, golden_steps=60):
    """Distance from each point to the spine: the nearest of ``per_segment`` samples per segment
    over three periods around the point, refined by golden-section search over the two sample
    intervals beside it (squared distances only; no residual, no Newton)."""
    sp = y.spine
    kn = np.asarray(sp.knots)
    t = np.arange(per_segment) / per_segment
    u1 = (kn[:-1, None] + t[None] * np.diff(kn)[:, None]).ravel()
    m1 = spine_points(sp, u1)
    per, ax = np.asarray(sp.period), sp.axis
    n0 = np.floor((pts[:, ax] - float(sp.points[0, ax])) / per[ax])
    best, best_u = np.full(len(pts), np.inf), np.zeros(len(pts))
    for shift in (-1.0, 0.0, 1.0):
        for lo in range(0, len(pts), 256):
            sl = slice(lo, lo + 256)
            q = pts[sl] - (n0[sl] + shift)[:, None] * per
            d2 = np.sum((q[:, None, :] - m1[None]) ** 2, axis=-1)
            i = d2.argmin(axis=1)
            v = d2[np.arange(len(i)), i]
            better = v < best[sl]
            best[sl] = np.where(better, v, best[sl])
            best_u[sl] = np.where(better, u1[i] + n0[sl] + shift, best_u[sl])
    h = np.max(np.diff(kn)) / per_segment
    a, b = best_u - h, best_u + h
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    P = jnp.asarray(pts)
    for _ in range(golden_steps):
        c, d = b - golden * (b - a), a + golden * (b - a)
        left = np.asarray(_sq_dist(y, jnp.asarray(c), P)) < np.asarray(_sq_dist(y, jnp.asarray(d), P))
        a, b = np.where(left, a, c), np.where(left, d, b)
    refined = np.asarray(_sq_dist(y, jnp.asarray(0.5 * (a + b)), P))
    return np.sqrt(np.minimum(best, refined))


def check(y, pts):
    """``(failures, worst optimality residual, worst excess distance over brute force)``; the
    residual is ``(P - M(u)) . e2(u)`` (a length), the excess ``|P - M(u)| - d_brute`` relative
    to the yarn's largest radius."""
    u, ok = _project(y, jnp.asarray(pts))
    m, dm = (np.asarray(x) for x in _evaluate(y, u))
    tangent = dm / np.linalg.norm(dm, axis=1, keepdims=True)
    residual = np.abs(np.sum((pts - m) * tangent, axis=1))
    excess = np.linalg.norm(pts - m, axis=1) - brute_force(y, pts)
    r_max = float(max(np.max(y.section.a), np.max(y.section.b)) * np.max(y.section.scale))
    return int(np.sum(~np.asarray(ok))), float(residual.max()), float(excess.max()) / r_max


# Tolerances from the problem. The solver closes its bracket to 2e-11 in u (|M'| is a few box
# lengths: a residual of 1e-10 at most). Brute force's nearest point is a true spine point, so
# the projection may not be farther from P than it, except by rounding and where the distance is
# flat: at a centre of curvature of a weft's offset arc every arc point is as near, up to the
# spline's departure from the arc (1e-7 of the radius here), and any of them will do: the inside
# test's boundary moves by less than that.
RESIDUAL_TOL = 1e-9
EXCESS_TOL = 1e-6


@settings(max_examples=int(os.environ.get("JAXWEAVE_PROJECTION_EXAMPLES", "8")), deadline=None, database=None,
          derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(("plain", "layer-to-layer", "texgen-orthogonal")), which=st.integers(0, 1000),
       seed=st.integers(0, 2**31 - 1))
def test_projection_is_the_nearest_spine_point(case, which, seed):
    yarns = _curved_yarns(_rve(case))
    y = yarns[which % len(yarns)]
    pts, _ = sample_points(y, np.random.default_rng(seed), 200)
    failures, residual, excess = check(y, pts)
    assert failures == 0
    assert residual < RESIDUAL_TOL
    assert excess < EXCESS_TOL


@pytest.mark.contract
@pytest.mark.parametrize("case", CASES)
def test_projection_on_every_preset_against_brute_force(case):
    """Issue 29's figure: ``CONTRACT_POINTS`` points per preset spread over its curved yarns,
    0 failures; the worst residual and excess are printed (``pytest -s``)."""
    yarns = _curved_yarns(_rve(case))
    rng = np.random.default_rng(29)
    per_yarn = -(-CONTRACT_POINTS // len(yarns))
    worst = [0, 0.0, -np.inf]
    for y in yarns:
        failures, residual, excess = check(y, sample_points(y, rng, per_yarn)[0])
        worst = [worst[0] + failures, max(worst[1], residual), max(worst[2], excess)]
    print(f"\n{case}: {per_yarn * len(yarns)} points, {worst[0]} failures, worst residual {worst[1]:.2e}, "
          f"worst excess over brute force {worst[2]:.2e} of the largest radius")
    assert worst[0] == 0
    assert worst[1] < RESIDUAL_TOL
    assert worst[2] < EXCESS_TOL


def test_solver_finds_a_minimum_not_a_maximum():
    """A point exactly at the centre of a circular arc of the spine sees every arc point at the
    same distance; just below the centre (away from the arc) the distance has a maximum where
    the foot would be and minima at the arc's ends: the bracket's orientation (g from + to -)
    makes the solve end on a minimum, where the second derivative of the distance is positive."""
    theta = np.linspace(0.0, np.pi, 25)[1:-1]
    arc = np.stack([np.zeros_like(theta), 1.0 - np.cos(theta), np.sin(theta)], axis=1)
    ctrl = np.concatenate([[[0.0, -1.0, 0.0]], arc, [[0.0, 3.0, 0.0]]])
    from jaxweave.section import constant_section
    from jaxweave.spine import spline_spine
    from jaxweave.yarn import Yarn

    y = Yarn(spline_spine(ctrl, np.array([0.0, 5.0, 0.0]), np.array([1.0, 0.0, 0.0])), constant_section(0.5, 0.1))
    pts = np.array([[0.0, 1.0, z] for z in (0.0, -0.05, -0.2, 0.05, 0.3)])
    u, ok = _project(y, jnp.asarray(pts))
    assert bool(np.all(np.asarray(ok)))
    second = jax.vmap(jax.grad(jax.grad(lambda uu, p: jnp.sum((y.spine.evaluate(uu) - p) ** 2))))(u, jnp.asarray(pts))
    assert np.all(np.asarray(second) > 0)
    assert check(y, pts)[2] < EXCESS_TOL


def test_bracket_samples_are_the_spine_points_of_their_parameters():
    """Each sample of the bracket search names one spine point: its parameter ``u`` and its
    point ``M`` agree (``M = spine.evaluate(u)``), the samples on knots exactly at the knots.
    The segment and ``t`` of a sample come from one integer division (projection._samples);
    from a float knot index, XLA at -O0 computed ``floor(s)`` and ``s - floor(s)`` in two
    kernels that rounded apart, in batches of 64 points or more, and the bracket lost its root.
    Here: 128 points of layer-to-layer's binders at once, every sample of each point's range."""
    from jaxweave.projection import N_FINE, N_SAMPLES, _samples

    spine = _curved_yarns(_rve("layer-to-layer"))[-1].spine
    assert spine.monotone
    rng = np.random.default_rng(3)
    length = float(spine.period[spine.axis])
    x = rng.uniform(0.0, length, 128)
    p = np.zeros((128, 3))
    p[:, spine.axis] = x
    p += rng.normal(scale=0.2, size=(128, 3)) * (np.arange(3) != spine.axis)
    denom = N_SAMPLES * N_FINE

    @jax.jit
    def samples(spine, p):
        def one(p):
            n, j_lo, j_hi = spine.knot_range(p[spine.axis] - 0.5, p[spine.axis] + 0.5)
            u, g, d2, _ = _samples(spine, p, n, j_lo, j_hi - j_lo, jnp.arange(denom + 1), denom)
            return u, g, d2, n, j_lo, j_hi - j_lo
        return jax.vmap(one)(p)

    u, g, d2, n, j_lo, span = (np.asarray(a) for a in samples(spine, jnp.asarray(p)))
    m, dm = (np.asarray(a) for a in jax.jit(jax.vmap(jax.vmap(spine.point_and_derivative)))(jnp.asarray(u)))
    r = p[:, None, :] - m
    scale = np.max(np.abs(p)) + 1.0
    np.testing.assert_allclose(d2, np.sum(r * r, axis=-1), rtol=0, atol=1e-12 * scale**2)
    np.testing.assert_allclose(g, np.sum(r * dm, axis=-1), rtol=0, atol=1e-12 * scale * np.abs(dm).max())
    # The samples on knots: q a multiple of denom / gcd(span, denom) puts s on an integer.
    knots, k = np.asarray(spine.knots), spine.n_segments
    for row in range(len(p)):
        q = np.arange(denom + 1)
        s = j_lo[row] * denom + span[row] * q
        on = s % denom == 0
        j = s[on] // denom
        expected = n[row] + np.floor_divide(j, k) + knots[j % k]  # (knots of neighbouring periods)
        np.testing.assert_allclose(u[row, on], expected, rtol=0, atol=1e-14)
