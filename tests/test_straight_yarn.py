"""Analytic checks on straight elliptic yarns: volume, projection, inside test, distance."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.section import EllipseSection, constant_section


def _straight(a=0.4, b=0.1, length=3.0, start=(0.0, 0.5, 0.2)):
    spine = jw.straight_spine(jnp.array(start), jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0]))
    return jw.Yarn(spine, constant_section(a, b))


def test_volume_is_pi_a_b_L():
    a, b, length = 0.37, 0.113, 2.9
    y = _straight(a, b, length)
    assert abs(float(y.volume()) - np.pi * a * b * length) <= 1e-10 * np.pi * a * b * length


def test_linear_radii_volume_exact():
    # a(u), b(u) piecewise linear between stations: V = L * integral of pi a(u) b(u) du.
    length = 2.0
    spine = jw.straight_spine(jnp.zeros(3), jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0]))
    st = jnp.array([0.0, 0.3, 0.7])
    a = jnp.array([0.3, 0.4, 0.35])
    b = jnp.array([0.1, 0.08, 0.12])
    y = jw.Yarn(spine, EllipseSection(st, a, b))
    uu = np.linspace(0, 1, 200001)
    aa = np.interp(uu, np.r_[st, 1.0], np.r_[a, a[0]])
    bb = np.interp(uu, np.r_[st, 1.0], np.r_[b, b[0]])
    ref = length * np.trapezoid(np.pi * aa * bb, uu)
    assert abs(float(y.volume()) - ref) < 1e-9 * ref


def test_projection_recovers_parameter():
    y = _straight()
    key = jax.random.PRNGKey(0)
    u_true = jax.random.uniform(key, (1000,), minval=-2.0, maxval=3.0)
    off = jax.random.normal(jax.random.PRNGKey(1), (1000, 2)) * 0.05
    pts = jax.vmap(y.spine.evaluate)(u_true) + jnp.concatenate([jnp.zeros((1000, 1)), off], axis=1)
    u, ok = jax.vmap(lambda p: jw.project(y, p))(pts)
    assert bool(ok.all())
    np.testing.assert_allclose(np.asarray(u), np.asarray(u_true), atol=1e-12)


def test_inside_agrees_with_analytic_ellipse():
    a, b = 0.4, 0.1
    y = _straight(a, b, start=(0.0, 0.0, 0.0))
    key = jax.random.PRNGKey(2)
    n = 100_000
    pts = jax.random.uniform(key, (n, 3), minval=jnp.array([0.0, -0.5, -0.15]), maxval=jnp.array([3.0, 0.5, 0.15]))
    ins = jax.jit(jax.vmap(lambda p: jw.inside(y, p)[0]))(pts)
    truth = (pts[:, 1] / a) ** 2 + (pts[:, 2] / b) ** 2 <= 1.0
    assert int(jnp.sum(ins != truth)) == 0


@pytest.mark.parametrize("a,b,spread", [(0.4, 0.1, 1.5), (0.1, 0.4, 1.5), (0.25, 0.25, 1.5), (1.0, 0.05, 1.02)])
def test_ellipse_distance_against_dense_sampling(a, b, spread):
    """The last case: an ellipse 20 times wider than high, the points close about it (its medial
    axis and evolute included), where Newton from the lower bound needs the most steps; the loop
    stops when every point's iterate has (ellipse_signed_distance)."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-spread * max(a, b), spread * max(a, b), size=(400, 2))
    if spread < 1.5:
        pts[:, 1] *= 2 * b / max(a, b)
    d = np.asarray(jw.ellipse_signed_distance(jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1]), a, b))
    th = np.linspace(0, 2 * np.pi, 20001)
    ell = lambda t: np.stack([a * np.cos(t), b * np.sin(t)], axis=1)  # noqa: E731
    curve = ell(th)
    for p, dp in zip(pts, d):
        # Brute force in two passes: the whole ellipse, then densely around the best samples.
        dist = np.sqrt(((curve - p) ** 2).sum(1))
        best = th[np.argsort(dist)[:4]]
        fine = np.concatenate([np.linspace(t - 4e-4, t + 4e-4, 4001) for t in best])
        ref = np.sqrt(((ell(fine) - p) ** 2).sum(1)).min()
        inside = (p[0] / a) ** 2 + (p[1] / b) ** 2 < 1
        assert abs(abs(dp) - ref) < 1e-8, (p, dp, ref)
        assert (dp < 0) == inside


def test_ellipse_distance_gradient_through_its_early_stopping_loop():
    """Reverse mode through the while loop (jit and vmap included) against central differences
    in all four arguments, outside, inside and near the flat ellipse's evolute."""
    f = jax.jit(jax.vmap(jax.grad(lambda q: jw.ellipse_signed_distance(q[0], q[1], q[2], q[3]))))
    q = np.array([[0.7, 0.3, 0.4, 0.1], [0.1, 0.05, 0.4, 0.1], [0.9, 0.01, 1.0, 0.05], [-0.3, 0.2, 0.25, 0.25]])
    got = np.asarray(f(jnp.asarray(q)))
    h = 1e-6
    for i, row in enumerate(q):
        for k in range(4):
            up, down = row.copy(), row.copy()
            up[k] += h
            down[k] -= h
            fd = (float(jw.ellipse_signed_distance(*up)) - float(jw.ellipse_signed_distance(*down))) / (2 * h)
            assert abs(got[i, k] - fd) < 1e-6, (row, k, got[i, k], fd)


def test_signed_distance_is_true_not_radial():
    # A point off the end of the major axis: radial and true distances differ.
    y = _straight(0.4, 0.1, start=(0.0, 0.0, 0.0))
    p = jnp.array([1.0, 0.3, 0.2])
    d = float(jw.signed_distance(y, p))
    ref = float(jw.ellipse_signed_distance(jnp.array(0.3), jnp.array(0.2), 0.4, 0.1))
    # e1 = -x2 for a warp yarn, so xi1 = -0.3; the distance is symmetric.
    assert abs(d - ref) < 1e-12
