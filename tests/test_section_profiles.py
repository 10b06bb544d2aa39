"""Section profiles a(u), b(u) (paper 2.1, Fig. 7) given per family in the weave: radii at the
stations, exact volumes, paths that still clear every warp yarn, and gradients through them."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import jaxweave as jw
from jaxweave import properties as props

from .helpers import assert_close_rel, central_difference, surface_points

WARP = {"u": [0.0, 0.5], "width": [1.0, 0.8], "height": [0.9, 1.0]}
WEFT = {"u": [0.25, 0.75], "height": [1.0, 0.7]}
BINDER = {"u": [0.1, 0.4, 0.7], "width": [0.9, 1.0, 0.85], "height": [0.9, 1.0, 0.8]}


@pytest.fixture(scope="module")
def profiled():
    w = dataclasses.replace(jw.preset("layer-to-layer"), profiles={"warp": WARP, "weft": WEFT, "binder": BINDER})
    return w, jw.build_rve(w)


def _factors(profile, u):
    st = np.asarray(profile["u"])
    fw = np.interp(u, st, profile.get("width", np.ones(len(st))), period=1.0)
    fh = np.interp(u, st, profile.get("height", np.ones(len(st))), period=1.0)
    return fw, fh


def test_radii_follow_each_familys_profile(profiled):
    w, rve = profiled
    u = np.linspace(0.0, 1.0, 37, endpoint=False)
    names = ["warp"] * w.n_warp + list(w.weft_family)
    widths = [w.warp_width] * w.n_warp + list(w.weft_width)
    heights = [w.warp_height] * w.n_warp + list(w.weft_height)
    for k in range(rve.n_yarns):
        a, b = (np.asarray(r) for r in rve.yarn(k).section.radii(jnp.asarray(u)))
        fw, fh = _factors(w.profiles[names[k]], u)
        np.testing.assert_allclose(a, widths[k] / 2 * fw, rtol=1e-13, err_msg=f"yarn {k} a(u)")
        np.testing.assert_allclose(b, heights[k] / 2 * fh, rtol=1e-13, err_msg=f"yarn {k} b(u)")


def test_warp_volume_is_the_integral_of_pi_a_b(profiled):
    w, rve = profiled
    fw = lambda u: _factors(w.profiles["warp"], u)[0]  # noqa: E731
    fh = lambda u: _factors(w.profiles["warp"], u)[1]  # noqa: E731
    length = float(rve.lengths[0])
    exact = np.pi * w.warp_width / 2 * w.warp_height / 2 * length * quad(lambda u: fw(u) * fh(u), 0, 1,
                                                                          points=[0.5])[0]
    assert abs(float(rve.yarn(0).volume()) / exact - 1) < 1e-12


def test_profiled_weft_surfaces_stay_out_of_the_warp(profiled):
    """Brute force, independent of the path construction: points on every weft and binder
    surface have a signed distance >= 0 to every warp yarn (the profiles only thin the yarns)."""
    w, rve = profiled
    uu, vv = np.meshgrid(np.linspace(0, 1, 96, endpoint=False), np.linspace(0, 1, 12, endpoint=False))
    pts = []
    for k in range(w.n_warp, w.n_yarns):
        y = rve.yarn(k)
        pts.append(surface_points(y, uu.ravel(), vv.ravel()))
    warp_only = eqx.tree_at(lambda r: r.groups, rve, rve.groups[:1])  # distances to the warp yarns only
    d = np.asarray(jax.jit(lambda r, p: r.signed_distances(p))(warp_only, jnp.asarray(np.concatenate(pts))))
    assert d.min() > -1e-9
    # and the profiles do thin them: the volume fraction drops against the constant sections.
    assert props.yarn_volume_fraction(rve) < props.yarn_volume_fraction(jw.build_rve(jw.preset("layer-to-layer")))


def test_volume_fraction_gradient_with_profiles(profiled):
    w = dataclasses.replace(profiled[0], layer_spacing=0.44)  # slack for the finite-difference steps
    p0 = jw.default_params(w)

    def f(s):
        p = dataclasses.replace(p0, warp_a=p0.warp_a * s, weft_b=p0.weft_b * s)
        return props.fibre_volume_fraction(jw.build_rve(w, p))

    assert_close_rel(jax.jit(jax.grad(f))(1.0), central_difference(jax.jit(f), 1.0, 1e-6), 1e-6, what="radius scale")


def test_min_radius_counts_the_profiles(profiled):
    """The smallest radius (which sets mesh sizes) is the nominal one times the smallest factor."""
    w, rve = profiled
    fam = np.asarray(w.weft_family)
    expect = min(
        w.warp_height / 2 * min(WARP["height"]),
        w.weft_height[fam == "weft"].min() / 2 * min(WEFT["height"]),
        w.weft_height[fam == "binder"].min() / 2 * min(BINDER["height"]),
        w.warp_width / 2 * min(WARP["width"]),
        w.weft_width[fam == "binder"].min() / 2 * min(BINDER["width"]),
    )
    assert rve.min_radius() == pytest.approx(expect, rel=1e-12)


@pytest.mark.slow  # 76 s in the default profile; moved out to keep CI under 10 minutes (9:28 on 2026-12-13)
def test_the_surface_stage_closes_around_profiles():
    """The surface stage on varying sections: every region closed and outward (check_surface),
    and each yarn's enclosed volume against the core's in the same box. (The seam triangles of a
    yarn's torus mesh once outweighed the others in its orientation test; a profile flipped it.)"""
    from jaxweave.inflate import inflate_until_contact
    from jaxweave.mesh.surface import build_surfaces, check_surface
    from jaxweave.rve import RVE

    w = dataclasses.replace(jw.preset("plain"), profiles={"warp": WARP, "weft": WEFT})
    free = inflate_until_contact(jw.build_rve(w)).rve
    s = build_surfaces(free, ns=3, levels=1)
    vol = np.asarray(check_surface(s)["region_volumes"])
    box = RVE(jnp.asarray(s.lo), jnp.asarray(s.hi), free.groups, trimmed=free.trimmed)
    geo = np.asarray(props.yarn_volumes(box))
    # ns = 3 is coarse (8 segments a quarter section): about 1.2% measured; 0.37% at ns = 4.
    assert np.abs(vol[1:] / geo - 1).max() < 0.02
