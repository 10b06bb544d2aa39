"""Exact periodic constraints between non-matching opposite box faces (robust route, issue 5.2).

For periodic boundary conditions ``u(x + L_a e_a) - u(x) = U_a`` (``U_a`` the displacement of a
reference node for direction ``a``, carrying the macroscopic strain times the period), every node
on a "high" face (x_a = hi_a) is tied to the displacement interpolated, linearly on the opposite
face's triangle, at its image ``x - L_a e_a``:

    u(slave) - sum_i w_i u(master_i) - sum_a s_a U_a = 0.

Linear interpolation on a face triangle is exact for an affine displacement field, so the
constraints hold exactly for any homogeneous strain. Nodes on edges and corners take the image
over every periodic axis they sit on; a master that is itself a slave (on another high face) is
replaced by its own expansion, so each slave appears in one equation only and never as a master
(as Abaqus requires of the first, eliminated, term of an ``*EQUATION``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .volume.tetmesh import MeshError, TetMesh, boundary_faces, plane_of_faces, row_index

__all__ = ["PeriodicConstraints", "node_partners", "periodic_constraints"]


@dataclass(frozen=True)
class PeriodicConstraints:
    """``u[slave[e]] - sum_j weight[e, j] u[master[e, j]] - sum_a shift[e, a] U_a = 0``.

    Attributes:
        slave: (E,) node indices, each once.
        master: (E, K) node indices, -1 padding.
        weight: (E, K) interpolation weights (0 on padding), summing to 1 per row.
        shift: (E, 3) coefficients of the reference displacements per axis: 1 for each period the
            slave's image crosses, fractions where a master was itself replaced by its
            expansion, 0 for a non-periodic axis.
        axes: the periodic axes.
    """

    slave: np.ndarray
    master: np.ndarray
    weight: np.ndarray
    shift: np.ndarray
    axes: tuple

    def residual(self, displacement: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """(E, 3) residuals for nodal displacements (N, 3) and reference displacements (3, 3)
        (row a: U_a)."""
        m = np.where(self.master >= 0, self.master, 0)
        interp = np.einsum("ek,ekd->ed", self.weight, displacement[m])
        return displacement[self.slave] - interp - self.shift @ reference


def _locate(tri2, queries, tol=1e-9):
    """For each 2D query the triangle containing it (largest smallest barycentric coordinate)
    and its barycentric weights."""
    a, b, c = tri2[:, 0], tri2[:, 1], tri2[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    lo_box, hi_box = tri2.min(axis=1), tri2.max(axis=1)
    span = float(np.max(hi_box - lo_box)) if len(tri2) else 1.0
    best = np.full(len(queries), -1)
    weights = np.zeros((len(queries), 3))
    for s in range(0, len(queries), 256):
        q = queries[s : s + 256]
        near = np.all((q[:, None] >= lo_box[None] - tol * span) & (q[:, None] <= hi_box[None] + tol * span), axis=2)
        for i in range(len(q)):
            cand = np.where(near[i])[0]
            if len(cand) == 0:
                continue
            p = q[i]
            aa, bb, cc, dd = a[cand], b[cand], c[cand], det[cand]
            l1 = ((bb[:, 0] - p[0]) * (cc[:, 1] - p[1]) - (cc[:, 0] - p[0]) * (bb[:, 1] - p[1])) / dd
            l2 = ((cc[:, 0] - p[0]) * (aa[:, 1] - p[1]) - (aa[:, 0] - p[0]) * (cc[:, 1] - p[1])) / dd
            lam = np.stack([l1, l2, 1.0 - l1 - l2], axis=1)
            j = int(np.argmax(lam.min(axis=1)))
            if lam[j].min() >= -tol:
                best[s + i] = cand[j]
                weights[s + i] = np.clip(lam[j], 0.0, None) / np.clip(lam[j], 0.0, None).sum()
    return best, weights


def node_partners(mesh: TetMesh, axes=(0, 1), tol: float = 1e-12) -> dict:
    """How many nodes of each low face (x_a = lo_a) have a node of the high face at their image
    ``x + L_a e_a`` within ``tol`` times the box diagonal: all of them for a node-matching
    (periodic) mesh, as the gmsh route gives. Returns ``{"x1": [matched, nodes], ...}``."""
    pts, lo, hi = mesh.points, mesh.lo, mesh.hi
    on_box = np.zeros(len(pts), dtype=bool)
    on_box[boundary_faces(mesh.tets).ravel()] = True
    scale = float(np.linalg.norm(hi - lo))
    out = {}
    for a in axes:
        low = pts[on_box & (pts[:, a] == lo[a])]
        high = pts[on_box & (pts[:, a] == hi[a])]
        image = low.copy()
        image[:, a] = hi[a]
        matched = 0
        if len(low) and len(high):
            # the high node in the same cell of a grid 100 tolerances wide, then the exact distance
            cell = 100.0 * tol * scale
            j = row_index(np.round(high / cell).astype(np.int64), np.round(image / cell).astype(np.int64))
            close = np.linalg.norm(high[np.maximum(j, 0)] - image, axis=1) <= tol * scale
            matched = int(np.sum((j >= 0) & close))
        out[f"x{a + 1}"] = [matched, int(len(low))]
    return out


def periodic_constraints(mesh: TetMesh, axes=(0, 1)) -> PeriodicConstraints:
    """The periodic equations of a box mesh whose boundary lies exactly on the box planes."""
    axes = tuple(sorted(set(int(a) for a in axes)))
    if not axes or any(a not in (0, 1, 2) for a in axes):
        raise ValueError(f"axes: expected a subset of (0, 1, 2), got {axes}")
    pts, lo, hi = mesh.points, mesh.lo, mesh.hi
    faces = boundary_faces(mesh.tets)
    f_axis, f_side, dist = plane_of_faces(pts, faces, lo, hi)
    if np.any(dist > 0):
        raise MeshError("periodic: boundary faces must lie exactly on the box planes (snap the mesh first)")
    on_box = np.zeros(len(pts), dtype=bool)
    on_box[faces.ravel()] = True
    shift = np.zeros((len(pts), 3))
    for a in axes:
        shift[:, a] = on_box & (pts[:, a] == hi[a])
    is_slave = shift.any(axis=1)
    slaves = np.where(is_slave)[0]
    period = hi - lo

    # Direct equations: each slave against the low face of its first periodic axis.
    direct = {}
    for a in axes:
        mine = slaves[(shift[slaves, a] == 1) & ~np.any(shift[slaves][:, [b for b in axes if b < a]], axis=1)]
        if len(mine) == 0:
            continue
        face = faces[(f_axis == a) & (f_side == 0)]
        other = [b for b in range(3) if b != a]
        image = pts[mine] - shift[mine] * period
        tri, w = _locate(pts[:, other][face], image[:, other])
        if np.any(tri < 0):
            k = mine[np.where(tri < 0)[0][0]]
            raise MeshError(f"periodic: the image of node {k} at {image[tri < 0][0]} lies on no face triangle")
        for s, t, ww in zip(mine, tri, w):
            direct[int(s)] = ({int(n): float(x) for n, x in zip(face[t], ww) if x > 1e-14}, shift[s].copy())

    # Substitute masters that are slaves themselves until none is left.
    def expand(terms, sh, depth=0):
        if depth > 6:
            raise MeshError("periodic: master substitution did not terminate")
        out, sh = {}, sh.copy()
        for n, w in terms.items():
            if n in direct:
                sub, sub_sh = expand(*direct[n], depth + 1)
                for m, x in sub.items():
                    out[m] = out.get(m, 0.0) + w * x
                sh = sh + w * sub_sh
            else:
                out[n] = out.get(n, 0.0) + w
        return out, sh

    rows = [expand(*direct[int(s)]) for s in slaves]
    k = max((len(t) for t, _ in rows), default=1)
    master = np.full((len(rows), k), -1, dtype=np.int64)
    weight = np.zeros((len(rows), k))
    sh = np.zeros((len(rows), 3))
    for i, (terms, s) in enumerate(rows):
        items = sorted(terms.items())
        master[i, : len(items)] = [n for n, _ in items]
        weight[i, : len(items)] = [x for _, x in items]
        sh[i] = s
    return PeriodicConstraints(slaves.astype(np.int64), master, weight, sh, axes)
