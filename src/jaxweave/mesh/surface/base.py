"""The surface stage's types and the triangle-soup helpers that every step of it uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...export import signed_volume
from ...rve import RVE
from ..quadtree import Forest

__all__ = [
    "STRIP",
    "SurfaceError",
    "YarnForest",
    "SurfaceMesh",
    "triangle_angles",
    "rve_box",
    "compact_mesh",
    "directed_edges",
    "boundary_edges",
    "periodic_axes",
    "triangle_areas",
    "components",
]

#: ``SurfaceMesh.kind`` of the strip triangles that join a slave to the master's contour.
STRIP = 3


class SurfaceError(ValueError):
    """The surface stage cannot build a valid surface for this RVE (the message says why)."""


@dataclass(frozen=True)
class YarnForest:
    """One yarn's adapted multi-quadtree and its parameter-space scales."""

    index: int
    forest: Forest
    t_max: float  # coarse cell size (length of one of the 4 * 2^ns section segments)
    length: float  # spine arc length of one period
    n_contact_leaves: int
    offset: float  # growth of the sections in the contact test
    contact: np.ndarray  # (finest cells) bool: the cell's leaf had a point in contact when tested

    @property
    def h_min(self) -> float:
        return self.t_max / 2**self.forest.max_level


@dataclass(frozen=True)
class SurfaceMesh:
    """An assembled conforming surface: points (P, 3) float64, triangles (T, 3) int64, and per
    triangle the regions on its two sides; the normal of a triangle points from ``side_a`` to
    ``side_b``. ``kind`` is 0 for a yarn surface triangle (the quadtree's, trimmed), 1 for a cap,
    2 for a resin box face, 3 (:data:`STRIP`) for a triangle of the strip that closes a slave's
    surface to the master's contour at a conforming interface;
    ``contact`` the yarn (1-based) that a yarn surface triangle touches on the offset geometry,
    0 for none (and for caps and faces)."""

    points: np.ndarray
    triangles: np.ndarray
    side_a: np.ndarray
    side_b: np.ndarray
    kind: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    contact: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    forests: tuple = ()  # the YarnForest of every yarn (for pictures and inspection)

    def __post_init__(self):
        if self.contact is None:
            object.__setattr__(self, "contact", np.zeros(len(self.triangles), dtype=np.int64))
        for name in ("points", "triangles", "side_a", "side_b", "kind", "contact"):
            object.__setattr__(self, name, np.asarray(getattr(self, name)))
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"surface mesh: points must have shape (P, 3), got {self.points.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise ValueError(f"surface mesh: triangles must have shape (T, 3), got {self.triangles.shape}")
        n = len(self.triangles)
        for name in ("side_a", "side_b", "kind", "contact"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"surface mesh: {name} must have one entry per triangle")
        if n and (self.triangles.min() < 0 or self.triangles.max() >= len(self.points)):
            raise ValueError("surface mesh: triangle index out of range")

    @property
    def n_regions(self) -> int:
        return int(max(self.side_a.max(), self.side_b.max())) + 1

    def region_triangles(self, k: int) -> np.ndarray:
        """The closed boundary of region ``k``, oriented outwards from it."""
        t = self.triangles
        return np.concatenate([t[self.side_a == k], t[self.side_b == k][:, ::-1]])

    def region_volumes(self) -> np.ndarray:
        """Enclosed volume of every region (0 resin, k yarn k) by the divergence theorem."""
        return np.array([signed_volume(self.points, self.region_triangles(k)) for k in range(self.n_regions)])

    def angles(self) -> np.ndarray:
        """Smallest angle of every triangle, degrees."""
        return triangle_angles(self.points, self.triangles).min(axis=1)


def triangle_angles(points, triangles) -> np.ndarray:
    """The three angles of every triangle, degrees, shape (T, 3)."""
    p = points[triangles]
    out = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        c = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        out.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return np.stack(out, axis=1)


def rve_box(rve: RVE, shift=None, margin: float = 0.0):
    """The box of the surface stage: the RVE's, translated by ``shift`` and grown by ``margin``
    below and above in x3."""
    lo, hi = np.asarray(rve.lo, dtype=float).copy(), np.asarray(rve.hi, dtype=float).copy()
    if shift is not None:
        shift = np.asarray(shift, dtype=float)
        lo, hi = lo + shift, hi + shift
    lo[2] -= margin
    hi[2] += margin
    return lo, hi


def compact_mesh(points, tris):
    """The points that ``tris`` uses and the triangles renumbered onto them."""
    used, inv = np.unique(tris, return_inverse=True)
    return points[used], inv.reshape(-1, 3)


def directed_edges(tris):
    """The three directed edges of every triangle, edge k of all triangles first: shape (3T, 2)."""
    return np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])


def in_sorted(values, pool):
    """Which of ``values`` are in ``pool``, a sorted array (``np.isin`` with the pool sorted once)."""
    values = np.asarray(values)
    if not len(pool):
        return np.zeros(values.shape, dtype=bool)
    return pool[np.minimum(np.searchsorted(pool, values), len(pool) - 1)] == values


def isin(values, pool):
    """``np.isin(values, pool)`` for large 1-D integer arrays: both sorted, then one binary search
    per value in sorted order. On the 7M edge keys of a 32-yarn surface it takes 3.8 s against
    np.isin's 17 s (numpy 2.4, whose hash-based path is slow there)."""
    values = np.asarray(values)
    order = np.argsort(values)
    out = np.empty(len(values), dtype=bool)
    out[order] = in_sorted(values[order], np.sort(pool))
    return out


def boundary_edges(tris):
    """Directed edges used once (the reverse edge absent): the boundary of an oriented surface."""
    e = directed_edges(tris)
    n = int(tris.max()) + 1
    fwd = e[:, 0] * n + e[:, 1]
    rev = e[:, 1] * n + e[:, 0]
    return e[~isin(fwd, rev)]


def periodic_axes(rve: RVE) -> tuple:
    """The axes along which the box is a period: x1, x2, and x3 in a box periodic in x3."""
    return (0, 1, 2) if rve.periodic_x3 else (0, 1)


def triangle_areas(points, tris) -> np.ndarray:
    """Area of every triangle, shape (T,)."""
    p = points[tris]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


# -- conforming interfaces (Fig. 20) ----------------------------------------------------------------
def components(tris, open_edges=None) -> np.ndarray:
    """Connected component of each triangle (through shared edges; only through the edges
    marked in ``open_edges``, a mask in :func:`directed_edges` order, when given)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(tris)
    e = np.sort(directed_edges(tris), axis=1)
    owner = np.tile(np.arange(n), 3)
    key = e[:, 0] * (int(tris.max()) + 1) + e[:, 1]
    if open_edges is not None:
        e, owner, key = e[open_edges], owner[open_edges], key[open_edges]
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = owner[order][:-1][same], owner[order][1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]
