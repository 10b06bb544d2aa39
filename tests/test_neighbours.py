"""The shared broad phase: the (point, yarn) candidates hold every point a yarn holds, and the
contact measure built on them equals the dense measure of every point against every yarn."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxweave as jw
from jaxweave.mesh.sample import contact_measure, enlarged, surface_points
from jaxweave.neighbours import chunk_boxes, point_candidates, spine_chunk_boxes
from jaxweave.section import EllipseSection
from jaxweave.spine import straight_spine
from jaxweave.yarn import Yarn

from .helpers import backend_compiles


def _surface_samples(rve, n, seed=0):
    rng = np.random.default_rng(seed)
    pts = [surface_points(rve.yarn(k), rng.random(n), rng.random(n))[0] for k in range(rve.n_yarns)]
    return np.concatenate(pts), np.repeat(np.arange(rve.n_yarns), n)


def test_boxes_hold_a_section_that_swells_between_the_knots():
    """A straight yarn has two knots, at u = 0 and 1; its width peaks between them (0.6 at
    u = 0.5 against 0.2 at the knots, a scale field of 1.3 on top): the boxes take the largest
    radii of the stations within a chunk and the largest scale, so they still hold the surface."""
    spine = straight_spine(jnp.zeros(3), jnp.array([4.0, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0]))
    scale = jnp.ones((2, 8)).at[1, 0].set(1.3)  # theta = 0: along e1 = -x2, at u = 0.5
    section = EllipseSection(jnp.array([0.0, 0.5]), jnp.array([0.2, 0.6]), jnp.array([0.1, 0.15]),
                             jnp.array([0.0, 0.5]), scale)
    yarn = Yarn(spine, section)
    (box,) = np.asarray(jax.jit(spine_chunk_boxes)(yarn, 0.0))
    uu, vv = (x.ravel() for x in np.meshgrid(np.arange(400) / 400, np.arange(72) / 72, indexing="ij"))
    pts = np.asarray(jax.jit(jax.vmap(yarn.surface))(jnp.asarray(uu), jnp.asarray(vv)))
    assert np.all((pts >= box[0]) & (pts <= box[1]))
    widest = -pts[:, 1].min()
    assert widest > 0.6 * 1.25 and -box[0, 1] < widest * 1.06  # held, and not by a wide margin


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
    dense = np.array(eqx.filter_jit(lambda r, q: r.radial_measures(q))(big, jnp.asarray(pts)))
    dense[own, np.arange(len(pts))] = np.inf
    touch = dense.min(axis=0) <= 1.0
    assert touch.sum() > 100
    np.testing.assert_array_equal(rho <= 1.0, touch)
    np.testing.assert_array_equal(other[touch], dense.argmin(axis=0)[touch])
    np.testing.assert_allclose(rho[touch], dense.min(axis=0)[touch], rtol=0, atol=1e-13)


def test_measure_candidates_compiles_one_program_per_group_and_measure(rves):
    """A call with a few points and one with thousands run the same compiled program (blocks of a
    fixed size in calls of a fixed count): the second call compiles nothing, and the points they
    share get the same measures."""
    from jaxweave.neighbours import measure_candidates

    _, rve = rves["plain"]
    rng = np.random.default_rng(7)
    many = rng.uniform(0, 1, (3000, 3)) * rve.box_lengths()
    yarn = rng.integers(0, rve.n_yarns, len(many))
    k = rve.n_yarns + 1
    yarn[:k] = np.arange(k) % rve.n_yarns  # the few points reach every group
    few = measure_candidates(rve, many[:k], yarn[:k])  # the first call compiles
    with backend_compiles() as names:
        every = measure_candidates(rve, many, yarn)
    assert [n for n in names if "block_measures" in n] == []
    np.testing.assert_allclose(every[:k], few, rtol=0, atol=1e-13)


def test_contact_measure_in_a_box_periodic_in_x3_tests_the_copies_above_and_below():
    """Plain plies stacked 0.2 apart in x3: a point 0.01 under the lowest surface point's copy one
    period up (and one 0.01 over the highest point's copy one period down) lies in that yarn's
    copy on the geometry grown by 0.02, which only the x3 images find; the single ply has no yarn
    there."""
    rve = jw.build_rve(jw.preset("plain"))
    pts, own = _surface_samples(rve, 300)
    low, high = np.argmin(pts[:, 2]), np.argmax(pts[:, 2])
    z0, z1 = float(pts[low, 2]), float(pts[high, 2])
    period = z1 - z0 + 0.2
    stacked = jw.RVE(rve.lo.at[2].set(z0), rve.hi.at[2].set(z0 + period), rve.groups, trimmed=True, periodic_x3=True)
    q = np.stack([pts[low] + [0.0, 0.0, period - 0.01], pts[high] - [0.0, 0.0, period - 0.01]])
    yarns = own[[low, high]]
    others = (yarns + 1) % rve.n_yarns
    flat = contact_measure(enlarged(rve, 0.02), q, others)[0]
    stack, hit = contact_measure(enlarged(stacked, 0.02), q, others)
    assert np.all(flat > 1.0) and np.all(stack <= 1.0)
    np.testing.assert_array_equal(hit, yarns)


def test_yarn_slots_map_every_global_index_to_its_group_and_place(rves):
    for name, (_, rve) in rves.items():
        group, local = rve.yarn_slots()
        for k in range(rve.n_yarns):
            assert rve.groups[group[k]].index[local[k]] == k, name
