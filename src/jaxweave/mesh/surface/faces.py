"""Step 4: the box faces (2.4.2, Figs. 27-28), triangulated with the trimmed yarns' boundaries on them
as constraints; a yarn piece's cap is the triangles on its side of its boundary.
"""

from __future__ import annotations

import numpy as np

from ...rve import RVE
from .base import SurfaceError, boundary_edges, components, directed_edges

__all__ = ["edge_points", "face_paths", "face_border", "face_mesh", "cap_boundaries"]


# -- 4: box faces ----------------------------------------------------------------------------------
def edge_points(lo, hi, h):
    """The discretisation of the box edges along each axis: coordinates including both ends."""
    return [np.linspace(lo[a], hi[a], max(2, int(np.ceil((hi[a] - lo[a]) / h)) + 1)) for a in range(3)]


_NOT_SIMPLE = (
    "surfaces: a trimmed yarn's boundary is not a set of simple curves (a box plane touching a yarn's"
    " surface, e.g. a trim plane at the flat top of a yarn): move the trim planes or the box"
)


def face_paths(edges):
    """The yarn boundary edges lying in one box face (directed, as in the yarns' outward
    triangles) as paths: ``[(vertex ids, closed)]``. A closed path is a loop inside the face;
    an open one (a chain) starts and ends on the face's border, where the yarn crosses a box
    edge and its boundary goes on in the neighbouring face."""
    nxt = {}
    for a, b in edges:
        a, b = int(a), int(b)
        if a in nxt:
            raise SurfaceError(_NOT_SIMPLE)
        nxt[a] = b
    entered = set(nxt.values())
    if len(entered) != len(nxt):
        raise SurfaceError(_NOT_SIMPLE)
    paths, seen = [], set()
    for start in nxt:
        if start in entered:
            continue
        path = [start]
        while path[-1] in nxt:
            path.append(nxt[path[-1]])
        seen.update(path)
        paths.append((np.array(path), False))
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        paths.append((np.array(loop), True))
    return paths


def face_border(points, a: int, value: float, lo, hi, edge_pts, ends, gap: float = 0.3):
    """The border of the box face ``x_a = value``, counter-clockwise in ``(x_b, x_c)``: its 2D
    points, and per point the yarn vertex it is (-1 for a point of the box edges'
    discretisation). ``ends`` are the yarn vertices on the border (the ends of the face's chains,
    where a yarn crosses a box edge): they go in, and the edge points closer than ``gap`` edge
    steps to one of them go out (the same rule on both faces of a box edge, so they share it).
    Also returns, per box edge of the border, ``(key, positions of the yarn vertices on it)``."""
    b, c = (a + 1) % 3, (a + 2) % 3
    ends = np.asarray(ends, dtype=np.int64)
    pe = points[ends]
    on_side = [pe[:, c] == lo[c], pe[:, b] == hi[b], pe[:, c] == hi[c], pe[:, b] == lo[b]]
    if len(ends) and not np.all(np.sum(on_side, axis=0) == 1):
        raise SurfaceError(
            f"surfaces: a yarn's boundary on the face x{a + 1} = {value:g} ends inside the face or at a box"
            " corner: move the box (shift) or the trim planes"
        )
    xy, who, keys = [], [], []
    sides = ((c, lo[c], b, False), (b, hi[b], c, False), (c, hi[c], b, True), (b, lo[b], c, True))
    for (fixed, fval, run, desc), on in zip(sides, on_side):
        base = edge_pts[run]
        ins = ends[on]
        t_ins = points[ins, run]
        keep = np.ones(len(base), dtype=bool)
        if len(ins):
            step = (base[-1] - base[0]) / (len(base) - 1)
            keep = np.abs(base[:, None] - t_ins[None, :]).min(axis=1) > gap * step
            keep[[0, -1]] = True
        t = np.concatenate([base[keep], t_ins])
        ids = np.concatenate([np.full(int(keep.sum()), -1), ins])
        order = np.argsort(t, kind="stable")
        if desc:
            order = order[::-1]
        t, ids = t[order][:-1], ids[order][:-1]  # the side's end corner starts the next side
        q = np.zeros((len(t), 3))
        q[:, a], q[:, fixed], q[:, run] = value, fval, t
        xy.append(q[:, [b, c]])
        who.append(ids)
        keys.append((frozenset({(a, float(value)), (fixed, float(fval))}), tuple(np.sort(t_ins).tolist())))
    return np.concatenate(xy), np.concatenate(who), keys


def face_mesh(points, a: int, border_xy, border_ids, paths, owners, inside_left: bool, h_far, quality: float):
    """Triangulate one box face (Triangle): its border and the yarns' paths on it as
    constraints, no point added on them, graded from the paths outwards. Each triangle gets the
    region it bounds: yarn ``k + 1`` inside a path of ``owners = k``, 0 (resin) elsewhere, found
    by filling the triangles between constraints from the side of each path edge where the yarn
    is (left of its direction when ``inside_left``).

    Returns ``(vertices (V, 2), triangles (T, 3), region (T,), vertex map)``: the vertex map
    gives, per vertex, the yarn vertex id it is or -1 (the border's own points first, then the
    paths' vertices, then Triangle's inner points)."""
    import triangle

    b, c = (a + 1) % 3, (a + 2) % 3
    # A vertex may be on two yarns' paths (the edge of an interface that reaches the face).
    path_ids = np.unique(np.concatenate([ids for ids, _ in paths])) if paths else np.zeros(0, dtype=np.int64)
    new = border_ids < 0
    n_new = int(new.sum())
    border = np.cumsum(new) - 1
    border[~new] = n_new + np.searchsorted(path_ids, border_ids[~new])  # path_ids is sorted
    segs = [np.stack([border, np.roll(border, -1)], axis=1)]
    heads, tails, owner = [], [], []
    for (ids, closed), k in zip(paths, owners):
        loc = n_new + np.searchsorted(path_ids, ids)
        nxt = np.roll(loc, -1) if closed else loc[1:]
        heads.append(loc[: len(nxt)])
        tails.append(nxt)
        owner.append(np.full(len(nxt), k))
    verts = np.concatenate([border_xy[new], points[path_ids][:, [b, c]]])
    if heads:
        heads, tails, owner = np.concatenate(heads), np.concatenate(tails), np.concatenate(owner)
        segs.append(np.stack([heads, tails], axis=1))
    else:
        heads = tails = owner = np.zeros(0, dtype=np.int64)
    seg = np.concatenate(segs)
    seg = np.unique(np.sort(seg, axis=1), axis=0)
    area = np.sqrt(3) / 4 * h_far**2
    out = triangle.triangulate({"vertices": verts, "segments": seg}, f"pq{quality}YYa{area:.17g}Q")
    v, t = out["vertices"], out["triangles"].astype(np.int64)
    if len(v) < len(verts) or not np.array_equal(v[: len(verts)], verts):
        raise SurfaceError(f"surfaces: the face x{a + 1} could not be triangulated with the yarn boundaries kept")
    # Regions: the triangles connected through edges that are not constraints form components;
    # a component on the yarn's side of one of its boundary edges is that yarn's cap.
    nv = len(v)
    e = directed_edges(t)
    key = e[:, 0] * nv + e[:, 1]
    barrier = np.isin(key, np.concatenate([seg[:, 0] * nv + seg[:, 1], seg[:, 1] * nv + seg[:, 0]]))
    comp = components(t, open_edges=~barrier)
    region = np.zeros(comp.max() + 1, dtype=np.int64)
    if len(heads):
        order = np.argsort(key)
        tri_of = np.tile(np.arange(len(t)), 3)[order]
        left = tri_of[np.searchsorted(key[order], heads * nv + tails)]
        right = tri_of[np.searchsorted(key[order], tails * nv + heads)]
        inside, outside = (left, right) if inside_left else (right, left)
        region[comp[inside]] = owner + 1
        if np.any(region[comp[inside]] != owner + 1) or np.any(region[comp[outside]] == owner + 1):
            raise SurfaceError(f"surfaces: the yarn caps on the face x{a + 1} overlap")
    vmap = np.full(nv, -1, dtype=np.int64)
    vmap[n_new : n_new + len(path_ids)] = path_ids
    return v, t, region[comp], vmap


def cap_boundaries(rve: RVE, points, tris, side_a, side_b, lo, hi):
    """Per box face ``(axis, 0 lo / 1 hi)``, the edges ``(v0, v1, k)`` where yarn ``k``'s surface
    (its own triangles, and the interfaces it shares as slave, reversed) ends on that face,
    directed as in the yarn's outward triangles; a yarn surface whose boundary leaves the box
    planes, or runs along a box edge, raises :class:`SurfaceError`."""
    planes = (0, 1, 2) if rve.trimmed else (0, 1)
    out = {(a, s): [] for a in (0, 1, 2) for s in (0, 1)}
    if not tris:
        return out
    t, sa, sb = np.concatenate(tris), np.concatenate(side_a), np.concatenate(side_b)
    for k in range(rve.n_yarns):
        own = np.concatenate([t[sa == k + 1], t[sb == k + 1][:, ::-1]])
        if not len(own):
            continue
        e = boundary_edges(own)
        on = {(a, s): (points[e[:, 0], a] == v) & (points[e[:, 1], a] == v)
              for a in planes for s, v in ((0, lo[a]), (1, hi[a]))}
        if len(e) and not np.all(np.sum(list(on.values()), axis=0) == 1):
            raise SurfaceError(
                f"surfaces: yarn {k + 1} is cut along a box edge (or its boundary leaves the box planes):"
                " move the box (shift) or the trim planes"
            )
        for face, mask in on.items():
            out[face] += [(int(e0), int(e1), k) for e0, e1 in e[mask]]
    return out
