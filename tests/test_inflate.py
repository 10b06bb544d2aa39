"""Shrink-then-inflate until contact (2.6): analytic cylinders (Fig. 32), contact-free presets
checked by independent dense sampling, the too-dense error, and the smooth variant's gradients."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave import buffers
from jaxweave import inflate as inf
from jaxweave.inflate import broadphase, driver, stop_rule
from jaxweave.inflate import grid as ngrid
from jaxweave.neighbours import chunk_boxes, spine_chunk_boxes
from jaxweave.properties import yarn_volume_fraction
from jaxweave.rve import RVE, YarnGroup, default_params, take_rows
from jaxweave.section import EllipseSection
from jaxweave.spine import straight_spine
from jaxweave.yarn import Yarn

from .helpers import central_difference, surface_points


def _cylinders(distance, radius=1.0, length=4.0, period=10.0):
    """Two parallel circular cylinders along x1 at x2 = 0 and x2 = distance (Fig. 32)."""
    starts = jnp.array([[0.0, 0.0, 0.0], [0.0, distance, 0.0]])
    spines = jax.vmap(lambda s: straight_spine(s, jnp.array([length, 0.0, 0.0]), jnp.array([0.0, -1.0, 0.0])))(starts)
    r = jnp.full((2, 1), radius)
    sections = EllipseSection(jnp.zeros((2, 1)), r, r, jnp.zeros((2, 1)), jnp.ones((2, 1, 1)))
    group = YarnGroup(Yarn(spines, sections), jnp.full(2, 0.7), index=(0, 1), family=(1, 1), transverse_axis=1)
    return RVE(jnp.array([0.0, -period / 2, -radius]), jnp.array([length, period / 2, radius]), (group,))


def _node_points(rve, k):
    y = rve.yarn(k)
    n_u, n_t = y.section.scale.shape
    u = jnp.arange(n_u) / n_u
    v = jnp.arange(n_t) / n_t
    pts = jax.vmap(lambda uu: jax.vmap(lambda vv: y.surface(uu, vv))(v))(u)
    return np.asarray(pts), np.asarray(y.section.scale)


@pytest.mark.slow
@pytest.mark.parametrize("refine", [1, 3])
def test_cylinders_meet_on_the_mid_plane(refine):
    """Nodes solved exactly (refine=1) lie on the plane x2 = d / 2; the conforming step
    (refine=3) only pulls them back by the bilinear interpolation error between nodes, so that
    no point of the surface, nodes or between, passes the plane."""
    d = 1.5
    res = inf.inflate_until_contact(_cylinders(d), offset=0.0, n_theta=32, refine=refine)
    assert res.threshold == pytest.approx(0.7)  # overlap until 2 r s < d, i.e. s < 0.75
    tol = 1e-9 if refine == 1 else 1e-2
    for k, sign in ((0, 1.0), (1, -1.0)):
        pts, scale = _node_points(res.rve, k)
        x2 = pts[..., 1]
        # Never past the plane x2 = d / 2 (cylinder 0 on its left, cylinder 1 on its right) ...
        assert np.all(sign * (x2 - d / 2) <= 1e-9)
        # ... and the nodes inside the contact patch lie on it (planar interface, Fig. 32).
        cut = scale < 1.0
        inner = cut & np.roll(cut, 1, axis=1) & np.roll(cut, -1, axis=1)
        assert inner.sum() >= 4 * scale.shape[0]
        assert np.max(np.abs(x2[inner] - d / 2)) < tol
        # Away from the contact the section keeps its nominal radius.
        assert np.all(scale[:, ~np.any(cut, axis=0)] == 1.0)
    if refine > 1:
        # Without an offset, what is left between the refined samples is second order (< 0.2%
        # of the radius here); the default-style offset of 2% of the radius absorbs it.
        depth, _ = inf.surface_penetration(res.rve, res.pairs, n_samples=3000)
        assert depth.max() <= 2e-3
        res = inf.inflate_until_contact(_cylinders(d), offset=0.02, n_theta=32, refine=refine)
        depth, dmin = inf.surface_penetration(res.rve, res.pairs, n_samples=3000)
        assert depth.max() == 0.0 and 0.0 < dmin.min() < 0.02


def _crossing(height, radius=1.0, length=4.0):
    """A warp along x1 at x3 = 0 and a weft along x2 crossing over it at x3 = ``height``
    (circular sections of ``radius``): they overlap where ``height < 2 radius``."""
    def group(start, period, width_axis, axis, index, family):
        spine = jax.vmap(lambda s: straight_spine(s, jnp.asarray(period), jnp.asarray(width_axis), axis=axis))(
            jnp.asarray([start]))
        r = jnp.full((1, 1), radius)
        section = EllipseSection(jnp.zeros((1, 1)), r, r, jnp.zeros((1, 1)), jnp.ones((1, 1, 1)))
        return YarnGroup(Yarn(spine, section), jnp.full(1, 0.7), index=(index,), family=(family,),
                         transverse_axis=1 - axis)

    warp = group([0.0, 0.0, 0.0], [length, 0.0, 0.0], [0.0, -1.0, 0.0], 0, 0, 1)
    weft = group([length / 2, -length / 2, height], [0.0, length, 0.0], [1.0, 0.0, 0.0], 1, 1, 2)
    return RVE(jnp.array([0.0, -length / 2, -radius]), jnp.array([length, length / 2, height + radius]), (warp, weft))


@pytest.mark.contract
@pytest.mark.parametrize("master", ["warp", "weft"])
def test_master_family_keeps_its_shape(master):
    """A warp and a weft that overlap (Fig. 33 b): the master family's section is unchanged to
    1e-12, the slave's is cut down where it meets the master, and the slave's surface then
    stays outside the master's nominal section. Balanced (Fig. 33 c), both give way."""
    height, radius = 1.6, 1.0
    res = inf.inflate_until_contact(_crossing(height, radius), offset=0.0, n_theta=16, master=master)
    k_master, k_slave = (0, 1) if master == "warp" else (1, 0)
    master_scale = np.asarray(res.rve.yarn(k_master).section.scale)
    slave_scale = np.asarray(res.rve.yarn(k_slave).section.scale)
    assert np.max(np.abs(master_scale - 1.0)) <= 1e-12
    assert slave_scale.min() < 0.95
    # Every slave surface node is outside the master's nominal (circular) section, up to the
    # bilinear error between the nodes where the refined pass pulled it back.
    pts, _ = _node_points(res.rve, k_slave)
    if master == "warp":
        dist = np.hypot(pts[..., 1], pts[..., 2])  # the warp's axis: x2 = x3 = 0
    else:
        dist = np.hypot(pts[..., 0] - 2.0, pts[..., 2] - height)  # the weft's: x1 = 2, x3 = height
    assert dist.min() >= radius * (1 - 1e-9)
    balanced = inf.inflate_until_contact(_crossing(height, radius), offset=0.0, n_theta=16)
    for k in (0, 1):
        assert np.asarray(balanced.rve.yarn(k).section.scale).min() < 0.95


@pytest.mark.slow  # kept out of the default profile (CI budget)
def test_too_dense_names_the_pair():
    with pytest.raises(ValueError, match=r"too dense: yarn 1 \(warp\) and yarn 2 \(warp\)"):
        inf.inflate_until_contact(_cylinders(0.05), offset=0.0, n_theta=32)


def test_bad_arguments():
    rve = _cylinders(1.5)
    for kwargs, field in (
        ({"increment": 0.0}, "increment"),
        ({"min_shrink": 1.5}, "min_shrink"),
        ({"offset": -1.0}, "offset"),
        ({"master": "stuffer"}, "master"),
        ({"n_theta": 4}, "n_theta"),
    ):
        with pytest.raises(ValueError, match=field):
            inf.inflate_until_contact(rve, **kwargs)


def _min_radius(rve):
    return min(min(float(np.min(g.yarns.section.a)), float(np.min(g.yarns.section.b))) for g in rve.groups)


def _check_contact_free(weave, path, n_samples=3000):
    rve = jw.build_rve(weave, path=path)
    res = inf.inflate_until_contact(rve)
    depth, dmin = inf.surface_penetration(res.rve, res.pairs, n_samples=n_samples, seed=7)
    r = _min_radius(rve)
    assert depth.max() <= 1e-6 * r, f"{weave.name}: penetration {depth.max() / r:.3g} of the smallest radius"
    assert np.all(res.min_scale > 0.3)
    return rve, res, dmin


@pytest.mark.slow
def test_spline_plain_weave_is_made_contact_free():
    """The TexGen-style input (splines through the crossings) interpenetrates by ~40% of the
    weft's half-height; inflated until contact, dense sampling finds no penetration."""
    w = jw.preset("plain")
    rve, res, dmin = _check_contact_free(w, "spline")
    nominal, _ = inf.surface_penetration(rve, res.pairs, n_samples=3000, seed=7)
    assert nominal.max() > 0.2 * _min_radius(rve)
    assert res.threshold < 1.0
    assert dmin.min() > 0  # a resin gap of the order of the offset remains
    assert float(yarn_volume_fraction(res.rve)) < float(yarn_volume_fraction(rve))


#: The presets made contact-free in CI (``make test-contract``): a 2D weave, the 3D orthogonal,
#: layer-to-layer and angle interlock; twill, satin and layer-to-layer-32 (the same families,
#: 80-210 s each) are in the slow profile.
CONTRACT_PRESETS = ("plain", "orthogonal", "layer-to-layer", "angle-interlock")


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.contract if n in CONTRACT_PRESETS
                                                 else pytest.mark.slow) for n in jw.preset_names()])
def test_every_preset_contact_free(name):
    _check_contact_free(jw.preset(name), "offset")


@pytest.mark.slow
def test_spline_layer_to_layer_contact_free():
    _check_contact_free(jw.preset("layer-to-layer"), "spline")


@pytest.mark.contract
def test_smooth_variant_gradients_match_finite_differences():
    w = jw.preset("plain")
    res = inf.inflate_until_contact(jw.build_rve(w, path="spline"))
    p0 = default_params(w)

    def measures(warp_b):
        rve = jw.build_rve(w, eqx.tree_at(lambda q: q.warp_b, p0, warp_b), path="spline")
        out = inf.smooth_contact_free(rve, res.pairs, res.grid, res.offset)
        return jnp.stack([yarn_volume_fraction(out), jnp.sum(inf.contact_area(out))]), out

    # One compiled function gives the values (for the differences), the derivative and the
    # smooth RVE itself.
    value_and_tangent = jax.jit(lambda x: jax.jvp(measures, (x,), (jnp.ones_like(x),), has_aux=True))
    x0 = float(p0.warp_b)
    _, grad, smooth = value_and_tangent(jnp.asarray(x0))
    grad = np.asarray(grad)
    for i in range(2):
        fd = central_difference(lambda x, i=i: value_and_tangent(jnp.asarray(x))[0][i], x0)
        assert abs(grad[i] - fd) <= 1e-5 * abs(fd) + 1e-9, (i, grad[i], fd)
    depth, _ = inf.surface_penetration(smooth, res.pairs, n_samples=2000)
    assert depth.max() <= 1e-6 * _min_radius(jw.build_rve(w))


def test_batches_in_threads_give_the_fields_of_one_thread(plain_contact_free, monkeypatch):
    """The suite runs inflate with one thread (``JAXWEAVE_THREADS=1``, conftest); the batches in
    two threads give the same fields, bit for bit, and the same threshold."""
    monkeypatch.setenv("JAXWEAVE_THREADS", "2")
    assert driver.cpu_count() == 2
    res = inf.inflate_until_contact(jw.build_rve(jw.preset("plain")))
    assert res.threshold == plain_contact_free.threshold
    for a, b in zip(res.rve.groups, plain_contact_free.rve.groups):
        np.testing.assert_array_equal(np.asarray(a.yarns.section.scale), np.asarray(b.yarns.section.scale))


def test_pair_chunks_cover_every_pair_once_and_buffers_fit():
    """The stop rule's batching: every pair in exactly one chunk (a dropped pair would be a
    missed contact), chunks of one size within the limit; buffers hold what they are sized for
    with at most a third of padding."""
    for n_rows, per_call in ((256, 42), (128, 85), (5, 100), (10, 3), (1, 1), (7, 7)):
        chunks = list(buffers.even_chunks(n_rows, per_call))
        assert len({len(sel) for sel, _ in chunks}) == 1 and len(chunks[0][0]) <= per_call
        real = np.concatenate([sel[:k] for sel, k in chunks])
        np.testing.assert_array_equal(real, np.arange(n_rows))
    for n in range(1, 5000):
        size = buffers.bucket(n)
        assert size >= n and (size <= 8 or (size - n) < size / 3)
        size = buffers.bucket(n, minimum=16, halves=False)
        assert size >= max(n, 16) and size & (size - 1) == 0 and (size == 16 or size < 2 * n)
    assert [buffers.padded_size(n, (8, 64)) for n in (1, 8, 9, 64)] == [8, 8, 64, 64]
    with pytest.raises(ValueError, match="padded_size"):
        buffers.padded_size(65, (8, 64))


def test_meeting_root_converges_where_illinois_is_slow():
    """The root solve runs until converged (Illinois from a bracket whose ends differ by four
    orders of magnitude needs about sixteen steps; a fixed six left 3e-2 here, and 6e-3 on
    binder rays of the layer-to-layer weave), and its Newton step carries the
    implicit-function derivative (d root / d c = 1)."""

    def root(c):
        f = lambda s, u: (jnp.exp(20.0 * (c - s)) - 1.0, u)  # noqa: E731  root s = c
        return stop_rule.root_in_bracket(f, 0.5, 1.0, f(0.5, 0.0)[0], f(1.0, 0.0)[0], 0.0, 0.0)[0]

    for c in (0.95, 0.93, 0.6):
        assert abs(float(jax.jit(root)(c)) - c) < 1e-10
        assert float(jax.grad(root)(c)) == pytest.approx(1.0, abs=1e-5)


def _exact_fields(rve, res, refine=3):
    """The node fields from the stop rule solved from scratch on every refined ray of every
    pair (``stop_rule.batch_exact``, one pair per call: bounded memory), then the same conforming
    step."""
    ordered = driver.both_ways(res.pairs)
    levels = driver.shrink_levels(0.1, 0.1)
    gindex = {k: gi for gi, g in enumerate(rve.groups) for k in g.index}
    modes = jnp.zeros(len(ordered), dtype=int)
    per_pair = []
    for rows, src, dst, ref, axis, period in jw.rve.pair_batches(rve, ordered):
        key = stop_rule.PairKey(res.grid.n_u[gindex[int(ordered[rows[0], 0])]], res.grid.n_theta, axis, refine)
        big = ngrid.enlarged(dst, res.offset)
        for i in range(len(rows)):
            limits = stop_rule.batch_exact(src, big, np.array([i]), ref, period, modes, levels, key=key,
                                           options=inf.InflateOptions())[0]
            per_pair.append((rows[i : i + 1], limits))
    return ngrid.node_fields(rve, res.grid, ngrid.assemble_limits(rve, res.grid, ordered, per_pair, refine), refine)


def _texgen_orthogonal():
    from jaxweave.texgen import read_texgen

    return read_texgen(str(Path(__file__).parent / "data" / "texgen" / "orthogonal.tg3")).rve


@pytest.mark.slow  # about 45 s each; the default profile's clean-clone CI run reached 9:30 of its 10 minutes
@pytest.mark.parametrize("name", ["plain", "layer-to-layer", "texgen"])
def test_two_pass_stop_rule_gives_the_fields_of_the_full_solve(name):
    """The stop rule's two passes (nodes in full; refined samples one warm evaluation each at
    the bilinear value, a root only where that value is past the meeting point) give the node
    fields of the stop rule solved from scratch on every refined ray; also on a model TexGen
    wrote, whose power-ellipse sections are a nominal scale field that the limits multiply."""
    rve = _texgen_orthogonal() if name == "texgen" else jw.build_rve(jw.preset(name), path="spline")
    res = inf.inflate_until_contact(rve)
    exact = _exact_fields(rve, res)
    for g, x in zip(res.rve.groups, exact):
        assert res.contact_nodes[list(g.index)].sum() > 0  # contacts found
        np.testing.assert_allclose(np.asarray(g.yarns.section.scale).reshape(x.shape), np.asarray(x), atol=1e-10)


@pytest.mark.slow
def test_a_violation_without_a_bracket_falls_back_to_the_full_solve(monkeypatch):
    """With the violations' bracket emptied (its lower end at the bilinear value itself), every
    violation is a fallback: each such pair is solved from scratch, to the same fields."""
    rve = jw.build_rve(jw.preset("plain"), path="spline")
    a = inf.inflate_until_contact(rve)
    exact = []
    original = driver.batch_exact
    monkeypatch.setattr(driver, "batch_exact", lambda *args, **kw: exact.append(len(args[2])) or original(*args, **kw))
    b = inf.inflate_until_contact(rve, options=inf.InflateOptions(bracket_margin=-10.0))
    assert len(exact) == 2 * len(a.pairs)  # every ordered pair has a violation
    assert a.threshold == b.threshold
    for g, h in zip(a.rve.groups, b.rve.groups):
        np.testing.assert_allclose(np.asarray(g.yarns.section.scale), np.asarray(h.yarns.section.scale), atol=1e-10)


@pytest.mark.slow
def test_meeting_points_are_roots_on_a_binder():
    """On the layer-to-layer weave with spline paths, every node ray of a warp that meets a
    binder stops at a root of the meeting function, solved in full (Eq. 4 from scratch) at the
    scale returned (the iterations use warm-started projections); every refined ray's stored
    value is at or before its meeting point."""
    rve = jw.build_rve(jw.preset("layer-to-layer"), path="spline")
    offset = driver.default_offset(rve)
    grid = inf.node_grid(rve, 24)
    ordered = np.array([[8, 14]])
    levels = driver.shrink_levels(0.1, 0.1)
    out = list(driver.evaluate_pairs(rve, ordered, np.zeros(1, dtype=np.int64), grid, offset, levels, refine=3))
    (_, (ist, scale), _, _), = out
    (_, src, dst, ref, axis, period), = jw.rve.pair_batches(rve, ordered)
    src, big = jax.tree.map(lambda x: x[0], src), jax.tree.map(lambda x: x[0], ngrid.enlarged(dst, offset))
    n_u = grid.n_u[next(gi for gi, g in enumerate(rve.groups) if 8 in g.index)]
    keep = np.asarray(ist[0]) < n_u * 3
    u = jnp.asarray(np.asarray(ist[0])[keep]) / (n_u * 3)
    _, frames = ngrid.station_frames(src, n_u, 3)
    m, d, _ = ngrid.station_rays(src, u, take_rows(frames, jnp.asarray(np.asarray(ist[0])[keep])), grid.n_theta * 3)
    s = np.asarray(scale[0])[keep]
    on_node = (np.asarray(ist[0])[keep] % 3 == 0)[:, None] & (np.arange(s.shape[1]) % 3 == 0)[None, :]
    f = jax.vmap(stop_rule.meet_function(big, ref[0], axis, period, False))
    node_hit = on_node & (s < 1.0)
    assert node_hit.sum() > 10
    assert float(jnp.max(jnp.abs(f(m[node_hit], d[node_hit], jnp.asarray(s[node_hit]))))) < 1e-9
    other = ~on_node & (s < 1.0)
    assert other.sum() > 100
    assert float(jnp.min(f(m[other], d[other], jnp.asarray(s[other])))) > -1e-9


def test_chunked_loops_give_the_vmap_on_their_valid_rows():
    """The evaluation loops: in steps of a few rows, the skip mode (chunks without a valid row
    hold zeros) and the count mode (rows past the chunk of the last valid one hold zeros) give
    ``vmap(fn)`` on every row they evaluate, the real rows among them."""
    fn = lambda x, y: (jnp.sin(x) * y, x > 0.5)  # noqa: E731
    x = jnp.linspace(0.0, 1.0, 23)
    y = jnp.arange(23.0)
    ref = jax.vmap(fn)(x, y)
    for count in (0, 1, 7, 8, 9, 23, 40):
        got = jax.jit(lambda c: buffers.chunked(fn, count=c, chunk=8)(x, y))(count)
        run = min(23, -(-count // 8) * 8)  # rows of the chunks the loop ran
        for g, r in zip(got, ref):
            np.testing.assert_array_equal(g[:run], r[:run])
            assert not np.any(np.asarray(g[run:]))
    valid = jnp.zeros(23, bool).at[jnp.array([2, 17])].set(True)  # chunks 0 and 2 of 0..2
    got = jax.jit(lambda v: buffers.chunked(fn, valid=v, chunk=8)(x, y))(valid)
    kept = np.r_[0:8, 16:23]
    for g, r in zip(got, ref):
        np.testing.assert_array_equal(np.asarray(g)[kept], np.asarray(r)[kept])
        assert not np.any(np.asarray(g)[8:16])


_group_boxes = jax.jit(jax.vmap(broadphase.box_images))


@pytest.mark.parametrize("name, path", [("layer-to-layer", "spline"), ("angle-interlock", "offset")])
def test_chunk_boxes_hold_the_whole_surface(name, path):
    """The broad phase's boxes (chunks of spine segments grown by 5% over the section's extent
    at their knots) hold every point of the yarn's surface, between the knots too: a surface
    point outside them would be a contact never looked at. Both uses: inflate's (a box per few
    segments, and its images a period either way) and contact detection's and the surface
    stage's (:func:`jaxweave.neighbours.chunk_boxes`, 8 segments a box). Dense samples, 2,000
    along the spine (about ten per knot interval of the binders) times 36 around, on
    TexGen-style spline binders (tight bends) and offset paths."""
    rve = jw.build_rve(jw.preset(name), path=path)
    uu, vv = (x.ravel() for x in np.meshgrid(np.arange(2000) / 2000, np.arange(36) / 36, indexing="ij"))
    shared = chunk_boxes(rve)
    for g in rve.groups:
        images = np.asarray(_group_boxes(g.yarns))  # (n, n_boxes, 2, 3)
        for k in range(g.n):
            pts = surface_points(g.yarn(k), uu, vv)
            for boxes in (images[k], shared[g.index[k]]):
                held = np.zeros(len(uu), dtype=bool)
                for lo, hi in boxes:
                    held |= np.all((pts >= lo) & (pts <= hi), axis=1)
                assert held.all(), (name, g.index[k], int((~held).sum()))


def test_near_rays_from_the_station_box_lists_are_those_of_every_box():
    """Pass 2 tests a ray's box against the boxes its station's box meets only (a ray's box lies
    in its station's): the near rays are those of a brute-force test against every box image of
    the neighbour (its nearest transverse image, five periods along its run); with the list cut
    short (a station that meets more boxes than it holds), every ray of such a station is near."""
    rve = jw.build_rve(jw.preset("layer-to-layer"), path="spline")
    grid = inf.node_grid(rve, 24)
    (_, src, dst, ref, axis, period), = jw.rve.pair_batches(rve, np.array([[0, 12]]))  # a warp, a weft
    src = jax.tree.map(lambda x: x[0], src)
    dst = jax.tree.map(lambda x: x[0], ngrid.enlarged(dst, driver.default_offset(rve)))
    n_u = grid.n_u[next(gi for gi, g in enumerate(rve.groups) if 0 in g.index)]
    # Jitted (run eagerly, each of their small ops would compile on its own).
    u, frames = jax.jit(ngrid.station_frames, static_argnums=(1, 2))(src, n_u, 3)
    near_stations = jax.jit(broadphase.near_stations, static_argnums=4)
    counts = np.asarray(near_stations(src, frames, dst, ref[0], axis, period))
    st = jnp.asarray(counts > 0)
    n_st = int(st.sum())
    assert n_st > 0 and counts.max() > 1
    candidates = jax.jit(broadphase.near_candidates, static_argnums=(4, 7, 9, 10))

    def near(cap_box):
        ist, m, d, _, out = candidates(src, u, frames, st, 72, dst, ref[0], axis, period, n_st, cap_box)
        return np.asarray(ist), np.asarray(m), np.asarray(d), np.asarray(out)

    ist, m, d, exact = near(int(counts.max()))
    lo, hi = np.minimum(m, m + d), np.maximum(m, m + d)
    shift = np.zeros_like(m)
    shift[:, axis] = -period * np.round((m[:, axis] - float(ref[0])) / period)
    n_seg = dst.spine.points.shape[0] - 1
    boxes = np.asarray(spine_chunk_boxes(dst, 0.0, chunk=max(1, min(8, n_seg // 16))))
    run, run_period = dst.spine.axis, float(dst.spine.period[dst.spine.axis])
    brute = np.zeros(len(m), bool)
    for k in range(-2, 3):
        step = np.zeros(3)
        step[run] = k * run_period
        b_lo, b_hi = boxes[:, 0] + step, boxes[:, 1] + step
        meets = np.all((lo + shift)[:, None] <= b_hi[None], -1) & np.all(b_lo[None] <= (hi + shift)[:, None], -1)
        brute |= np.any(meets, axis=1)
    np.testing.assert_array_equal(exact, brute)
    assert 0 < brute.sum() < len(brute)
    _, _, _, cut = near(1)
    crowded = np.repeat(counts[ist] > 1, 72)
    assert crowded.any() and np.all(cut[crowded]) and np.array_equal(cut[~crowded], brute[~crowded])


@pytest.mark.slow  # about 30 s; the default profile's clean-clone CI run took 9:52 with it (session 18)
def test_a_batch_that_overflows_its_buffers_runs_again_and_gives_the_same_fields(monkeypatch):
    """The neighbour-list pattern's rerun: with the node meeting-ray and violation buffers
    first guessed far too small, every batch overflows, runs again with buffers that fit, and
    the fields are those of the default guesses."""
    rve = _cylinders(1.5)
    kw = dict(offset=0.0, n_theta=16, refine=2)
    a = inf.inflate_until_contact(rve, **kw)
    calls = []
    original = driver.batch_scales

    def counted(*args, **kw):
        calls.append(kw["caps"])  # the buffer sizes
        return original(*args, **kw)

    monkeypatch.setattr(driver, "batch_scales", counted)
    b = inf.inflate_until_contact(rve, **kw, options=inf.InflateOptions(meeting_guess=0.01, violation_guess=0.001))
    assert len(calls) >= 2 and calls[0][1] < calls[-1][1] and calls[0][4] < calls[-1][4]
    assert a.threshold == b.threshold
    for k in range(2):
        np.testing.assert_array_equal(np.asarray(a.rve.yarn(k).section.scale), np.asarray(b.rve.yarn(k).section.scale))


def test_compiled_code_is_released_near_the_mapping_cap(monkeypatch):
    from jaxweave import _jit_memory

    f = jax.jit(lambda x: x + 1.0)
    f(1.0)
    assert f._cache_size() == 1
    monkeypatch.setattr(_jit_memory, "map_counts", lambda: (100, 65530))
    assert not _jit_memory.release_if_crowded()
    assert f._cache_size() == 1
    monkeypatch.setattr(_jit_memory, "map_counts", lambda: (50000, 65530))
    assert _jit_memory.release_if_crowded()
    assert f._cache_size() == 0
    assert float(f(1.0)) == 2.0  # compiles again
    monkeypatch.undo()
    counts = _jit_memory.map_counts()
    assert counts is None or 0 < counts[0] < counts[1]
