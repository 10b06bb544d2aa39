"""Weave coding, validation with clear errors, and the presets' facts."""

import dataclasses
import math
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.weave import Weave, parse_code, transition_kinds


def test_parse_and_kinds():
    assert parse_code("3+") == 7 and parse_code("0-") == 0
    # plain: over -> under is the classic A+B- wrap (0); the return A-B+ too.
    assert transition_kinds(np.array([[1, 0]])).tolist() == [[0, 0]]
    # same layer, same side: a straight Hermite join (3)
    assert transition_kinds(np.array([[1, 1]])).tolist() == [[3, 3]]
    # binder 3+ -> 2+ descends (wraps A), 2+ -> 3+ ascends (wraps B)
    assert transition_kinds(np.array([[7, 5]])).tolist() == [[1, 2]]


def test_layer_to_layer_32_is_the_texgen_case():
    w = jw.preset("layer-to-layer-32")
    assert (w.n_columns, w.n_layers, w.n_stacks) == (4, 4, 8)
    assert w.families() == {"warp": 16, "weft": 12, "binder": 4}
    assert (w.warp_width, w.warp_height) == (0.8, 0.2)
    binders = [i for i, f in enumerate(w.weft_family) if f == "binder"]
    assert w.coding_strings()[binders[0]] == ["3+", "2+", "1+", "2+"]
    assert w.coding_strings()[binders[1]] == ["1+", "2+", "3+", "2+"]  # half a period apart
    assert np.allclose(w.weft_width[binders], 0.4) and np.allclose(w.weft_height[binders], 0.1)


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(warp_width=-0.1), "warp_width"),
        (dict(warp_height=float("nan")), "warp_height"),
        (dict(warp_width=1.2), "warp_width"),  # wider than the spacing
        (dict(weft_width=1.5), "weft_width[0]"),
        (dict(layer_spacing=0.25), "coding["),  # a stuffer cannot fit between two layers
        (dict(weft_spacing=0.0), "weft_spacing"),
        (dict(n_layers=0), "n_layers"),
        (dict(packing={"warp": 1.5}), "packing.warp"),
    ],
)
def test_bad_dimensions_name_the_field(change, field):
    base = jw.preset("layer-to-layer").to_dict()
    for k in ("name", "description"):
        base.pop(k)
    base.update(change)
    with pytest.raises(ValueError, match=field.replace("[", r"\[")):
        Weave(**base)


@pytest.mark.parametrize(
    "coding, n_layers, match",
    [
        ([["0+", "0-"], ["0-"]], 1, "coding"),  # a row of the wrong length
        ([["0+", "2-"]], 2, r"coding\[0\]\[1\]: layer 2 out of range"),
        ([["0*", "0-"]], 1, "not of the form"),
        ([], 1, "coding"),
    ],
)
def test_bad_coding(coding, n_layers, match):
    with pytest.raises(ValueError, match=match):
        Weave(coding=coding, n_layers=n_layers)


def test_path_through_a_warp_is_refused():
    # Binder over the top at column 0 and straight back under at column 1, with the columns
    # so close that the path cannot pass between them.
    with pytest.raises(ValueError, match="through a warp yarn"):
        Weave(coding=[["0+", "0-"]], warp_width=0.9, weft_height=0.2, warp_spacing=1.0)


def test_overlapping_yarns_in_one_stack_are_refused():
    with pytest.raises(ValueError, match="overlap at column 0"):
        Weave(coding=[["0+", "0+"], ["0+", "0+"]], weft_stack=[0, 0], warp_width=0.7, weft_width=0.7)


def test_bad_params_are_refused():
    w = jw.preset("plain")
    p = jw.default_params(w)
    import equinox as eqx

    with pytest.raises(ValueError, match="params.warp_b"):
        jw.build_rve(w, eqx.tree_at(lambda q: q.warp_b, p, jnp.asarray(-0.1)))
    with pytest.raises(ValueError, match="params.weft_b"):
        jw.build_rve(w, eqx.tree_at(lambda q: q.weft_b, p, p.weft_b.at[0].set(jnp.nan)))


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown name 'nope'"):
        jw.preset("nope")


def test_core_does_not_import_the_mesh_stage_or_plotting():
    code = (
        "import sys, jaxweave, jaxweave.properties, jaxweave.cli; "
        "bad = [m for m in ('pytetwild', 'meshio', 'matplotlib', 'pyvista') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_box_is_the_smallest_repeat(rves):
    for _name, (w, rve) in rves.items():
        lengths = np.asarray(rve.lengths)
        assert math.isclose(lengths[0], w.n_stacks * w.weft_spacing)
        assert math.isclose(lengths[1], w.n_columns * w.warp_spacing)
        assert lengths[2] > 0


def test_dataclass_replace_revalidates():
    w = jw.preset("plain")
    with pytest.raises(ValueError, match="warp_width"):
        dataclasses.replace(w, warp_width=2.0)
