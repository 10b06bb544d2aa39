"""The labelled tetrahedral mesh: its type, metrics (volumes, the quality of Eq. 6), checks, and the
region labels of points (0 resin, k yarn k).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ALPHA",
    "FACES",
    "EDGES",
    "MeshError",
    "MeshLimitError",
    "TetMesh",
    "tet_volumes",
    "tet_quality",
    "quality_summary",
    "boundary_faces",
    "plane_of_faces",
    "check_mesh",
    "box_triangles",
    "label_points",
    "row_index",
    "triple_keys",
]

#: Eq. 6: q = ALPHA * r_in / h_max is 1 for the regular tetrahedron.
ALPHA = 2.0 * np.sqrt(6.0)


# The faces of tet (0, 1, 2, 3), each oriented outwards for a positive tet.
FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


class MeshError(RuntimeError):
    """The volume mesher failed, ran past its time limit, or produced an invalid mesh."""


class MeshLimitError(MeshError):
    """The volume mesher was stopped at its time or memory limit (a :class:`MeshError`): the
    input may be fine, the budget was not; the default route does not fall back on it."""


@dataclass(frozen=True)
class TetMesh:
    """A labelled tetrahedral mesh of the box ``[lo, hi]``.

    Attributes:
        points: (N, 3) float64 node coordinates.
        tets: (M, 4) int64, positively oriented.
        region: (M,) int32: 0 resin, k for yarn k (1-based).
        lo, hi: (3,) the box.
        family: (M,) int32: 0 resin, 1 warp, 2 weft, 3 binder.
        frame: (M, 3, 3) per tet the fibre direction (row 0) and the section's two transverse
            axes (rows 1, 2); zero in the resin.
        material: (M,) int32 orientation bin (2.5), 1..m in yarns, 0 in the resin.
    """

    points: np.ndarray
    tets: np.ndarray
    region: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    family: np.ndarray | None = None
    frame: np.ndarray | None = None
    material: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got {self.points.shape}")
        if self.tets.ndim != 2 or self.tets.shape[1] != 4:
            raise ValueError(f"tets: expected shape (M, 4), got {self.tets.shape}")
        if self.region.shape != (len(self.tets),):
            raise ValueError(f"region: expected shape ({len(self.tets)},), got {self.region.shape}")

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_tets(self) -> int:
        return len(self.tets)

    @property
    def fibre_direction(self) -> np.ndarray:
        if self.frame is None:
            raise ValueError("fibre_direction: this mesh has no fibre frames (see jaxweave.mesh.material)")
        return self.frame[:, 0]

    def volumes(self) -> np.ndarray:
        return tet_volumes(self.points, self.tets)

    def quality(self) -> np.ndarray:
        return tet_quality(self.points, self.tets)

    def centroids(self) -> np.ndarray:
        return self.points[self.tets].mean(axis=1)

    def region_volumes(self, n_regions: int | None = None) -> np.ndarray:
        """Volume per region (index 0 resin, k yarn k)."""
        n = int(self.region.max()) + 1 if n_regions is None else n_regions
        return np.bincount(self.region, weights=self.volumes(), minlength=n)


def tet_volumes(points, tets) -> np.ndarray:
    """Signed volumes, positive for a tet whose vertex 3 lies on the side of (0, 1, 2)'s normal."""
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def tet_quality(points, tets) -> np.ndarray:
    """Eq. 6: ``q = ALPHA * r_in / h_max`` (1 for a regular tet, 0 for a flat one)."""
    p = points[tets]
    f = p[:, FACES]  # (M, 4, 3, 3)
    areas = 0.5 * np.linalg.norm(np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0]), axis=-1).sum(axis=1)
    r_in = 3.0 * np.abs(tet_volumes(points, tets)) / areas
    h_max = np.linalg.norm(p[:, EDGES[:, 0]] - p[:, EDGES[:, 1]], axis=-1).max(axis=1)
    return ALPHA * r_in / h_max


def quality_summary(q: np.ndarray, bins: int = 10, mesh: TetMesh | None = None, worst: int = 5) -> dict:
    """Minimum, 1st percentile, median, the count below 0.2 (the goal of issue 5) and a histogram
    over [0, 1] of the Eq. 6 quality. With ``mesh`` (whose tets ``q`` rates), ``"worst"`` names
    the places of its ``worst`` poorest tets below 0.2: quality, region (0 resin, k yarn k) and
    centroid, poorest first."""
    counts, edges = np.histogram(q, bins=bins, range=(0.0, 1.0))
    out = {
        "min": float(q.min()),
        "below_0.2": int(np.sum(q < 0.2)),
        "p01": float(np.percentile(q, 1)),
        "median": float(np.median(q)),
        "histogram": {"edges": [round(float(e), 6) for e in edges], "counts": [int(c) for c in counts]},
    }
    if mesh is not None:
        poor = np.nonzero(q < 0.2)[0]
        poor = poor[np.argsort(q[poor], kind="stable")][:worst]
        centres = mesh.points[mesh.tets[poor]].mean(axis=1)
        out["worst"] = [{"q": float(q[i]), "region": int(mesh.region[i]), "centre": [float(x) for x in c]}
                        for i, c in zip(poor, centres)]
    return out


def triple_keys(rows) -> np.ndarray:
    """One int64 per row of ``rows`` (node triples, (n, 3), non-negative), equal exactly where the
    rows are equal: the three packed into 63 bits where every node is below 2**21, else the rows'
    ranks by ``np.unique(axis=0)``; so keys compare within one call only (concatenate the rows
    to compare). Counting faces by these is 10-25 times faster than by
    ``np.unique(rows, axis=0)`` (the faces of layer-to-layer-32's 2.3M tets: 2.0 s against 27 s)."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    n = int(rows.max()) + 1
    if n <= 2**21:
        return (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
    return np.unique(rows, axis=0, return_inverse=True)[1].ravel().astype(np.int64)


def _faces(tets):
    """All tet faces (4 per tet, outward) and how many tets hold each."""
    f = tets[:, FACES].reshape(-1, 3)
    _, inverse, counts = np.unique(triple_keys(np.sort(f, axis=1)), return_inverse=True, return_counts=True)
    return f, counts[inverse.ravel()]


def boundary_faces(tets) -> np.ndarray:
    """The faces that belong to one tet only, oriented outwards, shape (F, 3)."""
    f, count = _faces(tets)
    return f[count == 1]


def plane_of_faces(points, faces, lo, hi):
    """For each face the box plane (axis, side) closest to all three vertices, and that distance."""
    p = points[faces]  # (F, 3, 3)
    d = np.stack([np.abs(p - lo).max(axis=1), np.abs(p - hi).max(axis=1)], axis=-1)  # (F, 3 axes, 2 sides)
    flat = d.reshape(len(faces), 6)
    best = flat.argmin(axis=1)
    return best // 2, best % 2, flat[np.arange(len(faces)), best]


def check_mesh(mesh: TetMesh, rtol: float = 1e-9) -> dict:
    """Validity of a box mesh: raises :class:`MeshError` naming the first failed check.

    Checks: every tet positive; every face in one or two tets (two inside, one on the box);
    every boundary face exactly on a box plane; tet volumes summing to the box volume to
    ``rtol``. Returns the figures."""
    vol = mesh.volumes()
    if not np.all(vol > 0):
        raise MeshError(f"mesh: {int(np.sum(vol <= 0))} tets are inverted or flat")
    f, count = _faces(mesh.tets)
    if np.any(count > 2):
        raise MeshError(f"mesh: {int(np.sum(count > 2) // 3)} faces are shared by more than two tets")
    bnd = f[count == 1]
    _, _, dist = plane_of_faces(mesh.points, bnd, mesh.lo, mesh.hi)
    if np.any(dist > 0):
        raise MeshError(f"mesh: {int(np.sum(dist > 0))} boundary faces are off the box planes (max {dist.max():.3g})")
    box = float(np.prod(mesh.hi - mesh.lo))
    err = abs(float(vol.sum()) - box) / box
    if err > rtol:
        raise MeshError(f"mesh: tet volumes sum to {vol.sum():.12g}, box volume {box:.12g} (relative {err:.2e})")
    return {"n_boundary_faces": int(len(bnd)), "volume_error": err}


# -- the input soup -----------------------------------------------------------------------------
def box_triangles(lo, hi):
    """The box ``[lo, hi]``'s six faces as 12 outward-facing triangles: (corners (8, 3), triangles (12, 3))."""
    corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    tri = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return corners, np.array(tri)


@functools.cache
def _region_fn():
    """The jitted inside test, made once (jax imported lazily: this module is NumPy). It labels
    every tet of a mesh: compiled with LLVM's optimisation whatever ``XLA_FLAGS`` say
    (:data:`jaxweave._cache.OPTIMISED`)."""
    import jax

    from ..._cache import OPTIMISED

    return jax.jit(lambda rve, points: rve.region(points), compiler_options=OPTIMISED)


def label_points(rve, points) -> np.ndarray:
    """Region of each point (0 resin, k yarn k) by the core's test, in fixed-size chunks so that
    it compiles once per RVE structure (one query step each, :data:`jaxweave.rve.POINT_CHUNK`)."""
    from ...rve import POINT_CHUNK

    fn = _region_fn()
    out = []
    for s in range(0, len(points), POINT_CHUNK):
        chunk = points[s : s + POINT_CHUNK]
        pad = np.concatenate([chunk, np.repeat(chunk[:1], POINT_CHUNK - len(chunk), axis=0)])
        out.append(np.asarray(fn(rve, pad))[: len(chunk)])
    return np.concatenate(out)


def row_index(rows: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """For each query row the index of the bit-identical row of ``rows`` (both (n, 3) of one
    8-byte dtype: float64 coordinates, or int64 grid keys), -1 if none."""
    view = lambda a: np.ascontiguousarray(a).view(np.dtype((np.void, 24))).ravel()
    keys = view(rows)
    order = np.argsort(keys, kind="stable")
    q = view(queries.astype(rows.dtype))
    pos = np.clip(np.searchsorted(keys[order], q), 0, len(keys) - 1)
    hit = keys[order][pos] == q
    return np.where(hit, order[pos], -1)
