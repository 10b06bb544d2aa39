"""Fuzzing the command line with random configuration files (hypothesis).

Every case writes a random TOML configuration, valid or not, and runs ``jaxweave show FILE --json``
in-process. It must end in one of two ways: exit 0 with a JSON summary whose numbers are all
finite, or exit 2 with one ``jaxweave: error: KEY: reason`` line. Exit 1 (an unexpected exception
caught by the command line's last guard), a traceback or a NaN in the output fails (a hang would
stop the run at CI's time limit).

The fast profile (in ``make test``) is seeded (``derandomize``), so it runs the same cases every
time. Its valid weaves are drawn from a few coding shapes so that the JAX code compiles a handful
of times, not once per case. The long profile (``pytest -m slow tests/test_fuzz.py``; more cases
with ``JAXWEAVE_FUZZ_EXAMPLES=N``) draws from more shapes, both path kinds, two warp layers and
every preset, and also runs ``jaxweave geometry`` on a dozen cases (the contact-free geometry,
checked for penetration). Random meshing is not fuzzed (fTetWild takes 30 s and more per case).
"""

import contextlib
import io
import json
import math
import os
import re
import tempfile

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxweave import preset_names
from jaxweave.cli import main

FAST_EXAMPLES = 100  # 200 took 54 s: the clean-clone CI run reached 10:17 (session 18)
LONG_EXAMPLES = int(os.environ.get("JAXWEAVE_FUZZ_EXAMPLES", "300"))

BAD_NUMBERS = [0, -1, -0.5, math.nan, math.inf, -math.inf, 1e300, 1e-300, "1.0", True, [1.0], {}]
BAD_CODES = ["2+", "x", "+", "0", "", "0+-", 7, -1, True, 0.5, ["0+"]]
CODES = ["0+", "0-", "1+", "1-"]


@st.composite
def valid_weave(draw, shapes, presets, codes, layers):
    """A weave table that is well formed; its numbers are plausible but may still describe an
    impossible weave (yarns wider than their spacing, a coding the layers cannot hold)."""
    if draw(st.booleans()):
        weave = {"preset": draw(st.sampled_from(presets))}
    else:
        rows, cols = draw(st.sampled_from(shapes))
        weave = {"coding": draw(st.lists(st.lists(st.sampled_from(codes), min_size=cols, max_size=cols),
                                         min_size=rows, max_size=rows))}
        if layers > 1 and draw(st.booleans()):
            weave["n_layers"] = draw(st.integers(1, layers))
    spacing = {}
    for key in ("warp_spacing", "weft_spacing"):
        if draw(st.booleans()):
            weave[key] = spacing[key] = draw(st.floats(0.6, 1.6))
    if draw(st.booleans()):
        weave["layer_spacing"] = draw(st.floats(0.15, 0.8))
    for fam, key in (("warp", "weft_spacing"), ("weft", "warp_spacing")):
        if draw(st.booleans()):
            # Width relative to the spacing it must fit in: above 1 is refused.
            weave[fam] = {"width": spacing.get(key, 1.0) * draw(st.floats(0.3, 1.1)),
                          "height": draw(st.floats(0.05, 0.3)), "packing": draw(st.floats(0.4, 0.9))}
    return weave


def _numeric_leaves(doc, prefix=()):
    for k, v in doc.items():
        if isinstance(v, dict):
            yield from _numeric_leaves(v, prefix + (k,))
        elif isinstance(v, int | float) and not isinstance(v, bool):
            yield prefix + (k,)


@st.composite
def config(draw, shapes, presets, codes=CODES, layers=2, paths=("offset", "spline")):
    """A configuration: well formed, or with one fault put in (a bad number, an unknown key, a
    bad code, a ragged or empty coding, a bad choice, a table that is not a table)."""
    doc = {"weave": draw(valid_weave(shapes, presets, codes, layers))}
    if draw(st.booleans()):
        doc["rve"] = {"path": draw(st.sampled_from(paths))}
    if draw(st.integers(0, 3)) == 0:  # both families crimped: 2D weaves only, spline paths only
        doc["weave"]["crimp"] = draw(st.sampled_from(["weft", "both"]))
    if draw(st.booleans()):
        doc["contact"] = {"offset": draw(st.floats(0.0, 0.005))}
    if draw(st.booleans()):
        doc["mesh"] = {"size": draw(st.floats(1.0, 4.0)), "envelope": draw(st.floats(0.02, 0.2)),
                       "bins": draw(st.integers(1, 12)), "periodic": draw(st.booleans())}
    if draw(st.booleans()):
        doc["output"] = {"formats": draw(st.lists(st.sampled_from(["vtu", "msh", "inp"]), min_size=1, max_size=3))}
    fault = draw(st.sampled_from(["none"] * 6 + ["number", "number", "key", "code", "coding", "choice", "table",
                                                  "profile"]))
    if fault == "number":
        leaves = list(_numeric_leaves(doc)) + [("weave", "warp_spacing"), ("mesh", "size"), ("contact", "offset")]
        path = draw(st.sampled_from(leaves))
        table = doc
        for k in path[:-1]:
            table = table.setdefault(k, {})
        table[path[-1]] = draw(st.sampled_from(BAD_NUMBERS))
    elif fault == "key":
        table = draw(st.sampled_from([doc, doc["weave"], doc.setdefault("mesh", {}), doc.setdefault("rve", {})]))
        table[draw(st.sampled_from(["warp_spacingg", "extra", "Size", "trim"]))] = 1.0
    elif fault == "code":
        rows = doc["weave"].setdefault("coding", [["0+", "0-"], ["0-", "0+"]])
        i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(rows[0]) - 1))
        rows[i][j] = draw(st.sampled_from(BAD_CODES))
    elif fault == "coding":
        broken = [[], [[]], [["0+", "0-"], ["0-"]], "0+ 0-", [["0+"], [1.5, "0-"]]]
        doc["weave"]["coding"] = draw(st.sampled_from(broken))
    elif fault == "choice":
        key = draw(st.sampled_from([("rve", "path", "bogus"), ("contact", "master", "resin"),
                                    ("weave", "preset", "plainn"), ("rve", "trim_x3", [1.0, 0.0])]))
        doc.setdefault(key[0], {})[key[1]] = key[2]
    elif fault == "profile":
        broken = [{"u": [0.5, 0.1]}, {"u": [0.0, 1.0]}, {"u": [0.0], "width": [1.5]},
                  {"u": [0.0, 0.5], "height": [1.0]}, {"height": [1.0]}, {"u": "0.5"}, {"u": [math.nan]}, 0.5]
        doc["weave"].setdefault("warp", {})["profile"] = draw(st.sampled_from(broken))
    elif fault == "table":
        table = draw(st.sampled_from(["weave", "rve", "mesh", "contact", "output"]))
        doc[table] = draw(st.sampled_from([1, "x", [1, 2]]))
    return doc


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"non-finite number {name} in the output")

    return json.loads(text, parse_constant=refuse)


def _finite_everywhere(obj, where="summary"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite_everywhere(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _finite_everywhere(v, f"{where}[{i}]")
    elif isinstance(obj, float):
        assert math.isfinite(obj), f"{where} = {obj}"


# One line that names the key (its path, e.g. weave.warp.width or weave.coding[0][1]) before
# the reason.
ERROR_LINE = re.compile(r"^jaxweave: error: \w[\w.\[\]]*( = '[^']*')?( \(coding row \d+\))?: .+")


def run_cli(argv):
    """``jaxweave ARGV`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def check_outcome(doc, argv_tail, tmp):
    """Write ``doc``, run ``jaxweave ... FILE ...``; returns the exit code after checking it."""
    path = os.path.join(tmp, "case.toml")
    with open(path, "w") as fh:
        fh.write(tomli_w.dumps(doc))
    rc, out, err = run_cli([argv_tail[0], path, *argv_tail[1:]])
    assert rc in (0, 2), f"exit {rc} for {doc!r}: {err.strip()}"
    assert "Traceback" not in err
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and ERROR_LINE.match(lines[0]), f"unclear error for {doc!r}: {err!r}"
        assert out == ""
    else:
        _finite_everywhere(_strict_json(out))
    return rc, out


# The fast profile's valid weaves: one preset and single-layer 2 x 2 codings on offset paths
# (a few compiled shapes; each new shape costs 15-20 s of compilation).
FAST = {"shapes": [(2, 2)], "presets": ["plain"], "codes": ["0+", "0-"], "layers": 1, "paths": ("offset",)}
_SEEN = {"ok": 0, "error": 0}


@settings(max_examples=FAST_EXAMPLES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(doc=config(**FAST))
def test_show_survives_random_configs(doc):
    with tempfile.TemporaryDirectory() as tmp:
        rc, _ = check_outcome(doc, ["show", "--json"], tmp)
    _SEEN["ok" if rc == 0 else "error"] += 1


def test_fuzz_profile_saw_both_outcomes():
    """The fast profile is worth something only if it reaches both ends (runs after it)."""
    if _SEEN["ok"] + _SEEN["error"] < FAST_EXAMPLES:
        pytest.skip("the fuzz case above did not run in this session")
    assert _SEEN["ok"] >= 10 and _SEEN["error"] >= 50, _SEEN


@pytest.mark.slow
@settings(max_examples=LONG_EXAMPLES, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(doc=config([(1, 2), (2, 2), (2, 3), (3, 3), (4, 4)], preset_names()))
def test_show_survives_random_configs_long(doc):
    with tempfile.TemporaryDirectory() as tmp:
        check_outcome(doc, ["show", "--json"], tmp)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=config([(2, 2)], ["plain", "twill"]))
def test_geometry_survives_random_configs(doc):
    """The contact-free geometry of random weaves: valid ones come out without penetration."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out")
        rc, text = check_outcome(doc, ["geometry", "--out", out, "--json", "--no-png", "--no-surfaces"], tmp)
        if rc == 0:
            cf = _strict_json(text)["contact_free"]
            assert cf["max_penetration_over_min_radius"] <= 1e-6, cf
        else:
            assert not os.path.exists(out) or os.listdir(out) == []
