"""Deformed sections: a radial scale field r(u, theta) on the ellipse (issue 3, item 3)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.section import EllipseSection


def _yarn(scale_stations, scale, a=0.4, b=0.1, length=2.0):
    sp = jw.straight_spine(jnp.zeros(3), jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0]))
    sec = EllipseSection(jnp.zeros(1), jnp.array([a]), jnp.array([b]), jnp.asarray(scale_stations), jnp.asarray(scale))
    return jw.Yarn(sp, sec)


@pytest.mark.slow  # moved out of the default profile to keep CI under 10 minutes
def test_uniform_scale_is_a_scaled_ellipse():
    y = _yarn([0.0], [[0.8] * 16])
    assert abs(float(y.volume()) - np.pi * 0.32 * 0.08 * 2.0) < 1e-12
    pts = jax.random.uniform(jax.random.PRNGKey(0), (20000, 3), minval=jnp.array([0, -0.5, -0.15]),
                             maxval=jnp.array([2.0, 0.5, 0.15]))
    ins = jax.vmap(lambda p: jw.inside(y, p)[0])(pts)
    truth = (pts[:, 1] / 0.32) ** 2 + (pts[:, 2] / 0.08) ** 2 <= 1
    assert int(jnp.sum(ins != truth)) == 0
    d = jax.vmap(lambda p: jw.signed_distance(y, p))(pts[:300])
    ref = jw.ellipse_signed_distance(pts[:300, 1], pts[:300, 2], 0.32, 0.08)
    assert float(jnp.max(jnp.abs(d - ref))) < 2e-4  # polyline of 128 segments


@pytest.mark.slow  # moved out of the default profile to keep CI under 10 minutes
def test_flattened_top_volume_and_inside():
    # r = 1 except a dent on top, varying linearly along u between two stations.
    n_t = 32
    th = 2 * np.pi * np.arange(n_t) / n_t
    dent = np.where(np.sin(th) > 0.5, 0.7, 1.0)
    scale = np.stack([np.ones(n_t), dent])
    y = _yarn([0.0, 0.5], scale)
    # Monte Carlo of the volume against the closed-form integral
    n = 400_000
    pts = jax.random.uniform(jax.random.PRNGKey(1), (n, 3), minval=jnp.array([0, -0.45, -0.12]),
                             maxval=jnp.array([2.0, 0.45, 0.12]))
    ins = jax.jit(jax.vmap(lambda p: jw.inside(y, p)[0]))(pts)
    box = 2.0 * 0.9 * 0.24
    mc = float(jnp.mean(ins)) * box
    sigma = np.sqrt(float(jnp.mean(ins)) * (1 - float(jnp.mean(ins))) / n) * box
    vol = float(y.volume())
    assert vol < np.pi * 0.4 * 0.1 * 2.0
    assert abs(mc - vol) < 4 * sigma + 1e-4, (mc, vol, sigma)
    # the surface map honours the field: a point of the surface has measure 1
    m = jax.vmap(lambda u, v: y.section.measure(u, *_local(y, y.surface(u, v), u)))(
        jnp.linspace(0.01, 0.99, 50), jnp.linspace(0.0, 0.99, 50)
    )
    np.testing.assert_allclose(m, 1.0, atol=1e-12)


def _local(y, p, u):
    x1, x3, _, _ = jw.local_coordinates(y, p, u)
    return x1, x3


def test_volume_gradient_wrt_scale():
    def vol(s):
        return _yarn([0.0], s * jnp.ones((1, 8))).volume()

    g = jax.grad(vol)(0.9)
    fd = (vol(0.9 + 1e-6) - vol(0.9 - 1e-6)) / 2e-6
    assert abs(float(g) - float(fd)) < 1e-6 * abs(float(fd))
