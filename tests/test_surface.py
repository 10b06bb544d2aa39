"""Yarn surface meshes (issue 4): multi-quadtrees in parameter space, trimming by the box, box
faces, the assembled surface. The default profile builds the contact-free plain weave at a coarse
ns; the default ns and every preset are in the slow profile."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxweave as jw
from jaxweave.io import read_surface_vtu, write_surface_vtu
from jaxweave.mesh.quadtree import Forest, uniform_forest
from jaxweave.mesh.surface import (
    STRIP,
    SurfaceError,
    SurfaceMesh,
    adapt_forests,
    box_shift,
    build_surfaces,
    check_surface,
    find_intersections,
    triangle_areas,
)
from jaxweave.mesh.surface.adapt import STEEP_CUT
from jaxweave.mesh.surface.contacts import KEPT_ANGLE, WEDGE_ANGLE
from jaxweave.properties import yarn_volumes

NS, LEVELS = 3, 2


def _random_forest(seed=0, n_u=5, n_v=8, levels=3, p=0.3):
    rng = np.random.default_rng(seed)
    f = uniform_forest(n_u, n_v, levels)
    for _ in range(levels):
        lf = f.leaves()
        f = f.split(lf, rng.random(len(lf)) < p)
    return f


def _edges(keys):
    return np.concatenate([keys[:, [0, 1]], keys[:, [1, 2]], keys[:, [2, 0]]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_balanced_forest_triangulates_the_torus_without_hanging_nodes(seed):
    f = _random_forest(seed)
    g = f.balance()
    assert g.is_balanced()
    assert g.balance() is g, "balancing a balanced forest changes nothing"
    # The balance only splits: every finest cell keeps or raises its level.
    assert np.all(g.level >= f.level) and g.level.max() <= g.max_level
    lv = g.level
    for ax in (0, 1):
        assert np.abs(lv - np.roll(lv, 1, axis=ax)).max() <= 1
    ti, tj = g.triangulate()
    LU, LV = g.lattice
    keys = (ti % LU) * LV + (tj % LV)
    e = _edges(keys)
    fwd = set(map(tuple, e))
    assert len(fwd) == len(e), "each directed edge once"
    assert all((b, a) in fwd for a, b in fwd), "each edge in exactly two triangles: closed, no hanging node"
    # In (U, V) every triangle is a right isosceles triangle (half a cell, or a centre fan piece).
    a = np.stack([ti[:, 1] - ti[:, 0], tj[:, 1] - tj[:, 0]], axis=1).astype(float)
    b = np.stack([ti[:, 2] - ti[:, 0], tj[:, 2] - tj[:, 0]], axis=1).astype(float)
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    assert np.all(cross > 0), "counter-clockwise in (U, V)"
    # Area of the triangles = area of the torus lattice.
    assert cross.sum() / 2 == pytest.approx(LU * LV)


def test_forest_rejects_bad_shapes_and_splits_only_to_max_level():
    with pytest.raises(ValueError, match="n_u"):
        uniform_forest(0, 4, 2)
    with pytest.raises(ValueError, match="level map"):
        Forest(2, 2, 1, np.zeros((3, 4)))
    f = uniform_forest(2, 2, 1)
    f = f.split(f.leaves(), True)
    assert f.level.min() == 1
    assert f.split(f.leaves(), True) is f, "leaves at the finest level are not split"
    unbalanced = Forest(1, 1, 2, np.array([[2, 2, 0, 0], [2, 2, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="balanced"):
        unbalanced.triangulate()


@pytest.fixture(scope="module")
def plain_surface(plain_contact_free):
    rve = plain_contact_free.rve
    return rve, build_surfaces(rve, ns=NS, levels=LEVELS)


def test_plain_surface_is_closed_oriented_and_periodic(plain_surface):
    rve, s = plain_surface
    stats = check_surface(s)  # closed, oriented, periodic faces, volumes sum to the box
    assert stats["n_triangles"] == len(s.triangles)
    assert set(np.unique(s.side_a)) == {0, 1, 2, 3, 4}
    # Yarn surfaces face the resin or, at a contact, the slave yarn; caps and faces the outside;
    # the strips that join the slaves to the masters' contours face the resin.
    assert set(np.unique(s.side_b[s.kind == 0])) == {0, 3, 4} and np.all(s.side_b[s.kind == STRIP] == 0)
    assert np.all(s.side_b[(s.kind == 1) | (s.kind == 2)] == -1)
    # The box: the RVE's, moved so that no plane cuts a yarn lengthwise, plus a resin layer in x3.
    L = np.asarray(rve.hi - rve.lo)
    np.testing.assert_allclose(s.hi[:2] - s.lo[:2], L[:2], rtol=0, atol=1e-12)
    assert s.lo[2] < float(rve.lo[2]) and s.hi[2] > float(rve.hi[2])


def test_check_surface_catches_a_doubled_triangle_and_a_hole(plain_surface):
    """The check's faults, made on purpose: a yarn triangle stored twice (reversed, so no edge is
    used twice in one direction before the duplicate test), and one taken away (open edges)."""
    import dataclasses

    _, s = plain_surface
    k = int(np.flatnonzero(s.side_a > 0)[0])
    rows = np.r_[np.arange(len(s.triangles)), k]
    tris = s.triangles[rows].copy()
    tris[-1] = tris[-1, ::-1]
    doubled = dataclasses.replace(s, triangles=tris, side_a=s.side_a[rows], side_b=s.side_b[rows],
                                  kind=s.kind[rows], contact=s.contact[rows])
    with pytest.raises(SurfaceError, match="stored twice"):
        check_surface(doubled)
    keep = np.arange(len(s.triangles)) != k
    holed = dataclasses.replace(s, triangles=s.triangles[keep], side_a=s.side_a[keep], side_b=s.side_b[keep],
                                kind=s.kind[keep], contact=s.contact[keep])
    with pytest.raises(SurfaceError, match="not closed"):
        check_surface(holed)


def test_contacts_are_shared_interfaces(plain_surface):
    rve, s = plain_surface
    assert s.info["interfaces"] == {"conforming": 4, "skipped": 0}  # each warp on each weft
    iface = (s.kind == 0) & (s.side_b > 0)
    # Masters are the warps (family 1), slaves the wefts; each interface triangle is stored once
    # and belongs to the closed boundaries of both yarns (check_surface closes every region).
    assert set(zip(s.side_a[iface].tolist(), s.side_b[iface].tolist())) == {(1, 3), (1, 4), (2, 3), (2, 4)}
    for a, b in ((1, 3), (2, 4)):
        shared = s.triangles[iface & (s.side_a == a) & (s.side_b == b)]
        rows_b = {tuple(sorted(t)) for t in s.region_triangles(b)}
        assert all(tuple(sorted(t)) in rows_b for t in shared), "the slave's boundary uses the master's triangles"
    # The interface covers the contact the master reports, grown a little by the smoothing of
    # its contour (Fig. 19: notches filled, nothing removed).
    area = triangle_areas(s.points, s.triangles[iface]).sum()
    touching = sum(v for k, v in s.info["contact_area"].items() if k[0] in "12")
    assert touching <= area <= 1.2 * touching
    # Without the conforming step every contact keeps its resin gap.
    gap = build_surfaces(rve, ns=NS, levels=1, conforming=False)
    check_surface(gap)
    assert gap.info["interfaces"]["conforming"] == 0 and np.all(gap.side_b[gap.kind == 0] == 0)


def test_plain_surface_volumes_match_the_core(plain_surface):
    rve, s = plain_surface
    core = np.asarray(yarn_volumes(rve))
    vol = s.region_volumes()
    # Inscribed polygons of 32 segments lose 0.6-1% of a section's area (measured 0.64% for a
    # circle); the default ns = 4 (0.5%) is in the slow profile.
    err = vol[1:] / core - 1
    assert np.all(err < 0) and np.all(err > -0.012), err
    assert vol.sum() == pytest.approx(float(np.prod(s.hi - s.lo)), rel=1e-12)


def test_refinement_is_local_and_quadtree_angles_are_bounded(plain_surface, plain_contact_free):
    rve, s = plain_surface
    forests = adapt_forests(rve, NS, LEVELS, shift=box_shift(rve), margin=s.info["t_max"])
    for yf in forests:
        assert yf.forest.is_balanced()
        assert yf.n_contact_leaves > 0, "every plain-weave yarn has contacts"
        assert yf.forest.level.max() == LEVELS and yf.forest.level.min() == 0
    p, t = s.points, s.triangles[s.kind == 0]
    edge = np.max(np.linalg.norm(p[t] - p[np.roll(t, 1, axis=1)], axis=2), axis=1)
    on_plane = np.zeros(len(t), dtype=bool)
    for a in (0, 1):
        for value in (s.lo[a], s.hi[a]):
            on_plane |= (p[t][:, :, a] == value).any(axis=1)
    coarse = np.median(np.sort(edge)[-len(edge) // 10 :])  # the coarsest tenth
    assert np.median(edge[on_plane]) * 2 ** (LEVELS - 1) <= coarse
    ang = s.angles()
    assert ang[s.kind == 0].min() >= 5.0
    assert ang[(s.kind == 1) | (s.kind == 2)].min() >= 20.0  # Triangle asked for 28 degrees on the faces


def test_plain_surface_has_no_crossing_triangles(plain_surface):
    _, s = plain_surface
    assert len(find_intersections(s.points, s.triangles)) == 0
    # The predicate finds crossings: a copy of yarn 1's triangles moved by a fraction of a radius.
    t1 = s.triangles[(s.side_a == 1) & (s.kind == 0)]
    moved = s.points.copy()
    moved[:, 2] += 0.01
    pts = np.concatenate([s.points, moved])
    tris = np.concatenate([t1, t1 + len(s.points)])
    assert len(find_intersections(pts, tris)) > 0


def _contour_wedges(s):
    """Triangle by triangle: at each edge of an interface triangle that a strip triangle shares,
    the angle (degrees) between that strip triangle and the master's own triangle beyond the
    contour (the resin wedge), with the strip triangle's third node."""
    iface = (s.side_a > 0) & (s.side_b > 0)
    by_edge = {}
    for i, t in enumerate(s.triangles.tolist()):
        for k in range(3):
            by_edge.setdefault(frozenset((t[k], t[(k + 1) % 3])), []).append((i, t[(k + 2) % 3]))
    out = []
    for edge, around in by_edge.items():
        if not any(iface[i] for i, _ in around):
            continue
        strips = [w for i, w in around if s.kind[i] == STRIP]
        masters = [w for i, w in around if s.kind[i] == 0 and s.side_b[i] == 0]
        if len(strips) != 1 or len(masters) != 1:
            continue
        u, v = (s.points[x] for x in edge)
        d = (v - u) / np.linalg.norm(v - u)
        a, b = (s.points[w] - u for w in (strips[0], masters[0]))
        a, b = a - a.dot(d) * d, b - b.dot(d) * d
        out.append((np.degrees(np.arccos(np.clip(a.dot(b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))), strips[0]))
    return out


def test_strip_flips_reach_a_local_optimum_and_keep_the_strip():
    """_improve_strip on a badly zipped strip between two rings (three steps along one, then three
    along the other): its boundary edges stay, every triangle keeps a node on each ring, the
    smallest angle rises, and no single edge flip left (checked one by one, in plain Python)
    would raise the smaller of its two triangles' smallest angles without a fold."""
    from jaxweave.mesh.surface.base import boundary_edges, triangle_angles
    from jaxweave.mesh.surface.contacts import _improve_strip

    m = 24
    t = 2 * np.pi * np.arange(m) / m
    ring = np.stack([np.cos(t), np.sin(t), np.zeros(m)], axis=1)
    top = np.stack([np.cos(t + np.pi / m), np.sin(t + np.pi / m), np.full(m, 0.3)], axis=1)
    points = np.concatenate([ring, top])
    tris, i, j = [], 0, 0
    for block in range(2 * m // 3):
        for _ in range(3):
            if block % 2 == 0:
                tris.append((i % m, (i + 1) % m, m + j % m))
                i += 1
            else:
                tris.append((i % m, m + (j + 1) % m, m + j % m))
                j += 1
    strip = np.array(tris)
    out = _improve_strip(points, strip, np.arange(m))

    def edge_set(t):
        return set(map(tuple, boundary_edges(t).tolist()))

    assert edge_set(out) == edge_set(strip)
    assert np.all((out < m).any(axis=1) & (out >= m).any(axis=1))
    a_in, a_out = triangle_angles(points, strip).min(axis=1), triangle_angles(points, out).min(axis=1)
    assert a_out.min() > a_in.min() + 5.0, (a_in.min(), a_out.min())

    def normal(t):
        p = points[list(t)]
        return np.cross(p[1] - p[0], p[2] - p[0])

    def smallest(t):
        return triangle_angles(points, np.array([t])).min()

    tri_list = [tuple(x) for x in out.tolist()]
    undirected = {frozenset(e) for t in tri_list for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    owner = {(t[k], t[(k + 1) % 3]): t for t in tri_list for k in range(3)}
    for (u, v), t1 in owner.items():
        t2 = owner.get((v, u))
        if t2 is None:
            continue
        w1 = next(x for x in t1 if x not in (u, v))
        w2 = next(x for x in t2 if x not in (u, v))
        n1, n2 = (u, w2, w1), (v, w1, w2)
        if w1 == w2 or frozenset((w1, w2)) in undirected:
            continue
        if not all(any(x < m for x in t) and any(x >= m for x in t) for t in (n1, n2)):
            continue
        if np.dot(normal(n1), normal(n2)) <= 0 or np.dot(normal(n1), normal(t1) + normal(t2)) <= 0:
            continue
        assert min(smallest(n1), smallest(n2)) <= min(smallest(t1), smallest(t2)) + 1e-9, (u, v)


def test_opened_wedges_stand_at_the_angle_and_cost_the_slaves_little(plain_surface):
    rve, opened = plain_surface  # the default: wedges opened to WEDGE_ANGLE
    assert opened.info["wedge_angle"] == WEDGE_ANGLE == 25.0
    s = build_surfaces(rve, ns=NS, levels=LEVELS, wedge_angle=None)  # the strips as zipped
    check_surface(opened)
    assert len(find_intersections(opened.points, opened.triangles)) == 0
    # The same regions and triangle kinds (the strips' edges flipped, the nodes renumbered by the
    # weld); only the slaves' strip nodes off the contour moved, none on a box plane.
    for name in ("side_a", "side_b", "kind"):
        np.testing.assert_array_equal(getattr(opened, name), getattr(s, name))
    old_rows = {tuple(p) for p in s.points.tolist()}
    moved = np.array([i for i, p in enumerate(opened.points.tolist()) if tuple(p) not in old_rows])
    assert len(moved) == opened.info["wedge_nodes_moved"] > 0
    assert len(opened.points) == len(s.points)
    strip_nodes = np.unique(opened.triangles[opened.kind == STRIP])
    iface_nodes = np.unique(opened.triangles[(opened.side_a > 0) & (opened.side_b > 0)])
    assert np.all(np.isin(moved, strip_nodes)) and not np.any(np.isin(moved, iface_nodes))
    assert not np.any((opened.points[moved] == s.lo) | (opened.points[moved] == s.hi))
    # Every other triangle is the one it was, corner for corner, but at the moved nodes.
    kept = opened.kind != STRIP
    differs = np.any(opened.points[opened.triangles[kept]] != s.points[s.triangles[kept]], axis=2)
    assert np.all(np.isin(opened.triangles[kept][differs], moved))
    before = _contour_wedges(s)
    assert min(a for a, _ in before) < WEDGE_ANGLE  # the strips alone leave sharper wedges
    on_plane = np.any((opened.points == s.lo) | (opened.points == s.hi), axis=1)
    after = [a for a, w in _contour_wedges(opened) if not on_plane[w]]
    assert len(after) > 0 and min(after) >= WEDGE_ANGLE - 1e-6
    # The slaves' own triangles keep their smallest angle, or KEPT_ANGLE where that is less.
    kept_before, kept_after = s.angles()[s.kind == 0].min(), opened.angles()[opened.kind == 0].min()
    assert kept_after >= min(kept_before, KEPT_ANGLE) - 1e-9, (kept_before, kept_after)
    # Masters (warps 1, 2) keep their volumes; the slaves' change by a sliver.
    v0, v1 = s.region_volumes(), opened.region_volumes()
    np.testing.assert_allclose(v1[1:3], v0[1:3], rtol=1e-12)
    change = v1[3:] / v0[3:] - 1
    assert np.all(np.abs(change) < 5e-3), change
    assert v1.sum() == pytest.approx(v0.sum(), rel=1e-12)


def test_surface_is_deterministic_and_round_trips(plain_surface, tmp_path):
    rve, s = plain_surface
    again = build_surfaces(rve, ns=NS, levels=LEVELS)
    np.testing.assert_array_equal(again.points, s.points)
    np.testing.assert_array_equal(again.triangles, s.triangles)
    np.testing.assert_array_equal(again.side_a, s.side_a)
    path = write_surface_vtu(str(tmp_path / "surfaces.vtu"), s)
    back = read_surface_vtu(path)
    np.testing.assert_allclose(back["points"], s.points, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(back["triangles"], s.triangles)
    for name in ("side_a", "side_b", "kind", "contact"):
        np.testing.assert_array_equal(back[name], getattr(s, name))


def test_surface_bad_input(plain_contact_free):
    rve = plain_contact_free.rve
    with pytest.raises(ValueError, match="ns"):
        build_surfaces(rve, ns=0)
    with pytest.raises(ValueError, match="offset"):
        build_surfaces(rve, offset=-1.0)
    with pytest.raises(ValueError, match="x3_margin"):
        build_surfaces(rve, x3_margin=float("nan"))
    with pytest.raises(ValueError, match="shift"):
        build_surfaces(rve, shift="middle")
    trimmed = jw.build_rve(jw.preset("plain"), trim_x3=(-0.05, 0.05))
    with pytest.raises(ValueError, match="x3_margin: the box is trimmed"):
        build_surfaces(trimmed, x3_margin=0.1)
    for bad in (0.0, 50.0, float("nan")):
        with pytest.raises(ValueError, match="wedge_angle"):
            build_surfaces(rve, wedge_angle=bad)
    with pytest.raises(ValueError, match="points"):
        SurfaceMesh(np.zeros((3, 2)), np.zeros((1, 3), int), np.zeros(1), np.zeros(1), np.zeros(1), 0, 1)


def _face_caps_against_sampling(rve, s, a: int, value: float, n: int = 200):
    """Per yarn, the cap area on the box face x_a = value and the area of the face inside that
    yarn by the core's inside test at one point in each cell of an n x n grid of the face
    (independent of the surface; at n = 200 to 400 on the x3-trimmed plain weave the ratios
    stand at -0.8 % and +0.8 % with a scatter of 0.3 %)."""
    from jaxweave.mesh.volume import label_points

    b, c = (a + 1) % 3, (a + 2) % 3
    p, t = s.points, s.triangles
    on = np.all(p[t][:, :, a] == value, axis=1) & (s.kind == 1)
    caps = np.bincount(s.side_a[on], weights=triangle_areas(p, t[on]), minlength=rve.n_yarns + 1)[1:]
    # One point at random in each cell of the grid (a fixed seed): the caps' straight edges
    # along the grid lines bias a regular grid by up to half a cell along them.
    jitter = np.random.default_rng(0).random((2, n * n))
    q = np.zeros((n * n, 3))
    q[:, a] = value
    q[:, b] = s.lo[b] + (np.repeat(np.arange(n), n) + jitter[0]) / n * (s.hi[b] - s.lo[b])
    q[:, c] = s.lo[c] + (np.tile(np.arange(n), n) + jitter[1]) / n * (s.hi[c] - s.lo[c])
    cell = (s.hi[b] - s.lo[b]) * (s.hi[c] - s.lo[c]) / n**2
    sampled = np.bincount(label_points(rve, q), minlength=rve.n_yarns + 1)[1:] * cell
    return caps, sampled


@pytest.fixture(scope="module")
def plain_trimmed(plain_contact_free):
    """The plain weave made contact-free, in a box trimmed in x3 through its crossings (Figs.
    23-25): the RVE of ``build_rve(..., trim_x3=(-0.05, 0.05))`` made contact-free, since inflate
    does not read the box (and so without a second inflate)."""
    rve = plain_contact_free.rve
    rve = jw.RVE(rve.lo.at[2].set(-0.05), rve.hi.at[2].set(0.05), rve.groups, trimmed=True)
    return rve, build_surfaces(rve)


def test_x3_trimmed_surface_is_closed_with_caps_on_the_trim_planes(plain_trimmed):
    rve, s = plain_trimmed
    check_surface(s)  # closed, oriented, x1 and x2 faces periodic, volumes sum to the box
    np.testing.assert_array_equal(s.lo[2:], np.asarray(rve.lo)[2:])  # the trim planes are the box
    np.testing.assert_array_equal(s.hi[2:], np.asarray(rve.hi)[2:])
    core = np.asarray(yarn_volumes(rve))  # the core's volumes between the trim planes
    assert np.max(np.abs(s.region_volumes()[1:] / core - 1)) <= 0.005
    # Every yarn is cut by both planes: its caps there cover the face area inside it, as the
    # core's inside test samples it.
    for value in (s.lo[2], s.hi[2]):
        caps, sampled = _face_caps_against_sampling(rve, s, 2, value)
        assert np.all(sampled > 0)
        np.testing.assert_allclose(caps, sampled, rtol=0.02)
    # The yarn boundaries cross the box edges (a warp cut by x3 = hi ends on the x1 faces):
    # the cap loops of the x1 faces are open there and go on on the x3 faces.
    p, t = s.points, s.triangles
    caps = t[s.kind == 1]
    on_edge = (np.isin(p[:, 0], (s.lo[0], s.hi[0])) & np.isin(p[:, 2], (s.lo[2], s.hi[2])))
    assert on_edge[caps].any()
    assert len(find_intersections(s.points, s.triangles)) == 0
    assert s.angles()[s.kind != STRIP].min() >= 2.0
    # The planes cut through every crossing: each contact is a shared interface that reaches
    # the trim planes, the master's and the slave's caps meeting along it.
    assert s.info["interfaces"] == {"conforming": 8, "skipped": 0}
    iface = (s.kind == 0) & (s.side_b > 0)
    assert np.isin(p[t[iface]][:, :, 2], (s.lo[2], s.hi[2])).any()
    on_top = np.all(p[t][:, :, 2] == s.hi[2], axis=1) & (s.kind == 1)
    top_vertices = [set(t[on_top & (s.side_a == k)].ravel()) for k in range(1, 5)]
    assert top_vertices[0] & top_vertices[2], "warp 1 and weft 1 caps share the interface's edge"


def _periodic_x3(rve, trim):
    """The contact-free RVE in a box trimmed by ``trim`` and periodic in x3 (the scale fields
    do not depend on the box: no second inflate)."""
    lo, hi = rve.lo.at[2].set(trim[0]), rve.hi.at[2].set(trim[1])
    return jw.RVE(lo, hi, rve.groups, trimmed=True, periodic_x3=True)


@pytest.mark.slow  # about 36 s; the default profile's clean-clone CI run reached 10:17 (session 18)
def test_box_periodic_in_x3_moves_the_cut_off_pieces_by_a_period(plain_contact_free):
    """Fig. 23b: the trim plane x3 = lo runs through the crossings; what it cuts off the bottom
    of the yarns comes back below x3 = hi, the x3 faces are copies of each other, and the
    contacts cut by the plane are interfaces on both faces."""
    full = plain_contact_free.rve
    z_top = float(full.hi[2])
    rve = _periodic_x3(full, (-0.05, 0.49))  # period 0.54, the fabric 0.45 thick
    s = build_surfaces(rve, ns=2, levels=1)
    assert s.info["periodic_x3"]
    check_surface(s)  # closed, oriented; x1, x2 and x3 faces periodic copies
    # Every yarn whole (the core's full volumes), to the polygon error of ns 2.
    core = np.asarray(yarn_volumes(full))
    np.testing.assert_allclose(np.asarray(yarn_volumes(rve)), core, rtol=1e-12)
    assert np.max(np.abs(s.region_volumes()[1:] / core - 1)) <= 0.02
    # The pieces cut off below x3 = lo are above the fabric now.
    p, t = s.points, s.triangles
    assert (p[t[s.kind == 0]][:, :, 2] > z_top + 0.05).any()
    for value in (s.lo[2], s.hi[2]):  # (the caps of ns 2 are coarse where the plane is near flat)
        caps, sampled = _face_caps_against_sampling(rve, s, 2, value)
        assert np.all(sampled > 0)
        np.testing.assert_allclose(caps, sampled, rtol=0.08)
    assert s.info["interfaces"]["skipped"] == 0, s.info["interfaces"]
    assert _interface_edges_on(s, 2, s.lo[2]) == _interface_edges_on(s, 2, s.hi[2]) != set()
    assert len(find_intersections(s.points, s.triangles)) == 0
    # A period shorter than the yarns' extent: the stacked copies would overlap.
    with pytest.raises(SurfaceError, match="periodic_x3"):
        build_surfaces(_periodic_x3(full, (-0.05, 0.38)), ns=2, levels=1)


def test_a_slave_contour_grazing_a_periodic_plane_gives_no_strip_edge_in_the_plane(plain_contact_free):
    """At ns 3, levels 2 in this box the slaves' rings touch x3 = lo and x3 = hi at lone vertices
    between triangles that end on the plane (their contours went on, off, on the plane): those
    triangles stay, and no strip folds onto a box face along an edge of its own (before, check
    failed here: 'an edge is used twice in one direction')."""
    rve = _periodic_x3(plain_contact_free.rve, (-0.05, 0.49))
    s = build_surfaces(rve, ns=3, levels=2)
    check_surface(s)
    assert s.info["interfaces"] == {"conforming": 8, "skipped": 0}
    p, strip = s.points, s.triangles[s.kind == STRIP]
    edges = np.sort(np.concatenate([strip[:, [0, 1]], strip[:, [1, 2]], strip[:, [2, 0]]]), axis=1)
    inner, count = np.unique(edges, axis=0, return_counts=True)
    inner = inner[count == 2]  # the edges between two strip triangles
    for value in (s.lo[2], s.hi[2]):
        assert not np.any(np.all(p[inner][:, :, 2] == value, axis=1))
    assert len(find_intersections(s.points, s.triangles)) == 0


@pytest.mark.slow
def test_box_periodic_in_x3_at_the_default_ns(plain_contact_free):
    full = plain_contact_free.rve
    rve = _periodic_x3(full, (-0.05, 0.49))
    s = build_surfaces(rve)
    check_surface(s)
    assert np.max(np.abs(s.region_volumes()[1:] / np.asarray(yarn_volumes(full)) - 1)) <= 0.005
    for value in (s.lo[2], s.hi[2]):
        caps, sampled = _face_caps_against_sampling(rve, s, 2, value)
        np.testing.assert_allclose(caps, sampled, rtol=0.02)
    assert s.info["interfaces"]["skipped"] == 0, s.info["interfaces"]
    assert len(find_intersections(s.points, s.triangles)) == 0
    assert s.angles()[s.kind == 0].min() >= 5.0


@pytest.mark.slow  # about 27 s; the default profile's clean-clone CI run took 9:52 with it (session 18)
def test_box_planes_may_cut_yarns_along_their_length(plain_contact_free):
    # The RVE's own box (no translation): its x1 and x2 planes run through the yarns lengthwise
    # (the iso-v cuts of Fig. 22) and its vertical edges through a yarn.
    rve = plain_contact_free.rve
    s = build_surfaces(rve, shift=None)
    check_surface(s)
    core = np.asarray(yarn_volumes(rve))
    assert np.max(np.abs(s.region_volumes()[1:] / core - 1)) <= 0.005
    for a in (0, 1):
        caps, sampled = _face_caps_against_sampling(rve, s, a, s.lo[a])
        np.testing.assert_allclose(caps, sampled, rtol=0.02, atol=2e-3 * sampled.max())
    assert len(find_intersections(s.points, s.triangles)) == 0
    # The planes also cut through the crossings: each contact's pieces on the two sides of a
    # plane are shared interfaces, and they end on the plane along the same edges up to the
    # period (the hi face is a copy of the lo face: check_surface above).
    assert s.info["interfaces"]["skipped"] == 0 and s.info["interfaces"]["conforming"] > 4, s.info["interfaces"]
    assert _interface_edges_on(s, 0, s.lo[0]) == _interface_edges_on(s, 0, s.hi[0]) != set()
    assert _interface_edges_on(s, 1, s.lo[1]) == _interface_edges_on(s, 1, s.hi[1]) != set()


def _interface_edges_on(s, a: int, value: float) -> set:
    """The edges of master-slave interface triangles lying in the plane x_a = value, as sorted
    pairs of their in-plane coordinates (rounded), to compare opposite faces."""
    iface = s.triangles[(s.kind == 0) & (s.side_b > 0)]
    out = set()
    for i, j in ((0, 1), (1, 2), (2, 0)):
        e = iface[:, [i, j]]
        on = np.all(s.points[e][:, :, a] == value, axis=1)
        q = np.round(np.delete(s.points[e[on]], a, axis=2), 9)
        out |= {tuple(sorted(map(tuple, pair))) for pair in q.tolist()}
    return out


def test_a_plane_cut_contact_keeps_its_gap_on_both_sides(plain_contact_free, monkeypatch):
    """Where one piece of a contact cut by a periodic plane cannot be made an interface (here:
    every piece that reaches x1 = lo is refused), its continuation at the opposite face is
    undone too, so that the two faces still match."""
    from jaxweave.mesh.surface import contacts

    contour = contacts.contour

    def refuse_at_lo(points, patch_tris, cut_keys, lo, hi):
        if np.any(points[patch_tris.ravel(), 0] == lo[0]):
            return None
        return contour(points, patch_tris, cut_keys, lo, hi)

    monkeypatch.setattr(contacts, "contour", refuse_at_lo)
    s = build_surfaces(plain_contact_free.rve, ns=NS, levels=1, shift=None)
    check_surface(s)  # the x1 faces are still copies of each other
    assert not _interface_edges_on(s, 0, s.lo[0]) and not _interface_edges_on(s, 0, s.hi[0])
    assert _interface_edges_on(s, 1, s.lo[1]) == _interface_edges_on(s, 1, s.hi[1]) != set()
    assert s.info["interfaces"]["conforming"] > 0 and s.info["interfaces"]["skipped"] > 0


@pytest.mark.slow
def test_plain_default_ns_volume_and_convergence(plain_contact_free):
    rve = plain_contact_free.rve
    core = np.asarray(yarn_volumes(rve))
    s = build_surfaces(rve)  # the defaults, conforming interfaces included
    check_surface(s)
    assert np.max(np.abs(s.region_volumes()[1:] / core - 1)) <= 0.005
    # The discretisation error alone (no interfaces: a slave also gains the resin gap under the
    # master's patch, which does not shrink with ns) falls as the square of the ring's segments.
    worst = []
    for ns in (3, 4, 5):
        s = build_surfaces(rve, ns=ns, levels=1, conforming=False)
        check_surface(s)
        worst.append(float(np.max(np.abs(s.region_volumes()[1:] / core - 1))))
    assert worst[1] <= 0.005, worst
    assert worst[0] > worst[1] > worst[2], worst
    assert worst[2] < worst[1] / 2.5, "the polygon error falls as (segments)^-2"


@pytest.mark.slow
@pytest.mark.parametrize("name", jw.preset_names())
def test_every_preset_gets_a_valid_surface(name):
    from jaxweave.inflate import inflate_until_contact

    rve = inflate_until_contact(jw.build_rve(jw.preset(name))).rve
    s = build_surfaces(rve)
    check_surface(s)
    err = s.region_volumes()[1:] / np.asarray(yarn_volumes(rve)) - 1
    assert np.all(np.abs(err) <= 0.005), err
    ang = s.angles()
    assert ang[s.kind == 0].min() >= 5.0  # the quadtree's triangles, trimmed
    assert ang[s.kind == STRIP].min() >= 1.0  # the zipped strips at the interfaces
    # At the defaults (the box translated so that no x1 or x2 plane cuts a yarn along its
    # length) every contact is a shared interface: none is left with its gap.
    assert s.info["interfaces"]["conforming"] > 0 and s.info["interfaces"]["skipped"] == 0, s.info["interfaces"]
    assert len(find_intersections(s.points, s.triangles)) == 0


def test_contour_smoothing_fills_notches_and_keeps_the_patch():
    from jaxweave.mesh.surface.contacts import smooth_patch

    # A fan of four triangles around vertex 0; the patch holds the 1st and 3rd: the 2nd shares
    # two edges with them (a notch) and joins; the 4th and the triangle on edge 1-2 share one
    # edge with the patch each and do not.
    fan = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [1, 6, 2]])
    grown = smooth_patch(fan, np.arange(5), np.array([True, False, True, False, False]))
    assert set(grown.tolist()) == {0, 1, 2}, "the notch joins; a one-edge neighbour does not"
    assert {0, 2} <= set(grown.tolist()), "no patch triangle (hence no contour node) is removed"


def _smooth_patch_by_hand(tris, candidates, patch, rounds=4):
    """The notch rule of :func:`smooth_patch`, triangle by triangle over every candidate."""
    patch = set(candidates[patch].tolist())
    edges = [{frozenset(e) for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))} for t in tris.tolist()]
    for _ in range(rounds):
        on = set().union(*(edges[t] for t in patch)) if patch else set()
        add = {int(t) for t in candidates if t not in patch and len(edges[t] & on) >= 2}
        if not add:
            break
        patch |= add
    return sorted(patch)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contour_smoothing_equals_the_rule_applied_triangle_by_triangle(seed):
    """smooth_patch looks only near the patch and numbers edges once: on a random balanced
    quadtree torus, with random free triangles and a random patch, it grows the patch exactly as
    the rule applied to every candidate by hand does."""
    from jaxweave.mesh.surface.contacts import smooth_patch

    f = _random_forest(seed).balance()
    ti, tj = f.triangulate()
    LU, LV = f.lattice
    tris = np.unique((ti % LU) * LV + (tj % LV), return_inverse=True)[1].reshape(-1, 3)
    rng = np.random.default_rng(seed)
    candidates = np.flatnonzero(rng.random(len(tris)) < 0.8)
    patch = rng.random(len(candidates)) < 0.05
    grown = smooth_patch(tris, candidates, patch)
    assert grown.tolist() == _smooth_patch_by_hand(tris, candidates, patch)
    assert len(grown) > patch.sum(), "the random patch has notches to fill"


def test_isin_helpers_equal_numpy():
    from jaxweave.mesh.surface.base import in_sorted, isin

    rng = np.random.default_rng(3)
    values, pool = rng.integers(0, 10**12, 5000), rng.integers(0, 10**12, 3000)
    values[:1000] = pool[:1000]
    assert np.array_equal(isin(values, pool), np.isin(values, pool))
    assert np.array_equal(in_sorted(values, np.sort(pool)), np.isin(values, pool))
    assert not isin(values, pool[:0]).any() and len(isin(values[:0], pool)) == 0


def test_weld_equals_numpys_unique_rows():
    from jaxweave.mesh.surface.check import weld

    rng = np.random.default_rng(4)
    points = rng.integers(0, 12, (4000, 3)) / 7.0  # many exact duplicates
    tris = rng.integers(0, len(points), (1500, 3))
    uniq, inv = np.unique(points, axis=0, return_inverse=True)
    p, t = weld(points, tris)
    assert np.array_equal(p, uniq) and np.array_equal(t, inv.reshape(-1)[tris])


def test_surface_points_are_the_yarn_surface_at_equal_arc_length_steps():
    """sample.surface_points (per distinct U the spine point, frame, radii and contour table, then
    per point the angle) against the brute force: the yarn's own surface map at the parameters it
    returns, and the arc lengths along the spine and around a deformed section measured on
    dense polylines."""
    from jaxweave.mesh.sample import surface_points as sample_surface
    from jaxweave.section import EllipseSection

    from .helpers import spine_points
    from .helpers import surface_points as yarn_surface

    yarn = jw.build_rve(jw.preset("twill")).yarn(4)  # a crimped weft
    sec = yarn.section
    th = np.arange(16) * 2 * np.pi / 16
    field = 1 + 0.15 * np.cos(2 * th)[None, :] * np.array([1.0, -0.5, 0.3])[:, None]  # 3 stations
    yarn = eqx.tree_at(lambda y: y.section, yarn,
                       EllipseSection(sec.stations, sec.a, sec.b, jnp.array([0.0, 0.3, 0.6]), jnp.asarray(field)))
    LU, LV = 40, 64
    ki, kj = np.meshgrid(np.arange(LU + 1), np.arange(LV + 1), indexing="ij")
    uf, vf = ki.ravel() / LU, kj.ravel() / LV
    pts, u, theta, centre = sample_surface(yarn, uf, vf)
    np.testing.assert_allclose(pts, yarn_surface(yarn, u, theta / (2 * np.pi)), rtol=0, atol=1e-13)
    np.testing.assert_allclose(centre, spine_points(yarn.spine, u), rtol=0, atol=1e-13)
    # Along the spine: the arc length from u = 0 to u, over the period's, is uf (2,048-sample table).
    dense = np.linspace(0, 1, 200001)
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(spine_points(yarn.spine, dense), axis=0), axis=1))]
    np.testing.assert_allclose(np.interp(u, dense, s / s[-1]), uf, rtol=0, atol=2e-6)
    # Around the section at u: the contour's arc length from theta = 0 to theta, over its
    # perimeter, is vf (256-sample table).
    for k in (0, 7, 23):  # a few columns
        col = slice(k * (LV + 1), (k + 1) * (LV + 1))
        t = np.linspace(0, 2 * np.pi, 20001)
        ring = yarn_surface(yarn, np.full(len(t), u[col][0]), t / (2 * np.pi))
        c = np.r_[0, np.cumsum(np.linalg.norm(np.diff(ring, axis=0), axis=1))]
        np.testing.assert_allclose(np.interp(theta[col], t, c / c[-1]), vf[col], rtol=0, atol=1e-4)


def test_box_shift_puts_every_plane_in_a_gap_or_through_a_centre_line():
    """box_shift moves each periodic plane into the widest gap between the yarns that run
    parallel to it (no yarn cut along its length); where they cover every position, through the
    centre line of one of them; a yarn that spans the whole period is refused with a
    SurfaceError that says which axis."""
    import equinox as eqx

    rve = jw.build_rve(jw.preset("twill"))
    shift = box_shift(rve)
    lo, L = np.asarray(rve.lo), np.asarray(rve.lengths)
    for ax in (0, 1):
        plane = (lo[ax] + shift[ax] - lo[ax]) % L[ax]
        for g in rve.groups:
            if g.transverse_axis != ax:
                continue
            pts = np.asarray(g.yarns.spine.points)[:, :, ax]
            r = np.maximum(np.asarray(g.yarns.section.a).max(1), np.asarray(g.yarns.section.b).max(1))
            for lo_k, hi_k in zip(pts.min(1) - r, pts.max(1) + r):
                # the plane, taken modulo the period, lies outside the yarn's transverse extent
                rel = (plane - (lo_k - lo[ax])) % L[ax]
                assert rel > hi_k - lo_k, (ax, plane, lo_k, hi_k)

    def scaled(factor):
        warp = rve.groups[0]
        sec = eqx.tree_at(lambda s: s.scale, warp.yarns.section, jnp.full_like(warp.yarns.section.scale, factor))
        warp = eqx.tree_at(lambda g: g.yarns.section, warp, sec)
        return eqx.tree_at(lambda r_: r_.groups, rve, (warp, *rve.groups[1:]))

    covered = scaled(1.6)  # warp 0.7 wide at spacing 1: 1.12 wide, overlapping neighbours
    plane = (lo[1] + box_shift(covered)[1] - lo[1]) % L[1]
    centres = np.asarray(covered.groups[0].yarns.spine.points)[:, :, 1].mean(axis=1)
    assert np.min(np.abs((centres - lo[1]) % L[1] - plane)) < 1e-12
    with pytest.raises(SurfaceError, match="spans the whole period along x2"):
        box_shift(scaled(6.0))  # 4.2 wide in a period of 4


@pytest.mark.parametrize("name", ["orthogonal", "layer-to-layer"])
def test_box_shift_keeps_the_planes_off_the_binders_legs(name):
    """A box plane across a binder's through-thickness leg cuts it along its length, in slivers
    of yarn and resin (the orthogonal preset's x2 planes did: 555 tets below q 0.2 with gmsh).
    Sampled densely along every spine, box_shift's planes meet each yarn that runs across them,
    within a radius of the plane, at STEEP_CUT (60 degrees) from square or less, and cut each yarn that runs
    parallel to them (if at all) through its centre line."""
    import jax

    rve = jw.build_rve(jw.preset(name))
    shift = box_shift(rve)
    L = np.asarray(rve.lengths)
    u = jnp.linspace(0.0, 1.0, 4001)
    for ax in (0, 1):
        for g in rve.groups:
            for k in np.asarray(g.index):
                yarn = rve.yarn(int(k))
                x = np.asarray(jax.vmap(yarn.spine.evaluate)(u))[:, ax] - float(rve.lo[ax]) - shift[ax]

                def off(x):  # distance to the nearest plane
                    return np.abs((x + L[ax] / 2) % L[ax] - L[ax] / 2)

                r = float(max(np.max(yarn.section.a), np.max(yarn.section.b)))
                if g.transverse_axis == ax:  # parallel: outside the yarn, or through its centre
                    assert off(x).min() > r or off(np.mean(x)) < 1e-9, (name, ax, k)
                    continue
                t = np.asarray(jax.vmap(yarn.spine.tangent)(u))
                tilt = np.degrees(np.arccos(np.clip(np.abs(t[:, ax]) / np.linalg.norm(t, axis=1), 0, 1)))
                assert tilt[off(x) <= r].max() <= STEEP_CUT + 1e-9, (name, ax, k, tilt[off(x) <= r].max())


def test_render_surfaces_picture(plain_surface, tmp_path):
    """The surface-stage picture (the busiest yarn's quadtree, a box face) is written, not blank,
    and shows the cells in contact in their colour."""
    import matplotlib.image as mpimg

    from jaxweave.plot import render_surfaces

    _, surface = plain_surface
    busiest = max(surface.forests, key=lambda f: f.n_contact_leaves)
    assert busiest.n_contact_leaves > 0
    path = render_surfaces(surface, busiest, str(tmp_path / "s.png"), title="plain")
    rgb = mpimg.imread(path)[..., :3]
    assert rgb.shape[0] > 300 and rgb.shape[1] > 800 and rgb.std() > 0.05
    orange = np.all(np.abs(rgb - np.array([1.0, 0.498, 0.055])) < 0.03, axis=-1)  # #ff7f0e
    assert orange.mean() > 1e-3


def test_render_surfaces_shows_the_trim_plane(plain_trimmed, tmp_path):
    """For a box trimmed in x3 the picture's face is the trim plane x3 = hi, with the warp and
    weft caps in their family colours."""
    import matplotlib.image as mpimg

    from jaxweave.plot import FAMILY_COLOURS, render_surfaces

    _, surface = plain_trimmed
    path = render_surfaces(surface, surface.forests[0], str(tmp_path / "t.png"), title="trimmed")
    rgb = mpimg.imread(path)[..., :3]
    for family in (1, 2):  # warp and weft caps both on the trim plane
        colour = np.array([int(FAMILY_COLOURS[family][i : i + 2], 16) / 255 for i in (1, 3, 5)])
        assert np.all(np.abs(rgb - colour) < 0.03, axis=-1).mean() > 2e-3


def test_snapping_rules_keep_the_cut_simple():
    """grazing: a vertex snapped onto the plane at a saddle (neighbours alternating sides, four
    branches of the cut) or with every neighbour on one side is not snapped; one on a plain
    crossing (two branches) is."""
    from jaxweave.mesh.surface.trim import grazing

    fan = np.array([[0, k, k % 6 + 1] for k in range(1, 7)])  # vertex 0 and a ring of 6
    on = np.zeros(7, dtype=bool)
    on[0] = True
    crossing = np.array([0.0, 1, 1, 1, -1, -1, -1])
    saddle = np.array([0.0, 1, 1, -1, -1, 1, -1])  # + + - - + -: four sign changes
    touching = np.array([0.0, 1, 1, 1, 1, 1, 1])
    assert not grazing(fan, crossing, on)[0]
    assert grazing(fan, saddle, on)[0]
    assert grazing(fan, touching, on)[0]
    assert grazing(fan, -saddle, on)[0] and not grazing(fan, -crossing, on)[0]  # either side kept
