"""The studies (issue 7) on small cases: tomography fit, volume-fraction targeting."""

import jax.numpy as jnp
import numpy as np
import pytest
from studies import fit_tomography as ft
from studies import target_volume_fraction as tv

import jaxweave as jw

from .helpers import central_difference


# ------------------------------------------------------------------------------------------
# Tomography fit
# ------------------------------------------------------------------------------------------
def test_polygon_ellipse_recovers_an_ellipse():
    th = np.linspace(0, 2 * np.pi, 2001)[:-1]
    ct, cz, a, b = ft.polygon_ellipse(0.3 + 0.4 * np.cos(th), -0.1 + 0.1 * np.sin(th))
    np.testing.assert_allclose([ct, cz, a, b], [0.3, -0.1, 0.4, 0.1], rtol=1e-5, atol=1e-8)


@pytest.mark.slow  # moved out of the default profile to keep CI under 10 minutes
def test_fit_recovers_the_truth_from_noisy_slices(tmp_path):
    """Plain weave, radii varying by 8% along every yarn, slices blurred, grey-level noise and
    contour points jittered by one voxel: a(u), b(u) within 2% RMS, spines within half a voxel."""
    out = ft.run("plain", voxels_per_b=8.0, n_slices=12, jitter=1.0, n_ctrl=10, n_stations=10,
                 out_dir=str(tmp_path))
    assert out["a_rms_rel_max"] <= 0.02, out["per_yarn"]
    assert out["b_rms_rel_max"] <= 0.02, out["per_yarn"]
    assert out["spine_rms_voxels_max"] <= 0.5, out["per_yarn"]
    # The fit reaches the noise floor: residuals about the jitter (1 voxel), not the initial guess.
    assert 0.5 <= out["rms_residual_voxels"] <= 1.5
    assert out["fit_s"] < 60
    from matplotlib.image import imread

    img = imread(out["residual_map"])
    assert img.shape[0] > 100 and img[..., :3].std() > 0.05


def test_sections_file_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    data = {
        "points": rng.random((120, 3)),
        "yarn": np.repeat([0, 1], 60),
        "slice": np.tile(np.arange(60), 2),
        "axis": np.array([0, 1]),
        "period": np.array([2.0, 3.0]),
    }
    for name in ("s.npz", "s.csv"):
        ft.save_sections(str(tmp_path / name), data)
        back = ft.load_sections(str(tmp_path / name), period=(2.0, 3.0))
        for k in data:
            np.testing.assert_allclose(back[k], data[k], rtol=1e-8)
    with pytest.raises(ValueError, match="period"):
        ft.load_sections(str(tmp_path / "s.csv"))
    bad = dict(data, axis=np.array([0, 2]))
    with pytest.raises(ValueError, match="axis"):
        ft._validate(bad)
    few = dict(data, yarn=np.r_[np.zeros(110, int), np.ones(10, int)])
    with pytest.raises(ValueError, match="yarn 1: only 10"):
        ft._validate(few)
    nan = dict(data, points=np.where(np.arange(360).reshape(120, 3) == 7, np.nan, data["points"]))
    with pytest.raises(ValueError, match="points"):
        ft._validate(nan)


# ------------------------------------------------------------------------------------------
# Volume-fraction targeting
# ------------------------------------------------------------------------------------------
def test_root_finders_on_a_known_function():
    f = lambda s: 0.9 / s**2  # noqa: E731
    fg = lambda s: (f(s), -1.8 / s**3)  # noqa: E731
    s, v, n = tv.newton(fg, 0.55, 0.6, 1.5, 1e-10)
    assert abs(v - 0.55) <= 1e-10 and abs(s - np.sqrt(0.9 / 0.55)) < 1e-8
    sb, vb, nb = tv.bisection(f, 0.55, 0.6, 1.5, 1e-10)
    assert abs(vb - 0.55) <= 1e-10 and nb > n


@pytest.mark.slow
def test_targets_hit_with_fewer_evaluations_than_bisection():
    """The cross-ply stack: each target to 1e-4 (asked 1e-5) with the geometry contact-free;
    Newton through the smooth contact solve needs fewer evaluations than bisection."""
    problem = tv.make_problem(tv.cross_ply(0.8), 0.8, 1.5)
    out = tv.solve_targets(problem, [0.50, 0.55, 0.60], tol=1e-5)
    for row in out["targets"]:
        assert abs(row["newton"]["error"]) <= 1e-4
        assert abs(row["bisection"]["error"]) <= 1e-4
        assert row["newton"]["evals"] < row["bisection"]["evals"]
        assert row["solution"]["max_penetration_over_min_radius"] <= 1e-6


@pytest.mark.slow
def test_volume_fraction_gradient_matches_finite_differences():
    problem = tv.make_problem(tv.cross_ply(0.8), 0.8, 1.5)
    value, value_and_grad = tv.objective(problem)
    for s0 in (0.95, 1.1):
        _, g = value_and_grad(jnp.asarray(s0))
        fd = central_difference(lambda s: value(jnp.asarray(s)), s0, h=1e-5)
        assert abs(float(g) - fd) <= 1e-5 * abs(fd), (s0, float(g), fd)


def test_bad_bracket_is_refused():
    with pytest.raises(ValueError, match="s_min, s_max"):
        tv.make_problem(tv.cross_ply(0.8), 1.2, 1.5)


@pytest.mark.slow
def test_unreachable_target_is_refused(capsys):
    assert tv.main(["--targets", "0.99", "--s-min", "0.95", "--s-max", "1.0", "--no-baseline"]) == 2
    assert "not reachable" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# Batch dataset
# ------------------------------------------------------------------------------------------
def test_batch_is_resumable_and_records_bad_samples(tmp_path):
    from jaxweave import batch as bd

    w = jw.preset("plain")
    ms = bd.latin_hypercube(8, seed=1)
    lo = np.array([r[0] for r in bd.RANGES.values()])
    hi = np.array([r[1] for r in bd.RANGES.values()])
    assert np.all((ms >= lo) & (ms <= hi))
    # Latin hypercube: every variable has one sample in each of the 8 strata.
    strata = np.floor((ms - lo) / (hi - lo) * 8).astype(int)
    assert all(sorted(col) == list(range(8)) for col in strata.T)
    ms[3, list(bd.RANGES).index("warp_a")] = 1.5  # wider than the spacing: refused, recorded
    res = bd.evaluate_batch(w, ms, str(tmp_path), chunk=4, progress=lambda s: None)
    t = res["table"]
    assert res["evaluated"] == 8 and res["ok"] == 7
    assert not t["ok"][3] and t["error"][3].startswith(("warp", "coding"))  # Weave's own message
    good = t["ok"]
    for col in bd.COLUMNS:
        assert np.all(np.isfinite(t[col][good])), col
    # Against the library's own functions on the sample's concrete parameters (the single-sample
    # path agrees with the vmapped one to 6e-15 in benchmarks/bench_batch.py).
    rve = jw.build_rve(w, bd.sample_params(jw.default_params(w), jnp.asarray(ms[0])))
    from jaxweave.properties import crimp, yarn_volume_fraction

    assert abs(float(yarn_volume_fraction(rve)) - t["yarn_volume_fraction"][0]) < 1e-12
    assert abs(float(jnp.max(crimp(rve))) - t["crimp_max"][0]) < 1e-12
    # A rerun does no repeated work.
    again = bd.evaluate_batch(w, ms, str(tmp_path), chunk=4, progress=lambda s: None)
    assert again["skipped"] == 8 and again["evaluated"] == 0
    np.testing.assert_array_equal(again["table"]["fibre_volume_fraction"], t["fibre_volume_fraction"])
    assert (tmp_path / "samples.csv").read_text().count("\n") == 9


def test_batch_gap_from_the_probed_samples_equals_the_whole_grid():
    """The evaluator measures each pair's gap (and each weft's clearance) only on the samples that
    hold its least value in the probe states, their feet by Newton steps from the states' feet: on
    samples drawn apart from them, every column equals the whole grid's by the full projection."""
    from jaxweave import batch as bd

    w = jw.preset("orthogonal")
    culled = bd.Evaluator(w, n_u=24, n_v=8, n_refine=8)
    dense = bd.Evaluator(w, n_u=24, n_v=8, n_refine=8, dense=True)
    assert dense.samples is None and culled.samples.shape[0] == 2 * len(culled.pairs)
    # The culled gap's feet come from Newton steps in brackets about the states' feet (the dense
    # one runs the full projection): their agreement below tests the brackets too.
    assert culled.feet.shape == culled.samples.shape + (3,)
    assert np.all(culled.feet[..., 1] < culled.feet[..., 0]) and np.all(culled.feet[..., 0] < culled.feet[..., 2])
    # A fraction of the grid, each row's samples distinct.
    counts = (culled.samples >= 0).sum(axis=1)
    assert counts.max() < 0.5 * 24 * 8 and counts.min() >= 8
    for row in culled.samples:
        kept = row[row >= 0]
        assert len(np.unique(kept)) == len(kept)
    assert np.mean(culled.clearance >= 0) * culled.clearance.shape[-1] < 0.5 * 2048  # the clearance's too
    ms = bd.latin_hypercube(6, seed=3)
    got, want = culled.many(ms), dense.many(ms)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(want[:, bd.COLUMNS.index("n_contacts")] > 0)  # the pairs are close: the gap is tested


def test_min_gap_refuses_feet_that_do_not_match_its_samples(rves):
    from jaxweave.contact import candidate_pairs
    from jaxweave.properties import min_gap

    _, rve = rves["plain"]
    pairs = candidate_pairs(rve)
    with pytest.raises(ValueError, match="feet: shape"):
        min_gap(rve, pairs, feet=np.zeros((2 * len(pairs), 4, 3)))
    samples = np.zeros((2 * len(pairs), 4), dtype=int)
    with pytest.raises(ValueError, match="feet: shape"):
        min_gap(rve, pairs, samples=samples, feet=np.zeros((2 * len(pairs), 5, 3)))


@pytest.mark.slow
def test_mesh_batch_on_a_local_dask_cluster(tmp_path):
    """Three samples meshed on a LocalCluster, one failure injected: recorded, the others valid;
    a rerun does no repeated work."""
    from dask.distributed import Client, LocalCluster

    from jaxweave import batch as bd
    from jaxweave.io import read_inp

    w = jw.preset("plain")
    ms = bd.latin_hypercube(3, seed=2)
    opts = bd.weave_mesh_options(w, 4.0, 0.1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster, Client(cluster) as client:
        out = bd.mesh_batch("plain", ms, [0, 1, 2], str(tmp_path), opts, scheduler=client, fail_sample=1,
                            progress=lambda s: None)
        assert out["meshed"] == 2 and out["failed"] == [1]
        assert (tmp_path / "meshes" / "00001.error.json").exists()
        for i in (0, 2):
            inp = read_inp(str(tmp_path / "meshes" / f"{i:05d}" / "rve.inp"))
            assert len(inp["elements"]) > 1000
        again = bd.mesh_batch("plain", ms, [0, 2], str(tmp_path), opts, scheduler=client, progress=lambda s: None)
        assert again["skipped"] == 2 and again["meshed"] == 0


def test_batch_cli_bad_input(capsys, tmp_path):
    from jaxweave.cli import main

    assert main(["batch", "plain", "--n", "0", "--out", str(tmp_path / "b")]) == 2
    assert main(["batch", "nope", "--out", str(tmp_path / "b")]) == 2
    assert main(["batch", "plain", "--out", str(tmp_path / "no" / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "--n" in err[0] and "unknown name" in err[1] and "--out" in err[2]


# ------------------------------------------------------------------------------------------
# Stiffness targeting
# ------------------------------------------------------------------------------------------
def test_stiffness_solvers_on_a_known_system():
    """Newton (with the exact Jacobian) and Nelder-Mead reach the root of a smooth 2x2 system in
    the box; Newton in fewer evaluations."""
    from studies import target_stiffness as ts

    root = np.array([0.9, 1.05])

    def r(x):
        return np.array([x[0] ** 2 / x[1] - root[0] ** 2 / root[1], x[0] + 2 * x[1] - root[0] - 2 * root[1]])

    def rj(x):
        return r(x), np.array([[2 * x[0] / x[1], -x[0] ** 2 / x[1] ** 2], [1.0, 2.0]])

    x, res, n = ts.newton(rj, np.ones(2), 0.6, 1.1, 1e-10)
    np.testing.assert_allclose(x, root, atol=1e-8)
    xb, resb, nb = ts.nelder_mead(r, np.ones(2), 0.6, 1.1, 1e-6)
    assert np.max(np.abs(resb)) <= 1e-6 and nb > n
    ends = ts.fixed_fraction_ends(np.array([0.4, 0.6]), 0.6, 1.1)  # keep 0.4 x0 + 0.6 x1
    for e in ends:
        assert abs(0.4 * (e[0] - 1) + 0.6 * (e[1] - 1)) < 1e-12 and np.any(np.isclose(e, 0.6) | np.isclose(e, 1.1))
    with pytest.raises(ValueError, match="x_min, x_max"):
        ts.make_problem(ts.cross_ply(), None, x_min=1.2)


@pytest.mark.slow  # about a minute: compiling the FFT homogenisation and its forward derivative
def test_stiffness_targets_hit_with_fewer_evaluations_than_nelder_mead(tmp_path, capsys):
    """The cross-ply on 8^3 voxels: E1/E2 reaches each target at the nominal fibre volume
    fraction to 1e-4 relative, Newton in fewer evaluations than Nelder-Mead; the Jacobian equals
    central differences; an unreachable target is refused."""
    import json

    from studies import target_stiffness as ts

    assert ts.main(["--shape", "8,8,8", "--json", str(tmp_path / "out.json")]) == 0
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["jacobian_check"]["max_relative_difference"] < 1e-4
    for row in out["targets"]:
        for solver in ("newton", "nelder_mead"):
            assert max(abs(v) for v in row[solver]["residuals"]) <= 1e-4
        assert row["newton"]["evals"] < row["nelder_mead"]["evals"]
    capsys.readouterr()
    assert ts.main(["--shape", "8,8,8", "--targets", "2.0", "--no-check"]) == 2
    assert "not reachable" in capsys.readouterr().err
