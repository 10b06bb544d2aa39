"""Multi-quadtrees on a periodic parameter rectangle (paper 2.4.1, Figs. 15-18), plain NumPy.

A yarn surface is meshed in its parameter space (U, V): one period of the spine by the whole
section perimeter, periodic in both directions (a torus). The coarse grid has ``n_u x n_v`` cells,
each the root of a quadtree that may be split at most ``max_level`` times.

The forest is stored as a *level map*: one small integer per finest cell, the level of the leaf
that covers it. A leaf of level ``l`` is an aligned block of ``2^(max_level - l)`` finest cells on a
side. That makes splitting, the 2:1 balance and the neighbour lookups array operations.

Nodes live on the *doubled* finest lattice (period ``2 * n_u * 2^max_level`` by
``2 * n_v * 2^max_level``), so that leaf corners, edge midpoints and centres all have integer
coordinates ``(I, J)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Forest", "Leaves", "uniform_forest"]


@dataclass(frozen=True)
class Leaves:
    """The leaves of a forest: level and lower-left finest cell ``(i0, j0)``, size ``s`` in finest
    cells (all arrays of one length, in row-major order of ``(i0, j0)``)."""

    level: np.ndarray
    i0: np.ndarray
    j0: np.ndarray
    size: np.ndarray

    def __len__(self) -> int:
        return len(self.level)


@dataclass(frozen=True)
class Forest:
    """A periodic multi-quadtree: ``level[i, j]`` is the level of the leaf covering finest cell
    ``(i, j)``, shape ``(n_u * 2^max_level, n_v * 2^max_level)``."""

    n_u: int
    n_v: int
    max_level: int
    level: np.ndarray

    def __post_init__(self):
        if self.n_u < 1 or self.n_v < 1:
            raise ValueError(f"forest: need at least one root cell each way, got n_u={self.n_u}, n_v={self.n_v}")
        if self.max_level < 0:
            raise ValueError(f"forest: max_level must be >= 0, got {self.max_level}")
        f = 2**self.max_level
        level = np.asarray(self.level, dtype=np.int8)
        if level.shape != (self.n_u * f, self.n_v * f):
            raise ValueError(f"forest: level map has shape {level.shape}, expected {(self.n_u * f, self.n_v * f)}")
        object.__setattr__(self, "level", level)

    @property
    def shape(self) -> tuple[int, int]:
        """Finest cells along U and V."""
        return self.level.shape

    def _cell_size(self):
        return np.left_shift(1, self.max_level - self.level.astype(np.int64))

    def origins(self):
        """Lower-left finest cell of the leaf covering each finest cell."""
        # Cell sizes are powers of two: i - i % s is i with its low bits cleared.
        mask = ~(self._cell_size() - 1)
        i = np.arange(self.shape[0])[:, None]
        j = np.arange(self.shape[1])[None, :]
        return i & mask, j & mask

    def leaves(self) -> Leaves:
        s = self._cell_size()
        oi, oj = self.origins()
        i = np.arange(self.shape[0])[:, None]
        j = np.arange(self.shape[1])[None, :]
        is_origin = (oi == i) & (oj == j)
        ii, jj = np.nonzero(is_origin)
        return Leaves(self.level[ii, jj].astype(np.int64), ii, jj, s[ii, jj])

    def split(self, leaves: Leaves, flags) -> Forest:
        """Split the flagged leaves (those below ``max_level``) into their four children."""
        flags = np.asarray(flags, dtype=bool) & (leaves.level < self.max_level)
        if not flags.any():
            return self
        mark = np.zeros(self.shape, dtype=bool)
        mark[leaves.i0[flags], leaves.j0[flags]] = True
        oi, oj = self.origins()
        level = self.level + mark[oi, oj].astype(np.int8)
        return Forest(self.n_u, self.n_v, self.max_level, level)

    def _unbalanced(self) -> np.ndarray:
        """Finest cells with an edge neighbour more than one level finer (periodic)."""
        lv = self.level
        nb = np.maximum.reduce([np.roll(lv, sh, axis=ax) for ax in (0, 1) for sh in (1, -1)])
        return nb > lv + 1

    def balance(self) -> Forest:
        """The 2:1 balanced forest: split leaves until no two edge-adjacent leaves differ by more
        than one level (the ratio of neighbouring cell sizes is at most 2)."""
        forest = self
        while True:
            bad = forest._unbalanced()
            if not bad.any():
                return forest
            oi, oj = forest.origins()
            mark = np.zeros(forest.shape, dtype=bool)
            mark[oi[bad], oj[bad]] = True
            forest = Forest(forest.n_u, forest.n_v, forest.max_level, forest.level + mark[oi, oj].astype(np.int8))

    def is_balanced(self) -> bool:
        return not self._unbalanced().any()

    @property
    def lattice(self) -> tuple[int, int]:
        """Periods of the doubled node lattice along U and V."""
        return 2 * self.shape[0], 2 * self.shape[1]

    def triangulate(self):
        """Triangles of the balanced forest with no hanging node.

        A leaf whose four neighbours are no finer is split along a diagonal; a leaf with finer
        neighbours gets a node at its centre and a fan to its corners and to the midpoints of the
        edges it shares with finer leaves (at most one per edge after the 2:1 balance).

        Returns ``(I, J)``: the lattice coordinates of each triangle's vertices, arrays ``(T, 3)``,
        counter-clockwise in (U, V). ``I`` may equal the lattice period
        on the last column (the seam, identified with 0 by the caller); likewise ``J``.
        """
        if not self.is_balanced():
            raise ValueError("forest: triangulate needs a 2:1 balanced forest (call balance() first)")
        lv = self.level
        nu, nv = self.shape
        lf = self.leaves()
        i0, j0, s, lev = lf.i0, lf.j0, lf.size, lf.level
        # A finer neighbour across an edge puts a node at that edge's midpoint.
        fine_b = lv[i0, (j0 - 1) % nv] > lev
        fine_r = lv[(i0 + s) % nu, j0] > lev
        fine_t = lv[i0, (j0 + s) % nv] > lev
        fine_l = lv[(i0 - 1) % nu, j0] > lev
        I0, J0, S = 2 * i0, 2 * j0, 2 * s
        h = s  # half a leaf on the doubled lattice
        # Ring of 8 slots, counter-clockwise from the lower-left corner: corner, edge midpoint, ...
        ring_i = np.stack([I0, I0 + h, I0 + S, I0 + S, I0 + S, I0 + h, I0, I0], axis=1)
        ring_j = np.stack([J0, J0, J0, J0 + h, J0 + S, J0 + S, J0 + S, J0 + h], axis=1)
        present = np.stack(
            [np.ones_like(fine_b), fine_b, np.ones_like(fine_b), fine_r, np.ones_like(fine_b), fine_t,
             np.ones_like(fine_b), fine_l],
            axis=1,
        )
        hanging = present[:, 1::2].any(axis=1)

        tri_i, tri_j = [], []
        # Plain leaves: two triangles (0, 2, 4) and (0, 4, 6) of the ring.
        p = ~hanging
        for a, b, c in ((0, 2, 4), (0, 4, 6)):
            tri_i.append(np.stack([ring_i[p, a], ring_i[p, b], ring_i[p, c]], axis=1))
            tri_j.append(np.stack([ring_j[p, a], ring_j[p, b], ring_j[p, c]], axis=1))
        # Leaves with hanging nodes: a fan from the centre over the present ring slots.
        ci, cj = I0[hanging] + h[hanging], J0[hanging] + h[hanging]
        ri, rj, pr = ring_i[hanging], ring_j[hanging], present[hanging]
        for k in range(8):
            nxt = np.where(pr[:, (k + 1) % 8], (k + 1) % 8, (k + 2) % 8)
            use = pr[:, k]
            rows = np.nonzero(use)[0]
            tri_i.append(np.stack([ci[rows], ri[rows, k], ri[rows, nxt[rows]]], axis=1))
            tri_j.append(np.stack([cj[rows], rj[rows, k], rj[rows, nxt[rows]]], axis=1))
        return np.concatenate(tri_i), np.concatenate(tri_j)


def uniform_forest(n_u: int, n_v: int, max_level: int) -> Forest:
    """A forest of unsplit roots."""
    f = 2**max_level
    return Forest(n_u, n_v, max_level, np.zeros((n_u * f, n_v * f), dtype=np.int8))
