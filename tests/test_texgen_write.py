"""The way back to TexGen: rve.json, polygon sections, export-texgen, and .tg3 as a source for
every command."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.properties import yarn_volume_fraction
from jaxweave.rve_file import read_rve_json, rve_from_dict, rve_to_dict, write_rve_json
from jaxweave.texgen import read_texgen
from jaxweave.texgen_sections import polygon_scale
from jaxweave.texgen_write import texgen_document, write_texgen

from .helpers import section_measures, spine_points
from .test_texgen import _plain_model, write_tg3


def _deformed_plain():
    """The plain preset with a made-up deformation field on every yarn (as inflate leaves)."""
    rve = jw.build_rve(jw.preset("plain"))
    groups = []
    for g in rve.groups:
        n, m, nt = g.n, 5, 12
        u = jnp.broadcast_to(jnp.arange(m) / m, (n, m))
        th = jnp.arange(nt) * 2 * np.pi / nt
        scale = 1.0 - 0.05 * (1 + jnp.cos(th))[None, None] * (1 + jnp.sin(2 * np.pi * u))[..., None] / 4
        sec = g.yarns.section
        yarns = jw.Yarn(g.yarns.spine, jw.EllipseSection(sec.stations, sec.a, sec.b, u, scale))
        groups.append(jw.rve.YarnGroup(yarns, g.packing, g.index, g.family, g.transverse_axis))
    return rve.with_groups(groups)


def test_rve_json_round_trip_is_exact(tmp_path):
    rve = _deformed_plain()
    back = read_rve_json(write_rve_json(str(tmp_path / "rve.json"), rve))
    assert back.n_yarns == rve.n_yarns and back.trimmed == rve.trimmed
    for k in range(rve.n_yarns):
        a, b = rve.yarn(k), back.yarn(k)
        assert jax.tree.structure(a) == jax.tree.structure(b)  # static fields (axis, monotone) included
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            assert np.array_equal(np.asarray(x), np.asarray(y))
    assert rve.families() == back.families()


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="other"), "not a jaxweave-rve"),
    (lambda d: d["yarns"][1]["section"].update(a=[-0.1]), r"rve.yarns\[1\].section: radii"),
    (lambda d: d["yarns"][0]["spine"].pop("derivs"), r"rve.yarns\[0\].spine.derivs: missing"),
    (lambda d: d["yarns"][2].update(family="resin"), r"rve.yarns\[2\].family"),
    (lambda d: d["yarns"][0]["spine"].update(points=[[float("nan")] * 3] * 2), "finite"),
    (lambda d: d.update(hi=d["lo"]), "hi > lo"),
])
def test_rve_json_bad_input_is_named(edit, message):
    d = json.loads(json.dumps(rve_to_dict(jw.build_rve(jw.preset("plain")))))
    edit(d)
    with pytest.raises(ValueError, match=message):
        rve_from_dict(d)


def test_polygon_scale_of_a_rectangle():
    """A rectangle's radius over its inscribed ellipse is 1 / max(|cos|, |sin|) (independent truth)."""
    w, h = 0.8, 0.2
    pts = np.array([(w / 2, 0), (w / 2, h / 2), (0, h / 2), (-w / 2, h / 2), (-w / 2, 0), (-w / 2, -h / 2),
                    (0, -h / 2), (w / 2, -h / 2)])
    a, b, scale, error = polygon_scale(pts, 64)
    th = np.arange(64) * 2 * np.pi / 64
    assert (a, b) == (w / 2, h / 2)
    np.testing.assert_allclose(scale, 1 / np.maximum(np.abs(np.cos(th)), np.abs(np.sin(th))), rtol=1e-12)
    assert 0 < error < 0.05 * b  # the corners fall between the sampled angles
    # Clockwise gives the same field; more angles, a smaller error.
    np.testing.assert_allclose(polygon_scale(pts[::-1], 64)[2], scale, rtol=1e-12)
    assert polygon_scale(pts, 256)[3] < error


def test_polygon_scale_refuses_a_polygon_not_around_its_node():
    bow = np.array([(1, 0), (0, 1), (0.2, -0.1), (-1, 0), (0, -1)])
    with pytest.raises(ValueError, match="star-shaped"):
        polygon_scale(bow, 32)
    with pytest.raises(ValueError, match="star-shaped"):
        polygon_scale(np.array([(1, 1), (2, 1), (2, 2), (1, 2)]), 32)  # the node outside
    with pytest.raises(ValueError, match="at least 3"):
        polygon_scale(np.array([(1, 0), (0, 1)]), 32)


def test_polygon_sections_are_read(tmp_path):
    """A TexGen polygon section (a rectangle) read as a scale field: the inside test's measure is 1
    on the rectangle's sides at the sampled angles."""
    write_tg3(tmp_path / "p.tg3", _plain_model())
    text = (tmp_path / "p.tg3").read_text()
    rect = ('<Section type="CSectionPolygon" RetainPoints="1">' + "".join(
        f'<PolygonPoint value="{x!r}, {y!r}"/>' for x, y in
        [(0.3, 0.0), (0.3, 0.05), (-0.3, 0.05), (-0.3, -0.05), (0.3, -0.05)]) + "</Section>")
    text = text.replace('<Section type="CSectionEllipse" Width="0.7" Height="0.12"/>', rect, 2)
    (tmp_path / "r.tg3").write_text(text)
    model = read_texgen(str(tmp_path / "r.tg3"), n_theta=48)
    assert any("sections: sampled at 48 angles" in n for n in model.notes)
    warp = model.rve.yarn(0)
    a, b = (float(x) for x in warp.section.radii(0.3))
    assert (a, b) == (0.3, 0.05)
    # Points on the rectangle's sides at the field's angles are on the contour (measure 1).
    th = np.arange(48) * 2 * np.pi / 48
    r = 1 / np.maximum(np.abs(np.cos(th)), np.abs(np.sin(th)))
    np.testing.assert_allclose(section_measures(warp.section, 0.3, r * a * np.cos(th), r * b * np.sin(th)), 1.0,
                               atol=1e-12)


def test_export_reads_back_as_the_same_geometry(tmp_path):
    """export -> read_texgen: the spines pass through the exported nodes, the path TexGen builds
    between them stays within the reported deviation, and the volume fraction is kept."""
    rve = _deformed_plain()
    path = str(tmp_path / "plain.tg3")
    info = write_texgen(path, rve)
    assert info["n_yarns"] == 4 and info["path_deviation"] < 1e-5 * rve.min_radius()
    model = read_texgen(path)
    back = model.rve
    assert back.n_yarns == 4 and back.families() == rve.families()
    np.testing.assert_allclose(np.asarray(back.lo), np.asarray(rve.lo))
    vf, vf_back = float(yarn_volume_fraction(rve)), float(yarn_volume_fraction(back))
    # Polygons of n points inscribed in the contours: an area short by about (2 pi / n)^2 / 6.
    assert abs(vf_back - vf) < (2 * np.pi / info["section_points"]) ** 2 / 6 * vf
    # TexGen's path between the exported nodes (read back: the Bezier through them) stays within
    # the reported deviation of jaxweave's spine, by nearest points of a dense sampling of it.
    from scipy.spatial import cKDTree

    for k in range(4):
        dense = spine_points(rve.yarn(k).spine, np.arange(1_000_000) / 1_000_000)
        spacing = float(np.max(np.linalg.norm(np.diff(dense, axis=0), axis=1)))
        yk = back.yarn(k)
        got = spine_points(yk.spine, (np.arange(4000) + 0.5) / 4000)
        dist, _ = cKDTree(dense).query(got)
        assert dist.max() <= info["path_deviation_per_yarn"][k] + spacing


def test_export_texgen_cli(tmp_path, capsys):
    from jaxweave.cli import main

    write_rve_json(str(tmp_path / "rve.json"), jw.build_rve(jw.preset("plain")))
    (tmp_path / "geometry.json").write_text("{}")
    out = tmp_path / "m.tg3"
    assert main(["export-texgen", str(tmp_path / "geometry.json"), str(out), "--json", "--section-points", "32"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_yarns"] == 4 and info["section_points"] == 32 and out.exists()
    assert read_texgen(str(out)).rve.n_yarns == 4
    assert main(["export-texgen", str(tmp_path / "none"), str(tmp_path / "x.tg3")]) == 2
    assert main(["export-texgen", str(tmp_path), str(tmp_path / "x.vtu")]) == 2
    assert main(["export-texgen", str(tmp_path), str(tmp_path / "x.tg3"), "--section-points", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "no rve.json" in err[0] and ".tg3" in err[1] and err[2].startswith("jaxweave: error: --section-points")
    assert not (tmp_path / "x.tg3").exists()


def test_tg3_is_a_source_where_a_weave_is_not_enough(tmp_path, capsys):
    from jaxweave.cli import main

    path = write_tg3(tmp_path / "p.tg3", _plain_model())
    assert main(["show", path, "--dump"]) == 2
    assert main(["batch", path, "--n", "2", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "TexGen model is not a weave config" in err[0] and "batch samples a preset" in err[1]


@pytest.mark.slow
def test_show_geometry_and_render_take_a_tg3(tmp_path, capsys):
    from jaxweave.cli import main

    path = write_tg3(tmp_path / "p.tg3", _plain_model())
    assert main(["show", path, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["name"] == "test" and info["n_yarns"] == 4 and "coding" not in info
    assert main(["render", path, "--out", str(tmp_path / "r"), "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    assert set(files) == {"picture", "yarns_3d", "sections"}
    assert main(["geometry", path, "--out", str(tmp_path / "g"), "--json", "--no-png", "--no-surfaces"]) == 0
    geo = json.loads(capsys.readouterr().out)
    assert geo["path"] == "texgen" and geo["contact_free"]["max_penetration"] <= 1e-6
    free = read_rve_json(str(tmp_path / "g" / "rve.json"))
    assert abs(float(yarn_volume_fraction(free)) - geo["contact_free"]["yarn_volume_fraction"]) < 1e-12
    assert main(["export-texgen", str(tmp_path / "g" / "geometry.json"), str(tmp_path / "cf.tg3")]) == 0
    assert read_texgen(str(tmp_path / "cf.tg3")).rve.n_yarns == 4


def _one_warp(tmp_path, section_xml, angle="0", n_theta=72):
    """The plain model's first warp with ``section_xml`` as its constant section, its nodes at ``angle``."""
    write_tg3(tmp_path / "p.tg3", _plain_model()[:1])
    text = (tmp_path / "p.tg3").read_text().replace('<Section type="CSectionEllipse" Width="0.7" Height="0.12"/>',
                                                    section_xml)
    text = text.replace('Angle="0"', f'Angle="{angle}"')
    (tmp_path / "s.tg3").write_text(text)
    return read_texgen(str(tmp_path / "s.tg3"), n_theta=n_theta)


def _measure_on(warp, u, pts):
    return section_measures(warp.section, u, pts[:, 0], pts[:, 1])


def test_lenticular_rectangle_rotated_and_scaled_sections(tmp_path):
    """TexGen's lenticular (two circular arcs), rectangle, rotated and scaled sections: points of the
    contour computed here from the geometry (independent of TexGen's parametrisation) measure 1."""
    w, h, d = 0.7, 0.12, 0.02
    # Lenticular: the upper arc, of height h - 2d above its chord, has its apex at h / 2.
    m = _one_warp(tmp_path, f'<Section type="CSectionLenticular" Width="{w}" Height="{h}" Distortion="{d}"/>')
    warp = m.rve.yarn(0)
    hu = h - 2 * d
    r = (w * w + hu * hu) / (4 * hu)
    x = np.linspace(-0.45 * w, 0.45 * w, 21)
    top = np.stack([x, np.sqrt(r * r - x * x) - (r - h / 2)], axis=1)  # the upper arc, its apex at h / 2
    assert np.max(np.abs(_measure_on(warp, 0.3, top) - 1)) < 1e-3
    assert any("largest distance to their contours" in n for n in m.notes)
    # A rectangle, turned by 90 degrees and scaled: width h * 2, height w / 2 at the end.
    rect = f'<Section type="CSectionRectangle" Width="{w}" Height="{h}"/>'
    turned = f'<Section type="CSectionScaled" Scale="2, 0.5"><Section type="CSectionRotated" Angle="{np.pi / 2!r}">' \
             f'{rect}</Section></Section>'
    warp = _one_warp(tmp_path, turned).rve.yarn(0)
    a, b = (float(v) for v in warp.section.radii(0.3))
    np.testing.assert_allclose([a, b], [h, w / 4], rtol=1e-12)
    th = np.arange(-9, 10) * 2 * np.pi / 72  # the field's angles within 45 degrees of x: the right side
    side = np.stack([np.full(th.shape, a), b * np.tan(th)], axis=1)
    assert np.max(np.abs(_measure_on(warp, 0.3, side) - 1)) < 1e-12


def test_hybrid_sections_are_their_pieces(tmp_path):
    """A CSectionHybrid of two half ellipses (the upper of height h1, the lower h2, divisions 0 and
    0.5): points of each half ellipse, from the geometry, measure 1, and the section's area is the
    two halves' (pi w (h1 + h2) / 8)."""
    w, h1, h2 = 0.7, 0.16, 0.08
    xml = (f'<Section type="CSectionHybrid"><Division Value="0"/><Division Value="0.5"/>'
           f'<Section type="CSectionEllipse" Width="{w}" Height="{h1}"/>'
           f'<Section type="CSectionEllipse" Width="{w}" Height="{h2}"/></Section>')
    m = _one_warp(tmp_path, xml, n_theta=288)  # the lower half, flatter than the half-extents' ellipse, is sampled
    warp = m.rve.yarn(0)
    phi = np.linspace(0.05, np.pi - 0.05, 15)
    upper = np.stack([w / 2 * np.cos(phi), h1 / 2 * np.sin(phi)], axis=1)
    lower = np.stack([w / 2 * np.cos(phi), -h2 / 2 * np.sin(phi)], axis=1)
    assert np.max(np.abs(_measure_on(warp, 0.3, np.concatenate([upper, lower])) - 1)) < 2e-4  # 9.7e-5
    assert any("largest distance to their contours" in n for n in m.notes)
    area = float(warp.section.area(0.3))
    np.testing.assert_allclose(area, np.pi * w * (h1 + h2) / 8, rtol=1e-4)  # 7.8e-6
    for bad, message in [
        ('<Section type="CSectionHybrid"/>', "needs one Section per Division"),
        ('<Section type="CSectionHybrid"><Division Value="0"/><Section type="CSectionRectangle" Width="0.7" '
         'Height="0.1"/></Section>', "a CSectionRectangle inside a CSectionHybrid is not supported"),
    ]:
        with pytest.raises(ValueError, match=message):
            _one_warp(tmp_path, bad)


def test_master_node_angle_scales_the_width(tmp_path):
    """A node Angle turns TexGen's section plane about Up: on a straight warp the normal cut is the
    ellipse of width w cos(Angle) (a sheared elliptic cylinder's normal section)."""
    m = _one_warp(tmp_path, '<Section type="CSectionEllipse" Width="0.7" Height="0.12"/>', angle="0.5")
    a, b = (float(v) for v in m.rve.yarn(0).section.radii(0.2))
    np.testing.assert_allclose([a, b], [0.35 * np.cos(0.5), 0.06], rtol=1e-12)
    assert any("Angle" in n for n in m.notes)
    with pytest.raises(ValueError, match=r"MasterNode\[0\].Angle"):
        _one_warp(tmp_path, '<Section type="CSectionEllipse" Width="0.7" Height="0.12"/>', angle="1.5")


def test_mid_node_sections_are_stations(tmp_path):
    """TexGen's mid-node sections (what its Refine writes) sit at their segment parameter t:
    at u = u_i + t (u_i+1 - u_i) the radii are the mid section's, linear on either side."""
    write_tg3(tmp_path / "p.tg3", _plain_model())
    text = (tmp_path / "p.tg3").read_text()
    mid = '<MidNodeSection nodeindex="1" t="0.25"><Section type="CSectionEllipse" Width="0.5" Height="0.1"/>' \
          '</MidNodeSection></NodeSection>'
    first = text.index('<NodeSection nodeindex="1">')
    end = text.index("</NodeSection>", first)
    (tmp_path / "m.tg3").write_text(text[:end] + mid + text[end + len("</NodeSection>"):])
    weft = read_texgen(str(tmp_path / "m.tg3")).rve.yarn(2)
    k = np.asarray(weft.spine.knots)
    u = k[1] + 0.25 * (k[2] - k[1])
    np.testing.assert_allclose([float(x) for x in weft.section.radii(u)], [0.25, 0.05], rtol=1e-12)
    np.testing.assert_allclose([float(x) for x in weft.section.radii((k[1] + u) / 2)], [0.275, 0.06], rtol=1e-12)
    bad = text[:end] + mid.replace('t="0.25"', 't="1.5"') + text[end + len("</NodeSection>"):]
    (tmp_path / "b.tg3").write_text(bad)
    with pytest.raises(ValueError, match=r"NodeSection\[1\].MidNodeSection\[0\].t: must increase"):
        read_texgen(str(tmp_path / "b.tg3"))


def test_export_drops_the_nodes_where_the_section_does_not_change():
    """A deformation field constant along a straight warp needs no master node of its own: the
    warp keeps its knot and the 1/min_nodes fill; a varying one keeps its stations."""
    varying = _deformed_plain()
    groups = []
    for g in varying.groups:
        sec = g.yarns.section
        flat = jnp.broadcast_to(sec.scale[:, :1], sec.scale.shape)  # every station the first's row
        yarns = jw.Yarn(g.yarns.spine, jw.EllipseSection(sec.stations, sec.a, sec.b, sec.scale_stations, flat))
        groups.append(jw.rve.YarnGroup(yarns, g.packing, g.index, g.family, g.transverse_axis))
    constant = varying.with_groups(groups)
    _, info = texgen_document(constant, n_theta=16)
    _, info_varying = texgen_document(varying, n_theta=16)
    warps = [k for k in range(4) if constant.yarn(k).spine.n_segments == 1]
    assert warps and all(info["master_nodes"][k] == 33 for k in warps)
    assert all(info_varying["master_nodes"][k] > 33 for k in warps)
