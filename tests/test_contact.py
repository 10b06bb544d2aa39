"""Contact detection: candidate pairs, classification, areas, penetration."""

from functools import partial

import equinox as eqx
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.contact import candidate_pairs, detect_contacts


@pytest.mark.slow  # kept out of the default profile (CI budget)
def test_candidate_pairs_contain_every_touching_pair(rves):
    _, rve = rves["layer-to-layer"]
    cand = {tuple(p) for p in candidate_pairs(rve, margin=0.01)}
    allp = {(i, j) for i in range(rve.n_yarns) for j in range(i + 1, rve.n_yarns)}
    assert len(cand) < len(allp)  # the boxes prune
    rep = detect_contacts(rve)
    assert {tuple(p) for p in rep.pairs} <= cand


def test_plain_weave_contacts(rves):
    w, rve = rves["plain"]
    rep = detect_contacts(rve, w)
    # every weft crosses both warps: 4 weaving contacts, touching (no penetration)
    assert rep.counts["weaving"] == 4 and sum(rep.counts.values()) == 4
    assert float(rep.max_penetration.max()) < 1e-9
    assert np.all(rep.area > 0)


@pytest.mark.slow  # 15 s: kept out of make test for CI's budget (make test-all runs it)
def test_layer_to_layer_32_contacts(rves):
    w, rve = rves["layer-to-layer-32"]
    rep = detect_contacts(rve, w)
    # 12 stuffers rest on 4 warp columns of their layer (weaving) and touch the 4 of the layer
    # above (the layer spacing is exactly warp + stuffer height: intermediate); 4 binders pass
    # over or under 4 coded sections each (weaving).
    assert rep.counts == {"weaving": 12 * 4 + 4 * 4, "intermediate": 12 * 4, "lateral": 0, "longitudinal": 0}
    assert float(rep.max_penetration.max()) < 1e-9


def test_overlap_is_reported_as_penetration():
    # Two warp layers touching (layer spacing = warp height); move the upper layer down by 0.02:
    # each column's two yarns overlap by 0.02, a longitudinal contact of that depth.
    w = jw.Weave(coding=[["1+", "1+"]], n_layers=2, layer_spacing=0.2, warp_width=0.6, weft_width=0.6)
    rve = jw.build_rve(w)
    pts = rve.groups[0].yarns.spine.points
    moved = pts.at[2:, :, 2].add(-0.02)
    rve = eqx.tree_at(lambda r: r.groups[0].yarns.spine.points, rve, moved)
    rep = detect_contacts(rve, w)
    for pair in ((0, 2), (1, 3)):
        k = [n for n, p in enumerate(rep.pairs) if tuple(p) == pair][0]
        assert rep.types[k] == "longitudinal"
        assert abs(float(rep.max_penetration[k]) - 0.02) < 1e-9
        assert rep.area[k] > 0
    k = [n for n, p in enumerate(rep.pairs) if tuple(p) == (0, 1)]
    assert not k  # side by side with a 0.4 gap: no contact


def test_side_by_side_warp_yarns_are_a_lateral_contact():
    # Warp 0.998 wide at spacing 1.0: a 0.002 gap, inside the default contact tolerance
    # (5% of the smallest radius, 0.005 here).
    w = jw.Weave(coding=[["0+", "0+"]], warp_width=0.998, weft_width=0.7)
    rep = detect_contacts(jw.build_rve(w), w)
    k = [n for n, p in enumerate(rep.pairs) if tuple(p) == (0, 1)]
    assert k and rep.types[k[0]] == "lateral"
    assert abs(float(rep.min_distance[k[0]]) - 0.002) < 1e-9
    assert float(rep.max_penetration[k[0]]) == 0.0


def test_candidate_pairs_buffer_overflow_reallocates(rves):
    """The jitted update reports its count; a buffer too small is regrown and the result is the same."""
    _, rve = rves["layer-to-layer"]
    full = candidate_pairs(rve, margin=0.01)
    small = candidate_pairs(rve, margin=0.01, capacity=1)
    np.testing.assert_array_equal(full, small)
    assert len(full) > 1 and np.all(full[:, 0] < full[:, 1])


def test_pair_distances_in_chunks_equal_one_call(monkeypatch):
    """Pairs go through in fixed chunks (the last padded) on large RVEs: the same numbers."""
    import jaxweave.rve as rve_module
    from jaxweave.contact import pair_distances

    rve = jw.build_rve(jw.preset("twill"))
    pairs = candidate_pairs(rve)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    d1, a1 = pair_distances(rve, both, n_u=8, n_v=4)
    monkeypatch.setattr(rve_module, "SAMPLES_PER_CALL", 3 * 32)  # chunks of 2 pairs
    assert max(len(r) for r, *_ in rve_module.pair_chunks(rve, both, 32)) == 2
    d2, a2 = pair_distances(rve, both, n_u=8, n_v=4)
    # Equal to rounding, not bit for bit: XLA vectorises a batch of 2 pairs and one of all of
    # them differently (16 of 1,024 distances differed by 8e-16 at the default optimisation).
    scale = rve.min_radius()
    np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(a1, a2, rtol=1e-12, atol=0)


def test_report_min_gap_is_the_least_distance_over_every_pair():
    """Warp yarns 0.9 wide at spacing 1.0 and the weft lifted far above them: no contact, and the
    report's gap (found by growing the candidates' margin) is the 0.1 gap between neighbouring
    warps, which the first candidates (margin 2 x tolerance) leave out."""
    w = jw.Weave(coding=[["0+", "0+"]], warp_width=0.9, weft_width=0.7)
    rve = jw.build_rve(w)
    lifted = rve.groups[1].yarns.spine.points.at[:, :, 2].add(2.0)
    rve = eqx.tree_at(lambda r: r.groups[1].yarns.spine.points, rve, lifted)
    rep = detect_contacts(rve, w)
    assert sum(rep.counts.values()) == 0 and rep.n_candidates == 0
    assert abs(rep.min_gap - 0.1) < 1e-9
    assert rep.to_dict()["min_gap"] == rep.min_gap


def test_detect_contacts_measures_only_what_the_boxes_let_through_and_loses_nothing(rves):
    """The report from the culled samples (each sample measured only against the yarns whose
    boxes hold it) equals the dense one: every sample of every candidate pair, both ways."""
    from jaxweave.contact import interference, pair_distances

    w, rve = rves["layer-to-layer"]
    rep = detect_contacts(rve, w, n_u=32, n_v=12, refine=False)
    cand = candidate_pairs(rve, margin=2 * rep.tolerance)
    n = len(cand)
    d, a = pair_distances(rve, np.concatenate([cand, cand[:, ::-1]]), n_u=32, n_v=12)
    min_d = np.minimum(d.min(axis=1)[:n], d.min(axis=1)[n:])
    side = np.where(d <= rep.tolerance, a, 0.0).sum(axis=1)
    keep = min_d <= rep.tolerance
    assert rep.n_candidates == n and keep.sum() == len(rep.pairs) > 0
    np.testing.assert_array_equal(rep.pairs, cand[keep])
    np.testing.assert_allclose(rep.min_distance, min_d[keep], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rep.area, ((side[:n] + side[n:]) / 2)[keep], rtol=1e-12)
    assert abs(rep.min_gap - min_d.min()) < 1e-12
    check = interference(rve, n_u=32, n_v=12, refine=False)
    inside = np.zeros((rve.n_yarns, 32 * 12), dtype=bool)
    np.logical_or.at(inside, np.concatenate([cand[:, 0], cand[:, 1]]), d < 0)
    assert check["points"] == int(inside.sum())
    assert abs(check["max_depth"] - max(0.0, -float(d.min()))) < 1e-12


def test_sampled_pair_minima_equal_every_sample_measured_within_reach(rves):
    """surface_penetration's kernel: the least distance of random samples measured only where the
    boxes grown by ``reach`` hold them equals the dense one (every sample of both yarns, both ways)
    wherever that is at most ``reach``, and is above ``reach`` elsewhere (the plain weave with its
    wefts lowered into the warps: penetrating pairs, and warp pairs 0.2 apart)."""
    from jaxweave.contact import pair_distances, sampled_pair_minima

    _, plain = rves["plain"]
    rve = eqx.tree_at(lambda r: r.groups[1].yarns.spine.points, plain,
                      plain.groups[1].yarns.spine.points.at[:, :, 2].add(-0.01))
    rng = np.random.default_rng(3)
    samples = (rng.random(400), rng.random(400))
    cand = candidate_pairs(rve, margin=0.3)
    pairs = np.concatenate([cand, [[cand[0, 1], cand[0, 0]]]])  # either order, repeated
    n = len(pairs)
    d, _ = pair_distances(rve, np.concatenate([pairs, pairs[:, ::-1]]), samples=samples)
    dense = np.minimum(d.min(axis=1)[:n], d.min(axis=1)[n:])
    reach = 0.05
    got = sampled_pair_minima(rve, pairs, samples, reach)
    near = dense <= reach
    assert near.any() and (~near).any() and dense.min() < 0
    np.testing.assert_allclose(got[near], dense[near], rtol=0, atol=1e-12)
    assert np.all(got[~near] > reach)


def test_sample_gaps_are_the_least_dense_distance_to_any_other_yarn(rves):
    """The 3D picture's gaps (contact.sample_gaps): each sample's least signed distance to any
    other yarn, measured only where another yarn's boxes grown by ``reach`` hold it, equals the
    least over every other yarn of the dense measure (pair_distances, every sample against every
    yarn) wherever that is at most ``reach``, and is inf elsewhere; the points are the surface at
    the samples (the plain weave with its wefts lowered into the warps)."""
    from jaxweave.contact import pair_distances, sample_gaps

    _, plain = rves["plain"]
    rve = eqx.tree_at(lambda r: r.groups[1].yarns.spine.points, plain,
                      plain.groups[1].yarns.spine.points.at[:, :, 2].add(-0.01))
    rng = np.random.default_rng(5)
    uv = rng.random((300, 2))
    n = rve.n_yarns
    every = np.array([(i, j) for i in range(n) for j in range(n) if i != j])
    d, _ = pair_distances(rve, every, samples=(uv[:, 0], uv[:, 1]))
    dense = np.full((n, len(uv)), np.inf)
    for (i, _), row in zip(every, d):
        dense[i] = np.minimum(dense[i], row)
    reach = 0.05
    points, gaps = sample_gaps(rve, (uv[:, 0], uv[:, 1]), reach)
    near = dense <= reach
    assert near.any() and (~near).any() and dense.min() < 0
    np.testing.assert_allclose(gaps[near], dense[near], rtol=0, atol=1e-12)
    assert np.all(np.isinf(gaps[~near]))
    k = 2  # a weft: its surface at the samples
    want = np.stack([np.asarray(rve.yarn(k).surface(u, v)) for u, v in uv[:5]])
    np.testing.assert_allclose(points[k, :5], want, rtol=0, atol=1e-12)


def test_refined_penetration_is_the_local_minimum_of_the_surface_distance(rves):
    """With the wefts of the plain weave lowered into the warps, each penetrating pair's refined
    depth is the local minimum over the source surface (found again by scipy's Nelder-Mead from
    the best sample of a 10x denser grid) to 1e-9, and never shallower than that dense grid."""
    import jax
    from scipy.optimize import minimize

    from jaxweave.contact import pair_distances
    from jaxweave.projection import signed_distance, wrap_transverse

    w, rve = rves["plain"]
    lowered = rve.groups[1].yarns.spine.points.at[:, :, 2].add(-0.01)
    rve = eqx.tree_at(lambda r: r.groups[1].yarns.spine.points, rve, lowered)
    coarse = detect_contacts(rve, w, n_u=24, n_v=8, refine=False)
    refined = detect_contacts(rve, w, n_u=24, n_v=8)
    np.testing.assert_array_equal(refined.pairs, coarse.pairs)
    assert np.all(refined.min_distance <= coarse.min_distance)
    deep = np.flatnonzero(refined.min_distance < -1e-3)
    assert len(deep) >= 2 and np.all(refined.min_distance[deep] < coarse.min_distance[deep] - 1e-6)
    n_u, n_v = 240, 80
    pairs = refined.pairs[deep]
    both = np.concatenate([pairs, pairs[:, ::-1]])
    d, _ = pair_distances(rve, both, n_u=n_u, n_v=n_v)
    group_of, local = rve.yarn_slots()

    @partial(jax.jit, static_argnums=4)
    def fun(x, ys, yd, ref, axis, period):
        return signed_distance(yd, wrap_transverse(ys.surface(x[0], x[1]), ref, axis, period))

    for k in range(len(pairs)):
        r = min((k, k + len(pairs)), key=lambda q: d[q].min())
        s_yarn, d_yarn = (int(y) for y in both[r])
        g = rve.groups[group_of[d_yarn]]
        args = (rve.yarn(s_yarn), rve.yarn(d_yarn), g.transverse_reference()[local[d_yarn]], g.transverse_axis,
                rve.lengths[g.transverse_axis])
        best = int(np.argmin(d[r]))
        x0 = np.array([(best // n_v + 0.5) / n_u, (best % n_v) / n_v])
        res = minimize(lambda x, args=args: float(fun(x, *args)), x0, method="Nelder-Mead",
                       options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 4000})
        assert refined.min_distance[deep[k]] <= d[r].min() + 1e-15  # never shallower than the dense grid
        assert abs(refined.min_distance[deep[k]] - res.fun) < 1e-9
