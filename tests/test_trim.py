"""Boxes trimmed in x3 (2.3): clipped yarn volumes against analytic and Monte Carlo values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import properties as props
from jaxweave.section import EllipseSection, constant_section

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
    assert_close_rel(jax.jit(jax.grad(f))(0.63), central_difference(jax.jit(f), 0.63, 1e-6), 1e-6, what="d vf / d trim")


def test_bad_trim():
    with pytest.raises(ValueError, match="trim_x3"):
        jw.build_rve(jw.preset("plain"), trim_x3=(0.2, 0.1))


@pytest.mark.slow  # about 48 s; the default profile's clean-clone CI run reached 10:17 (session 18)
def test_box_periodic_in_x3_counts_every_yarn_whole_and_sees_the_copies():
    """Fig. 23b: a box trimmed in x3 and periodic in x3 is one period of a stack of copies of
    the fabric; what a trim plane cuts off comes back through the other."""
    w = jw.preset("plain")
    full = jw.build_rve(w)
    z0, z1 = float(full.lo[2]), float(full.hi[2])
    trim = (z0 + 0.4 * (z1 - z0), z1 + 0.6 * (z1 - z0))  # through the yarns; the period is 1.2 thicknesses
    rve = jw.build_rve(w, trim_x3=trim, periodic_x3=True)
    assert rve.trimmed and rve.periodic_x3
    np.testing.assert_allclose(props.yarn_volumes(rve), props.yarn_volumes(full), rtol=1e-12)
    np.testing.assert_allclose(float(props.yarn_volume_fraction(rve)),
                               float(props.yarn_volumes(full).sum() / rve.box_volume()), rtol=1e-12)
    # The labels: a point of the box is in yarn k when it, or its copy one period above or
    # below, is in yarn k of the untrimmed fabric (checked on random points of the box).
    n = 4000
    pts = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (n, 3)) * rve.lengths + rve.lo)
    period = np.array([0.0, 0.0, trim[1] - trim[0]])
    region = np.asarray(rve.region(jnp.asarray(pts)))
    images = [np.asarray(full.region(jnp.asarray(pts + s * period))) for s in (-1, 0, 1)]
    expect = np.max(images, axis=0)  # at most one image is inside a yarn (the period exceeds the thickness)
    assert np.all((np.array(images) > 0).sum(axis=0) <= 1)
    np.testing.assert_array_equal(region, expect)
    assert ((images[0] > 0) | (images[2] > 0)).any(), "some points lie in a part that came through a trim plane"
    # x3_moves takes a point to the copy of its yarn it lies in.
    inside = np.flatnonzero(region > 0)
    moved = pts[inside] + rve.x3_moves(pts[inside], region[inside] - 1)
    np.testing.assert_array_equal(np.asarray(full.region(jnp.asarray(moved))), region[inside])
    # The fibre frames and the surface feet in the box are the untrimmed fabric's at the image
    # found above, moved back (the image index from the labels, not from x3_moves).
    from jaxweave.mesh.material import fibre_frames
    from jaxweave.mesh.sample import surface_feet

    shift = (np.argmax(np.array(images) > 0, axis=0)[inside] - 1)[:, None] * period
    back, yarn = pts[inside] + shift, region[inside] - 1
    np.testing.assert_allclose(fibre_frames(rve, pts[inside], region[inside])[1],
                               fibre_frames(full, back, region[inside])[1], rtol=0, atol=1e-12)
    feet, dist = surface_feet(rve, pts[inside], yarn)
    feet_full, dist_full = surface_feet(full, back, yarn)
    np.testing.assert_allclose(feet, feet_full - shift, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dist, dist_full, rtol=0, atol=1e-12)


def test_periodic_x3_needs_a_trim_longer_than_the_fabric():
    w = jw.preset("plain")
    full = jw.build_rve(w)
    with pytest.raises(ValueError, match="periodic_x3: needs trim_x3"):
        jw.build_rve(w, periodic_x3=True)
    thick = float(full.hi[2] - full.lo[2])
    with pytest.raises(ValueError, match="periodic_x3: the x3 period"):
        jw.build_rve(w, trim_x3=(0.0, 0.9 * thick), periodic_x3=True)
    with pytest.raises(ValueError, match="periodic_x3"):
        jw.RVE(full.lo, full.hi, full.groups, periodic_x3=True)


def _crimped(section):
    pts = jnp.array([[0.0, 0.0, 0.1], [0.5, 0.0, 0.0], [1.0, 0.0, -0.1], [1.5, 0.0, 0.0]])
    return jw.Yarn(jw.spline_spine(pts, jnp.array([2.0, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0])), section)


@pytest.mark.slow  # about 28 s; the default profile's clean-clone CI run took 9:52 with it (session 18)
def test_deformed_section_trimmed_like_the_ellipse():
    """A scale field of ones is the ellipse: the deformed path (clipped contour polygon and
    lenses, its first moment in the curvature correction) against the ellipse's closed form, on a
    crimped yarn with radii varying along it, and d volume / d plane height against both."""
    st, a, b = jnp.array([0.0, 0.5]), jnp.array([0.4, 0.35]), jnp.array([0.1, 0.12])
    ellipse = _crimped(EllipseSection(st, a, b))
    ones = _crimped(EllipseSection(st, a, b, st, jnp.ones((2, 36))))
    for z_range in [(-0.05, 0.08), (0.0, 0.3), (-1.0, 1.0)]:
        assert_close_rel(ones.volume(z_range=z_range), ellipse.volume(z_range=z_range), 1e-7, what=f"{z_range}")
    f = lambda z: ones.volume(z_range=(-0.05, z))  # noqa: E731
    grad = jax.grad(f)(0.08)
    assert_close_rel(grad, central_difference(f, 0.08, 1e-6), 1e-6, what="d volume / d z")
    assert_close_rel(grad, jax.grad(lambda z: ellipse.volume(z_range=(-0.05, z)))(0.08), 1e-4, what="vs ellipse")


def test_trimmed_power_ellipse_against_a_pixel_count():
    """TexGen's power ellipse (a scale field) on a straight yarn cut by a slab, against counting
    the pixels of a fine grid inside the contour (Eq. 5 measure) and between the planes."""
    from jaxweave.texgen_sections import power_ellipse_scale

    a, b, length = 0.4, 0.1, 2.0
    scale = jnp.asarray(power_ellipse_scale(2 * a, 2 * b, 0.5, 0.0, 72))[None, :]
    sec = EllipseSection(jnp.zeros(1), jnp.array([a]), jnp.array([b]), jnp.zeros(1), scale)
    y = jw.Yarn(jw.straight_spine(jnp.zeros(3), jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0])), sec)
    # Jitted (run eagerly, each small op of the contour clipping compiles on its own).
    sliced = jax.jit(lambda yarn, z: yarn.volume(z_range=z))
    full = float(jax.jit(lambda yarn: yarn.volume())(y))
    assert abs(float(sliced(y, (0.0, 1.0))) - full / 2) < 1e-12 * full
    assert abs(float(sliced(y, (-1.0, 1.0))) - full) < 1e-12 * full
    n = 2000
    xs = (np.arange(n) + 0.5) / n * 2.2 * a - 1.1 * a
    zs = (np.arange(n // 2) + 0.5) / (n // 2) * 2.2 * b - 1.1 * b
    xx, zz = (jnp.asarray(c) for c in np.meshgrid(xs, zs))
    pixel = (2.2 * a / n) * (2.2 * b / (n // 2))
    inside = np.asarray(jax.jit(lambda c, x, z: c.measure(0.0, x, z))(sec, xx, zz) <= 1.0)
    assert abs(inside.sum() * pixel * length - full) < 2e-4 * full  # the pixel count itself
    z_lo, z_hi = -0.3 * b, 0.6 * b
    slab = inside & (np.asarray(zz) >= z_lo) & (np.asarray(zz) <= z_hi)
    assert_close_rel(sliced(y, (z_lo, z_hi)), slab.sum() * pixel * length, 5e-4, what="slab")
