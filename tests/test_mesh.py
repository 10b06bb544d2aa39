"""The volume mesh end to end: validity, labels, fibre frames, periodic constraints, files,
failures. The default profile meshes one coarse plain weave through pytetwild; every preset at its
defaults (the default route: gmsh, fTetWild where it refuses) is in the contract (plain,
orthogonal) or the slow profile."""

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import jaxweave as jw
from jaxweave.cli import main
from jaxweave.mesh import MeshError, tetrahedralize_box
from jaxweave.mesh.volume import TetWild
from jaxweave.mesh.volume.gmsh_route import gmsh_missing
from jaxweave.mesh.volume.tetwild import MESH_OFFSET
from jaxweave.pipeline import mesh_rve, mesh_weave

from .helpers import assert_valid_mesh as _assert_valid
from .helpers import process_running

# Coarse enough for the default profile (about 30 s of meshing on 2 cores).
COARSE = {"size": 0.4, "mesher": TetWild(envelope=0.02, n_u=48, n_v=24), "threads": 2}


@pytest.fixture(scope="module")
def coarse_plain(plain_contact_free):
    """The plain weave made contact-free and meshed coarsely (mesh_rve: the geometry checks and
    the report's contact part run in the slow CLI test)."""
    return mesh_rve(plain_contact_free.rve, **COARSE)


def test_coarse_plain_mesh_is_valid(coarse_plain):
    # fit="volume" (the default): each yarn's meshed volume is its geometric volume.
    r = _assert_valid(coarse_plain, vf_rtol=1e-6)
    assert r["quality"]["min"] > 0.05
    assert r["n_tets"] == coarse_plain.mesh.n_tets and r["periodic_equations"] > 0


def test_interfaces_fitted_onto_the_yarn_surfaces(coarse_plain):
    from jaxweave.mesh.sample import surface_feet
    from jaxweave.mesh.volume.fit import interface_vertices

    info, m, rve = coarse_plain.report["mesher"], coarse_plain.mesh, coarse_plain.rve
    # As fTetWild left them, the coarse envelope (27% of the smallest radius) costs about 3.7% of
    # the yarn volume (it cuts the convex sections); on the surfaces, the chords' part remains.
    assert -0.05 < info["yarn_volume_error_unfitted"] < info["yarn_volume_error_fitted"] < 0
    assert abs(info["yarn_volume_error"]) < 1e-9
    assert info["fitted_vertices"] > 0.8 * info["interface_vertices"]
    verts, yarn, _ = interface_vertices(m.points, m.tets, m.region, m.lo, m.hi)
    feet, dist = surface_feet(rve, m.points[verts], yarn - 1)
    # The foot is p - distance x gradient of the distance: in one CI run one vertex of 1,185 was
    # off by 1e-5 relative (the gradient's length not exactly 1 there); the rest to 1e-6.
    np.testing.assert_allclose(np.linalg.norm(feet - m.points[verts], axis=1), np.abs(dist), rtol=1e-4, atol=1e-12)
    r_min = rve.min_radius()
    # Out by the volume offset (a fraction of the chords' sag), in by nothing much.
    assert np.median(np.abs(dist)) < 0.05 * r_min and info["volume_offset_max"] < 0.05 * r_min
    assert np.mean(dist >= 0.0) > 0.8


def test_coarse_plain_periodic_equations(coarse_plain):
    m, pc = coarse_plain.mesh, coarse_plain.periodic
    a = np.array([[0.01, 0.02, -0.03], [0.0, -0.01, 0.02], [0.03, 0.0, 0.01]])
    u = m.points @ a.T
    ref = np.stack([a @ (np.eye(3)[k] * (m.hi - m.lo)[k]) for k in range(3)])
    assert np.abs(pc.residual(u, ref)).max() < 1e-10
    # The faces do not match node for node: some equations interpolate.
    assert (pc.master >= 0).sum(axis=1).max() > 1


def test_time_limit_gives_a_clear_error(coarse_plain):
    with pytest.raises(MeshError, match="time limit of 0.5 s"):
        tetrahedralize_box(coarse_plain.rve, time_limit=0.5, **{k: v for k, v in COARSE.items()})


def test_render_a_mesh_folder(coarse_plain, tmp_path, capsys):
    """``jaxweave render DIR`` pictures a written mesh read back from its rve.vtu."""
    import matplotlib.image as mpimg

    from jaxweave.io import read_mesh_vtu, write_mesh_dir

    m = coarse_plain.mesh
    folder = tmp_path / "mesh"
    write_mesh_dir(str(folder), m, coarse_plain.quality, coarse_plain.report, coarse_plain.rve.n_yarns)
    back, quality = read_mesh_vtu(str(folder / "rve.vtu"))
    np.testing.assert_array_equal(back.tets, m.tets)
    np.testing.assert_array_equal(back.family, m.family)
    np.testing.assert_array_equal(back.lo, m.lo)
    np.testing.assert_array_equal(back.hi, m.hi)
    np.testing.assert_allclose(quality, coarse_plain.quality)
    assert main(["render", str(folder), "--out", str(tmp_path / "pics")]) == 0
    assert str(tmp_path / "pics" / "mesh.png") in capsys.readouterr().out
    img = mpimg.imread(tmp_path / "pics" / "mesh.png")
    assert img.shape[0] > 400 and img.shape[1] > 1200 and img[..., :3].std() > 0.05
    assert main(["render", str(tmp_path / "pics"), "--out", str(tmp_path / "x")]) == 2
    assert "has no rve.vtu" in capsys.readouterr().err


def test_memory_limit_gives_a_clear_error(plain_contact_free):
    """A mesher that needs more than its memory limit stops with an error naming the limit
    (here a limit too small even to load the mesher) instead of exhausting the machine."""
    with pytest.raises(MeshError, match="memory limit of 0.25 GiB"):
        tetrahedralize_box(plain_contact_free.rve, memory_limit=0.25, **COARSE)
    with pytest.raises(ValueError, match="memory_limit"):
        tetrahedralize_box(plain_contact_free.rve, memory_limit=-1.0, **COARSE)


@pytest.mark.slow
def test_time_limit_in_the_cli_leaves_no_files(tmp_path):
    out = tmp_path / "mesh"
    code = main(["mesh", "plain", "--out", str(out), "--time-limit", "0.5", "--quiet", "--size", "4"])
    assert code == 1
    assert not out.exists() or os.listdir(out) == []


@pytest.mark.slow
def test_killed_run_leaves_the_output_folder_as_it_was(tmp_path):
    """A run killed while fTetWild works (SIGKILL to the CLI and its mesher child) leaves the
    output folder exactly as it was: nothing added, nothing removed, no staging folder."""
    out = tmp_path / "mesh"
    out.mkdir()
    (out / "notes.txt").write_text("kept")
    cmd = [sys.executable, "-m", "jaxweave.cli", "mesh", "plain", "--out", str(out), "--size", "4", "--no-png",
           "--mesher", "tetwild"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    seen, deadline = "", time.monotonic() + 600
    try:
        while "tetrahedra" not in seen:  # the progress line printed before fTetWild starts
            ready, _, _ = select.select([proc.stderr], [], [], max(0.0, deadline - time.monotonic()))
            line = proc.stderr.readline() if ready else ""
            assert line, f"no meshing stage reached: {seen!r}"
            seen += line
        time.sleep(3.0)  # inside fTetWild (tens of seconds at this size)
        assert proc.poll() is None, "the run ended before it could be killed"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert os.listdir(out) == ["notes.txt"] and (out / "notes.txt").read_text() == "kept"
    assert os.listdir(tmp_path) == ["mesh"]
    # The fTetWild child (its own process group, its parent's pid last on its command line) dies
    # with its parent: the kernel kills it (PR_SET_PDEATHSIG).
    deadline = time.monotonic() + 10
    while _mesher_children_of(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _mesher_children_of(proc.pid), "the fTetWild child outlived its killed parent"


def _mesher_children_of(parent: int) -> list[int]:
    """Running mesher workers started by ``parent`` (found by their command lines in /proc)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
        except OSError:
            continue
        if any(a.endswith("_worker.py") for a in argv) and argv[-1].isdigit() and int(argv[-1]) == parent \
                and process_running(int(pid)):
            found.append(int(pid))
    return found


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--size", "-1"], "--size"),
        (["--envelope", "0"], "--envelope"),
        (["--time-limit", "-3"], "--time-limit"),
    ],
)
def test_mesh_cli_bad_input(tmp_path, capsys, argv, field):
    assert main(["mesh", "plain", "--out", str(tmp_path / "m"), *argv]) == 2
    assert field in capsys.readouterr().err


def test_mesh_cli_picks_the_route(tmp_path, capsys, monkeypatch):
    """``--mesher``: auto (the default) gives the chain both routes' options, the CLI's envelope
    and fit in fTetWild's; gmsh or tetwild that route alone; ``--fit surface`` is fTetWild's, refused
    by name on the others. The chain is stopped where it would start."""
    import jaxweave.pipeline
    from jaxweave.mesh.volume import Auto, Gmsh

    seen = []

    def stop(weave, surfaces=None, **options):
        seen.append((options["mesher"], surfaces))
        raise ValueError("stopped before the chain")

    monkeypatch.setattr(jaxweave.pipeline, "mesh_weave", stop)
    out = str(tmp_path / "m")
    for extra in ([], ["--mesher", "gmsh", "--surface-ns", "2"], ["--mesher", "tetwild", "--fit", "surface"]):
        assert main(["mesh", "plain", "--out", out, "--envelope", "0.3", *extra]) == 2
    auto, gmsh, tetwild = (m for m, _ in seen)
    r = jw.build_rve(jw.preset("plain")).min_radius()
    assert isinstance(auto, Auto) and auto.gmsh == Gmsh() and auto.tetwild.envelope == pytest.approx(0.3 * r)
    assert gmsh == Gmsh() and seen[1][1] == {"ns": 2, "levels": 1}
    assert isinstance(tetwild, TetWild) and tetwild.fit == "surface" and seen[2][1] is None
    assert seen[0][1] == {"ns": 3, "levels": 1}
    capsys.readouterr()
    for extra in ([], ["--mesher", "auto"], ["--mesher", "gmsh"]):
        assert main(["mesh", "plain", "--out", out, "--fit", "surface", *extra]) == 2
        assert "add --mesher tetwild" in capsys.readouterr().err
    assert len(seen) == 3


def test_mesh_cli_unknown_preset_and_missing_parent(tmp_path, capsys):
    assert main(["mesh", "no-such-weave", "--out", str(tmp_path / "m")]) == 2
    assert main(["mesh", "plain", "--out", str(tmp_path / "missing" / "m")]) == 2
    err = capsys.readouterr().err
    assert "no-such-weave" in err and "--out" in err


@pytest.mark.slow
def test_mesh_cli_writes_the_output_contract(tmp_path):
    from jaxweave.io import read_inp

    out = tmp_path / "mesh"
    # plain: smallest radius 0.075, so these are COARSE's lengths
    argv = ["mesh", "plain", "--out", str(out), "--quiet", "--json", "--size", "5.333", "--envelope", "0.26667"]
    assert main(argv) == 0
    assert sorted(os.listdir(out)) == ["mesh.png", "report.json", "rve.inp", "rve.msh", "rve.vtu"]
    report = json.loads((out / "report.json").read_text())
    for key in ("box", "n_points", "n_tets", "volume_fraction", "quality", "contacts", "max_penetration", "timings_s"):
        assert key in report
    import meshio

    vtu = meshio.read(out / "rve.vtu")
    inp = read_inp(str(out / "rve.inp"))
    assert len(inp["elements"]) == report["n_tets"] == len(vtu.cells_dict["tetra"])
    region = vtu.cell_data["region"][0]
    for k in range(1, 5):
        assert sorted(inp["elsets"][f"YARN_{k}"]) == (np.where(region == k)[0] + 1).tolist()
    fibre_sets = [sec["elset"] for sec in inp["sections"] if sec["orientation"] is not None]
    in_sets = sorted(e for name in fibre_sets for e in inp["elsets"][name])
    assert in_sets == (np.where(region > 0)[0] + 1).tolist()
    assert len(inp["equations"]) == 3 * report["periodic_equations"]


#: The presets whose meshes CI checks (``make test-contract``: a 2D weave and a 3D one, about
#: 1.5 and 2.5 minutes by the default route, and as long again for CalculiX's check); the others
#: are in the slow profile.
CONTRACT_MESHES = ("plain", "orthogonal")


def _preset_params():
    return [pytest.param(n, marks=pytest.mark.contract if n in CONTRACT_MESHES else pytest.mark.slow)
            for n in jw.preset_names()]


@pytest.mark.parametrize("name", _preset_params())
def test_every_preset_meshes_validly_at_its_defaults(name):
    """Meshed at the defaults, by the default route: gmsh on the surface stage (no fallback
    where gmsh is installed), valid, q >= 0.2, every low-face node with its periodic partner,
    every yarn's meshed volume its geometric one."""
    out = mesh_weave(jw.preset(name), threads=2)
    r = _assert_valid(out, vf_rtol=1e-6)
    assert r["quality"]["min"] >= 0.2, r["quality"]
    if gmsh_missing() is None:
        assert r["route"] == {"mesher": "auto", "used": "gmsh", "fallback": None, "reproducible": True}, r["route"]
        assert all(m == n > 0 for m, n in r["periodic_node_partners"].values()), r["periodic_node_partners"]
    else:
        assert r["route"]["used"] == "tetwild" and "not installed" in r["route"]["fallback"]


@pytest.mark.slow
def test_the_default_route_meshes_by_ftetwild_where_gmsh_is_missing(monkeypatch):
    """End to end, nothing stubbed: with gmsh hidden from the import system (the real check of
    gmsh_missing), the default route makes the plain weave contact-free with fTetWild's gap,
    meshes the tubes by fTetWild, and the mesh is valid; the report's route says why."""
    from jaxweave.mesh.volume import Auto

    monkeypatch.setitem(sys.modules, "gmsh", None)
    assert "not installed" in gmsh_missing()
    out = mesh_weave(jw.preset("plain"), mesher=Auto(tetwild=COARSE["mesher"]), size=COARSE["size"], threads=2)
    r = _assert_valid(out, vf_rtol=1e-6)
    assert r["route"]["used"] == "tetwild" and "not installed" in r["route"]["fallback"], r["route"]
    assert r["route"]["reproducible"] is False and r["mesher"]["mesher"] == "tetwild"
    assert r["inflate"]["offset"] == pytest.approx(MESH_OFFSET * COARSE["mesher"].envelope)  # fTetWild's gap


@pytest.mark.parametrize("name", _preset_params())
def test_calculix_solves_every_presets_mesh(name, tmp_path):
    """The rve.inp of the default route read and solved by CalculiX (no *ERROR), with an
    effective stiffness that is symmetric and whose moduli lie between the Reuss and Voigt
    bounds of the meshed materials. On the coarse surface of make demo (ns 2, levels 0): at the
    defaults the orthogonal preset is 693k tets, which CalculiX's direct solver takes over 10
    minutes to solve on two cores."""
    if shutil.which("ccx") is None:
        pytest.skip("CalculiX (ccx, Debian's calculix-ccx) is not on PATH")
    from jaxweave.homogenise import homogenise
    from jaxweave.io import write_mesh_dir
    from jaxweave.materials import read_materials

    out = mesh_weave(jw.preset(name), threads=2, surfaces={"ns": 2, "levels": 0})
    _assert_valid(out, vf_rtol=1e-6)
    materials = read_materials(os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "carbon-epoxy.toml"))
    write_mesh_dir(str(tmp_path), out.mesh, out.quality, out.report, out.rve.n_yarns, out.periodic, ("inp",))
    res = homogenise(str(tmp_path), materials, picture=False)
    assert res["checks"]["asymmetry"] < 1e-6
    e, lo, hi = res["engineering_constants"], res["bounds"]["reuss"], res["bounds"]["voigt"]
    for k in ("E1", "E2", "E3"):
        assert lo[k] <= e[k] <= hi[k], (k, lo[k], e[k], hi[k])


@pytest.mark.slow
def test_plain_meshes_from_the_conforming_surface(plain_contact_free):
    from jaxweave.mesh.surface import build_surfaces

    rve = plain_contact_free.rve
    surf = build_surfaces(rve, ns=3, levels=1)
    assert surf.info["interfaces"]["conforming"] == 4
    out = mesh_rve(rve, surface=surf, **COARSE)
    np.testing.assert_array_equal(out.mesh.lo, surf.lo)  # the surface stage's box
    np.testing.assert_array_equal(out.mesh.hi, surf.hi)
    r = _assert_valid(out, vf_rtol=0.05)
    assert r["quality"]["min"] > 0.05 and r["periodic_equations"] > 0


def test_mesh_error_is_a_runtime_error():
    assert issubclass(MeshError, RuntimeError)


def _without_timings(x):
    """A report with its clock readings (``timings_s``, ``*_s`` seconds) taken out."""
    if isinstance(x, dict):
        return {k: _without_timings(v) for k, v in x.items() if k != "timings_s" and not k.endswith("_s")}
    if isinstance(x, list):
        return [_without_timings(v) for v in x]
    return x


@pytest.mark.slow
def test_the_same_config_gives_byte_identical_files(tmp_path, capsys):
    """Issue 8, determinism: two runs of `jaxweave mesh` (fTetWild, one thread, its seeds pinned
    by jaxweave.mesh.seed) write byte-identical rve.vtu, rve.inp and rve.msh, and report.json
    equal but for the clock readings."""
    from jaxweave.cli import main
    from jaxweave.mesh.seed import seed_library

    if seed_library() is None:
        pytest.skip("no C++ compiler to build the seed library")
    for run in ("a", "b"):
        argv = ["mesh", "plain", "--out", str(tmp_path / run), "--quiet", "--no-png", "--threads", "1",
                "--mesher", "tetwild"]
        assert main(argv) == 0
    capsys.readouterr()
    for name in ("rve.vtu", "rve.inp", "rve.msh"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    reports = [json.loads((tmp_path / run / "report.json").read_text()) for run in ("a", "b")]
    assert reports[0]["mesher"]["deterministic"] is True
    assert _without_timings(reports[0]) == _without_timings(reports[1])
