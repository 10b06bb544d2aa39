"""The shared broad phase: the (point, yarn) candidates hold every point a yarn holds, and the
contact measure built on them equals the dense measure of every point against every yarn."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import jaxweave as jw
from jaxweave.mesh.sample import contact_measure, enlarged, surface_points
from jaxweave.neighbours import chunk_boxes, point_candidates


def _surface_samples(rve, n, seed=0):
    rng = np.random.default_rng(seed)
    pts = [surface_points(rve.yarn(k), rng.random(n), rng.random(n))[0] for k in range(rve.n_yarns)]
    return np.concatenate(pts), np.repeat(np.arange(rve.n_yarns), n)


def test_point_candidates_equal_a_brute_force_box_test(rves):
    """Every (point, yarn) pair whose point lies in one of the yarn's boxes under some periodic
    shift, found by testing every box against every point, and no other."""
    _, rve = rves["twill"]
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    pts = lo - 0.2 + rng.random((3000, 3)) * (hi - lo + 0.4)
    p, y, shift = point_candidates(rve, pts, margin=0.01)
    assert np.all(shift == 0)
    lengths = np.asarray(rve.lengths)
    expect = set()
    for k, boxes in enumerate(chunk_boxes(rve, margin=0.01)):
        for s1 in (-1, 0, 1):
            for s2 in (-1, 0, 1):
                b = boxes + np.array([s1 * lengths[0], s2 * lengths[1], 0.0])
                inside = np.all((pts[:, None] >= b[None, :, 0]) & (pts[:, None] <= b[None, :, 1]), axis=2).any(axis=1)
                expect |= {(int(i), k) for i in np.flatnonzero(inside)}
    assert set(zip(p.tolist(), y.tolist())) == expect
    assert 0 < len(expect) < 0.5 * len(pts) * rve.n_yarns  # the boxes prune


def test_contact_measure_equals_the_dense_measure(rves):
    """On the offset geometry of the layer-to-layer weave, the broad-phase measure finds exactly
    the touching points of the dense one (every point against every yarn but its own), with the
    same yarn and the same value to rounding."""
    _, rve = rves["layer-to-layer"]
    big = enlarged(rve, 0.02)
    pts, own = _surface_samples(rve, 400)
    rho, other = contact_measure(big, pts, own)
    dense = np.asarray(eqx.filter_jit(lambda r, q: r.radial_measures(q))(big, jnp.asarray(pts)))
    dense[own, np.arange(len(pts))] = np.inf
    touch = dense.min(axis=0) <= 1.0
    assert touch.sum() > 100
    np.testing.assert_array_equal(rho <= 1.0, touch)
    np.testing.assert_array_equal(other[touch], dense.argmin(axis=0)[touch])
    np.testing.assert_allclose(rho[touch], dense.min(axis=0)[touch], rtol=0, atol=1e-13)


def test_contact_measure_in_a_box_periodic_in_x3_tests_the_copies_above_and_below():
    """A stack of plain plies 0.05 apart in x3 (period = thickness + 0.05): on the geometry grown
    by 0.1 the ply's top touches the copy above, a contact found only through the x3 images."""
    rve = jw.build_rve(jw.preset("plain"))
    z0, z1 = float(rve.lo[2]), float(rve.hi[2])
    stacked = jw.RVE(rve.lo, rve.hi.at[2].set(z1 + 0.05), rve.groups, trimmed=True, periodic_x3=True)
    pts, own = _surface_samples(rve, 300)
    top = pts[:, 2] > z1 - 0.02
    flat = contact_measure(enlarged(rve, 0.1), pts, own)[0]
    stack = contact_measure(enlarged(stacked, 0.1), pts, own)[0]
    assert np.any(top & (stack <= 1.0) & (flat > 1.0))
    assert z1 - z0 < float(stacked.lengths[2])
