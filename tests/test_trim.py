"""Boxes trimmed in x3 (2.3): clipped yarn volumes against analytic and Monte Carlo values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import properties as props
from jaxweave.section import constant_section

from .helpers import assert_close_rel, central_difference


def test_straight_yarn_cut_through_its_centre_is_half():
    a, b, length = 0.4, 0.1, 2.0
    sp = jw.straight_spine(jnp.array([0.0, 0.0, 0.3]), jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0]))
    y = jw.Yarn(sp, constant_section(a, b))
    full = np.pi * a * b * length
    assert abs(float(y.volume(z_range=(0.3, 1.0))) - full / 2) < 1e-12
    assert abs(float(y.volume(z_range=(-1.0, 1.0))) - full) < 1e-12
    # a slab |z - 0.3| <= b/2: area fraction (2/pi)(asin(1/2) + (1/2) sqrt(3/4))
    frac = 2 / np.pi * (np.arcsin(0.5) + 0.5 * np.sqrt(0.75))
    assert abs(float(y.volume(z_range=(0.25, 0.35))) - frac * full) < 1e-12


@pytest.mark.slow
def test_trimmed_box_volume_fraction_against_monte_carlo():
    w = jw.preset("orthogonal")
    rve = jw.build_rve(w, trim_x3=(0.0, 0.75))
    vf = float(props.yarn_volume_fraction(rve))
    n = 200_000
    pts = jax.random.uniform(jax.random.PRNGKey(3), (n, 3)) * rve.lengths + rve.lo
    region = np.asarray(jax.jit(lambda r, p: r.region(p))(rve, pts))
    mc = float(np.mean(region > 0))
    sigma = np.sqrt(mc * (1 - mc) / n)
    assert abs(vf - mc) < 4 * sigma + 2e-3, (vf, mc, sigma)


def test_trimmed_volume_fraction_gradient():
    w = jw.preset("angle-interlock")

    def f(z):
        return props.yarn_volume_fraction(jw.build_rve(w, trim_x3=(0.1, z)))

    # z = 0.63 cuts weft paths and binders but no warp tangentially (the warp layer 2 starts at 0.7,
    # where the clipped area has a square-root kink).
    assert_close_rel(jax.grad(f)(0.63), central_difference(f, 0.63, 1e-6), 1e-6, what="d vf / d trim")


def test_bad_trim():
    with pytest.raises(ValueError, match="trim_x3"):
        jw.build_rve(jw.preset("plain"), trim_x3=(0.2, 0.1))
