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
    assert sorted(files) == ["picture", "sections", "weave_diagram", "yarns_3d"]
    for path in files.values():
        img = mpimg.imread(path)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05
    # The 3D view highlights the contacts: pixels in the contact colour (shaded), in the view
    # and in the legend; a plain weave's wefts touch the warps over about a tenth of the surface.
    from matplotlib.colors import to_rgb

    from jaxweave.plot import CONTACT_COLOUR

    rgb = mpimg.imread(files["yarns_3d"])[..., :3]
    hue = np.asarray(to_rgb(CONTACT_COLOUR))
    unit = rgb / np.maximum(np.linalg.norm(rgb, axis=-1, keepdims=True), 1e-9)
    contact = (unit @ (hue / np.linalg.norm(hue)) > 0.995) & (rgb.sum(-1) > 0.3)
    assert contact.mean() > 0.005, contact.mean()


def test_region_section_against_the_analytic_warp_ellipses():
    """The sections picture's pixels come from the inside test; in a plane x1 = const the warp
    sections are exact ellipses, so the pixels labelled warp are those inside one of them."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxweave as jw
    from jaxweave.plot import region_section, section_planes

    weave = jw.preset("plain")
    rve = jw.build_rve(weave)
    axis, x1 = section_planes(rve)[0]
    assert axis == 0
    region, (h0, h1, z0, z1) = region_section(rve, 0, x1, n=160)
    n_z, n = region.shape
    x2 = h0 + (np.arange(n) + 0.5) * (h1 - h0) / n
    x3 = z0 + (np.arange(n_z) + 0.5) * (z1 - z0) / n_z
    yy, zz = np.meshgrid(x2, x3)
    a, b = weave.warp_width / 2, weave.warp_height / 2
    warp = rve.groups[0]
    expected = np.zeros_like(region, dtype=bool)
    for c2, c3 in np.asarray(warp.yarns.spine.points[:, 0, 1:]):
        for shift in (-float(rve.lengths[1]), 0.0, float(rve.lengths[1])):
            expected |= ((yy - c2 - shift) / a) ** 2 + ((zz - c3) / b) ** 2 <= 1.0
    labelled = np.isin(region, np.asarray(warp.index) + 1)
    assert expected.sum() > 500
    assert (labelled != expected).mean() < 2e-3  # pixels within round-off of an ellipse boundary
    assert (region > 0).sum() > expected.sum()  # the wefts are there too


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

    from jaxweave import _progress as cli

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream in (io.StringIO(), Terminal()):
        monkeypatch.setattr("sys.stderr", stream)
        report = cli.progress_reporter(quiet=False)
        report("geometry")
        report("tetrahedra")
        assert bool(cli.LIVE) == stream.isatty()
        cli.stop_progress()
        assert not cli.LIVE
        text = stream.getvalue()
        assert "s] geometry ..." in text and "s] tetrahedra ..." in text
    quiet = io.StringIO()
    monkeypatch.setattr("sys.stderr", quiet)
    cli.progress_reporter(quiet=True)("geometry")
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


def test_surface_gaps_against_the_analytic_warp_ellipses():
    """The gaps behind the 3D picture's contact colour are true distances: on the warp yarns of
    an orthogonal weave alone (straight, side by side), a surface point's gap is its in-plane
    distance to the nearest neighbouring warp ellipse (and its periodic images), computed here
    by the closed-form point-to-ellipse distance, not by the projection solve; where no gap is
    given (inf), no neighbour is within the reach asked for."""
    import equinox as eqx
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxweave as jw
    from jaxweave.plot import surface_gaps

    weave = jw.preset("orthogonal")
    full = jw.build_rve(weave)
    warp_only = eqx.tree_at(lambda r: r.groups, full, full.groups[:1])
    warp = warp_only.groups[0]
    centres = np.asarray(warp.yarns.spine.points[:, 0, 1:])
    a, b = weave.warp_width / 2, weave.warp_height / 2
    l2 = float(full.lengths[1])
    reach = 0.3  # the side neighbours are 0.2 apart
    out = surface_gaps(warp_only, n_u=8, n_v=16, reach=reach)
    assert [k for k, *_ in out] == list(range(weave.n_warp))
    worst = 0.0
    for k, _, pts, gaps in out:
        q = pts.reshape(-1, 3)[:, 1:]
        expect = np.full(len(q), np.inf)
        for j, c in enumerate(centres):
            if j == k:
                continue
            for shift in (-l2, 0.0, l2):
                d = np.asarray(jw.ellipse_signed_distance(q[:, 0] - c[0] - shift, q[:, 1] - c[1], a, b))
                expect = np.minimum(expect, d)
        got = gaps.reshape(-1)
        near = np.isfinite(got)  # where no other yarn is within reach the gap is not computed (inf)
        assert near.mean() > 0.2 and np.all(expect[~near] > reach)
        worst = max(worst, float(np.abs(got[near] - expect[near]).max()))
    assert worst < 1e-9, worst
