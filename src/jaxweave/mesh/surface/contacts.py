"""Step 5: conforming interfaces (Figs. 19-20). Where two yarns touch, the slave's triangles in the
contact are replaced by the master's, so that the interface is one set of triangles with a yarn
on each side, joined to the slave's remaining surface by a strip.
"""

from __future__ import annotations

import numpy as np

from ..._numerics import rows_any
from ..sample import contact_measure, enlarged
from .base import STRIP, SurfaceError, boundary_edges, components, directed_edges, in_sorted, triangle_angles
from .check import periodic_agree, periodic_pairs
from .faces import face_paths

__all__ = ["tube_contacts", "smooth_patch", "contour", "conform_contacts", "open_wedges", "WEDGE_ANGLE"]

# The smallest resin wedge (degrees) left along a contact contour by default (:func:`open_wedges`):
# on the layer-to-layer preset (ns 3, levels 1, gmsh at 2 radii) 25 degrees left 9 tets below
# Eq. 6 quality 0.2 where the strips as zipped left 231; 30 degrees left 8 (docs/mesh.md).
WEDGE_ANGLE = 25.0
# The smallest angle (degrees) that shaping the strips may leave in a slave's own triangles at its
# loop, where they had at least that (:func:`open_wedges`).
KEPT_ANGLE = 10.0


def tube_contacts(rve, offset, points, tris, own_tri):
    """Per yarn surface triangle, the yarn (1-based) all three of its vertices touch on the offset
    geometry, else 0."""
    if not len(tris):
        return np.zeros(0, dtype=np.int64)
    own = np.full(len(points), -1, dtype=np.int64)
    own[tris.ravel()] = np.repeat(own_tri, 3)
    rho, other = contact_measure(enlarged(rve, offset), points, own)
    touch = np.where(rho <= 1.0, other + 1, 0)[tris]
    same = (touch[:, 0] == touch[:, 1]) & (touch[:, 1] == touch[:, 2])
    return np.where(same, touch[:, 0], 0)


def smooth_patch(tris, candidates: np.ndarray, patch: np.ndarray, rounds: int = 4) -> np.ndarray:
    """Break the 90-degree steps of a patch contour (Fig. 19) by adding, a few rounds, every
    triangle that has two of its edges on the patch (a notch): the contour loses its staircase
    corners and no node of the patch is removed. ``candidates`` are the indices of the
    triangles that may join (the yarn's free ones), ``patch`` a mask over them. Returns the
    indices of the grown patch."""
    if not len(candidates):
        return candidates[:0]
    # Only triangles within ``rounds`` vertex rings of the patch can join it: the rest go first.
    sub = tris[candidates]
    near = patch.copy()
    mark = np.zeros(int(sub.max()) + 1, dtype=bool)
    for _ in range(rounds):
        mark[sub[near]] = True
        near = rows_any(mark[sub])
    candidates, patch, sub = candidates[near], patch[near], sub[near]
    if not len(sub):
        return candidates[:0]
    e = np.sort(directed_edges(sub), axis=1)
    n = int(sub.max()) + 1
    # (T, 3): each triangle's undirected edges, numbered 0..E-1
    edge = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True)[1].reshape(3, -1).T
    patch = patch.copy()
    for _ in range(rounds):
        on_patch = np.zeros(int(edge.max()) + 1, dtype=bool)
        on_patch[edge[patch].ravel()] = True
        add = (on_patch[edge].sum(axis=1) >= 2) & ~patch
        if not add.any():
            break
        patch |= add
    return candidates[patch]


def _zip_loops(points, P, Q):
    """Triangulate the strip between two closed loops walked in the same direction: the
    triangles contain every edge ``P[i] -> P[i+1]`` and every edge ``Q[j+1] -> Q[j]``. Greedy: at
    each step advance the loop whose new diagonal is shorter."""
    n, m = len(P), len(Q)
    j0 = int(np.argmin(np.linalg.norm(points[Q] - points[P[0]], axis=1)))
    Q = np.roll(Q, -j0)
    out = []
    i = j = 0
    while i < n or j < m:
        pi, pn = P[i % n], P[(i + 1) % n]
        qj, qn = Q[j % m], Q[(j + 1) % m]
        if j == m or (i < n and np.linalg.norm(points[pn] - points[qj]) <= np.linalg.norm(points[qn] - points[pi])):
            out.append((pi, pn, qj))
            i += 1
        else:
            out.append((pi, qn, qj))
            j += 1
    return np.array(out, dtype=np.int64)


def _zip_chains(points, P, Q):
    """Triangulate the strip between two open chains walked in the same direction, from the
    segment ``P[0] Q[0]`` to the segment ``P[-1] Q[-1]``: the triangles contain every edge
    ``P[i] -> P[i+1]`` and every edge ``Q[j+1] -> Q[j]``. Greedy, as :func:`_zip_loops`."""
    out = []
    i = j = 0
    n, m = len(P) - 1, len(Q) - 1
    while i < n or j < m:
        if j == m or (i < n and np.linalg.norm(points[P[i + 1]] - points[Q[j]])
                      <= np.linalg.norm(points[Q[j + 1]] - points[P[i]])):
            out.append((P[i], P[i + 1], Q[j]))
            i += 1
        else:
            out.append((P[i], Q[j + 1], Q[j]))
            j += 1
    return np.array(out, dtype=np.int64)


def _planes_of(points, ids, lo, hi) -> list[set]:
    """The box planes ``(axis, 0 lo / 1 hi)`` each vertex lies on."""
    return [{(a, s_) for a in range(3) for s_, v in ((0, lo[a]), (1, hi[a])) if points[i, a] == v} for i in ids]


def contour(points, patch_tris, cut_keys, lo, hi):
    """The contour of a contact patch: its boundary edges less those where the yarn ends on a
    box plane, as ``(paths, closed)``: one closed loop, or chains whose ends all lie on box
    planes (a patch cut by a plane: one chain where the plane cuts off one side of it, two
    where it cuts a band out of it); ``None`` otherwise. ``cut_keys`` are the sorted keys
    ``v0 * n_points + v1`` of those cap edges, both directions."""
    e = boundary_edges(patch_tris)
    n = len(points)
    e = e[~in_sorted(e[:, 0] * n + e[:, 1], cut_keys)]
    try:
        paths = face_paths(e)
    except SurfaceError:
        return None
    if not paths:
        return None
    if paths[0][1]:
        return ([paths[0][0]], True) if len(paths) == 1 else None
    if any(closed or not all(_planes_of(points, [ids[0], ids[-1]], lo, hi)) for ids, closed in paths):
        return None
    return [ids for ids, _ in paths], False


def _zip_contours(points, P, Q, lo, hi):
    """The strip from the slave's contour ``P`` to the master's ``Q`` (reversed, so that both run
    the same way), as :func:`contour` gives them: between the two loops, or between each slave
    chain and the master chain whose ends are nearest (ends on the same box planes); ``None``
    where the chains do not pair up."""
    (P, closed), Q = P, [q[::-1] for q in Q[0]]
    if closed:
        return _zip_loops(points, P[0], Q[0])
    if len(P) != len(Q):
        return None
    out, used = [], set()
    for p in P:
        d = [np.linalg.norm(points[[p[0], p[-1]]] - points[[q[0], q[-1]]], axis=1).sum() for q in Q]
        j = int(np.argmin(d))
        q = Q[j]
        ends = _planes_of(points, [p[0], q[0], p[-1], q[-1]], lo, hi)
        if (j in used or d[j] > np.linalg.norm(points[[p[0], p[-1]]] - points[[q[-1], q[0]]], axis=1).sum()
                or not ends[0] & ends[1] or not ends[2] & ends[3]):
            return None
        used.add(j)
        out.append(_zip_chains(points, p, q))
    return np.concatenate(out)


def _plane_touches(tris, idx, at_plane, plane_v, n_points):
    """The slave triangles ``idx`` to remove, less those that touch a periodic plane at a vertex
    only where no removed triangle has an edge on the plane: the removed region then reaches a
    plane along its edges or not at all, and its contour does not zigzag along the plane (on it,
    off it, on it), which would give a strip with an edge in the plane, folded onto the box
    face. (The triangles kept are not paired across the period: only the edges on the plane
    are, so both faces stay alike.)"""
    if not len(idx):
        return idx
    edge_v = _plane_edge_vertices(tris, idx, at_plane, plane_v, n_points)
    lone = ~at_plane[idx] & (plane_v[idx] & ~edge_v[tris[idx]]).any(axis=1)
    return idx[~lone]


def _plane_edge_vertices(tris, idx, at_plane, plane_v, n_points):
    """Mask over the vertices: those on a periodic plane of the triangles ``idx`` that have an
    edge on it (``at_plane``), i.e. the ends of their plane edges."""
    mask = np.zeros(n_points, dtype=bool)
    sub = idx[at_plane[idx]]
    mask[tris[sub][plane_v[sub]]] = True
    return mask


def _improve_strip(points, strip, first_loop, rounds: int = 64):
    """Lawson flips inside a zipped strip: an edge shared by two strip triangles is flipped when
    that raises the smaller of their smallest angles, keeps both normals on the same side (no
    fold) and leaves every triangle with nodes on both loops (a triangle of three nodes of one
    contour could lie on that contour's own surface). The strip's boundary edges, hence its
    orientation and neighbours, do not change. ``first_loop`` holds the nodes of one loop.

    Each round weighs every strip edge at once and makes the flips that are the best (largest
    gain, then first) at both their triangles, so that no two share one; rounds go on until none
    is left (at most ``rounds``)."""
    strip = np.array(strip, dtype=np.int64)
    if not len(strip):
        return strip.reshape(0, 3)
    n = max(len(points), int(strip.max()) + 1)
    on_first = np.zeros(n, dtype=bool)
    on_first[np.asarray(first_loop, dtype=np.int64)] = True
    nt = len(strip)
    owner = np.tile(np.arange(nt), 3)

    def spans(t):
        k = on_first[t].sum(axis=1)
        return (k > 0) & (k < 3)

    def smallest(t):
        return triangle_angles(points, t).min(axis=1)

    for _ in range(rounds):
        e = directed_edges(strip)
        third = strip[:, [2, 0, 1]].T.ravel()  # the vertex opposite each edge, in the same order
        fwd = e[:, 0] * n + e[:, 1]
        order = np.argsort(fwd, kind="stable")
        rev = e[:, 1] * n + e[:, 0]
        at = np.minimum(np.searchsorted(fwd[order], rev), len(order) - 1)
        i = np.nonzero(fwd[order][at] == rev)[0]  # edge u -> v of ti, whose reverse is in tj
        j = order[at[i]]
        i, j = i[owner[i] < owner[j]], j[owner[i] < owner[j]]
        ti, tj, u, v, w1, w2 = owner[i], owner[j], e[i, 0], e[i, 1], third[i], third[j]
        new_key = np.minimum(w1, w2) * n + np.maximum(w1, w2)
        ok = (w1 != w2) & ~in_sorted(new_key, np.unique(np.minimum(fwd, rev)))
        n1, n2 = np.stack([u, w2, w1], axis=1), np.stack([v, w1, w2], axis=1)
        ok &= spans(n1) & spans(n2)
        a1, a2 = _normals(points, n1), _normals(points, n2)
        old = _normals(points, strip[ti]) + _normals(points, strip[tj])
        ok &= (np.einsum("ij,ij->i", a1, a2) > 0) & (np.einsum("ij,ij->i", a1, old) > 0)
        k = np.nonzero(ok)[0]
        gain = np.minimum(smallest(n1[k]), smallest(n2[k])) - np.minimum(smallest(strip[ti[k]]), smallest(strip[tj[k]]))
        k, gain = k[gain > 1e-9], gain[gain > 1e-9]
        if not len(k):
            break
        rank = np.empty(len(k), dtype=np.int64)
        rank[np.lexsort((k, -gain))] = np.arange(len(k))
        best = np.full(nt, len(k), dtype=np.int64)
        np.minimum.at(best, ti[k], rank)
        np.minimum.at(best, tj[k], rank)
        k = k[(best[ti[k]] == rank) & (best[tj[k]] == rank)]
        k = k[np.sort(np.unique(new_key[k], return_index=True)[1])]  # no new edge made twice
        strip[ti[k]], strip[tj[k]] = n1[k], n2[k]
    return strip


def conform_contacts(points, tris, own, contact, family, lo, hi, axes=(0, 1)):
    """Make each contact a shared interface (Fig. 20). The master yarn keeps its contact patch,
    its contour smoothed (Fig. 19, :func:`smooth_patch`), as the interface (side_a master,
    side_b slave); the slave's own patch is removed and the hole is closed by a strip zipped from
    its edge to the master patch's contour. The master of a pair is the yarn of the lower family
    code (warp, then weft, then binder), then of the lower index.

    A patch cut by a box plane has an open contour, chains from plane to plane, and the strip
    joins each slave chain to its master chain. At the periodic planes (normal to ``axes``: x1,
    x2, and x3 in a box periodic in x3) the piece at the lo face and its continuation at the hi
    face must agree where they meet the plane (the hi face is the lo face moved by the period):
    of two triangles ending on the same edge up to the period, both or neither are in a patch
    (:func:`periodic_agree`; the slave's ring along the plane follows the same rule on both
    faces, and leaves the triangles that touch the plane at a lone vertex,
    :func:`_plane_touches`), and where one of the two pieces is skipped, the other is undone
    too. Patches next to an interface already made, or whose contours do not pair up, keep
    their resin gap (counted as skipped).

    Returns the tube triangles with ``side_b``, ``contact``, ``side_a`` and ``kind`` (all new
    arrays; the strips are :data:`STRIP`) and the counts ``{"conforming": n, "skipped": m}``."""
    side_b = np.zeros(len(tris), dtype=np.int64)
    drop = np.zeros(len(tris), dtype=bool)
    strips = {}  # piece number -> (slave, strip triangles)
    applied = {}  # piece number -> (master patch, slave patch): the interfaces made
    # The edges where a yarn surface ends on a box plane (its cap boundary): a patch cut by a
    # plane has an open contour, from the plane to the plane.
    cut = boundary_edges(tris)
    cut_keys = np.sort(np.concatenate([cut[:, 0] * len(points) + cut[:, 1], cut[:, 1] * len(points) + cut[:, 0]]))
    periodic = periodic_pairs(points, tris, lo, hi, axes)
    at_plane = np.zeros(len(tris), dtype=bool)  # the triangles with an edge on a periodic plane
    at_plane[periodic.ravel()] = True
    plane_v = _on_planes(points, lo, hi, axes)[tris]  # (T, 3): which vertices of each triangle lie on a periodic plane
    counts = {"conforming": 0, "skipped": 0}
    touched = np.zeros(len(points), dtype=bool)
    pairs = {(int(o), int(c) - 1) for o, c in zip(own[contact > 0], contact[contact > 0])}
    n_pieces = 0
    order = np.argsort(own, kind="stable")  # each yarn's triangles, in index order
    cuts = np.searchsorted(own[order], np.arange(int(own.max()) + 2) if len(own) else [0])
    by_yarn = [order[cuts[k] : cuts[k + 1]] for k in range(len(cuts) - 1)]
    for a, b in sorted(pairs):
        if (family[a], a) > (family[b], b) or (b, a) not in pairs:
            continue  # visit each pair once, from its master
        cand_a, cand_b = (ix[~drop[ix] & (side_b[ix] == 0)] for ix in (by_yarn[a], by_yarn[b]))  # the free ones
        ia = periodic_agree(smooth_patch(tris, cand_a, contact[cand_a] == b + 1), periodic)
        # The slave's nodes close to the contour go too (one ring of triangles around its
        # patch), so that the strip to the master's contour is not a wall as thin as the gap.
        # Along a periodic plane the ring is the triangles whose edge on the plane touches the
        # patch's own edges on it, the same rule on both faces.
        ib = periodic_agree(smooth_patch(tris, cand_b, contact[cand_b] == a + 1), periodic)
        edge_v = _plane_edge_vertices(tris, ib, at_plane, plane_v, len(points))
        in_ib = np.zeros(len(points), dtype=bool)
        in_ib[tris[ib]] = True
        ring = np.where(at_plane[cand_b], rows_any(edge_v[tris[cand_b]] & plane_v[cand_b]),
                        rows_any(in_ib[tris[cand_b]]))
        ib = _plane_touches(tris, np.union1d(ib, cand_b[ring]), at_plane, plane_v, len(points))
        if not len(ia) or not len(ib):
            counts["skipped"] += 1
            continue
        ca, cb = components(tris[ia]), components(tris[ib])
        cent_b = [points[tris[ib[cb == k]]].mean(axis=(0, 1)) for k in range(cb.max() + 1)]
        for k in range(ca.max() + 1):
            pa = ia[ca == k]
            centre = points[tris[pa]].mean(axis=(0, 1))
            kb = int(np.argmin([np.linalg.norm(c - centre) for c in cent_b]))
            pb = ib[cb == kb]
            # A patch next to an interface or hole already made (their contours would share
            # nodes) keeps its gap.
            if touched[tris[pa]].any() or touched[tris[pb]].any() or drop[pb].any():
                counts["skipped"] += 1
                continue
            contour_a = contour(points, tris[pa], cut_keys, lo, hi)
            contour_b = contour(points, tris[pb], cut_keys, lo, hi)
            if contour_a is None or contour_b is None or contour_a[1] != contour_b[1]:
                counts["skipped"] += 1
                continue
            strip = _zip_contours(points, contour_b, contour_a, lo, hi)
            if strip is None:
                counts["skipped"] += 1
                continue
            strips[n_pieces] = (b, _improve_strip(points, strip, np.concatenate(contour_b[0])))
            applied[n_pieces] = (pa, pb)
            side_b[pa] = b + 1
            drop[pb] = True
            touched[tris[pa]] = True
            touched[tris[pb]] = True
            n_pieces += 1
    # Two triangles that end on the same periodic edge must end up alike (both plain yarn
    # surface, both interface with the same yarn, or both replaced by a strip): otherwise undo
    # the interfaces that made them differ, until none does (each round undoes at least one).
    piece_of = np.full(len(tris), -1, dtype=np.int64)
    for k, (pa, pb) in applied.items():
        piece_of[pa] = piece_of[pb] = k
    while len(periodic):
        status = np.where(drop, -1, side_b)
        bad = periodic[status[periodic[:, 0]] != status[periodic[:, 1]]].ravel()
        undo = np.unique(piece_of[bad])
        undo = undo[undo >= 0]
        if not len(undo):
            if len(bad):
                raise AssertionError("surfaces: a periodic edge differs with no interface to undo")  # pragma: no cover
            break
        for k in undo.tolist():
            pa, pb = applied.pop(k)
            side_b[pa], drop[pb] = 0, False
            piece_of[pa] = piece_of[pb] = -1
            del strips[k]
            counts["skipped"] += 1
    counts["conforming"] = len(applied)
    keep = ~drop
    new_t = [tris[keep]] + [t for _, t in strips.values()]
    new_a = [own[keep] + 1] + [np.full(len(t), k + 1) for k, t in strips.values()]
    new_b = [side_b[keep]] + [np.zeros(len(t), dtype=np.int64) for _, t in strips.values()]
    new_c = [contact[keep]] + [np.zeros(len(t), dtype=np.int64) for _, t in strips.values()]
    new_k = [np.zeros(int(keep.sum()), dtype=np.int64)] + [np.full(len(t), STRIP) for _, t in strips.values()]
    return (
        np.concatenate(new_t), np.concatenate(new_b), np.concatenate(new_c), np.concatenate(new_a),
        np.concatenate(new_k), counts,
    )


def open_wedges(points, tris, side_a, side_b, kind, lo, hi, min_angle: float, rounds: int = 5):
    """Shape the strips of the conforming interfaces for the volume mesher: smooth the slaves'
    loops, then open the resin wedges along the contours to at least ``min_angle`` degrees.

    At a contour edge three triangles meet: the interface (master patch), the master's own
    surface beyond it and the strip that joins the slave to the contour. The resin between the
    last two is a wedge as sharp as the slave parts from the master, and no tet filling it can
    be better than it is wide; nor can a tet on a strip triangle be better than that triangle.

    1. The slave's loop (the strip's nodes off the contour, where it meets the slave's kept
       surface) follows the slave's quadtree cells, with steps and corners that make strip
       triangles of a few degrees. ``rounds`` Laplacian steps (each node half way to the mean of
       its two loop neighbours) straighten it, the strip's edges are flipped again
       (:func:`_improve_strip`).
    2. Each loop node is then moved along the master surface's normal, into the slave, until
       every strip triangle it spans with a contour edge stands at ``min_angle`` or more from
       the master's surface beyond that edge.

    Loop nodes on a box plane stay (they would leave the plane, or their periodic partner), and
    so does a node whose move (a smoothing step or the lift) would turn one of the slave's own
    triangles over or give it an angle below :data:`KEPT_ANGLE` (or below its smallest angle,
    where that was less). The
    slaves change by a thin sliver (0.15 % of a yarn's volume at most on the layer-to-layer
    preset at 25 degrees, ns 3, levels 1); the masters, the interfaces and the contours do not
    move. Returns the moved points (a new array), the triangles (the strips' flipped) and the
    number of nodes moved."""
    n = len(points)
    iface = (side_a > 0) & (side_b > 0)
    strip = kind == STRIP
    on_plane = _on_planes(points, lo, hi, (0, 1, 2))
    on_contour = np.zeros(n, dtype=bool)
    on_contour[tris[iface].ravel()] = True
    # 1. The loops: the strip edges with neither end on a contour.
    st = tris[strip]
    loop = directed_edges(st)
    loop = np.unique(np.sort(loop[~rows_any(on_contour[loop])], axis=1), axis=0)
    degree = np.bincount(loop.ravel(), minlength=n)
    free = (degree == 2) & ~on_plane
    # The slave's own triangles at the loop keep their smallest angle (or KEPT_ANGLE, if that is
    # smaller) and their side: a node whose move would make one sharper or turn it over (more
    # than a right angle) goes back, and moves no more.
    near = tris[~strip & rows_any((degree > 0)[tris])]
    floor = np.minimum(triangle_angles(points, near).min(axis=1), KEPT_ANGLE)
    side = _normals(points, near)

    def hold(new, old):
        """``new`` with the nodes of the triangles it spoils put back to ``old``; and those nodes."""
        held = np.zeros(n, dtype=bool)
        for _ in range(8):
            bad = (triangle_angles(new, near).min(axis=1) < floor - 1e-9) | (
                np.einsum("ij,ij->i", _normals(new, near), side) <= 0)
            back = np.zeros(n, dtype=bool)
            back[near[bad].ravel()] = True
            back &= np.any(new != old, axis=1)
            if not back.any():
                break
            new[back] = old[back]
            held |= back
        return new, held

    out = points.copy()
    for _ in range(rounds):
        mean = np.zeros_like(out)
        np.add.at(mean, loop[:, 0], out[loop[:, 1]])
        np.add.at(mean, loop[:, 1], out[loop[:, 0]])
        new = out.copy()
        new[free] += 0.5 * (mean[free] / 2.0 - out[free])
        out, held = hold(new, out)
        free &= ~held
    tris = tris.copy()
    if len(st):
        tris[strip] = _improve_strip(out, st, np.nonzero(degree > 0)[0])
    # 2. The lift, per strip triangle on a contour edge, against the master's triangle beyond it
    # (only the triangles with a node on a contour can have such an edge).
    at_contour = np.nonzero(rows_any(on_contour[tris]))[0]
    e = directed_edges(tris[at_contour])
    third = tris[at_contour][:, [2, 0, 1]].T.ravel()  # the vertex opposite each edge, in the same order
    owner = np.tile(at_contour, 3)
    key = np.sort(e, axis=1) @ np.array([n, 1])
    edge_on_contour = in_sorted(key, np.unique(key[iface[owner]]))
    s_sel = edge_on_contour & strip[owner]
    m_sel = edge_on_contour & ~strip[owner] & ~iface[owner] & (side_b[owner] == 0)
    sk, sw, se = key[s_sel], third[s_sel], e[s_sel]
    order = np.argsort(key[m_sel], kind="stable")
    mk, mw, mt = key[m_sel][order], third[m_sel][order], owner[m_sel][order]
    at = np.clip(np.searchsorted(mk, sk), 0, max(len(mk) - 1, 0))
    found = (mk[at] == sk) & ~on_plane[sw] if len(mk) else np.zeros(len(sk), dtype=bool)
    sw, se, at = sw[found], se[found], at[found]
    lift = np.zeros(0)
    if len(sw):
        c0, c1 = out[se[:, 0]], out[se[:, 1]]
        tp = out[tris[mt[at]]]
        normal = np.cross(tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0])  # from the master into the resin
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        d = (c1 - c0) / np.linalg.norm(c1 - c0, axis=1, keepdims=True)

        def across(v):  # the part of v normal to the contour edge
            return v - np.einsum("ij,ij->i", v, d)[:, None] * d

        u = across(out[mw[at]] - c0)
        u -= np.einsum("ij,ij->i", u, normal)[:, None] * normal
        u /= np.linalg.norm(u, axis=1, keepdims=True)  # in the master's plane, away from the interface
        v = across(out[sw] - c0)
        height, width = np.einsum("ij,ij->i", v, normal), np.einsum("ij,ij->i", v, u)
        lift = np.where(width > 0, np.maximum(width * np.tan(np.radians(min_angle)) - height, 0.0), 0.0)
    if (lift > 0).any():
        up = lift > 0
        sw, lift, normal = sw[up], lift[up], normal[up]
        # A node spanned by several contour edges takes the largest lift (ties: the first edge).
        order = np.lexsort((-lift, sw))
        first = np.ones(len(order), dtype=bool)
        first[1:] = sw[order][1:] != sw[order][:-1]
        pick = order[first]
        new = out.copy()
        new[sw[pick]] += lift[pick, None] * normal[pick]
        out = hold(new, out)[0]
    return out, tris, int(np.sum(np.any(out != points, axis=1)))


def _normals(p, t):
    """The (unnormalised) normal of every triangle."""
    return np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])


def _on_planes(points, lo, hi, axes):
    """Mask over the points: those on a box plane normal to one of ``axes``."""
    on = np.zeros(len(points), dtype=bool)
    for a in axes:
        on |= (points[:, a] == lo[a]) | (points[:, a] == hi[a])
    return on
