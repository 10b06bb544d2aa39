"""The broad phase of the contact check and of the surface stage: which yarns may meet which yarns,
and which yarns may hold which points.

Both tests use the same boxes (:func:`chunk_boxes`): each yarn is covered by boxes of ``chunk``
consecutive spine segments, grown by the section's largest radius (times its largest scale) and a
margin, and tested in the periodic cell (the in-plane shifts by one period, and in a box periodic
in x3 the copies above and below). Only what the boxes let through goes on to the exact (narrow)
test, so the cost follows the contacts, not the number of yarns times the number of points.

* :func:`candidate_pairs`: yarn pairs whose boxes overlap (a neighbour list: a buffer allocated in
  Python, filled by a jitted update that reports overflow).
* :func:`point_candidates`: (point, yarn) pairs where a point lies in one of the yarn's boxes
  (NumPy: the points binned in an in-plane grid, each box testing the points of the cells it meets).

The inflate stage's own broad phase (:mod:`jaxweave.inflate.broadphase`) runs inside its jitted
stop rule, on boxes grown by the section's extent along each axis.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["chunk_boxes", "candidate_pairs", "point_candidates"]


def chunk_boxes(rve, chunk: int = 8, margin: float = 0.0) -> list:
    """Per yarn (global order), the boxes of its consecutive ``chunk`` spine segments grown by the
    section's largest radius times its largest scale and ``margin``: a list of (n_chunks, 2, 3)
    NumPy arrays (lower corner, upper corner)."""
    boxes = {}
    for g in rve.groups:
        pts = np.asarray(jax.lax.stop_gradient(g.yarns.spine.points))
        sec = g.yarns.section
        r = np.maximum(np.asarray(sec.a).max(axis=1), np.asarray(sec.b).max(axis=1))
        r = r * np.asarray(sec.scale).max(axis=(1, 2))
        for i, k in enumerate(g.index):
            p = pts[i]
            starts = np.arange(0, len(p) - 1, chunk)
            lo = np.stack([p[s : s + chunk + 1].min(axis=0) for s in starts]) - r[i] - margin
            hi = np.stack([p[s : s + chunk + 1].max(axis=0) for s in starts]) + r[i] + margin
            boxes[k] = np.stack([lo, hi], axis=1)
    return [boxes[k] for k in range(rve.n_yarns)]


def _in_plane_shifts(rve) -> np.ndarray:
    lengths = np.asarray(jax.lax.stop_gradient(rve.lengths))
    return np.array([[s1 * lengths[0], s2 * lengths[1], 0.0] for s1 in (-1, 0, 1) for s2 in (-1, 0, 1)])


def candidate_pairs(rve, margin: float = 0.0, chunk: int = 8, capacity: int | None = None) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, whose spine-chunk boxes overlap in the periodic cell
    (boxes of ``chunk`` spine segments grown by the section's largest radius and ``margin``).

    A neighbour list's allocate/update split: the boxes and a buffer of ``capacity`` pairs
    (default 8 per yarn) are allocated here; :func:`_pairs_update`, jitted, fills the buffer and
    reports the true count; on overflow the buffer grows to fit and the update runs again.
    Returns an int array (n_pairs, 2) in row-major order of (i, j)."""
    per_yarn = chunk_boxes(rve, chunk, margin)
    n = len(per_yarn)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    c = max(len(b) for b in per_yarn)
    boxes = np.empty((n, c, 2, 3))
    boxes[:, :, 0], boxes[:, :, 1] = np.inf, -np.inf  # padding boxes overlap nothing
    for k, b in enumerate(per_yarn):
        boxes[k, : len(b)] = b
    shifts = _in_plane_shifts(rve)
    cap = 8 * n if capacity is None else max(1, int(capacity))
    while True:
        idx, count = _pairs_update(jnp.asarray(boxes), jnp.asarray(shifts), cap)
        count = int(count)
        if count <= cap:
            flat = np.asarray(idx)[:count]
            return np.stack([flat // n, flat % n], axis=1).astype(np.int64)
        cap = count  # overflow: reallocate to fit, update again


@partial(jax.jit, static_argnums=2)
def _pairs_update(boxes, shifts, capacity: int):
    """Flat indices ``i * n + j`` (``i < j``) of the overlapping box sets, in a buffer of
    ``capacity`` (padded with -1), and their true count (> capacity means overflow)."""
    n = boxes.shape[0]

    def row(bi):  # bi (c, 2, 3) against every yarn's boxes under every periodic shift
        bj = boxes[None, :, :, :, :] + shifts[:, None, None, None, :]  # (9, n, c, 2, 3)
        lo_ok = bi[None, None, :, None, 0, :] <= bj[:, :, None, :, 1, :]
        hi_ok = bj[:, :, None, :, 0, :] <= bi[None, None, :, None, 1, :]
        return jnp.any(jnp.all(lo_ok & hi_ok, axis=-1), axis=(0, 2, 3))  # (n,)

    overlap = jax.lax.map(row, boxes)  # (n, n)
    mask = overlap & (jnp.arange(n)[None, :] > jnp.arange(n)[:, None])
    flat = mask.ravel()
    return jnp.nonzero(flat, size=capacity, fill_value=-1)[0], jnp.sum(flat)


class _PointGrid:
    """Points binned in square in-plane (x1, x2) cells, sorted by cell (row-major): the points of
    a row's run of cells are one slice of the sorted order."""

    def __init__(self, points, cell: float):
        self.lo = points[:, :2].min(axis=0)
        extent = points[:, :2].max(axis=0) - self.lo
        self.cell = max(float(cell), float(extent.max()) / 1024, 1e-12)  # at most 1024 x 1024 cells
        self.shape = (np.floor(extent / self.cell).astype(np.int64) + 1).tolist()
        ij = np.floor((points[:, :2] - self.lo) / self.cell).astype(np.int64)
        cid = ij[:, 0] * self.shape[1] + ij[:, 1]
        self.order = np.argsort(cid, kind="stable")
        self.start = np.searchsorted(cid[self.order], np.arange(self.shape[0] * self.shape[1] + 1))

    def near(self, box) -> np.ndarray:
        """Indices of the points in the cells that meet ``box``'s in-plane extent."""
        lo = np.floor((box[0, :2] - self.lo) / self.cell).astype(np.int64)
        hi = np.floor((box[1, :2] - self.lo) / self.cell).astype(np.int64)
        i0, j0 = max(lo[0], 0), max(lo[1], 0)
        i1, j1 = min(hi[0], self.shape[0] - 1), min(hi[1], self.shape[1] - 1)
        if i0 > i1 or j0 > j1:
            return np.zeros(0, dtype=np.int64)
        rows = [self.order[self.start[i * self.shape[1] + j0] : self.start[i * self.shape[1] + j1 + 1]]
                for i in range(i0, i1 + 1)]
        return np.concatenate(rows)


def point_candidates(rve, points, exclude=None, margin: float = 0.0, chunk: int = 8):
    """The (point, yarn) pairs where a point lies in one of the yarn's :func:`chunk_boxes` in the
    periodic cell: every pair for which the yarn may hold the point.

    Args:
        rve: the geometry (pass the offset one to find contacts on it).
        points: (n, 3).
        exclude: optional (n,) 0-based yarn index per point whose pair is left out (the point's
            own yarn), -1 for none.
        margin, chunk: as for :func:`chunk_boxes`.

    Returns ``(point, yarn, x3_shift)``: three int arrays of one length, sorted by point then
    yarn, each pair once per x3 image. ``x3_shift`` is 0, or in a box periodic in x3 where the
    point lies in the yarn's copy one period above or below, -1 or +1: the yarn itself may hold
    ``point + x3_shift * L3`` (one of the images :meth:`jaxweave.rve.RVE.radial_measures` tests)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    empty = (np.zeros(0, dtype=np.int64),) * 3
    if n == 0:
        return empty
    lengths = np.asarray(jax.lax.stop_gradient(rve.lengths))
    copies = (0, -1, 1) if rve.periodic_x3 else (0,)  # the yarn's copies, in periods along x3
    shifts = np.concatenate([_in_plane_shifts(rve) + np.array([0.0, 0.0, c * lengths[2]]) for c in copies])
    image_of = np.repeat([-c for c in copies], 9)  # a point in the copy c is the yarn's at p - c L3
    lo_all, hi_all = points.min(axis=0), points.max(axis=0)
    per_yarn = chunk_boxes(rve, chunk, margin)
    grid = _PointGrid(points, np.median(np.concatenate([b[:, 1, :2] - b[:, 0, :2] for b in per_yarn])))
    found_p, found_y, found_i = [], [], []
    for k, boxes in enumerate(per_yarn):
        b = boxes[None, :, :, :] + shifts[:, None, None, :]  # (n_shifts, n_chunks, 2, 3)
        img = np.broadcast_to(image_of[:, None], b.shape[:2]).reshape(-1)
        b = b.reshape(-1, 2, 3)
        meets = np.all((b[:, 0] <= hi_all) & (b[:, 1] >= lo_all), axis=1)
        for box, im in zip(b[meets], img[meets]):
            idx = grid.near(box)
            q = points[idx]
            hit = idx[np.all((q >= box[0]) & (q <= box[1]), axis=1)]
            if len(hit):
                found_p.append(hit)
                found_y.append(np.full(len(hit), k))
                found_i.append(np.full(len(hit), im))
    if not found_p:
        return empty
    p, y, im = (np.concatenate(x).astype(np.int64) for x in (found_p, found_y, found_i))
    if exclude is not None:
        keep = y != np.asarray(exclude, dtype=np.int64).ravel()[p]
        p, y, im = p[keep], y[keep], im[keep]
    n_y = rve.n_yarns
    key = np.unique((p * n_y + y) * 3 + (im + 1))
    return key // 3 // n_y, key // 3 % n_y, key % 3 - 1
