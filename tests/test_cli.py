"""The CLI, in-process: exit codes, JSON contract, files, pictures."""

import json

import numpy as np
import pytest

from jaxweave.cli import main


def test_presets_json(capsys):
    assert main(["presets", "--json"]) == 0
    items = json.loads(capsys.readouterr().out)
    names = {i["name"] for i in items}
    assert {"plain", "twill", "satin", "orthogonal", "layer-to-layer", "angle-interlock", "layer-to-layer-32"} <= names
    assert all(i["description"] for i in items)


def test_presets_text(capsys):
    assert main(["presets"]) == 0
    assert "layer-to-layer-32" in capsys.readouterr().out


def test_show_json_contract(capsys):
    assert main(["show", "plain", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in ("n_yarns", "families", "box", "yarn_volume_fraction", "fibre_volume_fraction", "min_gap",
                "max_penetration", "contacts"):
        assert key in info
    assert info["n_yarns"] == 4 and info["families"] == {"warp": 2, "weft": 2, "binder": 0}
    assert np.allclose(info["box"][0], [0, 2]) and np.allclose(info["box"][1], [0, 2])
    assert 0 < info["fibre_volume_fraction"] < info["yarn_volume_fraction"] < 1
    assert abs(info["min_gap"]) < 1e-8  # weft tangent to warp: contact, no penetration


def test_show_writes_files_and_picture(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["show", "plain", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert str(out / "rve.png") in text and str(out / "geometry.json") in text
    info = json.loads((out / "geometry.json").read_text())
    assert info["families"]["weft"] == 2 and info["contacts"]["weaving"] == 4
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "rve.png")
    assert img.shape[0] > 400 and img.shape[1] > 1000
    assert img[..., :3].std() > 0.05  # not blank
    diagram = mpimg.imread(out / "coding.png")  # the weave diagram of the coding matrix
    assert diagram.shape[0] > 200 and diagram.shape[1] >= 600 and diagram[..., :3].std() > 0.05
    assert str(out / "coding.png") in text


def test_render_a_preset(tmp_path, capsys):
    import matplotlib.image as mpimg

    out = tmp_path / "pics"
    assert main(["render", "plain", "--out", str(out), "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    assert sorted(files) == ["picture", "weave_diagram"]
    for path in files.values():
        img = mpimg.imread(path)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["show", "no-such-weave"], "unknown name 'no-such-weave'"),
        (["show", "plain", "--out", "/no/such/folder/x"], "--out"),
        (["frobnicate"], ""),
        (["render", "no-such-weave", "--out", "/tmp/jaxweave-render-never"], "unknown name 'no-such-weave'"),
        (["mesh", "plain", "--out", "/tmp/jaxweave-mesh-never", "--formats", "vtu,stl"], "--formats[1]: expected"),
    ],
)
def test_bad_input_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert "Traceback" not in err


def test_geometry_bad_preset_exit_2(tmp_path, capsys):
    assert main(["geometry", "no-such-weave", "--out", str(tmp_path / "g")]) == 2
    assert "no-such-weave" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


@pytest.mark.slow
def test_geometry_writes_contact_free_surfaces(tmp_path, capsys):
    import json

    import meshio

    out = tmp_path / "plain"
    assert main(["geometry", "plain", "--path", "spline", "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["nominal"]["max_penetration"] > 0
    assert info["contact_free"]["max_penetration"] <= 1e-6 * 0.075
    mesh = meshio.read(out / "yarns.vtu")
    assert sorted(set(mesh.cell_data["region"][0].tolist())) == [1, 2, 3, 4]
    surf = meshio.read(out / "surfaces.vtu")
    assert set(surf.cell_data_dict["side_a"]["triangle"].tolist()) == {0, 1, 2, 3, 4}
    assert set(surf.cell_data_dict["side_b"]["triangle"].tolist()) == {-1, 0}
    s = info["surfaces"]
    assert s["n_triangles"] == len(surf.cells_dict["triangle"]) and s["min_angle_deg"]["yarn"] >= 5
    assert json.loads((out / "geometry.json").read_text())["n_yarns"] == 4


def test_progress_lines_and_live_display(monkeypatch):
    """Plain stage lines in a log; on a terminal the same lines above a live (rich) line that
    main() stops; nothing with --quiet."""
    import io

    from jaxweave import cli

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream in (io.StringIO(), Terminal()):
        monkeypatch.setattr("sys.stderr", stream)
        report = cli._progress(quiet=False)
        report("geometry")
        report("tetrahedra")
        assert bool(cli._LIVE) == stream.isatty()
        cli._stop_progress()
        assert not cli._LIVE
        text = stream.getvalue()
        assert "s] geometry ..." in text and "s] tetrahedra ..." in text
    quiet = io.StringIO()
    monkeypatch.setattr("sys.stderr", quiet)
    cli._progress(quiet=True)("geometry")
    assert quiet.getvalue() == ""



def test_cli_reference_is_up_to_date():
    """docs/cli.md is generated from the parser (docs/make_cli_reference.py): every option of
    every subcommand is documented, and the page says what the parser does."""
    import importlib.util
    import pathlib

    script = pathlib.Path(__file__).resolve().parents[1] / "docs" / "make_cli_reference.py"
    spec = importlib.util.spec_from_file_location("make_cli_reference", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    page = pathlib.Path(module.PAGE).read_text()
    assert page == module.render(), "docs/cli.md is stale: run python docs/make_cli_reference.py"
    for flag in ("--memory-limit", "--from-surfaces", "--surface-ns", "--scheduler"):
        assert f"`{flag}`" in page
