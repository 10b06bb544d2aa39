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
    # float64 like the defaults, not a weakly typed scalar (a new type would compile again).
    return eqx.tree_at(lambda p: getattr(p, field), params, jnp.asarray(value, dtype=jnp.float64))


@pytest.fixture(scope="module")
def l2l():
    # Slack between the layers, so that finite-difference steps keep the paths feasible.
    w = dataclasses.replace(jw.preset("layer-to-layer"), layer_spacing=0.44)
    return w, jw.default_params(w)


#: The rows of :func:`l2l_measures`.
FIBRE_VF, YARN_VF, CRIMP, SIGNED_DISTANCE, FOOT = range(5)


@pytest.fixture(scope="module")
def l2l_measures(l2l):
    """The measures whose gradients the tests below check, as one jitted function of the weave
    parameters, and its Jacobian (reverse mode, as ``jax.grad``) at the defaults: the fibre and
    yarn volume fractions, the last binder's crimp, and the signed distance (Eq. 5) and projected
    parameter (Eq. 4) of a fixed point inside that binder, near its surface on a curved part of
    its path. One compile of each for the module: a jitted function per test compiled the whole
    construction again (15 s each)."""
    w, p0 = l2l
    k = w.n_warp + w.n_weft - 1  # the last binder
    y0 = jw.build_rve(w, p0).yarn(k)
    m, s = y0.spine.evaluate(0.31), y0.surface(0.31, 0.2)
    point = m + 0.7 * (s - m)

    def measures(p):
        rve = jw.build_rve(w, p)
        y = rve.yarn(k)
        return jnp.stack([props.fibre_volume_fraction(rve), props.yarn_volume_fraction(rve), props.crimp(rve)[-1],
                          jw.signed_distance(y, point), jw.project(y, point)[0]])

    measures = jax.jit(measures)
    return measures, jax.jit(jax.jacrev(measures))(p0)


@pytest.mark.parametrize("field", FIELDS)
def test_volume_fraction_gradient(l2l, l2l_measures, field):
    _, p0 = l2l
    f, jac = l2l_measures
    fd = central_difference(lambda x: f(_with(p0, field, x))[FIBRE_VF], float(getattr(p0, field)), 1e-6)
    assert_close_rel(getattr(jac, field)[FIBRE_VF], fd, 1e-6, what=field)


def test_weft_height_gradient_through_the_construction(l2l, l2l_measures):
    # weft_b moves the offset curves (Eq. 2), the tangent solve and the box height: the derivative
    # of the yarn volume fraction along a common scale of every weft height.
    _, p0 = l2l
    f, jac = l2l_measures
    g = jnp.dot(jac.weft_b[YARN_VF], p0.weft_b)
    fd = central_difference(lambda s: f(_with(p0, "weft_b", p0.weft_b * s))[YARN_VF], 1.0, 1e-6)
    assert_close_rel(g, fd, 1e-6, what="weft_b scale")


def test_crimp_gradient(l2l, l2l_measures):
    _, p0 = l2l
    f, jac = l2l_measures
    fd = central_difference(lambda x: f(_with(p0, "layer_spacing", x))[CRIMP], float(p0.layer_spacing), 1e-6)
    assert_close_rel(jac.layer_spacing[CRIMP], fd, 1e-6, what="crimp")


@pytest.mark.parametrize("field", ["warp_b", "layer_spacing", "warp_spacing"])
def test_signed_distance_and_projection_gradients(l2l, l2l_measures, field):
    """Through the Eq. 4 solve (implicit adjoint) and the weft construction."""
    _, p0 = l2l
    f, jac = l2l_measures
    x0 = float(getattr(p0, field))
    for row, name in ((SIGNED_DISTANCE, "signed distance"), (FOOT, "projected parameter")):
        fd = central_difference(lambda x, row=row: f(_with(p0, field, x))[row], x0, 1e-6)
        assert_close_rel(getattr(jac, field)[row], fd, 1e-6, atol=1e-10, what=f"{name} d/d{field}")


def test_projection_gradient_with_respect_to_the_point(l2l):
    w, p0 = l2l
    y = jw.build_rve(w).yarn(w.n_warp + 2)
    point = jnp.array([0.05, 1.3, 0.62])
    foot = jax.jit(lambda yarn, q: jw.project(yarn, q)[0])  # the yarn an argument: one compile
    g = jax.jit(jax.grad(foot, argnums=1))(y, point)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1.0)
        fd = central_difference(lambda t: foot(y, point + t * e), 0.0, 1e-6)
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
