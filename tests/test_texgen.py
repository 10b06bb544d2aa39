"""Reading TexGen .tg3 models: files written here in TexGen's XML layout, read back exactly."""

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import jaxweave as jw
from jaxweave.properties import yarn_volume_fraction, yarn_volumes
from jaxweave.texgen import read_texgen, texgen_path
from jaxweave.texgen_sections import power_ellipse_scale

from .helpers import section_measures, section_radii, spine_points


def _xyz(p):
    return ", ".join(repr(float(x)) for x in p)


def _section_xml(sec):
    if sec[0] == "ellipse":
        return f'<Section type="CSectionEllipse" Width="{sec[1]!r}" Height="{sec[2]!r}"/>'
    return (f'<Section type="CSectionPowerEllipse" Width="{sec[1]!r}" Height="{sec[2]!r}" '
            f'Power="{sec[3]!r}" XOffset="{sec[4]!r}"/>')


def write_tg3(path, yarns, box=None, interpolation="CInterpolationCubic"):
    """A .tg3 in TexGen's layout: ``yarns`` are dicts with ``nodes`` (one period, the closing node
    included), ``repeats`` and either ``section`` (constant) or ``node_sections`` (one per node)."""
    out = ['<?xml version="1.0" ?>', '<TexGenModel version="3.13.1">', '<Textile name="test" type="CTextile">']
    for k, y in enumerate(yarns):
        out.append(f'<Yarn index="{k}" NumSlaveNodes="20" NumSectionPoints="20">')
        out.append(f'<Interpolation Periodic="1" ForceInPlaneTangent="0" ForceMasterNodeTangent="0" '
                   f'type="{interpolation}"/>')
        if "section" in y:
            out.append('<YarnSection type="CYarnSectionConstant">' + _section_xml(y["section"]) + "</YarnSection>")
        else:
            out.append('<YarnSection type="CYarnSectionInterpNode" Ramped="0" Polar="0" ConstMesh="1">')
            for i, s in enumerate(y["node_sections"]):
                out.append(f'<NodeSection nodeindex="{i}">' + _section_xml(s) + "</NodeSection>")
            out.append("</YarnSection>")
        for r in y["repeats"]:
            out.append(f'<Repeat value="{_xyz(r)}"/>')
        for i, p in enumerate(y["nodes"]):
            out.append(f'<MasterNode index="{i}" Position="{_xyz(p)}" Tangent="0, 0, 0" Up="0, 0, 0" Angle="0"/>')
        out.append("</Yarn>")
    if box is not None:
        lo, hi = box
        out.append('<Domain type="CDomainPlanes">')
        for ax in range(3):
            n = [0, 0, 0]
            n[ax] = 1
            out.append(f'<Plane Normal="{_xyz(n)}" d="{lo[ax]!r}"/>')
            n[ax] = -1
            out.append(f'<Plane Normal="{_xyz(n)}" d="{-hi[ax]!r}"/>')
        out.append("</Domain>")
    out += ["</Textile>", "</TexGenModel>"]
    path.write_text("\n".join(out))
    return str(path)


def _plain_model():
    """A plain weave: two straight-ish warps along x1 and two crimped wefts along x2."""
    h = 0.1
    yarns = []
    for j, y in enumerate((0.0, 1.0)):
        s = 1 if j == 0 else -1
        nodes = [(0.0, y, s * h), (0.5, y, 0.0), (1.0, y, -s * h), (1.5, y, 0.0), (2.0, y, s * h)]
        yarns.append({"nodes": nodes, "repeats": [(2.0, 0, 0), (0, 2.0, 0)], "section": ("ellipse", 0.7, 0.12)})
    for i, x in enumerate((0.0, 1.0)):
        s = -1 if i == 0 else 1
        nodes = [(x, 0.0, s * h), (x, 0.5, 0.0), (x, 1.0, -s * h), (x, 1.5, 0.0), (x, 2.0, s * h)]
        secs = [("ellipse", 0.7, 0.12), ("ellipse", 0.6, 0.14), ("power", 0.7, 0.12, 0.6, 0.0),
                ("ellipse", 0.6, 0.14), ("ellipse", 0.7, 0.12)]
        yarns.append({"nodes": nodes, "repeats": [(2.0, 0, 0), (0, 2.0, 0)], "node_sections": secs})
    return yarns


def test_round_trip_paths_and_sections(tmp_path):
    yarns = _plain_model()
    model = read_texgen(write_tg3(tmp_path / "plain.tg3", yarns, box=((0, 0, -0.3), (2, 2, 0.3))))
    rve = model.rve
    assert rve.n_yarns == 4 and rve.trimmed
    np.testing.assert_allclose(np.asarray(rve.lo), [0, 0, -0.3])
    np.testing.assert_allclose(np.asarray(rve.hi), [2, 2, 0.3])
    assert [y["family"] for y in model.yarns] == ["warp", "warp", "weft", "weft"]
    for k, spec in enumerate(yarns):
        yarn = rve.yarn(k)
        nodes = np.asarray(spec["nodes"])
        # The spine passes through every master node, at its knots, to 1e-9.
        np.testing.assert_allclose(np.asarray(yarn.spine.points), nodes, atol=1e-9)
        got = spine_points(yarn.spine, yarn.spine.knots)
        np.testing.assert_allclose(got, nodes, atol=1e-9)
        secs = [spec["section"]] if "section" in spec else spec["node_sections"][:-1]
        a, b = section_radii(yarn.section, yarn.spine.knots[: len(secs)])
        np.testing.assert_allclose(a, [s[1] / 2 for s in secs], atol=1e-12)
        np.testing.assert_allclose(b, [s[2] / 2 for s in secs], atol=1e-12)
    # The power-ellipse node: the deformed contour passes through TexGen's points.
    weft = rve.yarn(2)
    u = weft.spine.knots[2]
    t = np.linspace(0, 1, 37)[:-1]
    x = 0.35 * np.cos(2 * np.pi * t)
    z = 0.06 * np.sign(np.sin(2 * np.pi * t)) * np.abs(np.sin(2 * np.pi * t)) ** 0.6
    np.testing.assert_allclose(section_measures(weft.section, u, x, z), 1.0, atol=2e-3)


def test_imported_model_volumes(tmp_path):
    model = read_texgen(write_tg3(tmp_path / "p.tg3", _plain_model()))
    rve = model.rve
    assert not rve.trimmed and float(rve.lengths[0]) == 2.0 and float(rve.lengths[1]) == 2.0
    v = np.asarray(yarn_volumes(rve))
    assert np.all(v > 0)
    # Warp 0 is an elliptic tube of constant section: its volume is pi a b times its length.
    length = float(rve.yarn(0).spine.length())
    assert abs(v[0] - np.pi * 0.35 * 0.06 * length) < 1e-3 * v[0]


@pytest.mark.slow
def test_imported_model_is_made_contact_free(tmp_path):
    rve = read_texgen(write_tg3(tmp_path / "p.tg3", _plain_model())).rve
    res = jw.inflate_until_contact(rve)
    depth, _ = jw.surface_penetration(res.rve, res.pairs, n_samples=1500)
    assert depth.max() <= 1e-6 * rve.min_radius()


DATA = Path(__file__).parent / "data" / "texgen"


def test_two_master_nodes_per_period_make_a_straight_yarn(tmp_path):
    """TexGen writes an orthogonal weave's straight warps with two master nodes per period."""
    nodes = [(0.0, 0.5, 0.2), (1.0, 0.5, 0.2), (2.0, 0.5, 0.2)]
    secs = [("ellipse", 0.8, 0.2), ("ellipse", 0.6, 0.2), ("ellipse", 0.8, 0.2)]
    spec = {"nodes": nodes, "repeats": [(2.0, 0, 0), (0, 1.0, 0)], "node_sections": secs}
    path = write_tg3(tmp_path / "s.tg3", [spec])
    yarn = read_texgen(path).rve.yarn(0)
    assert yarn.spine.n_segments == 1
    pts = spine_points(yarn.spine, [0.0, 0.25, 0.5])
    np.testing.assert_allclose(pts, [[0, 0.5, 0.2], [0.5, 0.5, 0.2], [1.0, 0.5, 0.2]], atol=1e-12)
    a = section_radii(yarn.section, [0.0, 0.25, 0.5])[0]
    np.testing.assert_allclose(a, [0.4, 0.35, 0.3], atol=1e-12)  # node sections at u = 0 and 1/2


def _bezier(p1, p4, t1, t2, t):
    """TexGen's Bezier segment (Core/InterpolationBezier.cpp), in Bernstein form."""
    length = np.linalg.norm(p4 - p1) / 3
    p2, p3 = p1 + t1 * length, p4 - t2 * length
    t = np.asarray(t)[:, None]
    return (1 - t) ** 3 * p1 + 3 * t * (1 - t) ** 2 * p2 + 3 * t**2 * (1 - t) * p3 + t**3 * p4


@pytest.mark.parametrize("interpolation", ["CInterpolationBezier", "CInterpolationCubic"])
def test_two_master_nodes_off_a_line_follow_texgen(tmp_path, interpolation):
    """TexGen's plain weave has two master nodes per period, up and down (TexGen's first tutorial
    model): read as TexGen's own curve, checked against its formulas written out here."""
    import scipy.interpolate

    bent = np.array([(0.0, 0.5, 0.2), (1.0, 0.5, 0.3), (2.0, 0.5, 0.2)])
    spec = {"nodes": bent, "repeats": [(2.0, 0, 0), (0, 1.0, 0)], "section": ("ellipse", 0.8, 0.1)}
    spine = read_texgen(write_tg3(tmp_path / "b.tg3", [spec], interpolation=interpolation)).rve.yarn(0).spine
    assert spine.n_segments == 2 and spine.monotone
    t = np.linspace(0.0, 1.0, 9)
    knots = np.asarray(spine.knots)
    got = [spine_points(spine, knots[i] + t * (knots[i + 1] - knots[i])) for i in range(2)]
    period = bent[2] - bent[0]
    if interpolation == "CInterpolationBezier":
        # Default tangents: the chord from the previous node to the next, normalised.
        tan = [period / 2, np.array([1.0, 0, 0]) * 2 / 2, period / 2]
        tan = [x / np.linalg.norm(x) for x in tan]
        want = [_bezier(bent[i], bent[i + 1], tan[i], tan[i + 1], t) for i in range(2)]
    else:
        # A uniform-parameter periodic C2 cubic per coordinate: the periodic part through scipy.
        drift = period[None, :] * np.arange(3)[:, None] / 2
        spl = scipy.interpolate.CubicSpline(np.arange(3.0), bent - drift, bc_type="periodic")
        want = [spl(i + t) + period[None, :] * (i + t)[:, None] / 2 for i in range(2)]
    np.testing.assert_allclose(np.concatenate(got), np.concatenate(want), rtol=0, atol=1e-12)


def test_texgen_path_errors_are_named(tmp_path):
    twice = [(0.0, 0.5, 0.2), (0.0, 0.5, 0.2), (1.0, 0.5, 0.3), (2.0, 0.5, 0.2)]
    spec = {"nodes": twice, "repeats": [(2.0, 0, 0), (0, 1.0, 0)], "section": ("ellipse", 0.8, 0.1)}
    with pytest.raises(ValueError, match=r"Yarn\[0\]: MasterNode\[1\]: at the position of the node before it"):
        read_texgen(write_tg3(tmp_path / "d.tg3", [spec]))
    up = np.array([[0.0, 0, 0], [1.0, 0, 0.5]])
    tangents = np.array([[1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])  # vertical at node 1
    with pytest.raises(ValueError, match=r"MasterNode\[1\]: its tangent is zero"):
        texgen_path(up, [2.0, 0, 0], tangents, force_master_tangent=True)
    with pytest.raises(ValueError, match="Interpolation: type 'CInterpolationLinear' is not supported"):
        texgen_path(up, [2.0, 0, 0], tangents, "CInterpolationLinear")


def test_monotone_flag_against_dense_samples():
    """A spine is flagged monotone (the projection's closed-form guess) only where its running
    coordinate increases along every segment: the flag against 2,001 samples per segment."""
    from jaxweave.texgen import _hermite_monotone

    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(200):
        k = int(rng.integers(2, 6))
        pts = np.sort(rng.random(k)) * 2.0
        nodes = np.stack([pts, np.zeros(k), rng.normal(scale=0.3, size=k)], axis=1)
        tangents = rng.normal(size=(k + 1, 3)) * rng.random() * 3
        tangents[:, 0] = np.abs(tangents[:, 0]) + 0.05  # forwards at the nodes
        tangents[-1] = tangents[0]
        knots, closed, derivs = texgen_path(nodes, [2.0, 0, 0], tangents)
        t = np.linspace(0.0, 1.0, 2001)[:, None]
        h = np.diff(knots)[None, :]
        p0, p1, d0, d1 = closed[:-1, 0], closed[1:, 0], derivs[:-1, 0] * h, derivs[1:, 0] * h
        x = ((2 * t**3 - 3 * t**2 + 1) * p0 + (t**3 - 2 * t**2 + t) * d0
             + (3 * t**2 - 2 * t**3) * p1 + (t**3 - t**2) * d1)
        dense = bool(np.all(np.diff(x, axis=0) > 0))
        assert _hermite_monotone(knots, closed, derivs, 0) == dense
        seen.add(dense)
    assert seen == {True, False}  # both kinds drawn


def test_one_master_node_off_the_period_is_refused(tmp_path):
    text = write_tg3(tmp_path / "one.tg3", [{"nodes": [(0.0, 0.5, 0.2), (2.0, 0.5, 0.2)],
                                             "repeats": [(2.0, 0, 0), (0, 1.0, 0)], "section": ("ellipse", 0.8, 0.1)}],
                     interpolation="CInterpolationBezier")
    Path(text).write_text(Path(text).read_text().replace('Tangent="0, 0, 0"', 'Tangent="1, 0, 0.5"', 1))
    with pytest.raises(ValueError, match=r"Yarn\[0\]: one master node per period with a tangent off"):
        read_texgen(text)


_SLAVE_NODES = json.loads((DATA / "slave_nodes.json").read_text())["models"]


@pytest.mark.parametrize("name", sorted(_SLAVE_NODES))
def test_spines_pass_through_texgen_slave_nodes(name):
    """jaxweave's spine at TexGen's segment parameters is TexGen's own path: the slave nodes that
    TexGen 3.14 (pytexgen 1.2.1) evaluated on the models of tests/data/texgen (Bezier with two,
    three and many master nodes per period, node tangents set or not, forced in-plane or not;
    cubic), written by tests/data/texgen/make_reference.py."""
    rve = read_texgen(str(DATA / f"{name}.tg3")).rve
    yarn_nodes = [[[float(x) for x in n.get("Position").split(",")] for n in y.findall("MasterNode")]
                  for y in ET.parse(DATA / f"{name}.tg3").getroot().find("Textile").findall("Yarn")]
    worst = 0.0
    for k, rows in enumerate(_SLAVE_NODES[name]["yarns"]):
        rows = np.asarray(rows)
        seg, t, want = rows[:, 0].astype(int), rows[:, 1], rows[:, 2:]
        spine = rve.yarn(k).spine
        if spine.n_segments > 1:
            knots = np.asarray(spine.knots)
        else:  # a straight yarn: the master nodes at their fractions of the period
            x_nodes = np.asarray(yarn_nodes[k])[:, spine.axis]
            knots = (x_nodes - x_nodes[0]) / (x_nodes[-1] - x_nodes[0])
        u = knots[seg] + t * (knots[seg + 1] - knots[seg])
        got = spine_points(spine, u)
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst <= 1e-9, f"{name}: largest distance from TexGen's slave nodes {worst:.3g}"


def test_texgens_tutorial_plain_weave():
    """TexGen's ``CTextileWeave2D(2, 2, 1, 0.2)`` (its first tutorial model), as TexGen wrote it:
    4 yarns, and the yarn volume fraction of TexGen's own ``GetDomainVolumeFraction`` (0.7105,
    from its surface mesh: a little below the exact 0.7183)."""
    model = read_texgen(str(DATA / "plain_weave.tg3"))
    assert [y["family"] for y in model.yarns] == ["warp", "warp", "weft", "weft"]
    assert abs(float(yarn_volume_fraction(model.rve)) - 0.71048) < 0.015 * 0.71048


def test_a_model_written_by_texgen():
    """A .tg3 that TexGen itself wrote (pytexgen 1.2.1 through benchmarks/texgen_side.py: its
    CTextileOrthogonal, power-ellipse sections, straight warps of two nodes per period, binders
    reaching past the domain in x3), read as it is: its yarn volume fraction in the domain
    (trimmed volumes of deformed sections) within 1% of TexGen's GetDomainVolumeFraction, 0.45716."""
    rve = read_texgen(str(DATA / "orthogonal.tg3")).rve
    assert rve.n_yarns == 16 and rve.trimmed
    err = abs(float(yarn_volume_fraction(rve)) - 0.45716) / 0.45716
    assert err < 0.01, err


@pytest.mark.slow
def test_a_texgen_model_is_made_contact_free():
    """The same TexGen model: the deepest interference is at least TexGen's own check's
    (DetectInterference: 0.015857, the deepest of its surface nodes) and close to it (on
    TexGen's exact paths the refined local extremum is 0.01673, 5.5% deeper; 20,000 random
    samples per yarn give 0.01676), and inflate until contact removes it (the power ellipses kept
    as the nominal shape)."""
    from jaxweave.contact import interference

    rve = read_texgen(str(DATA / "orthogonal.tg3")).rve
    assert 0.015857 <= interference(rve)["max_depth"] < 1.1 * 0.015857
    res = jw.inflate_until_contact(rve)
    depth, _ = jw.surface_penetration(res.rve, res.pairs, n_samples=4000)
    assert depth.max() <= 1e-6 * rve.min_radius()
    assert float(yarn_volume_fraction(res.rve)) > 0.97 * float(yarn_volume_fraction(rve))


def test_power_ellipse_scale_is_one_for_an_ellipse():
    np.testing.assert_allclose(power_ellipse_scale(0.4, 0.1, 1.0, 0.0, 48), 1.0, atol=1e-6)
    r = power_ellipse_scale(0.4, 0.1, 0.5, 0.0, 48)
    assert r.max() > 1.05  # a power below 1 is fuller than the ellipse


BAD = [
    ('<Section type="CSectionBogus"/>', "type 'CSectionBogus' is not supported"),
    ('<Section type="CSectionEllipse" Width="-1" Height="0.2"/>', "Width: must be > 0"),
    ('<Section type="CSectionLenticular" Width="1" Height="0.2" Distortion="0.2"/>', "Distortion: must lie within"),
    ('<Section type="CSectionRotated" Angle="0.1"/>', "CSectionRotated without its Section"),
    ('<Section type="CSectionEllipse" Width="1"/>', "missing attribute Height"),
    ('<Section type="CSectionEllipse" Width="x" Height="0.2"/>', "Width: expected a number"),
]


@pytest.mark.parametrize("section, message", BAD)
def test_unsupported_or_bad_sections_are_named(tmp_path, section, message):
    text = write_tg3(tmp_path / "ok.tg3", _plain_model()[:1])
    src = Path(text).read_text().replace('<Section type="CSectionEllipse" Width="0.7" Height="0.12"/>', section)
    (tmp_path / "bad.tg3").write_text(src)
    with pytest.raises(ValueError, match=message):
        read_texgen(str(tmp_path / "bad.tg3"))


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_texgen(str(tmp_path / "none.tg3"))
    (tmp_path / "x.tg3").write_text("<TexGenModel><Textile")
    with pytest.raises(ValueError, match="not valid XML"):
        read_texgen(str(tmp_path / "x.tg3"))
    oblique = _plain_model()[:1]
    oblique[0]["nodes"] = [(0, 0, 0), (1, 1, 0), (2, 2, 0)]
    with pytest.raises(ValueError, match=r"Yarn\[0\]: the path .* is not a period"):
        read_texgen(write_tg3(tmp_path / "o.tg3", oblique))
    with pytest.raises(ValueError, match="CInterpolationLinear"):
        read_texgen(write_tg3(tmp_path / "l.tg3", _plain_model(), interpolation="CInterpolationLinear"))
    with pytest.raises(ValueError, match="Domain: its x1 length"):
        read_texgen(write_tg3(tmp_path / "d.tg3", _plain_model(), box=((0, 0, -1), (3, 2, 1))))


def test_import_texgen_cli_bad_input(tmp_path, capsys):
    from jaxweave.cli import main

    assert main(["import-texgen", str(tmp_path / "none.tg3"), "--out", str(tmp_path / "o")]) == 2
    assert main(["import-texgen", str(tmp_path / "none.tg3"), "--out", str(tmp_path / "no" / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no such file" in err[0] and "--out" in err[1]


@pytest.mark.slow
def test_import_texgen_cli(tmp_path, capsys):
    import json

    from jaxweave.cli import main

    path = write_tg3(tmp_path / "p.tg3", _plain_model())
    assert main(["import-texgen", path, "--out", str(tmp_path / "o"), "--json", "--samples", "1000"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_yarns"] == 4 and info["contact_free"]["max_penetration"] <= 1e-6
    assert (tmp_path / "o" / "yarns.vtu").exists() and (tmp_path / "o" / "geometry.json").exists()


def test_import_texgen_refuses_to_mesh_overlapping_yarns(tmp_path, monkeypatch, capsys):
    """Never a wrong mesh silently: when the contact-free check still finds penetration, the
    import stops before meshing (exit 1), naming the depth left, and writes no mesh."""
    from types import SimpleNamespace

    from jaxweave import cli, pipeline

    def still_overlapping(rve, offset, master, samples):
        result = SimpleNamespace(rve=rve, to_dict=dict)
        return pipeline.ContactFree(result, np.array([0.01]), np.array([-0.01]))

    monkeypatch.setattr(pipeline, "contact_free", still_overlapping)
    path = write_tg3(tmp_path / "p.tg3", _plain_model())
    assert cli.main(["import-texgen", path, "--out", str(tmp_path / "o"), "--mesh", "--no-png", "--quiet"]) == 1
    assert "0.01 of penetration left" in capsys.readouterr().err
    assert not (tmp_path / "o" / "mesh").exists()


def test_force_in_plane_tangent_is_noted(tmp_path):
    """TexGen's ForceInPlaneTangent stands its sections upright; jaxweave's stay normal to the
    path, and the import says so rather than silently differing."""
    text = Path(write_tg3(tmp_path / "p.tg3", _plain_model())).read_text()
    (tmp_path / "f.tg3").write_text(text.replace('ForceInPlaneTangent="0"', 'ForceInPlaneTangent="1"', 1))
    notes = read_texgen(str(tmp_path / "f.tg3")).notes
    assert len(notes) == 1 and notes[0].startswith("Yarn[0]: ForceInPlaneTangent")
    assert read_texgen(str(tmp_path / "p.tg3")).notes == []
