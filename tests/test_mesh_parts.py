"""The mesh stage's NumPy parts on meshes built here (no mesher needed): quality, validity checks,
periodic constraints on non-matching faces, the Abaqus writer and reader, fibre frames."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.io import read_inp, write_inp, write_mesh_dir
from jaxweave.mesh import MeshError, TetMesh, check_mesh, tet_quality, tet_volumes
from jaxweave.mesh.material import angle_ranges, fibre_frames
from jaxweave.mesh.periodic import node_partners, periodic_constraints

from .helpers import box_mesh


def test_quality_of_regular_and_flat_tets():
    reg = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    assert tet_quality(reg, np.array([[0, 1, 2, 3]]))[0] == pytest.approx(1.0, abs=1e-12)
    flat = reg.copy()
    flat[3] = (flat[0] + flat[1] + flat[2]) / 3
    assert tet_quality(flat, np.array([[0, 1, 2, 3]]))[0] == pytest.approx(0.0, abs=1e-12)


def test_check_mesh_accepts_a_box_mesh_and_rejects_broken_ones():
    m = box_mesh(jitter=0.3)
    info = check_mesh(m)
    assert info["volume_error"] < 1e-12
    inverted = TetMesh(m.points, m.tets.copy(), m.region, m.lo, m.hi)
    inverted.tets[0] = inverted.tets[0][[0, 1, 3, 2]]
    with pytest.raises(MeshError, match="inverted"):
        check_mesh(inverted)
    holed = TetMesh(m.points, m.tets[1:], m.region[1:], m.lo, m.hi)
    with pytest.raises(MeshError, match="off the box planes|volumes sum"):
        check_mesh(holed)
    off = m.points.copy()
    off[np.argmax(off[:, 0]), 0] += 1e-3
    with pytest.raises(MeshError, match="off the box planes"):
        check_mesh(TetMesh(off, m.tets, m.region, m.lo, m.hi))


def test_surface_feet_are_the_nearest_contour_points(rves):
    from jaxweave.mesh.sample import surface_feet

    _, rve = rves["plain"]
    warp = rve.groups[0]
    k = warp.index[0]
    y = rve.yarn(k)
    a, b = float(y.section.a[0]), float(y.section.b[0])
    centre = np.asarray(y.spine.points[0])
    rng = np.random.default_rng(3)
    th = rng.uniform(0, 2 * np.pi, 200)
    r = rng.uniform(0.6, 1.4, 200)
    # Straight warp along x1: its sections are the ellipse (a along x2, b along x3); one period away
    # in x2 the nearest image is used.
    pts = np.stack([rng.uniform(0, 1, 200), centre[1] + r * a * np.cos(th), centre[2] + r * b * np.sin(th)], axis=1)
    pts[::2, 1] += float(rve.lengths[1])
    feet, dist = surface_feet(rve, pts, np.full(200, k))
    d = feet - pts
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-12)
    fy = feet[:, 1] - centre[1] - np.where(np.arange(200) % 2 == 0, float(rve.lengths[1]), 0.0)
    fz = feet[:, 2] - centre[2]
    np.testing.assert_allclose((fy / a) ** 2 + (fz / b) ** 2, 1.0, atol=1e-10)  # on the ellipse
    normal = np.stack([fy / a**2, fz / b**2], axis=1)
    cross = d[:, 1] * normal[:, 1] - d[:, 2] * normal[:, 0]
    assert np.abs(cross).max() < 1e-9 * np.abs(normal).max(), "p - foot along the ellipse normal"
    np.testing.assert_array_equal(np.sign(dist), np.sign(r - 1))


def test_safe_moves_never_take_a_tet_below_the_floor():
    from jaxweave.mesh.volume.fit import safe_move, signed_quality

    m = box_mesh(n=(6, 5, 4), jitter=0.3)
    rng = np.random.default_rng(1)
    inner = np.flatnonzero(np.all((m.points > m.lo + 1e-9) & (m.points < m.hi - 1e-9), axis=1))
    step = rng.normal(scale=0.1, size=(len(inner), 3))  # a third of the cell size: some would invert
    before = signed_quality(m.points, m.tets)
    moved, scale = safe_move(m.points, m.tets, inner, step, threshold=0.2, rounds=4)
    after = signed_quality(moved, m.tets)
    assert np.all(after >= np.minimum(0.2, before))
    assert set(np.unique(scale)) <= {0.0, 1.0, 0.5, 0.25, 0.125, 0.0625}
    assert 0 < np.sum(scale == 1.0) < len(inner), "some moves made whole, some cut back"
    np.testing.assert_array_equal(moved[inner], m.points[inner] + scale[:, None] * step)


def test_improve_boundary_lengthens_a_short_edge_along_a_box_edge():
    """Snapping can land two vertices near a box edge on it, a short edge apart (CI's orthogonal
    preset: 0.002 against 0.06, q 0.056); the repair slides them along the box edge."""
    from jaxweave.mesh.volume.fit import REPAIR_QUALITY, improve_boundary, signed_quality

    m = box_mesh(n=(4, 4, 4), lo=(0, 0, 0), hi=(1, 1, 1))
    pts = m.points.copy()
    v = np.flatnonzero(np.all(pts == [1.0, 1.0, 0.5], axis=1))[0]
    pts[v, 2] = 0.745  # 0.005 below its neighbour on the box edge
    assert signed_quality(pts, m.tets).min() < 0.05
    on_plane = (pts == m.lo) | (pts == m.hi)
    fixed = on_plane.sum(axis=1) == 3
    moved, n = improve_boundary(pts.copy(), m.tets, m.lo, m.hi, max_move=0.25, threshold=REPAIR_QUALITY)
    q = signed_quality(moved, m.tets)
    assert q.min() >= 0.2, q.min()
    assert n > 0 and moved[v, 2] < 0.745
    assert np.all(moved[on_plane] == pts[on_plane]), "box-plane vertices stay on their planes"
    assert np.all(moved[fixed] == pts[fixed]), "corners stay"
    assert np.abs(moved - pts).max() <= 0.25 + 1e-12


def test_tets_flattened_onto_a_box_edge_are_collapsed_away():
    """The plain preset's fTetWild mesh at the defaults once came out of snapping (CI, after a
    change of 1e-14 in the geometry) with two tets each holding three vertices on the box edge
    x1 = lo, x2 = hi: collinear, flat whatever improve_boundary moves, which raised. Merging the
    middle vertex into its neighbour on the edge removes both; the mesh is then valid."""
    from jaxweave.mesh.volume.fit import REPAIR_QUALITY, collapse_on_box_edges, improve_boundary

    d = np.load(os.path.join(os.path.dirname(__file__), "data", "snap_edge_sliver.npz"))
    pts, tets, lo, hi = d["points"], d["tets"].astype(np.int64), d["lo"], d["hi"]
    assert np.sum(tet_volumes(pts, tets) <= 0) == 2
    with pytest.raises(MeshError, match="inverted 2 tets"):
        improve_boundary(pts.copy(), tets, lo, hi, max_move=0.03, threshold=REPAIR_QUALITY)
    kept, n = collapse_on_box_edges(pts, tets, lo, hi)
    assert n == 1 and len(kept) == len(tets) - 2
    moved, _ = improve_boundary(pts.copy(), kept, lo, hi, max_move=0.03, threshold=REPAIR_QUALITY)
    used, kept = np.unique(kept, return_inverse=True)
    kept = kept.reshape(-1, 4)
    m = TetMesh(moved[used], kept, np.zeros(len(kept), dtype=np.int32), lo, hi)
    check_mesh(m)  # positive, faces in one or two tets, boundary on the planes, volumes sum to the box
    assert tet_quality(m.points, m.tets).min() >= 0.2


def test_conserve_volume_reaches_the_target_volume():
    from jaxweave.mesh.volume.fit import conserve_volume, signed_quality

    m = box_mesh(n=(8, 8, 8), lo=(0, 0, 0), hi=(1, 1, 1))
    c = m.centroids()
    # Two "yarns": blocks of tets in the resin, one touching the x1 = 0 box plane.
    region = np.zeros(len(m.tets), dtype=np.int32)
    region[np.all((c > [0.25, 0.25, 0.25]) & (c < [0.75, 0.5, 0.75]), axis=1)] = 1
    region[np.all((c > [0.0, 0.625, 0.25]) & (c < [0.5, 0.875, 0.5]), axis=1)] = 2
    vol = np.bincount(region, weights=m.volumes())
    target = np.array([0.0, 1.04 * vol[1], 0.97 * vol[2]])
    moved, info = conserve_volume(m.points, m.tets, region, m.lo, m.hi, target)
    got = np.bincount(region, weights=tet_volumes(moved, m.tets))
    np.testing.assert_allclose(got[1:], target[1:], rtol=1e-9)
    assert got.sum() == pytest.approx(1.0, abs=1e-12), "the box keeps its volume"
    assert np.all(signed_quality(moved, m.tets) >= np.minimum(0.2, signed_quality(m.points, m.tets)))
    on_plane = (m.points == m.lo) | (m.points == m.hi)
    assert np.all(moved[on_plane] == m.points[on_plane]), "box-plane vertices stay on their planes"
    assert info["volume_offset_max"] > 0
    assert np.any(moved[on_plane.any(axis=1)] != m.points[on_plane.any(axis=1)]), "some slid within their plane"
    # keep_planes (the periodic route): a vertex on a box plane does not move at all
    kept, _ = conserve_volume(m.points, m.tets, region, m.lo, m.hi, target, keep_planes=True)
    np.testing.assert_allclose(np.bincount(region, weights=tet_volumes(kept, m.tets))[1:], target[1:], rtol=1e-9)
    np.testing.assert_array_equal(kept[on_plane.any(axis=1)], m.points[on_plane.any(axis=1)])


def test_interface_normals_are_the_derivative_of_each_yarns_volume():
    from jaxweave.mesh.volume.fit import _interface_normals, _yarn_resin_faces, interface_vertices

    m = box_mesh(n=(6, 6, 6), lo=(0, 0, 0), hi=(1, 1, 1), jitter=0.2)
    c = m.centroids()
    region = np.zeros(len(m.tets), dtype=np.int32)
    region[np.all((c > 0.2) & (c < [0.8, 0.5, 0.8]), axis=1)] = 1
    region[np.all((c > [0.2, 0.5, 0.2]) & (c < 0.8), axis=1)] = 2  # touches yarn 1 at x2 = 0.5
    faces, side = _yarn_resin_faces(m.tets, region)
    assert set(np.unique(side)) == {1, 2}
    normal = _interface_normals(m.points, faces)
    cand, yarn, _ = interface_vertices(m.points, m.tets, region, m.lo, m.hi)
    assert len(cand) > 20
    h = 1e-6
    for v, k in zip(cand, yarn):
        fd = np.zeros(3)
        for d in range(3):
            vols = []
            for sign in (1, -1):
                p = m.points.copy()
                p[v, d] += sign * h
                vols.append(tet_volumes(p, m.tets)[region == k].sum())
            fd[d] = (vols[0] - vols[1]) / (2 * h)
        np.testing.assert_allclose(normal[v], fd, atol=1e-9)


def test_node_partners_count_the_matching_face_nodes():
    n = (4, 3, 2)
    assert node_partners(box_mesh(n)) == {"x1": [12, 12], "x2": [15, 15]}  # (n2+1)(n3+1), (n1+1)(n3+1)
    # jitter moves the nodes inside the high faces (off their edges): only the edge nodes match,
    # 2 (n2 + n3) of the x1 face and 2 (n1 + n3) of the x2 face
    assert node_partners(box_mesh(n, jitter=0.3)) == {"x1": [10, 12], "x2": [12, 15]}


@pytest.mark.parametrize("jitter", [0.0, 0.35])
def test_periodic_equations_hold_for_affine_fields(jitter):
    m = box_mesh(jitter=jitter, seed=3)
    pc = periodic_constraints(m)
    on_hi = np.isclose(m.points[:, 0], m.hi[0]) | np.isclose(m.points[:, 1], m.hi[1])
    assert set(pc.slave.tolist()) == set(np.where(on_hi)[0].tolist())
    assert not set(pc.slave.tolist()) & set(pc.master[pc.master >= 0].tolist()), "a slave is used as a master"
    np.testing.assert_allclose(pc.weight.sum(axis=1), 1.0, atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(3):
        a, c = rng.normal(size=(3, 3)), rng.normal(size=3)
        u = m.points @ a.T + c
        ref = np.stack([a @ (np.eye(3)[k] * (m.hi - m.lo)[k]) for k in range(3)])
        assert np.abs(pc.residual(u, ref)).max() < 1e-10
    if jitter:  # non-matching faces: interpolation, not node-to-node
        assert (pc.master >= 0).sum(axis=1).max() > 1
        u = np.sin(m.points[:, 1:2] * 3.0) * np.ones((1, 3))  # not affine: equations are violated
        assert np.abs(pc.residual(u, np.zeros((3, 3)))).max() > 1e-3


def _with_frames(m: TetMesh, n_yarns=2):
    rng = np.random.default_rng(0)
    region = rng.integers(0, n_yarns + 1, m.n_tets).astype(np.int32)
    frame = np.zeros((m.n_tets, 3, 3))
    t = rng.normal(size=(m.n_tets, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    e = np.cross(t, [0.3, 0.4, 0.5])
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    frame[:, 0], frame[:, 1], frame[:, 2] = t, e, np.cross(t, e)
    frame[region == 0] = 0
    family = np.where(region == 0, 0, region).astype(np.int32)
    material = np.where(region == 0, 0, 1 + rng.integers(0, 3, m.n_tets)).astype(np.int32)
    return TetMesh(m.points, m.tets, region, m.lo, m.hi, family, frame, material)


def test_abaqus_file_round_trip(tmp_path):
    m = _with_frames(box_mesh(jitter=0.3))
    pc = periodic_constraints(m)
    path = tmp_path / "rve.inp"
    write_inp(str(path), m, 2, pc)
    inp = read_inp(str(path))
    assert len(inp["nodes"]) == m.n_points + 2  # + the two reference nodes
    assert len(inp["elements"]) == m.n_tets
    np.testing.assert_array_equal(np.array([inp["elements"][i + 1] for i in range(m.n_tets)]) - 1, m.tets)
    for k in (1, 2):
        assert sorted(inp["elsets"][f"YARN_{k}"]) == (np.where(m.region == k)[0] + 1).tolist()
    assert sorted(inp["elsets"]["RESIN"]) == (np.where(m.region == 0)[0] + 1).tolist()
    # Every yarn tet is in one FIBRE_j set whose section's orientation has its axis 1 within the
    # tolerance (1 degree) of the tet's fibre direction; the resin in none.
    axis_of = {}
    for sec in inp["sections"]:
        if sec["orientation"] is not None:
            a = np.array(inp["orientations"][sec["orientation"]][:3])
            for e in inp["elsets"][sec["elset"]]:
                assert e not in axis_of
                axis_of[e] = a / np.linalg.norm(a)
    yarn = np.where(m.region > 0)[0]
    assert sorted(axis_of) == (yarn + 1).tolist()
    cos = np.abs(np.einsum("ij,ij->i", np.array([axis_of[e + 1] for e in yarn]), m.frame[yarn, 0]))
    assert np.degrees(np.arccos(np.clip(cos, 0, 1))).max() < 1.0 / np.sqrt(2) + 1e-9
    # Every equation, read back, holds for an affine field with the reference nodes at U_a.
    assert len(inp["equations"]) == 3 * len(pc.slave)
    a = np.array([[0.1, -0.2, 0.3], [0.05, 0.2, -0.1], [0.0, 0.15, 0.25]])
    u = {i + 1: a @ p for i, p in enumerate(m.points)}
    rp = {
        m.n_points + 1: a @ np.array([m.hi[0] - m.lo[0], 0, 0]),
        m.n_points + 2: a @ np.array([0, m.hi[1] - m.lo[1], 0]),
    }
    u.update(rp)
    worst = max(abs(sum(w * u[n][dof - 1] for n, dof, w in eq)) for eq in inp["equations"])
    assert worst < 1e-10


def test_mesh_dir_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    import jaxweave.io as jio

    m = _with_frames(box_mesh())
    out = tmp_path / "mesh"
    files = write_mesh_dir(str(out), m, m.quality(), {"n_tets": m.n_tets}, 2)
    assert sorted(os.listdir(out)) == ["report.json", "rve.inp", "rve.msh", "rve.vtu"]
    assert json.loads((out / "report.json").read_text())["n_tets"] == m.n_tets
    import meshio

    back = meshio.read(files["vtu"])
    np.testing.assert_array_equal(back.cells_dict["tetra"], m.tets)
    np.testing.assert_allclose(back.cell_data["fibre_direction"][0], m.frame[:, 0])
    np.testing.assert_array_equal(back.cell_data["region"][0], m.region)
    msh = meshio.read(files["msh"])
    np.testing.assert_array_equal(msh.cell_data["gmsh:physical"][0], m.region + 1)
    # Only the formats asked for (output.formats / --formats), the report always.
    files = write_mesh_dir(str(tmp_path / "inp_only"), m, m.quality(), {}, 2, formats=("inp",))
    assert sorted(files) == ["inp", "report"]
    assert sorted(os.listdir(tmp_path / "inp_only")) == ["report.json", "rve.inp"]
    with pytest.raises(ValueError, match="formats: expected some of vtu, msh, inp"):
        write_mesh_dir(str(tmp_path / "bad"), m, m.quality(), {}, 2, formats=("stl",))

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(jio, "write_inp", broken)
    out2 = tmp_path / "mesh2"
    with pytest.raises(OSError):
        write_mesh_dir(str(out2), m, m.quality(), {}, 2)
    assert not out2.exists()
    # A failed rewrite of a finished folder leaves it as it was, and no staging folder behind.
    before = {name: (out / name).read_bytes() for name in os.listdir(out)}
    with pytest.raises(OSError):
        write_mesh_dir(str(out), m, m.quality(), {"n_tets": -1}, 2)
    assert {name: (out / name).read_bytes() for name in os.listdir(out)} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inp_only", "mesh"]


@pytest.mark.slow  # 17 s; the default profile's coarse mesh checks unit, zero-in-resin and warp axes
def test_fibre_frames_follow_the_spines(rves):
    _, rve = rves["layer-to-layer"]
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    pts = lo + (hi - lo) * rng.uniform(size=(4000, 3))
    region = np.asarray(rve.region(jnp.asarray(pts)))
    family, frame, material = fibre_frames(rve, pts, region, n_bins=5)
    yarn = region > 0
    assert yarn.sum() > 500 and (~yarn).sum() > 500
    np.testing.assert_allclose(np.linalg.norm(frame[yarn], axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        np.einsum("mij,mkj->mik", frame[yarn], frame[yarn]), np.broadcast_to(np.eye(3), (yarn.sum(), 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(frame[yarn]), 1.0, atol=1e-12)
    assert np.all(frame[~yarn] == 0) and np.all(material[~yarn] == 0) and np.all(family[~yarn] == 0)
    warp = family == 1
    assert warp.sum() > 100
    np.testing.assert_allclose(frame[warp, 0], np.broadcast_to([1.0, 0, 0], (warp.sum(), 3)), atol=1e-6)
    assert set(np.unique(material[yarn])) <= set(range(1, 6))
    # Independent check of the tangent: the spine derivative at a brute-force nearest spine sample.
    dtheta = angle_ranges(rve)
    weft = np.where(family == 2)[0][:50]
    for i in weft:
        y = rve.yarn(int(region[i]) - 1)
        u = np.linspace(0, 1, 20001)
        import jax

        m = np.asarray(jax.vmap(y.spine.evaluate)(jnp.asarray(u)))
        q = pts[i].copy()
        q[0] -= (hi[0] - lo[0]) * np.round((q[0] - m[0, 0]) / (hi[0] - lo[0]))
        j = np.argmin(np.linalg.norm(m - q, axis=1))
        d = np.asarray(y.spine.derivative(jnp.asarray(u[j])))
        d = d / np.linalg.norm(d) * np.sign(d[1])
        assert np.linalg.norm(frame[i, 0] - d) < 2e-3
        theta = np.arccos(min(1.0, abs(frame[i, 0, 1])))
        k = int(region[i]) - 1
        expected = min(5, int(theta / dtheta[k] * 5) + 1) if dtheta[k] > 0 else 1
        assert material[i] == expected


def test_fibre_frames_in_chunks_equal_one_call(rves, monkeypatch):
    """A mesh bigger than FRAME_CHUNK centroids has its fibre frames computed in chunks (bounded
    memory): the same families, frames and material bins as in one call."""
    import jaxweave.mesh.material as material_module

    _, rve = rves["plain"]
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    pts = lo + (hi - lo) * rng.uniform(size=(1500, 3))
    region = np.asarray(rve.region(jnp.asarray(pts)))
    whole = fibre_frames(rve, pts, region, n_bins=4)
    monkeypatch.setattr(material_module, "FRAME_CHUNK", 256)  # 4 yarns x 64 columns per call
    chunked = fibre_frames(rve, pts, region, n_bins=4)
    assert (region > 0).sum() > 300
    np.testing.assert_array_equal(chunked[0], whole[0])
    np.testing.assert_allclose(chunked[1], whole[1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(chunked[2], whole[2])


def test_mesh_stage_not_imported_by_the_core():
    import subprocess
    import sys

    code = "import jaxweave, sys; print(any(m in sys.modules for m in ('pytetwild', 'meshio', 'jaxweave.mesh')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bad_mesh_options(rves):
    from jaxweave.mesh import tetrahedralize_box
    from jaxweave.mesh.volume import TetWild

    _, rve = rves["plain"]
    with pytest.raises(ValueError, match="size"):
        tetrahedralize_box(rve, size=-1.0)
    with pytest.raises(ValueError, match="envelope"):
        tetrahedralize_box(rve, mesher=TetWild(envelope=10.0))
    with pytest.raises(ValueError, match="x3_margin"):
        tetrahedralize_box(rve, mesher=TetWild(x3_margin=0.0))
    with pytest.raises(ValueError, match="opt_iter"):
        TetWild(opt_iter=-1)
    with pytest.raises(ValueError, match="fit"):
        TetWild(fit="exact")
    assert jw.preset_names()  # the presets are importable alongside


def test_mesh_picture(tmp_path):
    import matplotlib.image as mpimg

    from jaxweave.plot import render_mesh, tet_section

    m = _with_frames(box_mesh(jitter=0.3))
    idx, polys = tet_section(m.points, m.tets, 1, 0.75)
    # The cut polygons tile the section: their areas sum to the box's x1-x3 section.
    q = polys[:, :, [0, 2]]
    area = 0.5 * np.abs(np.sum(q[:, :, 0] * np.roll(q[:, :, 1], -1, 1) - np.roll(q[:, :, 0], -1, 1) * q[:, :, 1], 1))
    assert area.sum() == pytest.approx(2.0 * 1.0, rel=1e-12)
    path = render_mesh(m, m.quality(), str(tmp_path / "mesh.png"))
    img = mpimg.imread(path)
    assert img.shape[:2] == (528, 1760)
    assert img[..., :3].std() > 0.05  # not blank


def test_mesher_input_is_deterministic_and_covers_the_box(rves):
    """fTetWild itself is not deterministic (see docs/mesh.md); what jaxweave feeds it is."""
    from jaxweave.mesh.volume.tetwild import yarn_soup

    _, rve = rves["plain"]
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    a = yarn_soup(rve, lo, hi, 0.1, 32, 16)
    b = yarn_soup(rve, lo, hi, 0.1, 32, 16)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    points, tri, yarn = a
    assert set(np.unique(yarn)) == set(range(rve.n_yarns))
    # The tubes reach past the box in x1 and x2 (periodic continuation), within the margin.
    used = points[np.unique(tri)]
    assert np.all(used[:, :2].min(axis=0) < lo[:2]) and np.all(used[:, :2].max(axis=0) > hi[:2])


def test_atomic_files_get_the_usual_permissions(tmp_path):
    """Files written through a temporary name get 0666 less the umask, as with a plain open
    (not the 0600 of a temporary file): a picture or mesh others can read."""
    from jaxweave.export import atomic_path

    old = os.umask(0o022)
    try:
        with atomic_path(str(tmp_path / "a.txt")) as tmp, open(tmp, "w") as fh:
            fh.write("x")
    finally:
        os.umask(old)
    assert (os.stat(tmp_path / "a.txt").st_mode & 0o777) == 0o644


def test_mesh_weave_ties_the_contact_gaps_to_the_envelope(monkeypatch):
    """For fTetWild the contact-free geometry is made with gaps of MESH_OFFSET x the envelope
    (fTetWild did not finish layer-to-layer-32 with gaps 20 times thinner than its envelope);
    an offset given, or the gmsh route, is left alone. Stopped right at the inflate call."""
    import jaxweave.pipeline
    from jaxweave.mesh.volume import DEFAULT_ENVELOPE, MESH_OFFSET, TetWild
    from jaxweave.pipeline import mesh_weave

    seen = []

    def stop(rve, offset=None, master=None):
        seen.append(offset)
        raise RuntimeError("stopped at the inflate")

    monkeypatch.setattr(jaxweave.pipeline, "inflate_until_contact", stop)
    w = jw.preset("plain")
    r = jw.build_rve(w).min_radius()
    for kwargs in ({"mesher": "tetwild"}, {"mesher": TetWild(envelope=0.01)}, {"mesher": "tetwild", "offset": 0.002},
                   {"mesher": "gmsh"}, {}):
        with pytest.raises(RuntimeError, match="stopped at the inflate"):
            mesh_weave(w, **kwargs)
    assert seen[0] == pytest.approx(MESH_OFFSET * DEFAULT_ENVELOPE * r, rel=1e-12)
    # the default (auto) starts with the gmsh route: its own default gap
    assert seen[1:] == [pytest.approx(MESH_OFFSET * 0.01, rel=1e-12), 0.002, None, None]
    with pytest.raises(ValueError, match=r"envelope: must be in \(0, smallest section radius"):
        mesh_weave(w, mesher=TetWild(envelope=-1.0))
    assert len(seen) == 5  # refused before the inflate


@pytest.mark.parametrize("refusal", ["missing", "surface", "gmsh", "limit"])
def test_the_default_route_falls_back_to_ftetwild_where_gmsh_refuses(monkeypatch, refusal):
    """mesher=None (Auto): the periodic route first; where it refuses (gmsh not installed, a
    SurfaceError of the surface stage, a MeshError of gmsh) the robust route runs on the tubes
    (its contact gap then fTetWild's: the offset left to it, checked above) and the report's
    route says why; a run stopped at its time or memory limit is not a refusal and is raised.
    The one-route chain is stubbed: this checks the choice, the routes are tested on their own."""
    import jaxweave.pipeline as pipeline
    from jaxweave.mesh.surface import SurfaceError
    from jaxweave.mesh.volume import Gmsh, MeshError, MeshLimitError, TetWild

    calls = []
    errors = {"surface": SurfaceError("surfaces: the face x1 could not be triangulated"),
              "gmsh": MeshError("gmsh: failed with exit 1: HXT 3D mesh failed [region 0: the resin]"),
              "limit": MeshLimitError("gmsh: ran past its time limit of 1 s")}

    def one_route(weave, mesher, surfaces, offset, **chain):
        calls.append((type(mesher).__name__, surfaces, offset))
        if isinstance(mesher, Gmsh):
            raise errors[refusal]
        assert isinstance(mesher, TetWild)
        return pipeline.MeshResult(None, None, None, {"mesher": {"mesher": "tetwild", "deterministic": False}}, None)

    monkeypatch.setattr(pipeline, "_mesh_weave", one_route)
    if refusal == "missing":
        monkeypatch.setattr(pipeline, "gmsh_missing", lambda: "gmsh is not installed")
    w = jw.preset("plain")
    if refusal == "limit":
        with pytest.raises(MeshLimitError, match="time limit"):
            pipeline.mesh_weave(w, surfaces={"ns": 2})
        assert calls == [("Gmsh", {"ns": 2}, None)]
        return
    route = pipeline.mesh_weave(w, surfaces={"ns": 2}).report["route"]
    assert route["mesher"] == "auto" and route["used"] == "tetwild" and route["reproducible"] is False
    assert {"missing": "gmsh is not installed", "surface": "SurfaceError: surfaces: the face x1",
            "gmsh": "MeshError: gmsh: failed with exit 1: HXT"}[refusal] in route["fallback"]
    first = [] if refusal == "missing" else [("Gmsh", {"ns": 2}, None)]
    assert calls == first + [("TetWild", None, None)]


def test_row_reductions_and_leaf_origins_equal_numpys():
    """The surface stage's column-by-column row reductions and the quadtree's bit-mask leaf
    origins give exactly NumPy's ``any``/``all`` and ``i - i % s``."""
    from jaxweave._numerics import rows_all, rows_any
    from jaxweave.mesh.quadtree import Forest

    rng = np.random.default_rng(3)
    for shape in ((0, 3), (1, 3), (1000, 3), (500, 2)):
        mask = rng.random(shape) < 0.6
        assert np.array_equal(rows_any(mask), mask.any(axis=1))
        assert np.array_equal(rows_all(mask), mask.all(axis=1))
    forest = Forest(6, 4, 3, np.zeros((48, 32), dtype=np.int8))
    for _ in range(3):  # split random leaves, then balance: a forest of mixed levels
        leaves = forest.leaves()
        forest = forest.split(leaves, rng.random(len(leaves.level)) < 0.3)
    forest = forest.balance()
    size = 2 ** (forest.max_level - forest.level.astype(np.int64))
    i, j = np.arange(forest.shape[0])[:, None], np.arange(forest.shape[1])[None, :]
    oi, oj = forest.origins()
    assert len(np.unique(forest.level)) > 1
    assert np.array_equal(oi, i - i % size) and np.array_equal(oj, j - j % size)


def test_quality_summary_names_the_poorest_tets():
    from jaxweave.mesh.volume.tetmesh import quality_summary

    # A regular-ish tet, a flat one (q 0) in yarn 2 and a thin one (q < 0.2) in the resin.
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                       [5, 5, 5], [6, 5, 5], [5, 6, 5], [5.5, 5.5, 5.0],
                       [9, 9, 9], [10, 9, 9], [9, 10, 9], [9.3, 9.3, 9.05]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]])
    mesh = TetMesh(points, tets, np.array([1, 2, 0], dtype=np.int32), np.zeros(3), np.full(3, 10.0))
    q = tet_quality(points, tets)
    assert q[0] > 0.2 and q[1] == 0.0 and 0 < q[2] < 0.2
    s = quality_summary(q, mesh=mesh)
    assert s["below_0.2"] == 2 and [w["region"] for w in s["worst"]] == [2, 0]
    np.testing.assert_allclose(s["worst"][0]["centre"], points[4:8].mean(axis=0))
    assert s["worst"][1]["q"] == pytest.approx(q[2])
    assert "worst" not in quality_summary(q)
    assert quality_summary(q, mesh=mesh, worst=1)["worst"][0]["q"] == 0.0


def _sliver_box():
    """A box mesh with three interior nodes pushed towards their neighbours: 8 tets below q 0.2."""
    m = box_mesh(n=(3, 3, 3), hi=(1.0, 1.0, 1.0))
    pts = m.points.copy()
    inner = np.nonzero(np.all((pts > 1e-9) & (pts < 1 - 1e-9), axis=1))[0]
    for k, d in zip(inner[[0, 3, 6]], [(1, -1, 0), (1, 1, -1), (-1, 1, 0)]):
        pts[k] += 0.7 / 3 * np.asarray(d, dtype=float) / np.linalg.norm(d)
    return TetMesh(pts, m.tets, m.region, m.lo, m.hi)


def test_inserted_points_lift_every_poor_tet_and_keep_the_boundary():
    """mesh.volume._improve (the gmsh worker's last step) against independent checks: the mesh
    validity check, the boundary faces unchanged, the given nodes kept, and each of 4,000
    random points inside exactly one tet (barycentric coordinates, brute force)."""
    from jaxweave.mesh.volume import _improve
    from jaxweave.mesh.volume.tetmesh import boundary_faces

    m = _sliver_box()
    q = tet_quality(m.points, m.tets)
    assert q.min() < 0.02 and (q < 0.2).sum() == 8
    points, tets, inserted = _improve.improve(m.points, m.tets, 0.2)
    assert inserted > 0 and len(points) == len(m.points) + inserted
    assert tet_quality(points, tets).min() >= 0.2
    np.testing.assert_array_equal(points[: len(m.points)], m.points)
    assert set(np.unique(tets)) >= set(range(len(m.points)))  # every given node still used
    check_mesh(TetMesh(points, tets, np.zeros(len(tets), dtype=np.int32), m.lo, m.hi))
    before = {tuple(sorted(f)) for f in boundary_faces(m.tets)}
    assert {tuple(sorted(f)) for f in boundary_faces(tets)} == before
    x = np.random.default_rng(0).uniform(0, 1, (4000, 3))
    corners = points[tets]  # (M, 4, 3)
    mat = np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))  # (M, 3, 3)
    lam = np.einsum("mij,pmj->pmi", np.linalg.inv(mat), x[:, None, :] - corners[None, :, 0])
    bary = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
    assert np.all((bary > -1e-12).all(axis=2).sum(axis=1) == 1)
    again = _improve.improve(m.points, m.tets, 0.2)
    np.testing.assert_array_equal(again[0], points)
    np.testing.assert_array_equal(again[1], tets)


def test_improve_may_drop_a_free_node_and_keeps_the_fixed_ones():
    from jaxweave.mesh.volume import _improve

    m = _sliver_box()
    fixed = np.any((m.points < 1e-9) | (m.points > 1 - 1e-9), axis=1)  # the box faces' nodes
    points, tets, _ = _improve.improve(m.points, m.tets, 0.2, fixed=fixed)
    assert tet_quality(points, tets).min() >= 0.2
    assert set(np.nonzero(fixed)[0]) <= set(np.unique(tets))
    assert _improve.improve(m.points, m.tets, 0.5, max_tries=0)[2] == 0  # nothing tried, nothing changed


def test_improve_moves_a_free_node_that_crowds_a_fixed_face():
    """Kept as data (tests/data/crowded_face_node.npz): the 100 tets within two node rings of the
    one tet gmsh left below 0.2 on layer-to-layer-32 at ns 2 (yarn 24, q 0.198, three corners on
    the x2 = hi face, the fourth a yarn-interior node 0.008 off it), the region's boundary and the
    piece's own fixed. No cavity around the tet rose above it before; the star of the free corner,
    with the new point in its place (the node moved), lifts it; the fixed nodes and the boundary
    stay."""
    from jaxweave.mesh.volume import _improve
    from jaxweave.mesh.volume.tetmesh import boundary_faces

    with np.load(os.path.join(os.path.dirname(__file__), "data", "crowded_face_node.npz")) as d:
        pts, tets0, fixed = d["points"], d["tets"].astype(np.int64), d["fixed"]
    q = np.abs(_improve.quality(pts[tets0]))
    assert 0.19 < q.min() < 0.2 and (q < 0.2).sum() == 1
    poor = tets0[np.argmin(q)]
    assert fixed[poor].sum() == 3
    points, tets, inserted = _improve.improve(pts, tets0, 0.2, fixed=fixed)
    assert inserted >= 1
    assert np.abs(_improve.quality(points[tets])).min() >= 0.2
    assert poor[~fixed[poor]][0] not in np.unique(tets), "the crowding node was replaced"
    np.testing.assert_array_equal(points[: len(pts)], pts)
    assert set(np.flatnonzero(fixed)) <= set(np.unique(tets))
    vol = np.abs(_improve.signed_volumes(points[tets])).sum()
    assert vol == pytest.approx(np.abs(_improve.signed_volumes(pts[tets0])).sum(), rel=1e-12)
    assert {tuple(sorted(f)) for f in boundary_faces(tets)} == {tuple(sorted(f)) for f in boundary_faces(tets0)}


def test_lift_poor_tets_works_inside_each_region_only():
    """The gmsh route's step after the fit (gmsh_route.lift_poor_tets): the worker's cavities
    again, each inside one region, whose boundary nodes stay; region volumes, the box boundary
    and check_mesh as before; a mesh with no poor tet comes back as it is."""
    from jaxweave.mesh.volume.gmsh_route import lift_poor_tets
    from jaxweave.mesh.volume.tetmesh import boundary_faces

    m = _sliver_box()
    region = (m.centroids()[:, 2] > 2 / 3).astype(np.int32)  # a layer on top: its own region
    mesh = TetMesh(m.points, m.tets, region, m.lo, m.hi, info={"timings_s": {}})
    q = tet_quality(mesh.points, mesh.tets)
    out = lift_poor_tets(mesh)
    assert sum(out.info["points_inserted_after_fit"].values()) > 0
    assert q.min() < 0.02 and tet_quality(out.points, out.tets).min() >= 0.2
    check_mesh(out)
    np.testing.assert_allclose(out.region_volumes(2), mesh.region_volumes(2), rtol=1e-12)
    interface = np.intersect1d(np.unique(m.tets[region == 0]), np.unique(m.tets[region == 1]))
    assert len(interface) > 0
    for v in interface:  # each interface node is still there, at its place, in both regions
        w = np.flatnonzero(np.all(out.points == m.points[v], axis=1))
        assert len(w) == 1 and set(out.region[np.any(out.tets == w[0], axis=1)]) == {0, 1}
    sides = lambda t, p: {tuple(sorted(map(tuple, p[f].round(12).tolist()))) for f in boundary_faces(t)}  # noqa: E731
    assert sides(out.tets, out.points) == sides(m.tets, m.points)
    b = box_mesh(n=(2, 2, 2))
    good = TetMesh(b.points, b.tets, np.zeros(len(b.tets), dtype=np.int32), b.lo, b.hi, info={"timings_s": {}})
    assert lift_poor_tets(good) is good


@pytest.mark.parametrize("top", [50, 2**21, 2**40])
def test_triple_keys_are_equal_exactly_where_the_rows_are(top):
    """tetmesh.triple_keys (packed below 2**21 nodes, ranked above) against np.unique(axis=0)."""
    from jaxweave.mesh.volume.tetmesh import triple_keys

    rng = np.random.default_rng(top % 97)
    rows = rng.integers(0, top, (3000, 3))
    rows = np.concatenate([rows, rows[rng.integers(0, 3000, 1000)]])  # repeats
    if top == 2**21:
        rows[0] = top - 1  # the largest node that still packs
    keys = triple_keys(rows)
    assert keys.dtype == np.int64
    _, rank = np.unique(rows, axis=0, return_inverse=True)
    same_row = rank.ravel()[:, None] == rank.ravel()[None, :]
    np.testing.assert_array_equal(keys[:, None] == keys[None, :], same_row)
    assert len(triple_keys(np.zeros((0, 3), dtype=int))) == 0


def test_inserted_points_never_overlap_the_mesh_around_zero_volume_slivers():
    """tests/data/improve_unclosed_cavity.npz: gmsh's mesh of the orthogonal preset's yarn 10
    (ns 2, levels 0, offset 0.015), with zero-volume slivers between coplanar nodes. There a
    cavity's faces did not close, its new tets overlapped the mesh, and the whole mesh's tets
    summed to 6e-6 more than the box (check_mesh refused it). Independent checks: the volume,
    one orientation, faces in at most two tets, the boundary unchanged, the given nodes kept, and
    each of 6,000 random points in as many new tets as old ones (barycentric, brute force)."""
    from pathlib import Path

    from jaxweave.mesh.volume import _improve
    from jaxweave.mesh.volume.tetmesh import boundary_faces

    with np.load(Path(__file__).parent / "data" / "improve_unclosed_cavity.npz") as f:
        pts, tets, fixed = f["points"], f["tets"].astype(np.int64), f["fixed"]
    points, new, inserted = _improve.improve(pts, tets, 0.2, fixed=fixed)
    assert inserted > 0
    v0, v = tet_volumes(pts, tets), tet_volumes(points, new)
    assert np.all(v < 0) or np.all(v > 0)
    assert abs(np.abs(v).sum() - np.abs(v0).sum()) <= 1e-12 * np.abs(v0).sum()
    faces = np.sort(new[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    assert np.unique(faces, axis=0, return_counts=True)[1].max() <= 2
    assert {tuple(sorted(f)) for f in boundary_faces(new)} == {tuple(sorted(f)) for f in boundary_faces(tets)}
    np.testing.assert_array_equal(points[: len(pts)], pts)
    assert set(np.unique(new)) >= set(np.flatnonzero(fixed))

    def hits(points, tets, x):
        c = points[tets]
        mat = np.transpose(c[:, 1:] - c[:, :1], (0, 2, 1))
        lam = np.einsum("mij,pmj->pmi", np.linalg.inv(mat), x[:, None, :] - c[None, :, 0])
        bary = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
        return (bary > 1e-9).all(axis=2).sum(axis=1)

    lo, hi = pts.min(axis=0), pts.max(axis=0)
    x = np.random.default_rng(1).uniform(lo, hi, (6000, 3))
    before = hits(pts, tets, x)
    assert before.max() == 1 and before.sum() > 500
    np.testing.assert_array_equal(hits(points, new, x), before)
