"""Every claimed gradient against central finite differences (float64)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import properties as props

from .helpers import assert_close_rel, central_difference

FIELDS = ["warp_b", "warp_a", "layer_spacing", "warp_spacing", "weft_spacing"]


def _with(params, field, value):
    return eqx.tree_at(lambda p: getattr(p, field), params, jnp.asarray(value))


@pytest.fixture(scope="module")
def l2l():
    # Slack between the layers, so that finite-difference steps keep the paths feasible.
    w = dataclasses.replace(jw.preset("layer-to-layer"), layer_spacing=0.44)
    return w, jw.default_params(w)


@pytest.mark.parametrize("field", FIELDS)
def test_volume_fraction_gradient(l2l, field):
    w, p0 = l2l

    def f(p):
        return props.fibre_volume_fraction(jw.build_rve(w, p))

    # Jitted, here and in the tests below: run eagerly, every small op compiles on its own.
    g = jax.jit(jax.grad(f))(p0)
    x0 = float(getattr(p0, field))
    f = jax.jit(f)
    fd = central_difference(lambda x: f(_with(p0, field, x)), x0, 1e-6)
    assert_close_rel(getattr(g, field), fd, 1e-6, what=field)


def test_weft_height_gradient_through_the_construction(l2l):
    # weft_b moves the offset curves (Eq. 2), the tangent solve and the box height.
    w, p0 = l2l

    def f(s):
        p = eqx.tree_at(lambda q: q.weft_b, p0, p0.weft_b * s)
        return props.yarn_volume_fraction(jw.build_rve(w, p))

    g = jax.jit(jax.grad(f))(1.0)
    assert_close_rel(g, central_difference(jax.jit(f), 1.0, 1e-6), 1e-6, what="weft_b scale")


def test_crimp_gradient(l2l):
    w, p0 = l2l

    def f(x):
        return props.crimp(jw.build_rve(w, _with(p0, "layer_spacing", x)))[-1]

    x0 = float(p0.layer_spacing)
    assert_close_rel(jax.jit(jax.grad(f))(x0), central_difference(jax.jit(f), x0, 1e-6), 1e-6, what="crimp")


@pytest.mark.parametrize("field", ["warp_b", "layer_spacing", "warp_spacing"])
def test_signed_distance_and_projection_gradients(l2l, field):
    """Through the Eq. 4 solve (implicit adjoint) and the weft construction."""
    w, p0 = l2l
    k = w.n_warp + w.n_weft - 1  # the last binder
    # A point inside the binder, near its surface, on a curved part of its path.
    y0 = jw.build_rve(w, p0).yarn(k)
    m, s = y0.spine.evaluate(0.31), y0.surface(0.31, 0.2)
    point = m + 0.7 * (s - m)

    def sd(p):
        return jw.signed_distance(jw.build_rve(w, p).yarn(k), point)

    def u(p):
        return jw.project(jw.build_rve(w, p).yarn(k), point)[0]

    x0 = float(getattr(p0, field))
    for fn, name in ((sd, "signed distance"), (u, "projected parameter")):
        g = getattr(jax.jit(jax.grad(fn))(p0), field)
        fn = jax.jit(fn)
        fd = central_difference(lambda x: fn(_with(p0, field, x)), x0, 1e-6)
        assert_close_rel(g, fd, 1e-6, atol=1e-10, what=f"{name} d/d{field}")


def test_projection_gradient_with_respect_to_the_point(l2l):
    w, p0 = l2l
    y = jw.build_rve(w).yarn(w.n_warp + 2)
    point = jnp.array([0.05, 1.3, 0.62])
    g = jax.grad(lambda q: jw.project(y, q)[0])(point)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1.0)
        fd = central_difference(lambda t: jw.project(y, point + t * e)[0], 0.0, 1e-6)
        assert_close_rel(g[i], fd, 1e-6, atol=1e-10, what=f"du/dp{i}")


def test_warm_projection_gradient_is_the_implicit_one(l2l):
    """``project_near`` from a converged foot held constant (inflate's last Newton step): its
    derivative with respect to the point matches central differences of the full projection."""
    w, _ = l2l
    y = jw.build_rve(w).yarn(w.n_warp + 2)
    base = y.spine.evaluate(0.3)
    point = base + 0.6 * (y.surface(0.3, 0.2) - base) + jnp.array([0.01, 0.02, -0.01])  # inside the yarn
    u0 = jax.lax.stop_gradient(jw.project(y, point)[0])
    g = jax.grad(lambda q: jw.projection.project_near(y, q, u0, u0 - 0.1, u0 + 0.1))(point)
    assert float(jnp.linalg.norm(g)) > 1e-3  # a real dependence (not a far point's constant guess)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1.0)
        fd = central_difference(lambda t: jw.project(y, point + t * e)[0], 0.0, 1e-6)
        assert_close_rel(g[i], fd, 1e-6, atol=1e-10, what=f"warm du/dp{i}")


@pytest.mark.slow
def test_spline_spine_gradient_wrt_control_points():
    ctrl = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.3, 0.2], [2.0, -0.1, 0.4], [3.0, 0.2, 0.1]])
    period = jnp.array([4.0, 0.0, 0.0])

    def vol(z):
        pts = ctrl.at[1, 2].set(z)
        sp = jw.spline_spine(pts, period)
        return jw.Yarn(sp, jw.section.constant_section(0.3, 0.1)).volume()

    assert_close_rel(jax.grad(vol)(0.2), central_difference(vol, 0.2, 1e-6), 1e-6, what="d vol / d control point")


def test_min_gap_gradient_lateral_warp_pair():
    """The gap between neighbouring warp yarns is warp_spacing - warp_width: d/d spacing = 1."""
    w = jw.preset("plain")
    p0 = jw.default_params(w)
    pairs = np.array([[0, 1]])

    def gap(s):
        rve = jw.build_rve(w, _with(p0, "warp_spacing", s))
        return props.min_gap(rve, pairs=pairs)[0]

    s0 = float(p0.warp_spacing)
    gap, d_gap = jax.jit(gap), jax.jit(jax.grad(gap))
    assert_close_rel(gap(s0), s0 - w.warp_width, 1e-9, what="lateral gap")
    assert_close_rel(d_gap(s0), central_difference(gap, s0, 1e-6), 1e-6, what="d gap / d spacing")
    assert_close_rel(d_gap(s0), 1.0, 1e-6, what="d gap / d spacing")
