"""The meshers' post-processing. fTetWild's: boundary vertices snapped onto the box planes, flat boundary
tets dropped and the boundary layer repaired, and the yarn/resin interface vertices fitted onto
the exact yarn surfaces (and out to each yarn's geometric volume), no move taking a tet below
quality 0.2. The gmsh route's: the volume fit alone (:func:`conserve_volume` with its box-plane
nodes kept), its surface nodes being on the exact surfaces already.
"""

from __future__ import annotations

import numpy as np

from .tetmesh import FACES, MeshError, boundary_faces, plane_of_faces, tet_quality, tet_volumes, triple_keys

__all__ = [
    "snap_to_box",
    "drop_flat_on_box",
    "collapse_on_box_edges",
    "REPAIR_QUALITY",
    "improve_boundary",
    "signed_quality",
    "interface_vertices",
    "safe_move",
    "fit_interfaces",
    "conserve_volume",
    "geometric_volumes",
    "volume_error",
]


def snap_to_box(points, tets, lo, hi, tol):
    """Move the boundary vertices exactly onto the box planes their faces lie on."""
    bnd = boundary_faces(tets)
    axis, side, dist = plane_of_faces(points, bnd, lo, hi)
    if np.any(dist > tol):
        raise MeshError(
            f"tetwild: {int(np.sum(dist > tol))} boundary faces lie farther than {tol:.3g} from the box planes "
            f"(max {dist.max():.3g})"
        )
    snapped = points.copy()
    planes = np.where(side == 1, hi[axis], lo[axis])
    for c in range(3):
        snapped[bnd[:, c], axis] = planes
    moved = float(np.abs(snapped - points).max()) if len(bnd) else 0.0
    return snapped, moved


def drop_flat_on_box(points, tets, lo, hi):
    """Drop the tets that snapping flattened into a box plane (all four vertices on it): slivers
    along the boundary whose removal leaves their inner faces, on the plane, as boundary."""
    vol = tet_volumes(points, tets)
    p = points[tets]
    flat_on = np.zeros(len(tets), dtype=bool)
    for a in range(3):
        flat_on |= np.all(p[:, :, a] == lo[a], axis=1) | np.all(p[:, :, a] == hi[a], axis=1)
    drop = flat_on & (vol <= 0)
    return tets[~drop], int(drop.sum())


def _edge_triple(points, tet, on):
    """For a flat tet: ``(middle, ends)`` where three of its vertices lie on one box edge (each on
    the same two box planes, so collinear), the middle one by the coordinate along the edge;
    ``None`` otherwise."""
    for along in range(3):
        a1, a2 = [a for a in range(3) if a != along]
        on_edge = [v for v in tet if on[v, a1] and on[v, a2]]
        for v0 in on_edge:
            same = [v for v in on_edge if points[v, a1] == points[v0, a1] and points[v, a2] == points[v0, a2]]
            if len(same) >= 3:
                same = sorted(same, key=lambda v: points[v, along])
                return same[1], (same[0], same[-1])
    return None


def collapse_on_box_edges(points, tets, lo, hi):
    """Remove the tets that snapping flattened onto a box edge: three of their vertices on one
    edge (on the same two box planes), collinear whatever :func:`improve_boundary` does, since it
    moves a vertex on an edge along it. The middle vertex of the three is merged into the nearer
    of the other two (the farther where that inverts a tet), which removes the flat tet and the
    others that held both. Returns ``(tets, merged vertex count)``; the merged vertices stay in
    ``points``, unused. A flat tet that neither merge removes cleanly is left to
    :func:`improve_boundary` (which raises if it stays inverted)."""
    on = (points == lo) | (points == hi)
    merged, tried = 0, set()
    while True:
        vol = tet_volumes(points, tets)
        for b in np.where(vol <= 0)[0]:
            triple = _edge_triple(points, tets[b], on)
            if triple is None or triple[0] in tried:
                continue
            tried.add(triple[0])
            new = _merge_middle(points, tets, *triple)
            if new is not None:
                tets, merged = new, merged + 1
                break  # the tets changed: look again
        else:
            return tets, merged


def _merge_middle(points, tets, m, ends):
    """The tets with vertex ``m`` merged into the nearer of ``ends`` (the farther where the
    nearer inverts a tet or makes two tets the same), the emptied tets dropped; ``None`` where
    neither merge is clean."""
    for e in sorted(ends, key=lambda e: np.linalg.norm(points[e] - points[m])):
        new = np.where(tets == m, e, tets)
        rows = np.sort(new, axis=1)
        keep = np.all(rows[:, 1:] != rows[:, :-1], axis=1)  # four distinct vertices
        around = np.any(tets == m, axis=1) & keep
        distinct = len(np.unique(rows[keep], axis=0)) == int(keep.sum())
        if distinct and np.all(tet_volumes(points, new[around]) > 0):
            return new[keep]
    return None


#: The Eq. 6 quality :func:`improve_boundary` raises the poor tets towards on the fTetWild route: the
#: bar is 0.2, but raising only the tets below it left the orthogonal preset's worst at 0.2006 (its
#: neighbours, just above 0.2, left no room); raising all below 0.3 gives the worst ones room.
REPAIR_QUALITY = 0.3


def improve_boundary(points, tets, lo, hi, max_move: float, threshold: float = 0.2, rounds: int = 10):
    """Repair what snapping did to the boundary layer (and any other tet fTetWild left poor): tets
    that are inverted or below ``threshold`` in Eq. 6 quality get their vertices moved, each move at
    most ``max_move`` (so interfaces stay within the mesher's envelope) and accepted only when the
    worst tet around the vertex gets better. The moves tried: towards the centroid of the
    neighbours, away from the nearest other vertex of each poor tet (which lengthens the short
    edge that snapping makes where two vertices near a box edge land on it) and away from the
    opposite face (which lifts a flat tet). A vertex on one box plane moves within it, one on a
    box edge along it; a box corner stays. Returns (points, moved vertex count); raises
    :class:`MeshError` when an inverted tet is left."""
    flat = tets.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(len(points) + 1))
    ring_of = lambda v: order[starts[v] : starts[v + 1]] // 4  # noqa: E731
    free = ~((points == lo) | (points == hi))  # (N, 3): the axes a vertex may move along (exact after snapping)
    moved = set()
    for _ in range(rounds):
        q = signed_quality(points, tets)
        bad = np.where(q < threshold)[0]
        candidates = [v for v in np.unique(tets[bad]) if free[v].any()]
        changed = False
        for v in candidates:
            ring = ring_of(v)
            start = points[v].copy()
            best, best_q = None, signed_quality(points, tets[ring]).min()
            for step in _repair_steps(points, tets, ring[q[ring] < threshold], v, ring):
                step = np.where(free[v], step, 0.0)
                norm = np.linalg.norm(step)
                if norm == 0:
                    continue
                step *= min(1.0, max_move / norm)
                for scale in (1.0, 0.5, 0.25, 0.125):
                    points[v] = start + scale * step
                    after = signed_quality(points, tets[ring]).min()
                    if after > best_q:
                        best, best_q = points[v].copy(), after
            points[v] = start if best is None else best
            if best is not None:
                moved.add(int(v))
                changed = True
        if not changed:
            break
    n_bad = int(np.sum(tet_volumes(points, tets) <= 0))
    if n_bad:
        raise MeshError(
            f"snap: moving the boundary vertices onto the box planes inverted {n_bad} tets that could not be repaired"
        )
    return points, len(moved)


def _repair_steps(points, tets, poor, v, ring):
    """The moves :func:`improve_boundary` tries for vertex ``v`` (unscaled directions): towards the
    centroid of its ``ring`` of tets, and for each ``poor`` tet around it away from the nearest
    other vertex of that tet and along the normal of the opposite face, away from it."""
    steps = [points[tets[ring]].reshape(-1, 3).mean(axis=0) - points[v]]
    for tet in tets[poor]:
        others = points[tet[tet != v]]
        away = points[v] - others
        steps.append(away[np.argmin(np.linalg.norm(away, axis=1))])
        normal = np.cross(others[1] - others[0], others[2] - others[0])
        steps.append(normal * np.sign(np.dot(normal, points[v] - others[0])))
    return steps


def signed_quality(points, tets):
    """Eq. 6 quality with the sign of the volume (negative: an inverted tet)."""
    return tet_quality(points, tets) * np.sign(tet_volumes(points, tets))


def interface_vertices(points, tets, region, lo, hi):
    """The vertices free to move onto a yarn surface: those whose tets are the resin and one yarn
    k only, and that lie on at most one box plane. Returns (vertices, k (1-based), on_plane (N, 3))."""
    flat = tets.ravel()
    pairs = np.unique(np.stack([flat, np.repeat(region, 4)], axis=1), axis=0)  # distinct (vertex, region)
    n_regions = np.bincount(pairs[:, 0], minlength=len(points))
    with_resin = np.zeros(len(points), dtype=bool)
    with_resin[pairs[pairs[:, 1] == 0, 0]] = True
    yarn_of = np.zeros(len(points), dtype=np.int64)
    yarn_pairs = pairs[pairs[:, 1] > 0]
    yarn_of[yarn_pairs[:, 0]] = yarn_pairs[:, 1]
    on_plane = (points == lo) | (points == hi)
    cand = np.flatnonzero((n_regions == 2) & with_resin & (on_plane.sum(axis=1) <= 1))
    return cand, yarn_of[cand], on_plane


def safe_move(points, tets, verts, step, threshold: float, rounds: int):
    """``points[verts] += scale * step`` with the largest ``scale`` in {1, 1/2, ..., 2^-rounds, 0}
    per vertex that keeps every tet at or above ``min(threshold, its quality before)`` in Eq. 6
    (so nothing inverts). Moves are tried together; the vertices of a tet that falls below get
    their move halved, then dropped, until none does (each round rates again only the tets of the
    vertices whose move changed). Returns (points, scale)."""
    ring = tets[np.isin(tets, verts).any(axis=1)]
    floor = np.minimum(threshold, signed_quality(points, ring))
    slot = np.full(len(points), -1)
    slot[verts] = np.arange(len(verts))
    scale = np.ones(len(verts))
    moved = points.copy()
    moved[verts] += step
    bad = signed_quality(moved, ring) < floor
    it = 0
    while bad.any():  # ends: after `rounds` halvings a hit move is dropped, so the moved set shrinks
        hit = slot[ring[bad].ravel()]
        hit = np.unique(hit[hit >= 0])
        scale[hit] = 0.0 if it >= rounds else 0.5 * scale[hit]
        moved[verts[hit]] = points[verts[hit]] + scale[hit, None] * step[hit]
        changed = np.zeros(len(points), dtype=bool)
        changed[verts[hit]] = True
        again = np.flatnonzero(changed[ring].any(axis=1))
        bad[again] = signed_quality(moved, ring[again]) < floor[again]
        it += 1
    return moved, scale


def fit_interfaces(rve, points, tets, region, lo, hi, max_move: float, threshold: float = 0.2, rounds: int = 6):
    """Move the yarn/resin interface vertices onto the exact yarn surfaces.

    fTetWild keeps the interfaces within its envelope of the input tubes, and the tubes are
    polygons inscribed in the sections: both cut the convex sections, so the meshed yarns come out
    smaller than the geometry. Each vertex of :func:`interface_vertices` goes to the nearest
    point of its yarn's section contour in its section plane (within its box plane if it lies
    on one) through :func:`safe_move`; moves longer than ``max_move`` are not made.
    Returns (points, info)."""
    from ..sample import surface_feet

    cand, yarn, on_plane = interface_vertices(points, tets, region, lo, hi)
    info = {"interface_vertices": int(len(cand)), "fitted_vertices": 0, "max_fit_move": 0.0}
    if len(cand) == 0:
        return points, info
    target, _ = surface_feet(rve, points[cand], yarn - 1)
    step = target - points[cand]
    step[on_plane[cand]] = 0.0
    length = np.linalg.norm(step, axis=1)
    keep = np.isfinite(length) & (length > 0) & (length <= max_move)
    moved, scale = safe_move(points, tets, cand[keep], step[keep], threshold, rounds)
    info["fitted_vertices"] = int(np.sum(scale > 0))
    info["max_fit_move"] = float((scale * length[keep]).max(initial=0.0))
    return moved, info


def _yarn_resin_faces(tets, region):
    """The yarn/resin faces: ``(faces (F, 3), yarn side (F,))``, each face's vertices in the
    order of its yarn tet's ``FACES`` row (so that its normal points out of the yarn)."""
    f = tets[:, FACES].reshape(-1, 3)
    side = np.repeat(region, 4)
    key = triple_keys(np.sort(f, axis=1))
    order = np.argsort(key, kind="stable")
    sk = key[order]
    pair = np.flatnonzero(sk[1:] == sk[:-1])  # an interior face: two rows with one key
    first, second = order[pair], order[pair + 1]
    yarn_first = (side[first] > 0) & (side[second] == 0)
    yarn_second = (side[second] > 0) & (side[first] == 0)
    rows = np.concatenate([first[yarn_first], second[yarn_second]])
    return f[rows], side[rows]


def _interface_normals(points, faces):
    """Per vertex, one third of the area-weighted outward normals of its yarn/resin ``faces``
    (:func:`_yarn_resin_faces`; the derivative of its yarn's volume with respect to the vertex
    position), shape (N, 3)."""
    tri = points[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) / 6.0  # (area x unit normal) / 3
    at = faces.T.ravel()  # corner 0 of every face, then corner 1, then 2: np.add.at's order of sums
    return np.stack([np.bincount(at, weights=np.tile(n[:, d], 3), minlength=len(points)) for d in range(3)], axis=1)


def conserve_volume(points, tets, region, lo, hi, target, threshold: float = 0.2, rounds: int = 6, passes: int = 3,
                    keep_planes: bool = False):
    """Offset each yarn's interface vertices along their normals by one distance per yarn, so that
    its meshed volume equals ``target[k]`` (its geometric volume in the box; index 0 unused). A
    vertex on a box plane moves within it, or (``keep_planes``) not at all, which keeps the
    nodes of opposite faces matched.

    The vertices fitted onto the exact surface bound a polyhedron inscribed in the convex yarn:
    it misses the segments between the chords (sag ~ h^2 / 8R per edge h). This moves them out
    by about a third of the sag, to the placement whose enclosed volume is the yarn's, as a
    volume-conserving discretisation does. The volume derivative is exact (a vertex's area
    normal), so a few Newton passes through :func:`safe_move` reach it. Returns (points, info);
    ``info["volume_offset_max"]`` is the largest per-yarn offset asked (moves that
    :func:`safe_move` cut back are covered by the next pass), ``info["interface_vertices"]`` how
    many vertices were free to move."""
    n_reg = len(target)
    cand, yarn, on_plane = interface_vertices(points, tets, region, lo, hi)
    offset = np.zeros(n_reg)
    faces, _ = _yarn_resin_faces(tets, region)
    for _ in range(passes):
        deficit = np.asarray(target) - np.bincount(region, weights=tet_volumes(points, tets), minlength=n_reg)
        normal = _interface_normals(points, faces)[cand]
        length = np.linalg.norm(normal, axis=1)
        direction = normal / np.where(length > 0, length, 1.0)[:, None]
        direction[on_plane[cand]] = 0.0
        if keep_planes:
            direction[on_plane[cand].any(axis=1)] = 0.0
        rate = np.bincount(yarn, weights=np.einsum("ij,ij->i", normal, direction), minlength=n_reg)
        step_k = np.where(rate > 0, deficit / np.where(rate > 0, rate, 1.0), 0.0)
        step_k[0] = 0.0
        points, scale = safe_move(points, tets, cand, step_k[yarn][:, None] * direction, threshold, rounds)
        offset += step_k
    return points, {"volume_offset_max": float(np.abs(offset[1:]).max(initial=0.0)),
                    "interface_vertices": int(len(cand))}


def geometric_volumes(rve, lo, hi) -> np.ndarray:
    """Each yarn's geometric volume in the box ``[lo, hi]``, index k for yarn k (0: unused)."""
    import jax.numpy as jnp

    from ...properties import yarn_volumes
    from ...rve import RVE

    box = RVE(jnp.asarray(lo), jnp.asarray(hi), rve.groups, trimmed=rve.trimmed, periodic_x3=rve.periodic_x3)
    return np.concatenate([[0.0], np.asarray(yarn_volumes(box))])


def volume_error(points, tets, region, target) -> float:
    """(meshed - geometric) / geometric yarn volume, all yarns together."""
    meshed = np.bincount(region, weights=tet_volumes(points, tets), minlength=len(target))[1:]
    return float(meshed.sum() / np.sum(target[1:]) - 1.0)
