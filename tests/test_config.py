"""TOML configuration files: resolution, the dump round trip, and errors that name the key."""

import pytest

import jaxweave as jw
from jaxweave.cli import main
from jaxweave.config import dump_config, load_config, parse_config
from jaxweave.mesh.volume import DEFAULT_ENVELOPE

GOOD = """
[weave]
preset = "layer-to-layer"
name = "l2l-wide"
warp_spacing = 1.1

[weave.warp]
width = 0.9
packing = 0.75

[weave.binder]
height = 0.08

[weave.binder.profile]
u = [0.0, 0.25, 0.5, 0.75]
height = [1.0, 0.8, 1.0, 0.8]

[rve]
path = "spline"

[contact]
master = "warp"

[mesh]
size = 3.0
bins = 4

[output]
formats = ["vtu", "inp"]
"""


def test_preset_with_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(GOOD)
    cfg = load_config(str(f))
    w, base = cfg.weave, jw.preset("layer-to-layer")
    assert w.name == "l2l-wide" and w.warp_spacing == 1.1 and w.warp_width == 0.9
    assert w.packing["warp"] == 0.75 and w.packing["weft"] == base.packing["weft"]
    fam = list(w.weft_family)
    for i, f_ in enumerate(fam):
        expect = 0.08 if f_ == "binder" else base.weft_height[i]
        assert w.weft_height[i] == expect
    assert (w.coding == base.coding).all() and cfg.path == "spline" and cfg.master == "warp"
    assert cfg.mesh["size"] == 3.0 and cfg.mesh["bins"] == 4 and cfg.mesh["envelope"] == DEFAULT_ENVELOPE  # unset
    assert w.profiles == {"binder": {"u": (0.0, 0.25, 0.5, 0.75), "width": (1.0,) * 4, "height": (1.0, 0.8, 1.0, 0.8)}}
    assert cfg.output["formats"] == ("vtu", "inp")
    assert jw.build_rve(w, path="spline").min_radius() == pytest.approx(0.08 * 0.8 / 2, rel=1e-12)


def test_dump_reads_back_to_the_same_config(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text(GOOD)
    assert main(["show", "--config", str(f), "--dump"]) == 0
    dumped = capsys.readouterr().out
    g = tmp_path / "resolved.toml"
    g.write_text(dumped)
    a, b = load_config(str(f)), load_config(str(g))
    assert a.to_dict() == b.to_dict()
    assert dump_config(b) == dumped


def test_full_coding_matrix():
    cfg = parse_config({"weave": {"coding": [["0+", "0-"], ["0-", "0+"]], "warp": {"width": 0.7, "height": 0.15},
                                  "weft": {"width": [0.7, 0.6], "height": 0.15}}})
    assert cfg.weave.n_weft == 2 and list(cfg.weave.weft_width) == [0.7, 0.6]


def test_example_configs_load():
    import glob
    import os

    root = os.path.join(os.path.dirname(__file__), "..", "examples")
    files = sorted(glob.glob(os.path.join(root, "*.toml")))
    assert files
    for f in files:
        cfg = load_config(f)
        assert cfg.weave.n_yarns > 0
    big = load_config(os.path.join(root, "layer-to-layer-90.toml"))
    assert big.weave.n_yarns == 90 and big.mesh["fit"] == "volume" and big.offset is None
    assert big.mesh["mesher"] == "auto" and (big.mesh["surface_ns"], big.mesh["surface_levels"]) == (2, 0)


@pytest.mark.slow
def test_show_takes_a_config_file(tmp_path, capsys):
    f = tmp_path / "plain.toml"
    f.write_text('[weave]\npreset = "plain"\nname = "my-plain"\n')
    assert main(["show", str(f), "--json"]) == 0
    assert '"name": "my-plain"' in capsys.readouterr().out


BAD = [
    ("", "weave: missing table"),
    ("[weave]\n", "weave: give a preset"),
    ('[weave]\npreset = "nope"\n', "weave.preset: unknown preset"),
    ("[weave]\npreset = 3\n", "weave.preset: expected a string"),
    ('[weave]\npreset = "plain"\ncolour = 1\n', "weave.colour: unknown key"),
    ('[wave]\n[weave]\npreset = "plain"\n', "wave: unknown key"),
    ('[weave]\npreset = "plain"\nwarp_spacing = "wide"\n', "weave.warp_spacing: expected a number"),
    ('[weave]\npreset = "plain"\nwarp_spacing = -1.0\n', "weave.warp_spacing: must be > 0"),
    ('[weave]\npreset = "plain"\nwarp_spacing = nan\n', "weave.warp_spacing: must be finite"),
    ('[weave]\npreset = "plain"\nwarp_spacing = true\n', "weave.warp_spacing: expected a number"),
    ('[weave]\npreset = "plain"\n[weave.warp]\nwidth = 0.0\n', "weave.warp.width: must be > 0"),
    ('[weave]\npreset = "plain"\n[weave.warp]\nwidth = 1.5\n', "weave.warp.width: warp yarns wider"),
    ('[weave]\npreset = "plain"\n[weave.warp]\nthickness = 1\n', "weave.warp.thickness: unknown key"),
    ('[weave]\npreset = "layer-to-layer"\n[weave.binder]\nheight = -0.1\n', "weave.binder.height: must be > 0"),
    ('[weave]\npreset = "plain"\n[weave.binder]\nwidth = 0.3\n', "weave.binder: no coding row"),
    ('[weave]\npreset = "plain"\n[weave.weft]\nwidth = [0.5]\n', "weave.weft.width: expected 2 values"),
    ('[weave]\npreset = "plain"\n[weave.weft]\npacking = 1.5\n', "weave.weft.packing: must lie in"),
    ('[weave]\ncoding = "0+"\n', "weave.coding: expected a list"),
    ('[weave]\ncoding = [["0+", "x"]]\n', "weave.coding[0]"),
    ('[weave]\ncoding = [["0+", 1.5]]\n', "weave.coding[0][1]"),
    ('[weave]\ncoding = [["0+", "0-"], ["0+"]]\n', "weave.coding[1]"),
    ('[weave]\ncoding = [["3+"]]\nn_layers = 2\n', "weave.coding[0][0]: layer 3 out of range"),
    ('[weave]\ncoding = [["0+"]]\nn_layers = 1.5\n', "weave.n_layers: expected an integer"),
    ('[weave]\ncoding = [["0+"]]\nweft_family = ["warp"]\n', "weave.weft_family[0]: expected one of"),
    ('[weave]\npreset = "plain"\n[rve]\npath = "straight"\n', "rve.path: expected one of"),
    ('[weave]\npreset = "plain"\n[rve]\ntrim_x3 = [1.0, 0.0]\n', "rve.trim_x3: expected z_lo < z_hi"),
    ('[weave]\npreset = "plain"\n[rve]\nperiodic_x3 = true\n', "rve.periodic_x3: needs rve.trim_x3"),
    ('[weave]\npreset = "plain"\n[rve]\nperiodic_x3 = 1\n', "rve.periodic_x3: expected true or false"),
    ('[weave]\npreset = "plain"\n[contact]\noffset = -0.1\n', "contact.offset: must be >= 0"),
    ('[weave]\npreset = "plain"\n[contact]\nmaster = "resin"\n', "contact.master: expected one of"),
    ('[weave]\npreset = "plain"\n[mesh]\nsize = 0\n', "mesh.size: must be > 0"),
    ('[weave]\npreset = "plain"\n[mesh]\nenvelope = 2.0\n', "mesh.envelope: must be below 1"),
    ('[weave]\npreset = "plain"\n[mesh]\nthreads = -2\n', "mesh.threads: must be >= 0"),
    ('[weave]\npreset = "plain"\n[mesh]\nperiodic = "yes"\n', "mesh.periodic: expected true or false"),
    ('[weave]\npreset = "plain"\n[mesh]\nbins = 2.5\n', "mesh.bins: expected an integer"),
    ('[weave]\npreset = "plain"\n[mesh]\nopt_iter = -1\n', "mesh.opt_iter: must be >= 0"),
    ('[weave]\npreset = "plain"\n[weave.warp]\nprofile = 1\n', "weave.warp.profile: expected a table"),
    ('[weave]\npreset = "plain"\n[weave.warp.profile]\nwidth = [1.0]\n', "weave.warp.profile.u: missing"),
    ('[weave]\npreset = "plain"\n[weave.warp.profile]\nu = [0.5, 0.0]\n', "weave.warp.profile.u: expected stations"),
    ('[weave]\npreset = "plain"\n[weave.warp.profile]\nu = [0.0, 1.0]\n', "weave.warp.profile.u: expected stations"),
    ('[weave]\npreset = "plain"\n[weave.weft.profile]\nu = [0.0, 0.5]\nheight = [1.0]\n',
     "weave.weft.profile.height: expected 2 factors"),
    ('[weave]\npreset = "plain"\n[weave.weft.profile]\nu = [0.0, 0.5]\nwidth = [1.0, 1.2]\n',
     "weave.weft.profile.width: factors must lie in (0, 1]"),
    ('[weave]\npreset = "plain"\n[weave.weft.profile]\nu = [0.0]\ndepth = [1.0]\n',
     "weave.weft.profile.depth: unknown key"),
    ('[weave]\npreset = "plain"\n[weave.warp.profile]\nu = ["a"]\n', "weave.warp.profile.u[0]: expected a number"),
    ('[weave]\npreset = "plain"\n[output]\nformats = ["vtu", "stl"]\n', "output.formats[1]: expected one of"),
    ('[weave]\npreset = "plain"\n[output]\nformats = []\n', "output.formats: give at least one"),
    ('[weave]\npreset = "plain"\n[output]\npictures = true\n', "output.pictures: unknown key"),
    ('[weave]\npreset = "plain"\nweft_spacing = 1e300\n', "weave.weft_spacing: the lengths span more than 1e+06"),
    ('[weave]\npreset = "plain"\n[weave.warp]\nheight = 1e-300\n', "weave.warp.height: the lengths span more"),
    ("[weave\n", "is not valid TOML"),
]


@pytest.mark.parametrize("text, message", BAD, ids=[m for _, m in BAD])
def test_bad_config_exit_code_and_one_line(tmp_path, capsys, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["show", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_config_reference_is_generated_from_the_schema():
    """The key table of docs/config.md is generated from SCHEMA (docs/make_config_reference.py),
    and the parser accepts exactly the schema's keys: every generic key set to a valid,
    non-default value is read back, and each table rejects a key the schema does not have."""
    import importlib.util
    import pathlib

    from jaxweave.config import SCHEMA

    script = pathlib.Path(__file__).resolve().parents[1] / "docs" / "make_config_reference.py"
    spec = importlib.util.spec_from_file_location("make_config_reference", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    page = pathlib.Path(module.PAGE).read_text()
    assert page == module.render(page), "docs/config.md is stale: run python docs/make_config_reference.py"
    values = {"rve.path": "spline", "rve.trim_x3": [-0.1, 0.2], "rve.periodic_x3": True, "contact.offset": 0.002,
              "contact.master": "weft",
              "mesh.size": 3.0, "mesh.envelope": 0.05, "mesh.bins": 3, "mesh.threads": 2, "mesh.time_limit": 60.0,
              "mesh.periodic": False, "mesh.opt_iter": 5, "mesh.memory_limit": 4.0, "mesh.from_surfaces": True,
              "mesh.surface_ns": 4, "mesh.surface_levels": 2, "mesh.fit": "surface", "mesh.mesher": "gmsh",
              "output.formats": ["inp"]}
    assert set(values) == {k.path for k in SCHEMA if k.check is not None}
    doc = {"weave": {"preset": "plain"}}
    for path, v in values.items():
        table, key = path.split(".")
        doc.setdefault(table, {})[key] = v
    d = parse_config(doc).to_dict()
    for path, v in values.items():
        table, key = path.split(".")
        assert d[table][key] == v, path
    for table in ("rve", "contact", "mesh", "output"):
        with pytest.raises(ValueError, match=f"^{table}.colour: unknown key"):
            parse_config({"weave": {"preset": "plain"}, table: {"colour": 1}})


def test_missing_config_file_and_output_folder(tmp_path, capsys):
    assert main(["show", str(tmp_path / "none.toml")]) == 2
    f = tmp_path / "c.toml"
    f.write_text('[weave]\npreset = "plain"\n')
    assert main(["mesh", str(f), "--out", str(tmp_path / "no" / "dir")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "no such file" in err[0] and "--out" in err[1]
