"""Raises the few tetrahedra a mesher left below the quality floor by inserting interior
points: plain NumPy, used by the gmsh worker on its region's mesh (a child process that does not
import jax, so this module imports nothing from jaxweave).

A poor tet is replaced, with some of its neighbours (a *cavity*, tried smallest first: the tet;
the tet and the tets across its faces; the tets around one of its edges, longest first; two
rings of face neighbours; the tets around one of its corners, which for a corner free to go
moves it to the new point; the tets around all its corners), by the tets that join each face
of the cavity's boundary to one new point. The point is placed where the least quality (Eq. 6)
of those tets is greatest, by a pattern search from the tet's and the cavity's centroids and
the tet's corners. A cavity is taken only where its boundary is closed (each of its edges in
one face either way), every new tet has the mesh's orientation and the new tets' volume is the
cavity's, so that the cavity is star-shaped from the point and the new tets fill it exactly
(zero-volume slivers between coplanar nodes gave a cavity whose faces did not close: its new
tets overlapped the mesh), and where the least quality rises; the first cavity that reaches
the floor is taken, else the best. Its boundary is never changed: the surface's nodes and
triangles and every node of the rest of the mesh keep their coordinates, so the region still
meets its neighbours node for node. The poorest tet left is tried next (new tets too), each at
most once; the result depends on the input alone.
"""

from __future__ import annotations

import numpy as np

#: A tet's faces, each opposite one vertex, oriented outward for a positively oriented tet.
FACES = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)])
_EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
#: Pattern search directions: the 26 neighbours of a cube's centre.
_STEPS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                  dtype=float)
_STEPS /= np.linalg.norm(_STEPS, axis=1)[:, None]


def signed_volumes(p):
    """Signed volumes of tets given as (..., 4, 3) corners."""
    d = p[..., 1:, :] - p[..., :1, :]
    return np.einsum("...i,...i->...", np.cross(d[..., 0, :], d[..., 1, :]), d[..., 2, :]) / 6.0


def quality(p):
    """Eq. 6 quality, ``2 sqrt(6) r_in / h_max``, of tets given as (..., 4, 3) corners (1 for the
    regular tet, 0 for a flat one); its sign is the orientation's."""
    vol = signed_volumes(p)
    area = 0.0
    for i, j, k in FACES:
        area = area + np.linalg.norm(np.cross(p[..., j, :] - p[..., i, :], p[..., k, :] - p[..., i, :]), axis=-1) / 2
    h = np.max([np.linalg.norm(p[..., i, :] - p[..., j, :], axis=-1) for i, j in _EDGES], axis=0)
    return 2.0 * np.sqrt(6.0) * (3.0 * vol / area) / h


class _Adjacency:
    """Node -> tets of a tet mesh, and the tets across a tet's faces or around an edge (rebuilt
    after each change; few are made)."""

    def __init__(self, tets):
        order = np.argsort(tets.ravel(), kind="stable")
        self.node_tets = order // 4
        self.node_start = np.searchsorted(tets.ravel()[order], np.arange(tets.max() + 2))

    def around_node(self, v):
        return self.node_tets[self.node_start[v]:self.node_start[v + 1]]

    def across_faces(self, tets, t):
        """The tets that share a face with tet ``t``."""
        near = np.unique(np.concatenate([self.around_node(v) for v in tets[t]]))
        shared = (np.isin(tets[near], tets[t]).sum(axis=1) == 3)
        return near[shared]

    def around_edge(self, a, b):
        ta, tb = self.around_node(a), self.around_node(b)
        return np.intersect1d(ta, tb)


def _boundary(tets, cavity):
    """The faces of the cavity's tets that no other cavity tet shares, (F, 3), each turned inward:
    (face, a point on its inner side) has the orientation of the tet the face came from."""
    faces = tets[cavity][:, FACES]  # (C, 4, 3)
    keys = np.sort(faces.reshape(-1, 3), axis=1)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    return faces.reshape(-1, 3)[once][:, ::-1]


def _closed(faces) -> bool:
    """Whether oriented triangles ``faces`` (F, 3) close up: every directed edge once, and its
    reverse once."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    n = int(e.max()) + 1
    forward, backward = np.sort(e[:, 0] * n + e[:, 1]), np.sort(e[:, 1] * n + e[:, 0])
    return bool(np.array_equal(forward, backward) and np.all(forward[1:] != forward[:-1]))


def _fills(points, tets, cavity, faces, p, h) -> bool:
    """Whether the tets (face, ``p``) have the cavity's volume (to rounding)."""
    cone = signed_volumes(np.concatenate([points[faces], np.broadcast_to(p, (len(faces), 1, 3))], axis=1))
    hole = np.abs(signed_volumes(points[tets[cavity]])).sum()
    return abs(np.abs(cone).sum() - hole) <= 1e-9 * max(hole, h**3)


def _best_point(points, faces, start, scale, sign, iterations=60):
    """The point that maximises the least quality of the tets (face, point), by a pattern search
    (26 directions, the step halved when none improves, down to a thousandth) from the best of
    ``start``: ``(point, least quality)``, the quality negative where no tet set with the
    orientation ``sign`` was found."""
    corners = points[faces]  # (F, 3, 3)

    def score(p):  # p (K, 3) -> (K,)
        tet = np.concatenate([np.broadcast_to(corners, (len(p),) + corners.shape),
                              np.broadcast_to(p[:, None, None, :], (len(p), len(corners), 1, 3))], axis=2)
        return (sign * quality(tet)).min(axis=1)

    start = np.asarray(start, dtype=float)
    first = score(start)
    p, q = start[int(np.argmax(first))], float(first.max())
    step = scale
    for _ in range(iterations):
        cand = p + step * _STEPS
        s = score(cand)
        k = int(np.argmax(s))
        if s[k] > q:
            p, q = cand[k], float(s[k])
        else:
            step /= 2
            if step < 1e-3 * scale:
                break
    return p, q


def _cavities(points, tets, adj, t):
    """Candidate cavities around tet ``t``, smallest first: the tet, with the tets across its
    faces, the tets around each of its edges (longest first), two rings of face neighbours, the
    tets around each of its corners, and around all four."""
    yield np.array([t])
    across = adj.across_faces(tets, t)
    yield np.unique(np.concatenate([[t], across]))
    corners = tets[t]
    length = np.linalg.norm(points[corners[_EDGES[:, 0]]] - points[corners[_EDGES[:, 1]]], axis=1)
    for a, b in corners[_EDGES[np.argsort(-length, kind="stable")]]:
        yield adj.around_edge(a, b)
    ring = [across] + [adj.across_faces(tets, s) for s in across]
    yield np.unique(np.concatenate([[t]] + ring))
    for v in corners:  # a corner's star: for a free corner, the new point moves it
        yield adj.around_node(v)
    yield np.unique(np.concatenate([adj.around_node(v) for v in corners]))


def _key(tet):
    return tuple(sorted(int(v) for v in tet))


def improve(points, tets, floor, fixed=None, max_tries=200, rings=3):
    """Raise the tets below ``floor`` (Eq. 6) by inserting interior points (module docstring).

    ``points`` (N, 3) and ``tets`` (M, 4), all tets of one orientation. Returns ``(points,
    tets, inserted)``: the new points are appended after the given ones (which keep their
    rows); at most ``max_tries`` poor tets are tried. ``fixed`` (N,) bool: the nodes that must
    stay in the mesh (default all; the surface's at least); a node not fixed may be left unused,
    inside a cavity. The work is done on the tets within ``rings`` node rings of the poor ones
    (a cavity never reaches past them), then put back among the others."""
    points = np.asarray(points, dtype=float)
    tets = np.asarray(tets, dtype=np.int64)
    fixed = np.ones(len(points), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    if not len(tets):
        return points, tets, 0
    q = quality(points[tets])
    sign = 1.0 if np.median(q) > 0 else -1.0
    poor = sign * q < floor
    if not poor.any():
        return points, tets, 0
    near = np.zeros(len(points), dtype=bool)
    near[tets[poor]] = True
    for _ in range(rings):
        near[tets[near[tets].any(axis=1)]] = True
    local = near[tets].all(axis=1)
    points, sub, inserted = _improve_local(points, tets[local], sign * q[local], sign, floor, fixed, max_tries)
    return points, np.concatenate([tets[~local], sub]), inserted


def _improve_local(points, tets, q, sign, floor, fixed, max_tries):
    """:func:`improve` on the tets near the poor ones (``q``: their qualities, made positive)."""
    tried = set()
    inserted = 0
    adj = _Adjacency(tets)
    for _ in range(max_tries):
        poor = np.nonzero(q < floor)[0]
        poor = [t for t in poor[np.argsort(q[poor], kind="stable")] if _key(tets[t]) not in tried]
        if not poor:
            break
        t = poor[0]
        tried.add(_key(tets[t]))
        best = None
        for cavity in _cavities(points, tets, adj, t):
            faces = _boundary(tets, cavity)
            if not _closed(faces) or fixed[np.setdiff1d(np.unique(tets[cavity]), faces)].any():
                continue  # not a closed cavity, or a node that must stay would be lost
            h = np.linalg.norm(points[faces[:, 0]] - points[faces[:, 1]], axis=1).mean()
            start = [points[tets[t]].mean(axis=0), points[np.unique(faces)].mean(axis=0), *points[tets[t]]]
            p, got = _best_point(points, faces, start, 0.25 * h, sign)
            if got > q[cavity].min() and (best is None or got > best[2]) and _fills(points, tets, cavity, faces, p, h):
                best = (cavity, faces, got, p)
            if best is not None and best[2] >= floor:
                break
        if best is None:
            continue
        cavity, faces, _, p = best
        added = np.concatenate([faces, np.full((len(faces), 1), len(points))], axis=1)
        points = np.vstack([points, p[None]])
        fixed = np.append(fixed, False)
        keep = np.setdiff1d(np.arange(len(tets)), cavity)
        tets = np.concatenate([tets[keep], added])
        q = np.concatenate([q[keep], sign * quality(points[added])])
        adj = _Adjacency(tets)
        inserted += 1
    return points, tets, inserted
