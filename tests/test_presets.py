"""Every preset: C1 periodic spines, weft clearance by dense sampling, projections."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.section import ellipse_signed_distance

from .helpers import backend_compiles, spine_points, surface_points

NAMES = jw.preset_names()

# Jitted per-yarn evaluations (the yarn an argument, not a constant): called eagerly, a vmap
# runs op by op and compiles every small op of the spine for every new shape.
_point_and_derivative = jax.jit(jax.vmap(lambda s, u: s.point_and_derivative(u), in_axes=(None, 0)))
_frames = jax.jit(jax.vmap(lambda y, u: y.spine.frame(u), in_axes=(None, 0)))
_project = jax.jit(jax.vmap(lambda y, p: jw.project(y, p), in_axes=(None, 0)))
_inside = jax.jit(jax.vmap(lambda y, p: jw.inside(y, p)[0], in_axes=(None, 0)))
_residual = jax.jit(jax.vmap(lambda y, u, p: jnp.dot(p - y.spine.evaluate(u), y.spine.tangent(u)),
                             in_axes=(None, 0, 0)))
_project_near = jax.jit(jax.vmap(lambda y, p, g0, gap: jw.projection.project_near(y, p, g0, g0 - gap, g0 + gap),
                                 in_axes=(None, 0, 0, None)))


def _all_spines(rve):
    for g in rve.groups:
        for i in range(g.n):
            yield g.index[i], g.yarn(i).spine


@pytest.mark.parametrize("name", NAMES)
def test_spines_are_c1_and_periodic(rves, name):
    _, rve = rves[name]
    eps = 1e-9
    for k, sp in _all_spines(rve):
        knots = np.asarray(sp.knots)
        _, d_mid, m_hi, d_hi, m_lo, d_lo = (
            np.asarray(x) for e in (0.0, eps, -eps) for x in _point_and_derivative(sp, knots + e)
        )
        jump_m = m_hi - m_lo - 2 * eps * d_mid
        scale = np.max(np.abs(d_mid))
        assert np.max(np.abs(jump_m)) < 1e-12 * scale + 1e-14, (name, k)
        assert np.max(np.abs(d_hi - d_lo)) < 1e-6 * scale, (name, k)
        # Periodicity: M(u + 1) = M(u) + period, M'(u + 1) = M'(u).
        u = np.array([0.0, 0.123, 0.77])
        (m0, d0), (m1, d1) = (_point_and_derivative(sp, x) for x in (u, u + 1.0))
        np.testing.assert_allclose(m1, np.asarray(m0) + np.asarray(sp.period), atol=1e-12)
        np.testing.assert_allclose(d1, d0, atol=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_weft_spines_horizontal_at_box_planes(rves, name):
    _, rve = rves[name]
    weft = rve.groups[1]
    for i in range(weft.n):
        t = weft.yarn(i).spine.tangent(0.0)
        assert abs(float(t[2])) < 1e-12 and float(t[1]) > 0.999999


@pytest.mark.parametrize("name", NAMES)
def test_weft_spine_clears_every_warp_by_dense_sampling(rves, name):
    """Independent of Eq. 4: the warp is straight along x1, so in the weft's plane its section
    is exactly its ellipse; every weft spine point must be >= b_weft from it."""
    w, rve = rves[name]
    warp, weft = rve.groups
    l2 = float(rve.lengths[1])
    u = np.linspace(0, 1, 40001)
    centres = np.asarray(warp.yarns.spine.points[:, 0, 1:])
    dist_fn = jax.jit(ellipse_signed_distance)
    for i in range(weft.n):
        y = weft.yarn(i)
        pts = spine_points(y.spine, u)[:, 1:]
        b = float(y.section.b[0])
        d = pts[None, :, :] - centres[:, None, :]
        dx = d[..., 0] - l2 * np.round(d[..., 0] / l2)
        dist = dist_fn(dx, d[..., 1], w.warp_width / 2, w.warp_height / 2)
        assert float(dist.min()) >= b * (1 - 1e-7), (name, i, float(dist.min()), b)


@pytest.mark.parametrize("name", NAMES)
def test_projection_optimality_and_brute_force(rves, name):
    _, rve = rves[name]
    rng = np.random.default_rng(7)
    for g in rve.groups:
        for i in range(0, g.n, max(1, g.n // 3)):
            y = g.yarn(i)
            u_true = rng.uniform(0, 1, 300)
            v = rng.uniform(0, 1, 300)
            scale = rng.uniform(0.0, 0.99, 300)
            base = spine_points(y.spine, u_true)
            surf = surface_points(y, u_true, v)
            pts = base + scale[:, None] * (surf - base)  # points inside the yarn
            u, ok = _project(y, pts)
            assert bool(ok.all())
            res = _residual(y, u, pts)
            assert float(jnp.max(jnp.abs(res))) < 1e-9
            # Brute force: the nearest of dense spine samples is the same foot point.
            dense_u = np.linspace(0, 1, 20001)
            dense = spine_points(y.spine, dense_u)
            for p, uu in zip(np.asarray(pts)[:50], np.asarray(u)[:50]):
                j = np.argmin(((dense - p) ** 2).sum(1))
                du = (uu - dense_u[j] + 0.5) % 1.0 - 0.5
                assert abs(du) < 2e-4, (name, g.index[i], uu, dense_u[j])
            ins = _inside(y, pts)
            assert bool(ins.all())
            # Warm-started (inflate's iterations): from a guess off by a hundredth of the local
            # knot gap, two Newton steps reach the same foot.
            gap = jnp.min(jnp.diff(y.spine.knots))
            guess = u + 0.01 * gap * jnp.asarray(rng.choice([-1.0, 1.0], len(u)))
            near = _project_near(y, pts, guess, gap)
            assert float(jnp.max(jnp.abs(near - u))) < 1e-10


def test_projection_converges_where_the_residual_slope_vanishes():
    """A binder-like spline through few nodes (TexGen's master nodes: tight bends) and points at
    its centres of curvature at the knots, shifted along the tangent: the residual's slope is 0
    at their initial guess (the knot), where a plain Newton step flies off. The old solver
    (Newton from the knot, kept in a tanh-mapped interval) ended on wrong foot points (residual
    2.7 here; on TexGen's layer-to-layer it called a point 0.17 outside a binder 0.025 inside
    it). The bracketed solver converges: optimality condition met, the nearest spine point of
    the bracket, outside the yarn."""
    from jaxweave.section import constant_section
    from jaxweave.spine import spline_spine
    from jaxweave.yarn import Yarn

    ctrl = np.array([[0, 0, 0], [0.5, 0, 0], [1, 0, 0.4], [1.5, 0, 0.8], [2, 0, 0.8], [2.5, 0, 0.8], [3, 0, 0.4],
                     [3.5, 0, 0]], float)
    sp = spline_spine(ctrl, np.array([4.0, 0, 0]), 1)
    y = Yarn(sp, constant_section(0.2, 0.05))
    knots = sp.knots[:-1]

    @jax.jit
    def candidates(eps):
        """Per knot: the point, its initial guess, the residual's slope there and |M'|^2."""

        def one(uk):
            d1, d2 = sp.derivative(uk), sp.second_derivative(uk)
            q = sp.evaluate(uk) + jnp.dot(d1, d1) / jnp.dot(d2, d2) * d2 + eps * d1 / jnp.linalg.norm(d1)
            slope = jax.grad(lambda u: jnp.dot(q - sp.evaluate(u), sp.derivative(u)))(uk)
            return q, sp.initial_parameter(q)[0], slope, jnp.dot(d1, d1)

        return jax.vmap(one)(knots)

    pts = []
    for eps in np.linspace(-0.05, 0.05, 11):
        p, u0, slope, speed2 = (np.asarray(x) for x in candidates(eps))
        keep = (np.abs(u0 - np.asarray(knots)) < 1e-12) & (np.abs(slope / speed2) < 0.05)
        pts.append(p[keep])
    pts = jnp.asarray(np.concatenate(pts))
    assert len(pts) >= 8, len(pts)
    u, ok = jax.jit(jax.vmap(lambda q: jw.project(y, q, far=None, max_steps=32)))(pts)
    assert bool(ok.all())
    res = _residual(y, u, pts)
    assert float(jnp.max(jnp.abs(res))) < 1e-9
    assert not bool(_inside(y, pts).any())
    bracket = jax.jit(jax.vmap(sp.initial_parameter))(pts)
    feet = spine_points(y.spine, u)
    for q, foot, lo, hi in zip(np.asarray(pts), feet, np.asarray(bracket[1]), np.asarray(bracket[2])):
        dense = np.linspace(float(lo), float(hi), 4001)
        dist = np.linalg.norm(spine_points(y.spine, dense) - q, axis=1)
        assert np.linalg.norm(foot - q) <= dist.min() + 1e-9


@pytest.mark.parametrize("name", ["plain", pytest.param("layer-to-layer-32", marks=pytest.mark.slow)])
def test_rve_inside_against_brute_force(rves, name):
    """RVE.inside (projection, periodic images, far-point shortcut) against a brute-force test,
    both ways: the point is inside yarn k iff its nearest dense spine sample's section contains
    it (up to a margin of 1e-3 in the radial measure, the dense sampling's error)."""
    _, rve = rves[name]
    key = jax.random.PRNGKey(11)
    n = 1500
    pts = jax.random.uniform(key, (n, 3)) * rve.lengths + rve.lo
    ins = np.asarray(jax.jit(lambda r, p: r.inside(p))(rve, pts))
    d = np.asarray(jax.jit(lambda r, p: r.signed_distances(p))(rve, pts))
    assert ((d <= 0) == ins).all()
    # Brute force for a sample of yarns: nearest dense spine point, local ellipse test in its
    # frame, minimised over the 3 periodic images.
    for k in range(0, rve.n_yarns, 7):
        y = rve.yarn(k)
        g = next(g for g in rve.groups if k in g.index)
        ax = g.transverse_axis
        du = jnp.linspace(0, 1, 4001, endpoint=False)
        m = spine_points(y.spine, du)
        e1, _, e3 = (np.asarray(x) for x in _frames(y, du))
        a, b = (float(x[0]) for x in (y.section.a, y.section.b))
        brute = np.zeros(n, dtype=bool)  # inside with a margin: must be inside
        brute_near = np.zeros(n, dtype=bool)  # inside or just outside: everything inside must be
        for shift in (-1, 0, 1):
            for per in (-1, 0, 1):
                q = np.asarray(pts).copy()
                q[:, ax] += shift * float(rve.lengths[ax])
                mm = m + per * np.asarray(y.spine.period)
                dd = ((q[:, None, :] - mm[None]) ** 2).sum(-1)
                j = dd.argmin(1)
                rel = q - mm[j]
                rho = (np.einsum("ij,ij->i", rel, e1[j]) / a) ** 2 + (np.einsum("ij,ij->i", rel, e3[j]) / b) ** 2
                brute |= (rho <= 1.0 - 1e-3)
                brute_near |= (rho <= 1.0 + 1e-3)
        # Both ways: brute-force inside (with a margin) is inside, and inside is brute-force
        # inside up to the margin (an inside test that says "inside" too often fails here).
        assert not (brute & ~ins[k]).any(), (name, k)
        assert not (ins[k] & ~brute_near).any(), (name, k)
        assert brute.sum() > 0, (name, k)


@pytest.mark.slow
def test_near_query_in_many_passes_equals_the_full_query(rves):
    _, rve = rves["plain"]
    pts = jax.random.uniform(jax.random.PRNGKey(5), (1000, 3)) * rve.lengths + rve.lo
    fn = lambda y, p: jw.inside(y, p)[0]  # noqa: E731
    full = rve.query(pts, fn)
    passes = rve.near_query(pts, fn, False, capacity=0.01)  # 10 points a pass: dozens of passes
    roomy = rve.near_query(pts, fn, False, capacity=1.0)
    assert bool((full == passes).all()) and bool((full == roomy).all())
    assert int(full.sum()) > 0


def test_public_queries_reuse_one_program_per_size_and_do_not_depend_on_the_padding(rves):
    """RVE.signed_distances on concrete points: padded to QUERY_SIZES, so a second count in the
    same size compiles nothing; the values do not depend on the padding rows (the values
    themselves: the brute-force tests above); no points give an empty result."""
    from jaxweave._query import QUERY_SIZES
    from jaxweave.buffers import padded_size

    _, rve = rves["plain"]
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(rve.lo), np.asarray(rve.hi)
    first, second = rng.uniform(lo, hi, (150, 3)), rng.uniform(lo, hi, (201, 3))
    assert padded_size(150, QUERY_SIZES) == padded_size(201, QUERY_SIZES)
    alone = rve.signed_distances(second[:150])
    with backend_compiles() as compiles:
        got = jax.block_until_ready(rve.signed_distances(second))
        empty = rve.signed_distances(first[:0])
    assert compiles == []
    assert got.shape == (rve.n_yarns, 201) and empty.shape == (rve.n_yarns, 0)
    np.testing.assert_array_equal(np.asarray(got)[:, :150], np.asarray(alone))


def test_a_large_query_runs_in_steps_with_the_same_values(rves, monkeypatch):
    """More than POINT_CHUNK points go through the queries in steps (bounded memory): the
    radial measures, regions and signed distances equal those of one step, point for point."""
    import jaxweave.rve as rve_module

    _, rve = rves["plain"]
    pts = jax.random.uniform(jax.random.PRNGKey(7), (250, 3)) * rve.lengths + rve.lo

    def queries(r, p):
        return r.radial_measures(p), r.region(p), r.signed_distances(p)

    one = jax.jit(queries)(rve, pts)
    monkeypatch.setattr(rve_module, "POINT_CHUNK", 64)  # 250 points: four steps, the last padded
    steps = jax.jit(queries)(rve, pts)
    for a, b in zip(one, steps):
        assert a.shape == b.shape == ((250,) if a.ndim == 1 else (rve.n_yarns, 250))
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    assert {0, 1, 2, 3, 4} == set(np.asarray(one[1]).tolist())


def test_every_row_of_a_group_comes_from_one_program(rves):
    """YarnGroup.yarn(i): the rows of a group share one compiled program (the index traced, not
    one program per row), and each is that row of the batched yarns, leaf for leaf."""
    _, rve = rves["layer-to-layer-32"]
    for g in rve.groups:
        g.yarn(0)
        with backend_compiles() as compiles:
            rows = [g.yarn(i) for i in range(g.n)]
        assert compiles == []
        for i, row in enumerate(rows):
            for got, batched in zip(jax.tree.leaves(row), jax.tree.leaves(g.yarns)):
                np.testing.assert_array_equal(np.asarray(got), np.asarray(batched)[i])
