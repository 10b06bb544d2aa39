"""The FFT (Galerkin) homogenisation of voxel stiffness fields against analytic laminates, bounds,
symmetry and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxweave.materials import Isotropic, voigt_reuss
from jaxweave.spectral import effective_stiffness

IN_PLANE, OUT_OF_PLANE = [0, 1, 5], [2, 3, 4]  # Voigt rows for layers normal to x3


def laminate(stiffnesses, fractions):
    """The exact effective stiffness of layers normal to x3: the in-plane strains and the
    out-of-plane stresses are the same in every layer."""
    i, o = IN_PLANE, OUT_OF_PLANE
    f = np.asarray(fractions) / np.sum(fractions)
    inv_oo = [np.linalg.inv(c[np.ix_(o, o)]) for c in stiffnesses]
    c_oo = np.linalg.inv(sum(w * a for w, a in zip(f, inv_oo)))
    right = sum(w * a @ c[np.ix_(o, i)] for w, a, c in zip(f, inv_oo, stiffnesses))
    left = sum(w * c[np.ix_(i, o)] @ a for w, a, c in zip(f, inv_oo, stiffnesses))
    c_ii = sum(w * (c[np.ix_(i, i)] - c[np.ix_(i, o)] @ a @ c[np.ix_(o, i)]) for w, a, c in zip(f, inv_oo, stiffnesses))
    out = np.zeros((6, 6))
    out[np.ix_(o, o)] = c_oo
    out[np.ix_(o, i)] = c_oo @ right
    out[np.ix_(i, o)] = left @ c_oo
    out[np.ix_(i, i)] = c_ii + left @ c_oo @ right
    return out


def layered_field(c_a, c_b, n=(4, 4, 32), split=16):
    field = np.broadcast_to(c_b, n + (6, 6)).copy()
    field[:, :, :split] = c_a
    return field


RESIN = Isotropic(3.5e3, 0.35).stiffness()
STIFF = Isotropic(70e3, 0.22).stiffness()


def test_gradient_symbol_is_the_rotated_difference():
    """On a random periodic field: each voxel's gradient is the mean of its four edge differences
    along each axis, the field's values taken at the voxel's corners (voxel index i: corner i)."""
    from jaxweave.spectral import gradient_symbol

    shape, lengths = (4, 5, 6), np.array([1.0, 2.0, 0.5])
    u = np.random.default_rng(0).normal(size=shape)
    d = np.asarray(gradient_symbol(shape, lengths))
    got = [np.fft.irfftn(np.fft.rfftn(u) * d[j], s=shape, axes=(0, 1, 2)) for j in range(3)]
    h = lengths / np.asarray(shape)
    up = lambda f, a: np.roll(f, -1, axis=a)  # noqa: E731  the value at index + 1 along axis a
    for j in range(3):
        others = [a for a in range(3) if a != j]
        edges = u, up(u, others[0]), up(u, others[1]), up(up(u, others[0]), others[1])
        want = sum(up(e, j) - e for e in edges) / (4 * h[j])
        np.testing.assert_allclose(got[j], want, atol=1e-12)


def test_a_homogeneous_field_returns_its_stiffness():
    c = effective_stiffness(np.broadcast_to(STIFF, (3, 4, 5, 6, 6)), lengths=(1.0, 2.0, 0.5))
    np.testing.assert_allclose(c, STIFF, rtol=1e-12, atol=1e-9 * STIFF.max())


def test_two_isotropic_layers_equal_the_analytic_laminate():
    """32 voxels through the thickness, a contrast of 20: the layered solution is exact on the grid."""
    exact = laminate([STIFF, RESIN], [16, 16])
    got = np.asarray(effective_stiffness(layered_field(STIFF, RESIN), lengths=(1.0, 1.0, 2.0)))
    np.testing.assert_allclose(got, exact, rtol=1e-8, atol=1e-8 * exact.max())
    # Unequal layers (5 of 32 stiff), and the same laminate turned to lie normal to x1.
    exact = laminate([STIFF, RESIN], [5, 27])
    got = np.asarray(effective_stiffness(layered_field(STIFF, RESIN, split=5)))
    np.testing.assert_allclose(got, exact, rtol=1e-8, atol=1e-8 * exact.max())
    turned = np.ascontiguousarray(np.transpose(layered_field(STIFF, RESIN, n=(4, 4, 32), split=5), (2, 1, 0, 3, 4)))
    perm = [2, 1, 0, 5, 4, 3]  # x1 <-> x3 in Voigt order (11, 22, 33, 23, 13, 12)
    got = np.asarray(effective_stiffness(turned))
    np.testing.assert_allclose(got, exact[np.ix_(perm, perm)], rtol=1e-8, atol=1e-8 * exact.max())


def test_a_cubic_inclusion_is_symmetric_cubic_and_within_the_bounds():
    n = 12
    field = np.broadcast_to(RESIN, (n, n, n, 6, 6)).copy()
    field[3:9, 3:9, 3:9] = STIFF
    c = np.asarray(effective_stiffness(field))
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-8 * c.max())
    # Cubic symmetry: the three axes alike.
    np.testing.assert_allclose(np.diag(c)[:3], c[0, 0], rtol=1e-8)
    np.testing.assert_allclose(np.diag(c)[3:], c[3, 3], rtol=1e-8)
    np.testing.assert_allclose([c[0, 1], c[0, 2], c[1, 2]], c[0, 1], rtol=1e-8)
    f = 6**3 / n**3
    voigt, reuss = voigt_reuss(np.stack([STIFF, RESIN]), np.array([f, 1 - f]))
    for k in range(6):
        assert reuss[k, k] < c[k, k] < voigt[k, k]
    assert np.all(np.linalg.eigvalsh(voigt - c) > 0) and np.all(np.linalg.eigvalsh(c - reuss) > 0)


def test_gradient_equals_central_differences():
    """d C33 / d E of the inclusion and d C33 / d (box height), through the implicit solve."""

    def c33(x):
        iso = jnp.asarray(Isotropic(1.0, 0.22).stiffness())
        f = jnp.broadcast_to(jnp.asarray(RESIN), (6, 6, 8, 6, 6))
        f = f.at[1:4, 2:5, :3].set(x[0] * iso)
        # The box's height: the voxels get flatter, and the displacement's symbol moves with them.
        return effective_stiffness(f, lengths=jnp.array([1.0, 1.0, x[1]]))[2, 2]

    x0 = np.array([40e3, 1.0])
    grad = np.asarray(jax.jit(jax.grad(c33))(jnp.asarray(x0)))
    step = np.array([1.0, 1e-5])
    fd = [(float(c33(jnp.asarray(x0 + s))) - float(c33(jnp.asarray(x0 - s)))) / (2 * s.sum()) for s in np.diag(step)]
    np.testing.assert_allclose(grad, fd, rtol=1e-5)
    assert np.all(np.abs(fd) > 1e-3)


def test_a_batch_under_vmap_equals_one_by_one():
    fields = np.stack([layered_field(STIFF, RESIN, n=(2, 2, 16), split=s) for s in (3, 9)])
    batch = np.asarray(jax.jit(jax.vmap(effective_stiffness))(jnp.asarray(fields)))
    for f, c in zip(fields, batch):
        np.testing.assert_allclose(c, np.asarray(effective_stiffness(f)), rtol=1e-9, atol=1e-9 * c.max())


@pytest.mark.parametrize(
    "field, lengths, match",
    [
        (np.zeros((4, 4, 6, 6)), (1, 1, 1), "stiffness: expected a"),
        (np.full((2, 2, 2, 6, 6), np.nan), (1, 1, 1), "NaN"),
        (np.broadcast_to(RESIN, (2, 2, 2, 6, 6)), (1, 0, 1), "lengths"),
    ],
)
def test_bad_input_is_named(field, lengths, match):
    with pytest.raises(ValueError, match=match):
        effective_stiffness(field, lengths=lengths)


def test_fibre_stiffness_turns_like_the_materials_module():
    from jaxweave.materials import TransverselyIsotropic, rotate_stiffness, rotation_matrix
    from jaxweave.spectral import fibre_stiffness

    local = TransverselyIsotropic(200e3, 15e3, 0.25, 0.4, 10e3).stiffness()
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, -0.2, 0.9], [-0.6, 0.7, 0.1]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    turned = np.asarray(jax.jit(jax.vmap(fibre_stiffness, in_axes=(None, 0)))(jnp.asarray(local), jnp.asarray(axes)))
    for a, c in zip(axes, turned):
        np.testing.assert_allclose(c, rotate_stiffness(local, rotation_matrix(a)), rtol=1e-12, atol=1e-9 * local.max())


# The plain preset's yarns as voxels: coarse grids for the fast suite.
MATERIALS_ARGS = dict(resin=(3.5e3, 0.35), yarn=(200e3, 15e3, 0.25, 0.4, 10e3))


def _materials():
    from jaxweave.materials import Materials, TransverselyIsotropic

    return Materials.uniform(Isotropic(*MATERIALS_ARGS["resin"]), TransverselyIsotropic(*MATERIALS_ARGS["yarn"]))


def test_voxel_yarn_fraction_converges_to_the_exact_volume_fraction():
    import jaxweave as jw
    from jaxweave.properties import yarn_volume_fraction
    from jaxweave.spectral import voxelise

    rve = jw.build_rve(jw.preset("plain"))
    exact = float(yarn_volume_fraction(rve))
    errors = [abs(float(voxelise(rve, _materials(), (n, n, n // 2)).fraction.mean()) / exact - 1) for n in (8, 16)]
    assert errors[1] < 0.05 and errors[1] < errors[0] / 2, errors
    f = voxelise(rve, _materials(), (8, 8, 4))
    assert float(f.fraction.min()) >= 0 and float(f.fraction.max()) <= 1
    resin = f.fraction == 0
    in_resin = np.asarray(f.stiffness)[np.asarray(resin)]
    np.testing.assert_allclose(in_resin, np.broadcast_to(RESIN, in_resin.shape))


@pytest.mark.slow  # 90 s, most of it compiling the forward derivative of the whole chain
def test_homogenise_fft_gradient_in_the_weave_parameters_equals_central_differences():
    """E1 and E3 (C11 and C33) of the plain preset with respect to the warp height and the weft
    spacing (which moves the box), through the projections, the voxels and the solve."""
    import jaxweave as jw
    from jaxweave.spectral import homogenise_fft

    weave = jw.preset("plain")
    p0 = jw.default_params(weave)

    def moduli(x):
        p = jw.WeaveParams(**{**{f: getattr(p0, f) for f in p0.__dataclass_fields__},
                              "warp_b": p0.warp_b * x[0], "weft_spacing": p0.weft_spacing * x[1]})
        c = homogenise_fft(jw.build_rve(weave, p), _materials(), shape=(8, 8, 4))
        return jnp.stack([c[0, 0], c[2, 2]])

    x0 = jnp.array([1.0, 1.0])
    jac = np.asarray(jax.jacfwd(moduli)(x0))
    h = 1e-5
    fd = np.stack([(np.asarray(moduli(x0.at[k].add(h))) - np.asarray(moduli(x0.at[k].add(-h)))) / (2 * h)
                   for k in range(2)], axis=1)
    np.testing.assert_allclose(jac, fd, rtol=1e-4)
    assert np.all(np.abs(fd) > 1.0), "both parameters move both moduli"


def test_grid_shape_takes_even_counts_of_voxels_no_larger_than_the_side():
    from jaxweave.spectral import grid_shape

    assert grid_shape([0, 0, -0.3], [4, 2, 1.1], 0.0625) == (64, 32, 24)  # 1.4 / 0.0625 = 22.4 -> 24
    assert grid_shape([0, 0, 0], [1, 1, 0.01], 0.5) == (2, 2, 2)
    with pytest.raises(ValueError, match="side"):
        grid_shape([0, 0, 0], [1, 1, 1], 0.0)


def test_homogenise_fft_cli_on_a_preset(tmp_path, capsys):
    """``jaxweave homogenise plain --fft``: the constants of the geometry ``jaxweave mesh``
    meshes, in the mesher's box (resin above and below), written to DIR/homogenised_fft.json."""
    import json

    from jaxweave.cli import main

    toml = tmp_path / "m.toml"
    toml.write_text('[resin]\nE = 3500.0\nnu = 0.35\n[yarn]\nE1 = 150000.0\nE2 = 10000.0\nnu12 = 0.3\n'
                    'nu23 = 0.4\nG12 = 5000.0\n')
    args = ["homogenise", "plain", "--fft", "--shape", "16,16,8", "--materials", str(toml), "--json"]
    assert main(args + ["--out", str(tmp_path / "h")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "h" / "homogenised_fft.json").read_text())["stiffness"] == res["stiffness"]
    c, vf = np.array(res["stiffness"]), res["volume_fraction"]
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-8 * c.max())
    assert res["shape"] == [16, 16, 8] and res["box"][2][0] < -0.225  # the resin layer below the yarns
    assert abs(vf["yarn_voxels"] / vf["yarn_exact"] - 1) < 0.1
    e = res["engineering_constants"]
    assert 3500 < min(e["E1"], e["E2"], e["E3"]) and max(e["E1"], e["E2"]) < 150000 * vf["yarn_exact"]
    assert main(["homogenise", "plain", "--fft", "--shape", "8,8", "--materials", str(toml)]) == 2
    assert "--shape: expected three voxel counts" in capsys.readouterr().err
    assert main(["homogenise", "plain", "--fft"]) == 2
    assert "--materials: the FFT route needs" in capsys.readouterr().err
    assert main(["homogenise", str(tmp_path), "--shape", "8,8,4"]) == 2
    assert "options of the FFT route" in capsys.readouterr().err


def test_batch_fft_columns_equal_each_sample_homogenised_alone(tmp_path):
    """``jaxweave batch --homogenise fft``: the vmapped constants of each valid sample equal
    those of the same sample's weave (built from its scaled dimensions) homogenised on its own."""
    import jaxweave as jw
    from jaxweave.batch import add_fft_columns, evaluate_batch, latin_hypercube, sample_weave
    from jaxweave.materials import engineering_constants
    from jaxweave.mesh.volume import DEFAULT_SIZE
    from jaxweave.spectral import homogenise_fft

    weave, shape = jw.preset("plain"), (8, 8, 4)
    ms = latin_hypercube(2, seed=1)
    evaluate_batch(weave, ms, str(tmp_path), chunk=2, progress=lambda s: None)
    table = add_fft_columns(weave, str(tmp_path), _materials(), shape, chunk=2, progress=lambda s: None)
    margin = np.array([0, 0, 0.5 * DEFAULT_SIZE * jw.build_rve(weave).min_radius()])
    for i in np.flatnonzero(table["ok"]):
        rve = jw.build_rve(sample_weave(weave, ms[i]))
        alone = engineering_constants(np.asarray(homogenise_fft(rve, _materials(), shape, rve.lo - margin,
                                                                rve.hi + margin)))
        for k in ("E1", "E2", "E3", "G12", "nu12"):
            assert abs(table[f"fft_{k}"][i] / alone[k] - 1) < 1e-6, (i, k)
    assert table["ok"].sum() == 2


def test_voxel_blocks_and_broad_phase_give_the_direct_fractions():
    """On a grid that the blocks do not divide (padded in x1), with and without the broad phase:
    each voxel's yarn fraction is the ramp of the signed distances that ``RVE.signed_distances``
    gives at its centre, in grid order. (No centre on the plain weave's mid-plane x3 = 0: there
    a point between a weft's crests has two feet on its spine, and rounding picks one.)"""
    import jaxweave as jw
    from jaxweave.spectral import voxel_centres, voxelise

    rve, shape = jw.build_rve(jw.preset("plain")), (9, 7, 6)
    centres = voxel_centres(rve.lo, rve.hi, shape).reshape(-1, 3)
    width = float(np.prod((rve.hi - rve.lo) / np.array(shape)) ** (1 / 3))
    direct = np.clip(0.5 - np.asarray(rve.signed_distances(centres)) / width, 0, 1).sum(axis=0)
    for capacity in (None, 0.5):
        f = voxelise(rve, _materials(), shape, capacity=capacity)
        np.testing.assert_allclose(np.asarray(f.fraction).reshape(-1), np.minimum(direct, 1.0), atol=1e-9)
