"""Step 3: a yarn's triangles repeated over the box (along its spine and across the periodic faces)
and clipped by the box planes (Figs. 22-25), with vertices near a plane snapped onto it first.
"""

from __future__ import annotations

import numpy as np

from ..._numerics import rows_all, rows_any
from ...rve import RVE
from ..quadtree import Forest
from ..sample import surface_points
from .base import SurfaceError, YarnForest, compact_mesh, directed_edges, triangle_angles

__all__ = ["grazing", "trimmed_yarn"]


def _torus_mesh(yarn, forest: Forest):
    """Nodes and triangles of one period: ``(points (N, 3), key_i, key_j, tri_i, tri_j, index)``
    where ``index[t]`` holds torus node numbers and (tri_i, tri_j) the unwrapped lattice
    coordinates (tri_i may equal the lattice period: the next period's first column)."""
    tri_i, tri_j = forest.triangulate()
    LU, LV = forest.lattice
    keys = (tri_i % LU) * LV + (tri_j % LV)
    uniq, index = np.unique(keys, return_inverse=True)
    ki, kj = uniq // LV, uniq % LV
    pts, _, _, centre = surface_points(yarn, ki / LU, kj / LV)
    index = index.reshape(-1, 3)
    # Orient outwards: each triangle's normal against the direction from the spine point of its
    # first vertex to the triangle, by majority. The triangles across the seam u = 1 take their
    # next-period vertices one period on (unwrapped, they would span the whole yarn and, in a sum
    # of dot products, outweigh the rest).
    q = pts[index] + (tri_i // LU)[:, :, None] * np.asarray(yarn.spine.period, dtype=float)
    normal = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    c = centre[index[:, 0]] + (tri_i[:, 0] // LU)[:, None] * np.asarray(yarn.spine.period, dtype=float)
    if np.mean(np.einsum("ij,ij->i", normal, q.mean(axis=1) - c) > 0) < 0.5:
        index = index[:, ::-1]
        tri_i = tri_i[:, ::-1]
    return pts, index, tri_i // LU


# -- 3: repeating and trimming --------------------------------------------------------------------
def _clip(points, tris, axis: int, value: float, keep_below: bool, snap: float, pinned=None):
    """Keep the part of the triangle mesh on one side of the plane ``x[axis] = value``.

    Cut points are placed on the triangle edges, exactly on the plane, once per edge (shared by
    the two triangles of that edge), so the result stays conforming. Vertices within ``snap`` of
    the plane move onto it first, except the ``pinned`` ones (on a box plane already): on the
    plane they would lie on a box edge, so they move away from it to ``snap`` instead, each on
    its side (in the plane they are on), and no sliver is cut next to them either. Returns new
    arrays."""
    points = points.copy()
    sign = 1.0 if keep_below else -1.0
    d = sign * (value - points[:, axis])
    if pinned is not None:
        # A pinned vertex in the plane up to rounding (the sign of its d is noise there) goes
        # to the +x side of the plane: the same physical side for the copies of a vertex at
        # opposite faces of this axis and of an earlier one.
        push = pinned & (np.abs(d) < snap)
        tiny = 1e-9 * max(1.0, float(np.abs(points[:, axis]).max()))
        d[push] = np.where(np.abs(d[push]) <= tiny, -sign * snap, np.where(d[push] > 0, snap, -snap))
        points[push, axis] = value - sign * d[push]
    on = np.abs(d) < snap
    # Never snap all three vertices of a triangle: it would lie in the plane (over the cap), and
    # where the surface grazes the plane the two sides would disagree on it. In each such
    # triangle the vertex farthest from the plane stays (|d| is symmetric between the lo and hi
    # copies, so both faces make the same choice). Nor snap where the surface would only touch
    # the plane (:func:`grazing`): those vertices stay where they are too. (Both rules look only
    # at the triangles with a vertex to snap, the band along the plane: ``on`` only shrinks.)
    band = tris[rows_any(on[tris])]
    while True:
        full = rows_all(on[band])
        if full.any():
            tt = band[full]
            on[tt[np.arange(len(tt)), np.abs(d[tt]).argmax(axis=1)]] = False
            continue
        touch = grazing(band, np.where(on, 0.0, d), on)
        if not touch.any():
            break
        on[touch] = False
    points[on, axis] = value
    d[on] = 0.0
    dt = d[tris]
    keep = rows_all(dt >= 0)
    cross = rows_any(dt > 0) & rows_any(dt < 0)
    out = [tris[keep]]
    if cross.any():
        ct, cd = tris[cross], dt[cross]
        a, b = ct, np.roll(ct, -1, axis=1)
        da, db = cd, np.roll(cd, -1, axis=1)
        strict = ((da > 0) & (db < 0)) | ((da < 0) & (db > 0))
        e_lo, e_hi = np.minimum(a, b)[strict], np.maximum(a, b)[strict]
        ekeys, inv = np.unique(e_lo * len(points) + e_hi, return_inverse=True)
        u_lo, u_hi = ekeys // len(points), ekeys % len(points)
        d_lo, d_hi = d[u_lo], d[u_hi]
        t = d_lo / (d_lo - d_hi)
        new = points[u_lo] + t[:, None] * (points[u_hi] - points[u_lo])
        new[:, axis] = value
        cut = np.full(strict.shape, -1, dtype=np.int64)
        cut[strict] = len(points) + inv
        points = np.concatenate([points, new])
        # Sutherland-Hodgman on each crossing triangle: 6 slots (vertex, cut on the next edge).
        slots = np.full((len(ct), 6), -1, dtype=np.int64)
        slots[:, 0::2] = np.where(da >= 0, a, -1)
        slots[:, 1::2] = cut
        order = np.argsort(slots < 0, axis=1, kind="stable")
        poly = np.take_along_axis(slots, order, axis=1)
        count = (poly >= 0).sum(axis=1)
        tri3 = poly[count == 3, :3]
        quad = poly[count == 4, :4]
        out += [tri3, _split_quads(points, quad)]
    tris = np.concatenate(out)
    return points, tris


def grazing(tris, d, on):
    """The snapped vertices (``on``, at ``d = 0``) where the clipped surface would touch the plane
    without crossing it: a vertex whose neighbours all lie on one side, and, of an edge in the
    plane whose two triangles lie on one side, the endpoint of larger index; or where the cut
    would pinch: a vertex at a saddle, with more than two branches of the cut through it. The
    rule does not depend on which side is kept, so the two copies of a yarn at opposite box faces
    agree."""
    n = len(d)
    e = directed_edges(tris)
    pos = np.zeros(n, dtype=bool)
    neg = np.zeros(n, dtype=bool)
    pos[e[d[e[:, 1]] > 0, 0]] = True  # (fancy-index assignment: np.logical_or.at is 20x slower)
    neg[e[d[e[:, 1]] < 0, 0]] = True
    bad = on & ~(pos & neg)
    # Branches of the cut through a vertex: through each triangle whose other two vertices lie on
    # opposite sides, and along each edge to a neighbour in the plane.
    opposite = np.sign(d[e[:, 1]]) * np.sign(d[np.concatenate([tris[:, 2], tris[:, 0], tris[:, 1]])]) < 0
    branches = np.bincount(e[:, 0], weights=opposite + on[e[:, 1]], minlength=n)
    bad |= on & (branches > 2)
    both = on[e[:, 0]] & on[e[:, 1]]
    if both.any():
        opp = np.concatenate([tris[:, 2], tris[:, 0], tris[:, 1]])[both]
        key = np.minimum(e[both, 0], e[both, 1]) * n + np.maximum(e[both, 0], e[both, 1])
        order = np.argsort(key, kind="stable")
        key, side = key[order], np.sign(d[opp[order]])
        pair = key[1:] == key[:-1]
        same = pair & (side[1:] == side[:-1])
        bad[key[1:][same] % n] = True
    return bad


def _split_quads(points, quad):
    """Two triangles per quad (a, b, c, d), along the diagonal that gives the larger smallest angle."""
    if not len(quad):
        return np.zeros((0, 3), dtype=np.int64)
    t1 = np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])
    t2 = np.concatenate([quad[:, [0, 1, 3]], quad[:, [1, 2, 3]]])
    n = len(quad)
    m1 = triangle_angles(points, t1).min(axis=1).reshape(2, n).min(axis=0)
    m2 = triangle_angles(points, t2).min(axis=1).reshape(2, n).min(axis=0)
    use1 = m1 >= m2
    return np.concatenate([np.where(use1[:, None], t1[:n], t2[:n]), np.where(use1[:, None], t1[n:], t2[n:])])


def trimmed_yarn(rve: RVE, k: int, yf: YarnForest, snap: float, lo, hi):
    """The yarn's surface inside the box: copies along the spine and across the transverse period
    (and the x3 period in a box periodic in x3), clipped by the four planes normal to x1 and x2,
    and by the two normal to x3 when the RVE is trimmed in x3. Returns ``(points, triangles)``
    oriented outwards, or empty arrays when no part of the yarn is in the box, and the yarn's
    extent in x3 ``(z_min, z_max)``."""
    yarn = rve.yarn(k)
    L = hi - lo
    pts0, idx, period_of = _torus_mesh(yarn, yf.forest)
    step = np.asarray(yarn.spine.period, dtype=float)
    run = int(yarn.spine.axis)
    if abs(step[run] - L[run]) > 1e-9 * L[run] or np.abs(np.delete(step, run)).max() > 1e-9 * L[run]:
        raise SurfaceError(
            f"surfaces: yarn {k + 1}: its spine repeats every {step.tolist()}, not the box period along x{run + 1}"
        )
    ext_lo, ext_hi = pts0.min(axis=0), pts0.max(axis=0)
    p0 = int(np.floor((lo[run] - ext_hi[run]) / L[run])) - 1
    p1 = int(np.ceil((hi[run] - ext_lo[run]) / L[run])) + 1
    n0 = len(pts0)
    periods = np.arange(p0, p1 + 2)
    tiled = np.concatenate([pts0 + p * step for p in periods])
    tris = np.concatenate([(idx + (period_of + p - p0) * n0) for p in periods[:-1]])
    trans = 1 - run
    copies = []

    def moves(ax):  # the periods by which the copies reach into the box along ax
        m0 = int(np.floor((lo[ax] - ext_hi[ax]) / L[ax]))
        m1 = int(np.ceil((hi[ax] - ext_lo[ax]) / L[ax]))
        return [m for m in range(m0, m1 + 1)
                if ext_hi[ax] + m * L[ax] > lo[ax] and ext_lo[ax] + m * L[ax] < hi[ax]]

    for m, m3 in ((m, m3) for m in moves(trans) for m3 in (moves(2) if rve.periodic_x3 else [0])):
        p = tiled.copy()
        p[:, trans] += m * L[trans]
        p[:, 2] += m3 * L[2]
        t = tris
        done = []
        for ax in (0, 1, 2) if rve.trimmed else (0, 1):
            for value, below in ((lo[ax], False), (hi[ax], True)):
                pinned = np.zeros(len(p), dtype=bool)
                for a_ in done:
                    pinned |= (p[:, a_] == lo[a_]) | (p[:, a_] == hi[a_])
                p, t = _clip(p, t, ax, value, below, snap, pinned)
            done.append(ax)
        if len(t):
            copies.append(compact_mesh(p, t))
    extent = (float(ext_lo[2]), float(ext_hi[2]))
    if not copies:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), extent
    points, off, tri = [], 0, []
    for p, t in copies:
        points.append(p)
        tri.append(t + off)
        off += len(p)
    points, tri = np.concatenate(points), np.concatenate(tri)
    return points, tri, extent
