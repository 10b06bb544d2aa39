"""The periodic route (issue 5.2, issue 8.2): gmsh fills the surface stage's conforming surface
without changing it, so the mesh keeps every surface triangle with the regions on its two sides,
opposite box faces match node for node, and the same input gives the same files; then (fit
"volume", issue 33) each yarn's yarn/resin nodes off the box faces are offset so that its meshed
volume is its geometric one.

The meshing tests are in the slow profile: their fixture (the plain weave made contact-free,
its surface stage and three gmsh runs) takes about 75 s, which the 10-minute budget of the
default profile does not leave; the option checks, the command line and one yarn's Netgen crash
run in the default profile."""

import json
import os

import numpy as np
import pytest

from jaxweave.io import write_mesh_dir
from jaxweave.mesh import MeshError
from jaxweave.mesh.periodic import node_partners
from jaxweave.mesh.volume import Gmsh, tetrahedralize_box, tetrahedralize_surface
from jaxweave.mesh.volume.tetmesh import FACES
from jaxweave.pipeline import mesh_rve

from .helpers import assert_valid_mesh

pytest.importorskip("gmsh")

# Coarse: the plain weave's surface at ns 2 (a quarter section in 4 segments).
SURFACE = {"ns": 2, "levels": 1}


@pytest.fixture(scope="module")
def plain_surface(plain_contact_free):
    from jaxweave.mesh.surface import build_surfaces

    return build_surfaces(plain_contact_free.rve, **SURFACE)


@pytest.fixture(scope="module")
def gmsh_plain(plain_contact_free, plain_surface):
    rve = plain_contact_free.rve
    # one gmsh child at a time, then two at once from another shell environment: the same mesh
    # either way (the children get a canonical environment: volume.child.canonical_env)
    runs = [mesh_rve(rve, surface=plain_surface, mesher="gmsh", size=4 * rve.min_radius(), threads=1)]
    with pytest.MonkeyPatch.context() as env:
        env.setenv("XDG_CACHE_HOME", os.path.expanduser("~/.cache"))
        env.setenv("JAXWEAVE_TEST_PADDING", "x" * 4000)
        runs.append(mesh_rve(rve, surface=plain_surface, mesher="gmsh", size=4 * rve.min_radius(), threads=2))
    return runs


@pytest.fixture(scope="module")
def gmsh_plain_unfitted(plain_contact_free, plain_surface):
    rve = plain_contact_free.rve
    return mesh_rve(rve, surface=plain_surface, mesher=Gmsh(fit="none"), size=4 * rve.min_radius(), threads=2)


@pytest.mark.slow
def test_gmsh_mesh_is_valid_and_keeps_the_surface(gmsh_plain_unfitted, plain_surface):
    out = gmsh_plain_unfitted
    # yarn volumes are the surface's, within its discretisation of the sections at ns 2
    r = assert_valid_mesh(out, vf_rtol=0.03)
    assert r["mesher"]["mesher"] == "gmsh" and r["mesher"]["fit"] == "none"
    # The worker's last step (points inserted into the poorest tets' cavities) leaves none below 0.2.
    assert r["quality"]["below_0.2"] == 0 and r["quality"]["min"] >= 0.2, r["quality"]
    m, s = out.mesh, plain_surface
    np.testing.assert_array_equal(m.lo, s.lo)
    np.testing.assert_array_equal(m.hi, s.hi)
    # Each surface triangle is a face of the mesh, with the regions of its two sides as the
    # tets on either side of it (found here from the coordinates, independently of the mesher).
    index = {p.tobytes(): i for i, p in enumerate(m.points)}
    node = np.array([index.get(p.tobytes(), -1) for p in s.points])
    used = np.unique(s.triangles)
    assert np.all(node[used] >= 0), "every surface node is a mesh node, bit for bit"
    faces = np.sort(m.tets[:, FACES].reshape(-1, 3), axis=1)
    owner = np.repeat(m.region, 4)
    sides = {}
    for f, reg in zip(map(tuple, faces.tolist()), owner.tolist()):
        sides.setdefault(f, []).append(reg)
    for tri, a, b in zip(s.triangles, s.side_a, s.side_b):
        got = sides[tuple(sorted(node[tri].tolist()))]
        want = sorted(x for x in (int(a), int(b)) if x >= 0)
        assert sorted(got) == want


@pytest.mark.slow
def test_gmsh_fit_keeps_each_yarns_volume_the_faces_and_the_contacts(gmsh_plain, gmsh_plain_unfitted):
    fitted, unfitted = gmsh_plain[0].mesh, gmsh_plain_unfitted.mesh
    r = assert_valid_mesh(gmsh_plain[0], vf_rtol=1e-9)
    # every yarn's meshed volume is its geometric one (the inscribed surface was short of it)
    geo, meshed = (np.asarray(r["yarn_volume"][k]) for k in ("geometric", "meshed"))
    np.testing.assert_allclose(meshed, geo, rtol=1e-9)
    before = np.asarray(gmsh_plain_unfitted.report["yarn_volume"]["meshed"])
    assert np.abs(before / geo - 1).max() > 1e-3
    assert r["mesher"]["yarn_volume_error_unfitted"] == pytest.approx(before.sum() / geo.sum() - 1, rel=1e-9)
    # the same tets; only nodes of one yarn and the resin, on no box plane, moved, and not far
    np.testing.assert_array_equal(fitted.tets, unfitted.tets)
    np.testing.assert_array_equal(fitted.region, unfitted.region)
    moved = np.flatnonzero(np.any(fitted.points != unfitted.points, axis=1))
    assert len(moved) == r["mesher"]["fitted_vertices"] > 0
    on_plane = np.any((unfitted.points == unfitted.lo) | (unfitted.points == unfitted.hi), axis=1)
    assert not on_plane[moved].any()
    regions = [set() for _ in range(len(unfitted.points))]
    for tet, reg in zip(unfitted.tets.tolist(), unfitted.region.tolist()):
        for v in tet:
            regions[v].add(reg)
    assert all(len(regions[v]) == 2 and 0 in regions[v] for v in moved), "a contact or yarn-interior node moved"
    r_min = gmsh_plain[0].rve.min_radius()
    assert np.linalg.norm(fitted.points[moved] - unfitted.points[moved], axis=1).max() < 0.1 * r_min
    assert fitted.quality().min() >= min(0.2, unfitted.quality().min())
    # so the faces match node for node as before
    assert node_partners(fitted) == node_partners(unfitted)


@pytest.mark.slow
def test_gmsh_mesh_is_periodic_node_for_node(gmsh_plain):
    out = gmsh_plain[0]
    partners = node_partners(out.mesh)
    assert out.report["periodic_node_partners"] == partners
    for axis in ("x1", "x2"):
        matched, total = partners[axis]
        assert total > 100 and matched == total
    # so each periodic equation ties a node to its partner alone, with weight 1
    c = out.periodic
    top = np.sort(c.weight, axis=1)[:, -1]
    np.testing.assert_allclose(top, 1.0, atol=1e-9)


@pytest.mark.slow
def test_the_same_surface_gives_the_same_files(gmsh_plain, tmp_path):
    """On one thread and on two, from two shell environments, the same surface gives
    byte-identical files (the report but for its clock readings and its thread count)."""
    a, b = gmsh_plain
    assert (a.mesh.info["threads"], b.mesh.info["threads"]) == (1, 2)
    assert a.report["mesher"]["deterministic"] is b.report["mesher"]["deterministic"] is True
    np.testing.assert_array_equal(a.mesh.points, b.mesh.points)
    np.testing.assert_array_equal(a.mesh.tets, b.mesh.tets)
    dirs = []
    for k, out in enumerate((a, b)):
        d = tmp_path / f"run{k}"
        report = {key: v for key, v in out.report.items() if key not in ("timings_s", "stages_s")}
        report["mesher"] = {key: v for key, v in report["mesher"].items() if key not in ("timings_s", "threads")}
        write_mesh_dir(str(d), out.mesh, out.quality, report, out.rve.n_yarns, out.periodic)
        dirs.append(d)
    names = sorted(os.listdir(dirs[0]))
    assert names == ["report.json", "rve.inp", "rve.msh", "rve.vtu"]
    for name in names:
        assert (dirs[0] / name).read_bytes() == (dirs[1] / name).read_bytes(), name
    assert json.loads((dirs[0] / "report.json").read_text())["n_tets"] == a.mesh.n_tets


def test_gmsh_needs_a_surface_and_checks_its_options():
    import jaxweave as jw

    rve = jw.build_rve(jw.preset("plain"))
    with pytest.raises(ValueError, match="mesher"):
        tetrahedralize_box(rve, mesher="gmsh")
    with pytest.raises(ValueError, match="mesher"):
        tetrahedralize_box(rve, mesher="netgen")
    with pytest.raises(ValueError, match="'auto' chooses the route for the whole chain"):
        tetrahedralize_box(rve, mesher="auto")
    with pytest.raises(ValueError, match="fit: must be one of volume, none for the gmsh route"):
        Gmsh(fit="surface")
    # the options are checked before the surface is looked at
    with pytest.raises(ValueError, match="size"):
        tetrahedralize_surface(None, size=-1.0)
    with pytest.raises(ValueError, match="optimize_thresholds"):
        tetrahedralize_surface(None, size=0.3, optimize_thresholds=(0.3, 1.5))


@pytest.mark.slow
def test_netgen_step_keeps_each_yarns_surface_and_never_lowers_its_quality(plain_contact_free, plain_surface):
    """The worker on one yarn at a time, with the quality floor out of reach (0.99) so that
    Netgen's optimiser is tried after the single threshold, against the same run with no floor:
    the yarn's surface nodes all stay bit for bit and its triangles stay tet faces, the smallest
    quality never falls, and on this surface it rises from a sliver to above 0.2 in some yarn."""
    from jaxweave.mesh.volume.child import GMSH_WORKER, run_child
    from jaxweave.mesh.volume.tetmesh import tet_quality

    s, size = plain_surface, 4 * plain_contact_free.rve.min_radius()
    gains = []
    for r in range(1, s.n_regions):
        mine = (s.side_a == r) | (s.side_b == r)
        used, local = np.unique(s.triangles[mine], return_inverse=True)
        base = dict(points=s.points[used], triangles=local.reshape(-1, 3), side_a=s.side_a[mine],
                    side_b=s.side_b[mine], region=r, size_max=size, optimize_thresholds=np.array([0.3]),
                    insert_tries=0)  # Netgen alone: the inserted points' step off
        plain = run_child(GMSH_WORKER, "gmsh", dict(base, floor=0.0), 300, None)
        tried = run_child(GMSH_WORKER, "gmsh", dict(base, floor=0.99), 300, None)
        assert bool(tried["meshed_again"]) and not bool(plain["meshed_again"])
        index = {p.tobytes(): i for i, p in enumerate(tried["points"])}
        node = np.array([index.get(p.tobytes(), -1) for p in s.points[used]])
        assert np.all(node >= 0)
        faces = {tuple(f) for f in np.sort(tried["tets"][:, FACES].reshape(-1, 3), axis=1).tolist()}
        assert all(tuple(sorted(node[t].tolist())) in faces for t in local.reshape(-1, 3))
        q0, q1 = tet_quality(plain["points"], plain["tets"]).min(), tet_quality(tried["points"], tried["tets"]).min()
        assert q1 >= q0
        # What the worker says of the try: kept only where the least quality rose; otherwise
        # (refused, or crashed in its fork) the mesh before it, which the run without it gave.
        outcome = str(tried["netgen"])
        assert outcome in ("kept", "refused", "crashed") and str(plain["netgen"]) == "not run"
        if outcome == "kept":
            assert q1 > q0
        else:
            np.testing.assert_array_equal(tried["points"], plain["points"])
            np.testing.assert_array_equal(tried["tets"], plain["tets"])
        gains.append((q0, q1))
    assert any(q0 < 0.1 and q1 > 0.2 for q0, q1 in gains), gains


def test_a_netgen_crash_costs_only_its_try():
    """Netgen's optimiser crashes (SIGSEGV) on some yarns: tests/data/netgen_crash_region.npz is
    the triangles of layer-to-layer-32's yarn 12 at ns 2 (contact-free, levels 1), on which it
    did with the single threshold 0.3. The try runs in a fork of the child: the region's mesh
    comes back as it was before Netgen (the same arrays as a run that never tries it), and the
    worker says so."""
    from pathlib import Path

    from jaxweave.mesh.volume.child import GMSH_WORKER, run_child
    from jaxweave.mesh.volume.tetmesh import tet_volumes

    with np.load(Path(__file__).parent / "data" / "netgen_crash_region.npz") as f:
        base = {k: f[k] for k in f.files}
    base.update(optimize_thresholds=np.array([0.3]), insert_tries=0)
    never = run_child(GMSH_WORKER, "gmsh", dict(base, floor=0.0), 120, None)  # the floor met: no Netgen
    tried = run_child(GMSH_WORKER, "gmsh", dict(base, floor=0.2), 120, None)
    assert str(never["netgen"]) == "not run"
    if str(tried["netgen"]) != "crashed":
        pytest.skip(f"this gmsh's Netgen no longer crashes on this yarn (its try: {tried['netgen']})")
    assert bool(tried["meshed_again"])
    np.testing.assert_array_equal(tried["points"], never["points"])
    np.testing.assert_array_equal(tried["tets"], never["tets"])
    v = tet_volumes(tried["points"], tried["tets"])
    assert np.all(v > 0) or np.all(v < 0)


@pytest.mark.slow  # 36 s: the CPU-time limit itself
def test_a_netgen_run_that_never_ends_costs_only_its_try():
    """Netgen's optimiser has also run forever: tests/data/netgen_hang_region.npz is
    layer-to-layer-32's yarn 11 at ns 2, levels 0 (its tets compiled at LLVM -O0, as the test
    suite runs), caught from the worker's folder (with its memory_limit) after 8 minutes in
    Netgen's fork. The fork is stopped past netgen_cpu_seconds of CPU time: the region keeps its
    mesh from before Netgen and the worker says "timed out"."""
    import time
    from pathlib import Path

    from jaxweave.mesh.volume.child import GMSH_WORKER, run_child
    from jaxweave.mesh.volume.tetmesh import tet_volumes

    with np.load(Path(__file__).parent / "data" / "netgen_hang_region.npz") as f:
        base = {k: f[k] for k in f.files if k != "memory_limit"}
    t = time.perf_counter()
    out = run_child(GMSH_WORKER, "gmsh", base, 300, None)
    if str(out["netgen"]) != "timed out":
        pytest.skip(f"Netgen ends on this yarn here (its try: {out['netgen']})")
    assert time.perf_counter() - t < 120
    v = tet_volumes(out["points"], out["tets"])
    assert len(v) > 1000 and (np.all(v > 0) or np.all(v < 0))


def test_a_region_hxt_refuses_is_filled_by_gmshs_delaunay():
    """tests/data/hxt_refused_region.npz is the resin of the twill weave's surface stage at ns 2,
    levels 0 (as benchmarks/bench_mesh.py built it), on which gmsh's HXT stops with "HXT 3D mesh
    failed" though the surface is closed and passes check_surface. The worker then fills it
    with gmsh's own Delaunay: every surface node kept bit for bit, every surface triangle a tet
    face, no inverted tet, and the tets' volume the one the surface encloses."""
    from pathlib import Path

    from jaxweave.mesh.volume.child import GMSH_WORKER, run_child
    from jaxweave.mesh.volume.tetmesh import row_index, tet_volumes

    with np.load(Path(__file__).parent / "data" / "hxt_refused_region.npz") as f:
        base = {k: f[k] for k in f.files}
    out = run_child(GMSH_WORKER, "gmsh", dict(base, insert_tries=0), 120, None)
    if str(out["algorithm"]) != "delaunay":
        pytest.skip("this gmsh's HXT fills this region now")
    points, tets = out["points"], out["tets"].astype(np.int64)
    node = row_index(points, base["points"])
    assert np.all(node >= 0)
    np.testing.assert_array_equal(points[node], base["points"])
    faces = {tuple(f) for f in np.sort(tets[:, FACES].reshape(-1, 3), axis=1).tolist()}
    assert all(tuple(t) in faces for t in np.sort(node[base["triangles"]], axis=1).tolist())
    v = tet_volumes(points, tets)
    assert np.all(v > 0) or np.all(v < 0)
    r = int(base["region"])
    tri = np.where((base["side_b"] == r)[:, None], base["triangles"][:, ::-1], base["triangles"])  # out of r
    p = base["points"][tri]
    enclosed = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    assert abs(np.abs(v).sum() - abs(enclosed)) <= 1e-9 * abs(enclosed)


@pytest.mark.slow
def test_gmsh_time_limit_holds_for_all_regions_and_leaves_no_child(plain_surface):
    """The regions' children share one time limit: past it the run stops with a MeshError that
    gives the limit, and no child is left running."""
    import subprocess
    import time

    t = time.perf_counter()
    with pytest.raises(MeshError, match="time limit of 3 s"):
        tetrahedralize_surface(plain_surface, size=0.02, time_limit=3, threads=2)  # too fine for 3 s
    assert time.perf_counter() - t < 30
    left = subprocess.run(["pgrep", "-P", str(os.getpid())], capture_output=True, text=True).stdout.split()
    assert left == []


@pytest.mark.slow
def test_gmsh_on_an_open_surface_is_a_clear_error(plain_surface):
    from dataclasses import replace

    keep = np.ones(len(plain_surface.triangles), dtype=bool)
    keep[np.where(plain_surface.side_a > 0)[0][:5]] = False  # five holes in a yarn surface
    broken = replace(
        plain_surface,
        triangles=plain_surface.triangles[keep],
        side_a=plain_surface.side_a[keep],
        side_b=plain_surface.side_b[keep],
        kind=plain_surface.kind[keep],
        contact=plain_surface.contact[keep],
    )
    with pytest.raises(MeshError, match="gmsh"):
        tetrahedralize_surface(broken, size=0.3, time_limit=120)


@pytest.mark.slow
def test_mesh_cli_with_gmsh(tmp_path, capsys):
    from jaxweave.cli import main

    out = tmp_path / "mesh"
    argv = ["mesh", "plain", "--out", str(out), "--mesher", "gmsh", "--surface-ns", "2", "--size", "4", "--no-png"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "(gmsh)" in text and "face nodes with their partner" in text and "fit       volume" in text
    report = json.loads((out / "report.json").read_text())
    assert report["mesher"]["mesher"] == "gmsh" and report["surfaces"]["ns"] == 2
    for matched, total in report["periodic_node_partners"].values():
        assert matched == total > 0
    # fit "volume" (the default) makes the yarns' meshed volume the geometric one
    vf = report["volume_fraction"]
    assert vf["yarn_meshed"] == pytest.approx(vf["yarn"], rel=1e-9)
    assert report["mesher"]["yarn_volume_error_unfitted"] < -1e-3
    assert main(["mesh", "plain", "--out", str(tmp_path / "no"), "--mesher", "gmsh", "--fit", "surface"]) == 2
    assert "'surface' is the fTetWild route's" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


@pytest.mark.slow
def test_gmsh_meshes_a_box_trimmed_in_x3():
    # The trim planes cut the plain weave through its crossings: the resin and the yarns come
    # out in several pieces each (one gmsh volume per piece), the contacts are interfaces that
    # reach the planes; the x1 and x2 faces still match node for node.
    import jaxweave as jw
    from jaxweave.inflate import inflate_until_contact
    from jaxweave.mesh.surface import build_surfaces

    rve = inflate_until_contact(jw.build_rve(jw.preset("plain"), trim_x3=(-0.05, 0.05))).rve
    surface = build_surfaces(rve, **SURFACE)
    assert surface.info["interfaces"]["skipped"] == 0
    out = mesh_rve(rve, surface=surface, mesher="gmsh", size=4 * rve.min_radius())
    assert_valid_mesh(out, vf_rtol=0.03)
    assert (out.mesh.lo[2], out.mesh.hi[2]) == (float(rve.lo[2]), float(rve.hi[2]))  # the trim planes
    for matched, total in node_partners(out.mesh).values():
        assert total > 50 and matched == total


@pytest.mark.slow
def test_gmsh_meshes_a_box_periodic_in_x3(plain_contact_free):
    # Fig. 23b: the box is one x3 period of a stack of plies (the parts cut off below x3 = lo
    # come back below x3 = hi), so its x3 faces match node for node too, and the periodic
    # equations tie x3 = hi to x3 = lo.
    import jaxweave as jw
    from jaxweave.mesh.surface import build_surfaces

    full = plain_contact_free.rve
    rve = jw.RVE(full.lo.at[2].set(-0.05), full.hi.at[2].set(0.49), full.groups, trimmed=True, periodic_x3=True)
    surface = build_surfaces(rve, **SURFACE)
    out = mesh_rve(rve, surface=surface, mesher="gmsh", size=4 * rve.min_radius())
    assert_valid_mesh(out, vf_rtol=0.03)
    partners = out.report["periodic_node_partners"]
    assert set(partners) == {"x1", "x2", "x3"}
    for matched, total in partners.values():
        assert total > 50 and matched == total
    assert out.periodic.axes == (0, 1, 2)
    # The yarn volume fraction counts every yarn whole (what the planes cut off is in the box).
    whole = float(np.asarray(jw.properties.yarn_volumes(full)).sum() / np.prod(out.mesh.hi - out.mesh.lo))
    np.testing.assert_allclose(out.report["volume_fraction"]["yarn"], whole, rtol=1e-9)
