"""Checks of an assembled surface (closed, consistently oriented, periodic, free of
self-intersections) and the periodic matching of face vertices.
"""

from __future__ import annotations

import numpy as np

from .base import SurfaceError, SurfaceMesh, directed_edges, isin, triangle_areas

__all__ = ["match_periodic", "weld", "check_surface", "find_intersections", "periodic_pairs", "periodic_agree"]


def _face_partners(points, lo_ids, hi_ids, b: int, c: int):
    """For each vertex ``hi_ids`` on a hi box face, the nearest of ``lo_ids`` on the opposite lo
    face by the in-plane coordinates ``(x_b, x_c)``: its position in ``lo_ids`` and the distance."""
    from scipy.spatial import cKDTree

    dist, j = cKDTree(points[lo_ids][:, [b, c]]).query(points[hi_ids][:, [b, c]])
    return j, dist


def match_periodic(points, lo_loops, hi_loops, b: int, c: int, rtol: float = 1e-9):
    """Give every hi-face loop vertex exactly the in-plane coordinates of its lo-face partner.
    Returns the partner map: an array ``partner[lo_vertex] = hi_vertex`` (-1 elsewhere)."""
    lo_ids = np.unique(np.concatenate(lo_loops)) if lo_loops else np.zeros(0, dtype=np.int64)
    hi_ids = np.unique(np.concatenate(hi_loops)) if hi_loops else np.zeros(0, dtype=np.int64)
    if len(lo_ids) != len(hi_ids):
        raise SurfaceError(
            f"surfaces: the yarn loops on opposite box faces differ ({len(lo_ids)} vs {len(hi_ids)} vertices):"
            " the yarns are not periodic in this box"
        )
    partner = np.full(len(points), -1, dtype=np.int64)
    if not len(lo_ids):
        return partner
    j, dist = _face_partners(points, lo_ids, hi_ids, b, c)
    scale = float(np.ptp(points[:, [b, c]], axis=0).max()) or 1.0
    if dist.max() > rtol * scale or len(np.unique(j)) != len(j):
        raise SurfaceError(
            f"surfaces: yarn loops on opposite box faces do not match (worst {dist.max():.3g}): not periodic"
        )
    points[hi_ids[:, None], [b, c]] = points[lo_ids[j]][:, [b, c]]
    partner[lo_ids[j]] = hi_ids
    return partner


def weld(points, tris):
    """Merge points with identical coordinates (box edges and corners shared by faces). The
    points come back sorted by (x1, x2, x3), as ``np.unique(points, axis=0)`` gives them, but
    found by one lexsort (np.unique's row sort takes 3 s on a 32-yarn surface)."""
    if not len(points):
        return points, tris
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0]))
    p = points[order]
    first = np.r_[True, (p[1:] != p[:-1]).any(axis=1)]
    inv = np.empty(len(points), dtype=np.int64)
    inv[order] = np.cumsum(first) - 1
    return p[first], inv[tris]


# -- checks ----------------------------------------------------------------------------------------
def check_surface(s: SurfaceMesh, rtol: float = 1e-12) -> dict:
    """Check the assembled surface; raise :class:`SurfaceError` on the first failure.

    * no degenerate triangle, no triangle stored twice;
    * every region's boundary (0 resin, k yarn k) is closed and consistently oriented: each of
      its directed edges appears once, and so does the reverse edge;
    * every region encloses a positive volume, and the volumes sum to the box volume;
    * the faces x1 = hi and x2 = hi carry the triangulations of x1 = lo and x2 = lo, moved by
      the period (and so do the x3 faces of a box periodic in x3, or not trimmed in x3).

    Returns a summary: counts, region volumes, smallest angles."""
    p, t = s.points, s.triangles
    scale = float(np.max(s.hi - s.lo))
    area = triangle_areas(p, t)
    if (area <= rtol * scale**2).any():
        raise SurfaceError(f"surface check: {int((area <= rtol * scale**2).sum())} degenerate triangles")
    key = np.sort(t, axis=1)
    key = key[np.lexsort(key.T[::-1])]  # rows in order: a triangle stored twice is two equal neighbours
    if len(t) > 1 and (key[1:] == key[:-1]).all(axis=1).any():
        raise SurfaceError("surface check: a triangle is stored twice")
    n = len(p)
    for k in range(s.n_regions):
        e = directed_edges(s.region_triangles(k))
        fwd = e[:, 0] * n + e[:, 1]
        uniq, count = np.unique(fwd, return_counts=True)
        if (count != 1).any():
            raise SurfaceError(f"surface check: region {k}: an edge is used twice in one direction")
        missing = ~isin(uniq, e[:, 1] * n + e[:, 0])
        if missing.any():
            raise SurfaceError(f"surface check: region {k} is not closed ({int(missing.sum())} open edges)")
    vol = s.region_volumes()
    # A yarn with no triangle lies outside the box (cut away by the x3 trim planes): volume 0.
    present = np.isin(np.arange(s.n_regions), np.concatenate([s.side_a, s.side_b]))
    if (vol[present] <= 0).any():
        raise SurfaceError(f"surface check: non-positive region volumes {vol.tolist()}")
    box = float(np.prod(s.hi - s.lo))
    if abs(vol.sum() - box) > 1e-9 * box:
        raise SurfaceError(f"surface check: region volumes sum to {vol.sum()}, the box is {box}")
    x3 = s.info.get("periodic_x3") or s.info.get("trimmed") is False
    for a in (0, 1, 2) if x3 else (0, 1):
        b, c = (a + 1) % 3, (a + 2) % 3
        faces = []
        for value in (s.lo[a], s.hi[a]):
            on = np.all(p[t][:, :, a] == value, axis=1)
            faces.append(_canonical(p[t[on]][:, :, [b, c]]))
        if faces[0].shape != faces[1].shape or not np.array_equal(faces[0], faces[1]):
            raise SurfaceError(f"surface check: the x{a + 1} faces are not periodic copies of each other")
    ang = s.angles()
    return {
        "n_points": int(n),
        "n_triangles": int(len(t)),
        "region_volumes": vol.tolist(),
        "min_angle_deg": {
            name: float(ang[s.kind == i].min()) if (s.kind == i).any() else None
            for i, name in enumerate(("yarn", "cap", "face", "strip"))
        },
    }


def _canonical(tri2):
    """Triangles given by their 2D vertex coordinates (T, 3, 2), as rows of 6 numbers independent
    of the vertex order in a triangle and of the triangle order (for exact comparisons)."""
    order = np.lexsort((tri2[:, :, 1], tri2[:, :, 0]), axis=1)
    rows = np.take_along_axis(tri2, order[:, :, None], axis=1).reshape(len(tri2), 6)
    return rows[np.lexsort(rows.T[::-1])]


def _orient(a, b, c, d):
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))


def find_intersections(points, triangles, batch: int = 2_000_000) -> np.ndarray:
    """Pairs of triangles that cross each other: an edge of one passes through the interior of the
    other. Triangles sharing a vertex are not compared (a conforming mesh makes them touch).
    Floating-point orientation tests with a small tolerance: touching counts as not crossing.

    Candidate pairs are the triangles listed in one cell of a uniform grid over their bounding
    boxes, tested ``batch`` pairs at a time. Returns an (m, 2) array of triangle indices, empty
    for a valid surface."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    box_lo, box_hi = p[t].min(axis=1), p[t].max(axis=1)
    cell = 2.0 * np.median(np.max(box_hi - box_lo, axis=1))
    origin = p.min(axis=0)
    g_lo = np.floor((box_lo - origin) / cell).astype(np.int64)
    g_hi = np.floor((box_hi - origin) / cell).astype(np.int64)
    span = g_hi - g_lo + 1
    dims = g_hi.max(axis=0) + 1
    rows_t, rows_k = [], []
    for dx in range(int(span[:, 0].max())):
        for dy in range(int(span[:, 1].max())):
            for dz in range(int(span[:, 2].max())):
                ok = (dx < span[:, 0]) & (dy < span[:, 1]) & (dz < span[:, 2])
                g = g_lo[ok] + np.array([dx, dy, dz])
                rows_t.append(np.nonzero(ok)[0])
                rows_k.append((g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2])
    tt, kk = np.concatenate(rows_t), np.concatenate(rows_k)
    order = np.argsort(kk, kind="stable")
    tt, kk = tt[order], kk[order]
    eps = 1e-12 * float(np.ptp(p, axis=0).max()) ** 3
    hits = []
    d = 1
    while True:
        same = np.nonzero(kk[d:] == kk[:-d])[0]
        if not len(same):
            break
        for start in range(0, len(same), batch):
            idx = same[start : start + batch]
            i, j = tt[idx], tt[idx + d]
            keep = np.all((box_lo[i] <= box_hi[j]) & (box_lo[j] <= box_hi[i]), axis=1)
            keep &= ~(t[i][:, :, None] == t[j][:, None, :]).any(axis=(1, 2))
            pairs = np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1)[keep]
            hits.append(pairs[_crossing(p, t, pairs, eps)])
        d += 1
    if not hits:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.concatenate(hits), axis=0)


def _crossing(p, t, pairs, eps) -> np.ndarray:
    """Whether an edge of one triangle of each pair passes through the other's interior."""
    hit = np.zeros(len(pairs), dtype=bool)
    for first, second in ((0, 1), (1, 0)):
        ta, tb = t[pairs[:, first]], t[pairs[:, second]]
        a, b, c = p[tb[:, 0]], p[tb[:, 1]], p[tb[:, 2]]
        for e in range(3):
            q0, q1 = p[ta[:, e]], p[ta[:, (e + 1) % 3]]
            s0, s1 = _orient(a, b, c, q0), _orient(a, b, c, q1)
            o1, o2, o3 = _orient(q0, q1, a, b), _orient(q0, q1, b, c), _orient(q0, q1, c, a)
            crosses = (s0 * s1 < 0) & (np.abs(s0) > eps) & (np.abs(s1) > eps)
            inside = ((o1 > eps) & (o2 > eps) & (o3 > eps)) | ((o1 < -eps) & (o2 < -eps) & (o3 < -eps))
            hit |= crosses & inside
    return hit


def periodic_pairs(points, tris, lo, hi, axes=(0, 1), rtol: float = 1e-9) -> np.ndarray:
    """Pairs ``(t, t')`` of yarn surface triangles on opposite periodic box faces (normal to one
    of ``axes``) that end on the same edge up to the period: ``t`` has an edge on the lo face,
    ``t'`` that edge moved by the period on the hi face (its vertices the lo edge's partners by
    :func:`_face_partners`; each yarn has vertices of its own, so the pair is of one yarn).
    Shape (P, 2)."""
    e = np.sort(directed_edges(tris), axis=1)
    tri_of = np.tile(np.arange(len(tris)), 3)
    n = len(points)
    scale = float(np.max(hi - lo))
    out = []
    for a in axes:
        b, c = (a + 1) % 3, (a + 2) % 3
        on = [(points[e[:, 0], a] == v) & (points[e[:, 1], a] == v) for v in (lo[a], hi[a])]
        if not on[0].any() or not on[1].any():
            continue
        lo_ids, hi_ids = np.unique(e[on[0]]), np.unique(e[on[1]])
        j, dist = _face_partners(points, lo_ids, hi_ids, b, c)
        partner = np.full(n, -1, dtype=np.int64)
        close = dist <= rtol * scale
        partner[hi_ids[close]] = lo_ids[j[close]]
        # Each hi edge as the lo edge its vertices map to, looked up among the lo edges.
        mapped = np.sort(partner[e[on[1]]], axis=1)
        lo_key = e[on[0], 0] * n + e[on[0], 1]
        order = np.argsort(lo_key)
        key = mapped[:, 0] * n + mapped[:, 1]
        at = np.minimum(np.searchsorted(lo_key[order], key), len(order) - 1)
        found = (mapped >= 0).all(axis=1) & (lo_key[order][at] == key)
        out.append(np.stack([tri_of[on[0]][order][at[found]], tri_of[on[1]][found]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2), dtype=np.int64)


def periodic_agree(idx, pairs):
    """The triangles ``idx`` less those whose periodic partner (:func:`periodic_pairs`) is not
    among them: of two triangles ending on the same periodic edge, both or neither remain."""
    if not len(pairs) or not len(idx):
        return idx
    mask = np.zeros(int(max(idx.max(), pairs.max())) + 1, dtype=bool)
    mask[idx] = True
    mask[pairs[mask[pairs[:, 0]] != mask[pairs[:, 1]]].ravel()] = False
    return np.nonzero(mask)[0]
