"""2D fabrics with both families crimped (``Weave(crimp="both")``, issue 35 item 5): validation,
and the balanced plain weave balanced, nominal and contact-free, against its mirror image."""

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import properties as props
from jaxweave.config import parse_config


def _balanced_plain():
    return dataclasses.replace(jw.preset("plain"), crimp="both")


@pytest.mark.parametrize(
    "change, match",
    [
        ({"crimp": "warp"}, r"crimp: expected one of 'weft', 'both'"),
        ({"crimp": "both", "coding": [["0+", "1-"], ["1+", "0-"]], "n_layers": 2, "layer_spacing": 0.4},
         "crimp: 'both' is for 2D fabrics .* 2 warp layers"),
        ({"crimp": "both", "coding": [["0+", "0-"], ["0-", "0+"]], "weft_stack": [0, 0], "n_stacks": 2},
         "crimp: 'both' .* more than one yarn in a stack"),
        ({"crimp": "both", "weft_family": ("weft", "binder")}, "crimp: 'both' .* binder"),
    ],
)
def test_bad_crimp_is_refused(change, match):
    base = dict(coding=[["0+", "0-"], ["0-", "0+"]], warp_width=0.7, warp_height=0.15, weft_width=0.7,
                weft_height=0.15)
    with pytest.raises(ValueError, match=match):
        jw.Weave(**{**base, **change})


def test_crimp_both_takes_spline_paths():
    w = _balanced_plain()
    with pytest.raises(ValueError, match="path: 'offset' builds weft paths round straight warp"):
        jw.build_rve(w, path="offset")
    config = parse_config({"weave": {"preset": "plain", "crimp": "both"}})
    assert config.weave.crimp == "both" and config.path == "spline"
    assert config.to_dict()["weave"]["crimp"] == "both"
    assert parse_config({"weave": {"preset": "plain"}}).path == "offset"
    with pytest.raises(ValueError, match="weave.crimp"):
        parse_config({"weave": {"preset": "plain", "crimp": "all"}})
    with pytest.raises(ValueError, match='rve.path: "offset" builds weft paths round straight warp'):
        parse_config({"weave": {"preset": "plain", "crimp": "both"}, "rve": {"path": "offset"}})


@pytest.fixture(scope="module")
def plain_balanced_contact_free():
    return jw.inflate_until_contact(jw.build_rve(_balanced_plain()))


def _mirror_grid(rve, n=(10, 10, 7)):
    """Grid points off the box faces and the mid-plane, and their images under the swap of x1 and
    x2 with x3 reversed (the symmetry of the balanced plain weave: warp j <-> weft j)."""
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    axes = [lo[k] + (np.arange(n[k]) + 0.37) / n[k] * (hi[k] - lo[k]) for k in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts, pts[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def _check_balanced(rve, n_columns):
    volumes = np.asarray(props.yarn_volumes(rve))
    np.testing.assert_allclose(volumes[n_columns:], volumes[:n_columns], rtol=1e-6)
    pts, mirror = _mirror_grid(rve)
    a = np.asarray(rve.region(jnp.asarray(pts)))
    b = np.asarray(rve.region(jnp.asarray(mirror)))
    # Region labels: 0 resin, 1 + j warp j, 1 + n_columns + j weft j.
    swap = np.concatenate([[0], np.arange(n_columns) + 1 + n_columns, np.arange(n_columns) + 1])
    assert np.count_nonzero(a > 0) > 0.2 * len(a) and set(np.unique(a)) == set(range(1 + 2 * n_columns))
    assert np.array_equal(swap[a], b), f"{np.count_nonzero(swap[a] != b)} grid points break the mirror symmetry"
    return volumes


def test_balanced_plain_weave_is_balanced():
    w = _balanced_plain()
    rve = jw.build_rve(w)
    cr = np.asarray(props.crimp(rve))
    assert cr.min() > 0.01  # both families crimp (the straight warp of crimp="weft" has none)
    np.testing.assert_allclose(cr, cr[0], rtol=1e-6)
    _check_balanced(rve, w.n_columns)
    # The splines pass through the passage points (every other control point, midpoints between).
    warp, weft = (np.asarray(g.yarns.spine.points) for g in rve.groups)
    np.testing.assert_allclose(weft[:, 0:-1:2, 2], w.passage_heights(), atol=1e-15)
    np.testing.assert_allclose(warp[:, 0:-1:2, 2], w.warp_passage_heights(), atol=1e-15)
    np.testing.assert_allclose(warp[:, 0:-1:2, 0], np.tile(np.arange(w.n_stacks) * w.weft_spacing, (w.n_warp, 1)))
    # Each yarn a half-height off the mid-plane at a crossing: the box spans one yarn height each way.
    np.testing.assert_allclose(np.asarray(rve.lo)[2], -w.warp_height, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(rve.hi)[2], w.weft_height[0], rtol=1e-12)


@pytest.mark.contract  # inflate on four yarns: about 100 s on 2 cores
def test_balanced_plain_weave_contact_free(plain_balanced_contact_free):
    res = plain_balanced_contact_free
    rve = res.rve
    _check_balanced(rve, 2)
    area = np.asarray(jw.contact_area(rve))
    assert area.min() > 0
    np.testing.assert_allclose(area, area[0], rtol=1e-6)
    depth, _ = jw.surface_penetration(rve, res.pairs, n_samples=2000)
    assert float(np.max(depth)) == 0.0


def test_straight_warp_passage_heights_are_the_layer_heights(rves):
    w, rve = rves["orthogonal"]
    z = np.asarray(rve.groups[0].yarns.spine.points)[:, 0, 2]
    np.testing.assert_allclose(w.warp_passage_heights(), np.broadcast_to(z[:, None], (w.n_warp, w.n_stacks)))


def test_show_names_the_paths_and_the_crimp(capsys):
    from jaxweave.cli import main

    toml = os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "plain-balanced.toml")
    assert main(["show", toml, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["path"] == "spline" and info["crimp"] == "both"
    assert info["max_penetration"] > 0  # the nominal spline paths meet
    assert main(["show", toml]) == 0
    assert "paths            spline, crimp both (warp and weft crimp); they meet" in capsys.readouterr().out
