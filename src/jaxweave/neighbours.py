"""The broad phase of contact detection, inflate and the surface stage: which yarns may meet which
yarns, which stations may reach a neighbour, and which yarns may hold which points.

Every test uses the same boxes (:func:`spine_chunk_boxes`): each yarn is covered by boxes of
``chunk`` consecutive spine segments, grown by the section's extent along each world axis (with
the stretch's largest radii and the yarn's largest scale) and a margin, and tested in the periodic
cell. Only what the boxes let through goes on to the exact (narrow) test, so the cost follows the
contacts, not the number of yarns times the number of points.

* :func:`candidate_pairs`: yarn pairs whose boxes overlap (in the in-plane periodic images), a
  neighbour list: a buffer allocated in Python, filled by a jitted update that reports overflow.
* :func:`point_candidates`: (point, yarn) pairs where a point lies in one of the yarn's boxes
  (NumPy: the points binned in an in-plane grid, each box testing the points of the cells it meets;
  in a box periodic in x3 also the copies above and below).
* The stop rule of inflate (:mod:`jaxweave.inflate.broadphase`) tests a source station's section
  box against the same boxes of its neighbour, inside its jitted kernel.

The narrow phase after :func:`point_candidates`, :func:`measure_candidates`, measures each
(point, yarn) pair (Eq. 5's radial measure or the section-plane signed distance) in blocks of one
yarn's points: the contact check's samples and the surface stage's contact test both go through it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import projection as _proj
from ._numerics import rows_all
from ._programs import cached_jit

__all__ = ["section_extent", "spine_chunk_boxes", "BOX_GROWTH", "chunk_boxes", "candidate_pairs", "point_candidates",
           "MEASURES", "measure_candidates"]


def section_extent(e1, e3, a, b):
    """Half the extent along each world axis of the ellipse ``(a e1, b e3)``:
    ``sqrt((a e1_c)^2 + (b e3_c)^2)``, broadcasting ``a``, ``b`` (...) against the axes (..., 3)."""
    return jnp.sqrt((a[..., None] * e1) ** 2 + (b[..., None] * e3) ** 2)


#: How much the boxes grow past the sections' extent at the knots: the frames turn, and the spine
#: bulges past its knots' hull, between two knots (tests/test_inflate.py: boxes grown by 0.97 or
#: 1.00 instead miss surface points of spline binders and offset paths).
BOX_GROWTH = 1.05


def spine_chunk_boxes(yarn, offset=0.0, chunk: int = 8):
    """The broad phase's boxes of one yarn: each holds ``chunk`` consecutive spine segments and
    their sections, grown by the section's extent along each world axis at the knots
    (``sqrt((a e1_c)^2 + (b e3_c)^2)``, with the largest radii of the chunk's stretch and the
    largest scale of the yarn's scale field) times :data:`BOX_GROWTH`, plus ``offset``.
    JAX (jittable, differentiable); ``(n_chunks, 2, 3)``: lower and upper corners."""
    spine, sec = yarn.spine, yarn.section
    pts, knots = spine.points, spine.knots
    n_seg = pts.shape[0] - 1
    n_chunks = -(-n_seg // chunk)
    idx = jnp.minimum(jnp.arange(n_chunks)[:, None] * chunk + jnp.arange(chunk + 1)[None, :], n_seg)
    a, b = jax.vmap(sec.radii)(knots)  # (K + 1,) each
    # Radii are linear between their stations: a chunk's largest is at a knot or a station within.
    within = (sec.stations[None, :] >= knots[idx[:, :1]]) & (sec.stations[None, :] <= knots[idx[:, -1:]])
    a_max = jnp.maximum(a[idx].max(axis=1), jnp.max(jnp.where(within, sec.a, 0.0), axis=1))
    b_max = jnp.maximum(b[idx].max(axis=1), jnp.max(jnp.where(within, sec.b, 0.0), axis=1))
    e1, _, e3 = jax.vmap(spine.frame)(knots)
    ext = section_extent(e1[idx], e3[idx], a_max[:, None], b_max[:, None])  # (n_chunks, chunk + 1, 3)
    grow = jnp.max(ext, axis=1) * (BOX_GROWTH * jnp.max(sec.scale)) + offset
    p = pts[idx]
    return jnp.stack([p.min(axis=1) - grow, p.max(axis=1) + grow], axis=1)


@cached_jit(static_argnums=2)
def _group_boxes(yarns, margin, chunk: int):
    return jax.vmap(lambda y: spine_chunk_boxes(y, margin, chunk))(yarns)


def chunk_boxes(rve, chunk: int = 8, margin: float = 0.0) -> list:
    """Per yarn (global order), its :func:`spine_chunk_boxes` (``chunk`` spine segments each)
    grown by ``margin`` besides: a list of (n_chunks, 2, 3) NumPy arrays (lower corner, upper
    corner)."""
    boxes = {}
    grow = jax.device_put(np.asarray(margin, dtype=float))
    for g in rve.groups:
        per_yarn = np.asarray(_group_boxes(jax.lax.stop_gradient(g.yarns), grow, chunk))
        for i, k in enumerate(g.index):
            boxes[k] = per_yarn[i]
    return [boxes[k] for k in range(rve.n_yarns)]


def _in_plane_shifts(rve) -> np.ndarray:
    lengths = rve.box_lengths()
    return np.array([[s1 * lengths[0], s2 * lengths[1], 0.0] for s1 in (-1, 0, 1) for s2 in (-1, 0, 1)])


def candidate_pairs(rve, margin: float = 0.0, chunk: int = 8, capacity: int | None = None) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, whose spine-chunk boxes (:func:`chunk_boxes`) overlap in the
    periodic cell.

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
        idx, count = _pairs_update(jax.device_put(boxes), jax.device_put(shifts), cap)
        count = int(count)
        if count <= cap:
            flat = np.asarray(idx)[:count]
            return np.stack([flat // n, flat % n], axis=1).astype(np.int64)
        cap = count  # overflow: reallocate to fit, update again


@cached_jit(static_argnums=2)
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
        self.points = points[self.order]  # in cell order: a run of cells is a slice

    def near(self, box) -> tuple[np.ndarray, np.ndarray]:
        """Indices and coordinates of the points in the cells that meet ``box``'s in-plane extent."""
        lo = np.floor((box[0, :2] - self.lo) / self.cell).astype(np.int64)
        hi = np.floor((box[1, :2] - self.lo) / self.cell).astype(np.int64)
        i0, j0 = max(lo[0], 0), max(lo[1], 0)
        i1, j1 = min(hi[0], self.shape[0] - 1), min(hi[1], self.shape[1] - 1)
        if i0 > i1 or j0 > j1:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        runs = [slice(self.start[i * self.shape[1] + j0], self.start[i * self.shape[1] + j1 + 1])
                for i in range(i0, i1 + 1)]
        return np.concatenate([self.order[r] for r in runs]), np.concatenate([self.points[r] for r in runs])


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
    lengths = rve.box_lengths()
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
        meets = rows_all((b[:, 0] <= hi_all) & (b[:, 1] >= lo_all))
        for box, im in zip(b[meets], img[meets]):
            idx, q = grid.near(box)
            hit = idx[rows_all((q >= box[0]) & (q <= box[1]))]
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


#: Points per block of :func:`measure_candidates` and blocks per call: one compiled shape per
#: group and measure. A block's points are measured against one yarn, gathered once per block
#: (gathered once per point, the yarn's arrays are copied for every lane and the measure runs
#: twice as slow). Blocks of 16 in calls of 64 measure a point as fast as blocks of 256 do
#: (layer-to-layer-32's weft, 16,384 points: 20.5 against 19.4 us a point, radial; in calls of
#: 1,024 blocks of 16 it was 28.6 us), pad a yarn's few points far less, and a small call costs
#: 1,024 evaluations, about 20 ms: the two block sizes and two call sizes this replaced were
#: four compiled programs of 2-5 s each per group and measure, in every process (a cold ``show
#: layer-to-layer-32`` compiles 32 functions, not 34: benchmarks/results/bench_cold.txt).
_BLOCK = 16
_BLOCKS_PER_CALL = 64

#: The narrow-phase measures: Eq. 5's radial measure (<= 1 inside or on the surface) and the
#: section-plane signed distance (negative inside).
MEASURES = {"radial": _proj.radial_measure, "signed": _proj.signed_distance}


@cached_jit(static_argnums=(2, 6))
def _block_measures(yarns, refs, axis: int, period, rows, points, kind: str):
    """The measure ``kind`` of the points of each block (``points`` (n_blocks, B, 3)) against the
    block's yarn ``rows`` of a group (nearest transverse image)."""
    measure = MEASURES[kind]

    def block(i, pts):
        yarn = jax.tree.map(lambda x: x[i], yarns)
        return jax.vmap(lambda p: measure(yarn, _proj.wrap_transverse(p, refs[i], axis, period)))(pts)

    return jax.vmap(block)(rows, points)


def _measure_group(g, period, yarn, points, kind):
    """The measures of ``points`` (n, 3) against the yarns ``yarn`` ((n,), local indices in group
    ``g``): each yarn's points cut into blocks of :data:`_BLOCK`, the blocks in calls of
    :data:`_BLOCKS_PER_CALL` (padding repeats a real point)."""
    order = np.argsort(yarn, kind="stable")
    y = yarn[order]
    first = np.r_[True, y[1:] != y[:-1]]  # the first pair of each yarn's run
    run_start = np.maximum.accumulate(np.where(first, np.arange(len(y)), 0))
    pos = np.arange(len(y)) - run_start
    new_block = pos % _BLOCK == 0
    block = np.cumsum(new_block) - 1
    slot = pos % _BLOCK
    block_yarn = y[new_block]
    refs = g.transverse_reference()
    out = np.empty(len(y))
    m = _BLOCKS_PER_CALL
    for b0 in range(0, len(block_yarn), m):
        nb = min(m, len(block_yarn) - b0)
        sel = np.arange(*np.searchsorted(block, (b0, b0 + nb)))  # the blocks are in order
        pts = np.broadcast_to(points[order[sel[0]]], (m, _BLOCK, 3)).copy()
        pts[block[sel] - b0, slot[sel]] = points[order[sel]]
        rows = np.zeros(m, dtype=np.int64)
        rows[:nb] = block_yarn[b0 : b0 + nb]
        val = _block_measures(g.yarns, refs, g.transverse_axis, period, jax.device_put(rows), jax.device_put(pts), kind)
        out[order[sel]] = np.asarray(val)[block[sel] - b0, slot[sel]]
    return out


def measure_candidates(rve, points, yarn, kind: str = "radial") -> np.ndarray:
    """The narrow phase after :func:`point_candidates`: the measure ``kind`` (a key of
    :data:`MEASURES`) of each point against its yarn, the nearest transverse image.

    Args:
        rve: the geometry.
        points: (n, 3), already moved by the pairs' ``x3_shift`` periods.
        yarn: (n,) 0-based global yarn index per point.

    Per group, in blocks of one yarn's points (few compiled shapes, bounded memory). NumPy (n,)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    yarn = np.asarray(yarn, dtype=np.int64).ravel()
    out = np.full(len(points), np.inf)
    group_of, local = rve.yarn_slots()
    for gi, g in enumerate(rve.groups):
        sel = np.flatnonzero(group_of[yarn] == gi)
        if len(sel):
            period = jax.device_put(rve.box_lengths()[g.transverse_axis])
            out[sel] = _measure_group(g, period, local[yarn[sel]], points[sel], kind)
    return out
