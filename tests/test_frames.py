"""Moving frames: Frenet-Serret with a constant binormal (Eq. 1) and rotation-minimising frames."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw


def _d_ds(spine, fn, u):
    """Derivative of fn along arc length at u, by forward-mode AD."""
    val, du = jax.jvp(fn, (u,), (jnp.ones_like(u),))
    return du / jnp.linalg.norm(spine.derivative(u))


def test_frenet_equations_on_weft_spines(rves):
    _, rve = rves["angle-interlock"]
    weft = rve.groups[1]
    for i in range(weft.n):
        sp = weft.yarn(i).spine
        knots = np.asarray(sp.knots)
        # inside segments (the curvature of a cubic spline jumps at knots)
        us = jnp.asarray((knots[:-1] + knots[1:]) / 2)

        @jax.jit
        @jax.vmap
        def check(u):
            t, n, b = jw.frenet_frame(sp, u)
            kappa = jw.signed_curvature(sp, u)
            dt = _d_ds(sp, lambda x: jw.frenet_frame(sp, x)[0], u)
            dn = _d_ds(sp, lambda x: jw.frenet_frame(sp, x)[1], u)
            db = _d_ds(sp, lambda x: jw.frenet_frame(sp, x)[2], u)
            return dt - kappa * n, dn + kappa * t, db, b, jnp.dot(t, n)

        r1, r2, db, b, tn = check(us)
        np.testing.assert_allclose(r1, 0.0, atol=1e-8)
        np.testing.assert_allclose(r2, 0.0, atol=1e-8)
        np.testing.assert_allclose(db, 0.0, atol=1e-12)
        np.testing.assert_allclose(b, np.broadcast_to([1.0, 0.0, 0.0], b.shape), atol=1e-12)  # B = x1
        np.testing.assert_allclose(tn, 0.0, atol=1e-12)


def test_point_and_derivatives_against_finite_differences(rves):
    """Spine.point_and_derivatives (one segment search): M and M' are those of
    point_and_derivative bit for bit, and inside the segments of a curved weft M' and M'' are the
    central differences of M and M' (the second derivative jumps at the knots)."""
    _, rve = rves["angle-interlock"]
    sp = rve.groups[1].yarn(0).spine
    knots = np.asarray(sp.knots)
    # Steps of 1e-3 of each segment's width stay inside it. There M' is quadratic in u, so its
    # central difference is exact but for rounding (about eps |M'| / h: 1e-8 of |M''| here); that
    # of M is off by h^2 |M'''| / 6 too (4e-10 of |M'|).
    us = jnp.asarray(knots[:-1] + np.array([0.3, 0.7])[:, None] * np.diff(knots)).ravel()
    h = jnp.asarray(np.tile(1e-3 * np.diff(knots), 2))[:, None]
    m, d1, d2 = jax.jit(jax.vmap(sp.point_and_derivatives))(us)
    m0, d10 = jax.jit(jax.vmap(sp.point_and_derivative))(us)
    np.testing.assert_array_equal(np.asarray(m), np.asarray(m0))
    np.testing.assert_array_equal(np.asarray(d1), np.asarray(d10))
    pa, da = jax.jit(jax.vmap(sp.point_and_derivative))(us + h[:, 0])
    pb, db = jax.jit(jax.vmap(sp.point_and_derivative))(us - h[:, 0])
    scale1, scale2 = float(np.abs(d1).max()), float(np.abs(d2).max())
    np.testing.assert_allclose(np.asarray((pa - pb) / (2 * h)), np.asarray(d1), rtol=0, atol=1e-7 * scale1)
    np.testing.assert_allclose(np.asarray((da - db) / (2 * h)), np.asarray(d2), rtol=0, atol=1e-6 * scale2)


@pytest.mark.slow  # moved out of the default profile to keep CI under 10 minutes
def test_rotation_minimising_frame_on_a_3d_spline():
    ctrl = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.3, 0.2], [2.0, -0.1, 0.4], [3.0, 0.2, -0.1], [4.0, -0.2, 0.1]])
    sp = jw.spline_spine(ctrl, jnp.array([5.0, 0.0, 0.0]))
    # Interpolates its control points, C2 at the knots.
    np.testing.assert_allclose(sp.points[:-1], ctrl, atol=1e-14)
    eps = 1e-7
    for u in np.asarray(sp.knots[1:-1]):
        np.testing.assert_allclose(sp.second_derivative(u - eps), sp.second_derivative(u + eps), rtol=1e-5, atol=1e-5)
    us = jnp.linspace(0.01, 0.99, 57)
    e1, e2, e3 = jax.vmap(sp.frame)(us)
    dots = jnp.stack([jnp.sum(e1 * e2, -1), jnp.sum(e1 * e3, -1), jnp.sum(e2 * e3, -1)])
    np.testing.assert_allclose(dots, 0.0, atol=1e-12)
    np.testing.assert_allclose(jnp.linalg.det(jnp.stack([e1, e2, e3], axis=1)), 1.0, atol=1e-12)
    # Rotation-minimising: de1/ds has (almost) no component along e3, except the small uniform
    # twist that closes the frame over a period.
    de1 = jax.vmap(lambda u: _d_ds(sp, lambda x: sp.frame(x)[0], u))(us)
    twist = np.asarray(jnp.sum(de1 * e3, -1))
    curv = float(jnp.max(jnp.linalg.norm(jax.vmap(lambda u: _d_ds(sp, sp.tangent, u))(us), axis=-1)))
    assert np.std(twist) < 0.05 * curv
    # periodic frame
    for a, b in zip(sp.frame(0.0), sp.frame(1.0)):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_spline_spine_builds_under_jit():
    ctrl = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.3, 0.2], [2.0, -0.1, 0.4], [3.0, 0.2, -0.1]])
    period = jnp.array([4.0, 0.0, 0.0])

    @jax.jit
    def point(c):
        return jw.spline_spine(c, period, axis=0).evaluate(0.3)

    eager = jw.spline_spine(ctrl, period)
    assert eager.monotone
    np.testing.assert_allclose(point(ctrl), eager.evaluate(0.3), atol=1e-14)
