"""Yarn surface meshes in parameter space, trimmed by the RVE box, and the box faces
(paper 2.3, 2.4.1, 2.4.2; Figs. 13-28), plain NumPy.

For every yarn:

1. **Parameter space.** One period of the yarn is the periodic rectangle (U, V), U the spine's
   arc length, V the section contour's. A quarter of the section is split into ``2^ns`` segments
   of equal length; their length ``t_max`` sets the coarse cells: ``4 * 2^ns`` around and about
   ``L^s / t_max`` along, each the root of a quadtree (:mod:`jaxweave.mesh.quadtree`).
2. **Adaptation** (Figs. 15-17). A cell is split (at most ``levels`` times) when one of its
   corners or its centre lies inside or in contact with another yarn, tested on the offset geometry
   (sections grown by ``offset``, 2.2), or lies within ``band`` cell sizes of an RVE plane
   (Fig. 16). The forest is then 2:1 balanced and triangulated without hanging nodes.
3. **Trimming** (Figs. 22-25). The period's mesh is repeated along the spine (the spine is
   periodic, so the copies are exact translations) and, where the yarn reaches a transverse
   face, shifted by the transverse period; every copy is clipped by the four planes normal to x1
   and x2, and by the two normal to x3 when the RVE is trimmed in x3 (``build_rve(...,
   trim_x3=...)``; with ``periodic_x3=True`` the copies are also moved by the x3 period, so
   what one trim plane cuts off comes back through the other, Fig. 23b). Clipping is done on
   the triangles (the cut points lie exactly on the plane), which handles cuts that are not
   iso-u lines, cuts along a yarn's length (the iso-v cuts) and pieces cut off by the x3 planes
   alike; vertices within ``snap`` finest cell sizes of a plane are moved onto it first, so no
   sliver is cut off.
4. **Box faces** (2.4.2, Figs. 27-28). Each box face is triangulated (Shewchuk's Triangle,
   through the ``triangle`` package) with the trimmed yarns' boundaries on it as constraints,
   graded from them outwards: closed loops, and open chains where a yarn crosses a box edge (its
   boundary goes on in the neighbouring face; both faces of the edge put the same points on
   it). The triangles on the yarn's side of its boundary are that yarn piece's cap. The faces
   x1 = hi and x2 = hi are copies of x1 = lo and x2 = lo moved by the period, so the assembled
   surface is periodic.
5. **Conforming interfaces** (Figs. 19-20): each contact becomes one set of triangles shared by
   the two yarns (:func:`_conform_contacts`), a contact cut by a box plane included (its pieces
   at opposite faces meet the plane along the same edges up to the period).

The result is one :class:`SurfaceMesh`: every triangle once, with the regions on its two sides
(``side_a`` -> ``side_b`` along its normal; 0 resin, k yarn k, -1 outside the box).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..export import signed_volume
from ..rve import RVE
from .quadtree import Forest, uniform_forest
from .sample import contact_measure, enlarged, perimeter, surface_points

__all__ = [
    "SurfaceMesh",
    "SurfaceError",
    "YarnForest",
    "adapt_forests",
    "box_shift",
    "build_surfaces",
    "check_surface",
    "find_intersections",
    "triangle_angles",
    "triangle_areas",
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


# -- 1-2: parameter space and adaptation ----------------------------------------------------------
def _plane_distance(points, lo, hi):
    """Distance of each point to the nearest RVE plane: the periodic planes x1, x2 = lo + m L and
    the two x3 planes."""
    L = hi - lo
    d = []
    for ax in (0, 1):
        r = np.mod(points[:, ax] - lo[ax], L[ax])
        d.append(np.minimum(r, L[ax] - r))
    d.append(np.minimum(np.abs(points[:, 2] - lo[2]), np.abs(points[:, 2] - hi[2])))
    return np.min(np.stack(d, axis=1), axis=1)


def box_shift(rve: RVE) -> np.ndarray:
    """A translation of the periodic box in x1 and x2 after which no box plane cuts a yarn along
    its length: each plane is put in the middle of the widest gap between the transverse extents
    of the yarns running parallel to it. (The cell stays a valid RVE: any translate of a period
    is one.) Where the yarns leave no gap, the plane goes through the centre line of the first of
    them instead (a lengthwise cut, square to the yarn's surface). Raises :class:`SurfaceError`
    when a yarn spans the whole period."""
    lo, hi = np.asarray(rve.lo, dtype=float), np.asarray(rve.hi, dtype=float)
    L = hi - lo
    shift = np.zeros(3)
    for ax in (0, 1):
        spans, centres = [], []
        for g in rve.groups:
            if g.transverse_axis != ax:
                continue
            pts = np.asarray(g.yarns.spine.points)[:, :, ax]
            centres += list(pts.mean(axis=1))
            sec = g.yarns.section
            r = np.maximum(np.asarray(sec.a).max(axis=1), np.asarray(sec.b).max(axis=1))
            r = r * np.asarray(sec.scale).max(axis=(1, 2))
            spans += list(zip(pts.min(axis=1) - r, pts.max(axis=1) + r))
        if not spans:
            continue
        # Covered intervals on the circle [lo, lo + L): sort, merge, find the widest free arc.
        ivs = sorted(((a - lo[ax]) % L[ax], (a - lo[ax]) % L[ax] + (b - a)) for a, b in spans)
        if any(b - a >= L[ax] for a, b in ivs):
            raise SurfaceError(f"surfaces: a yarn spans the whole period along x{ax + 1}: no box plane avoids it")
        merged = [list(ivs[0])]
        for a, b in ivs[1:]:
            if a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        gaps = [(merged[i + 1][0] - merged[i][1], merged[i][1]) for i in range(len(merged) - 1)]
        gaps.append((merged[0][0] + L[ax] - merged[-1][1], merged[-1][1]))
        width, start = max(gaps)
        shift[ax] = (centres[0] - lo[ax]) % L[ax] if width <= 0 else (start + width / 2) % L[ax]
    return shift


def _coarse_sizes(rve: RVE, ns: int) -> np.ndarray:
    """t_max per yarn: the length of one of the 4 * 2^ns equal segments of its section."""
    return np.array([perimeter(rve.yarn(k)) / (4 * 2**ns) for k in range(rve.n_yarns)])


def adapt_forests(
    rve: RVE, ns: int = 4, levels: int = 2, offset: float | None = None, band: float = 1.0, shift=None, margin=0.0
):
    """The adapted, 2:1 balanced multi-quadtree of every yarn (steps 1-2 of the module doc).

    Args:
        rve: the (contact-free) RVE.
        ns: a quarter of the section is split into ``2^ns`` equal-length segments (coarse size).
        levels: how many times a cell may be split (the finest cells are ``2^levels`` smaller).
        offset: growth of the sections for the contact test (2.2); default half the smallest
            finest cell size, at least 4% of the smallest radius (twice the default resin gap
            that ``inflate_until_contact`` leaves at a contact).
        band: cells within ``band`` of their own sizes of an RVE plane are split.
        shift: translation of the box (see :func:`box_shift`; default none).
        margin: resin layer added to the box above and below (x3).
    """
    if ns < 1 or levels < 0:
        raise ValueError(f"surfaces: need ns >= 1 and levels >= 0, got ns={ns}, levels={levels}")
    lo, hi = _box(rve, shift, margin)
    yarns = [rve.yarn(k) for k in range(rve.n_yarns)]
    t_max = _coarse_sizes(rve, ns)
    length = np.array([float(y.spine.length()) for y in yarns])
    if offset is None:
        # Half the finest cell, but never below twice the inflate step's default gap (2% of the
        # smallest radius): a finer offset would miss the contacts of a contact-free RVE.
        offset = max(0.5 * float(t_max.min()) / 2**levels, 0.04 * rve.min_radius())
    if not np.isfinite(offset) or offset < 0:
        raise ValueError(f"surfaces: offset must be a finite length >= 0, got {offset}")
    big = enlarged(rve, offset)
    forests = [uniform_forest(max(2, int(round(Ls / t))), 4 * 2**ns, levels) for Ls, t in zip(length, t_max)]
    n_contact = np.zeros(len(yarns), dtype=int)
    contact = [np.zeros(f.shape, dtype=bool) for f in forests]
    for level in range(levels):
        per_yarn = []
        for k, f in enumerate(forests):
            lf = f.leaves()
            sel = np.nonzero(lf.level == level)[0]
            # Corners and centre of each leaf, on the doubled lattice: shared corners once.
            LU, LV = f.lattice
            I0, J0, S = 2 * lf.i0[sel], 2 * lf.j0[sel], 2 * lf.size[sel]
            ci = np.stack([I0, I0 + S, I0 + S, I0, I0 + S // 2])
            cj = np.stack([J0, J0, J0 + S, J0 + S, J0 + S // 2])
            uniq, inv = np.unique((ci % LU) * LV + (cj % LV), return_inverse=True)
            pts = surface_points(yarns[k], (uniq // LV) / LU, (uniq % LV) / LV)[0]
            per_yarn.append((lf, sel, pts, inv.reshape(ci.shape)))
        allpts = np.concatenate([q[2] for q in per_yarn])
        own = np.concatenate([np.full(len(q[2]), k) for k, q in enumerate(per_yarn)])
        rho = contact_measure(big, allpts, own)[0] if len(allpts) else np.zeros(0)
        start = 0
        for k, (lf, sel, pts, inv) in enumerate(per_yarn):
            r = rho[start : start + len(pts)]
            start += len(pts)
            h = t_max[k] / 2**level
            touch = (r[inv] <= 1.0).any(axis=0)
            near = (_plane_distance(pts, lo, hi)[inv] < band * h).any(axis=0)
            flags = np.zeros(len(lf), dtype=bool)
            flags[sel] = touch | near
            n_contact[k] += int(touch.sum())
            f = forests[k]
            mark = np.zeros(f.shape, dtype=bool)
            mark[lf.i0[sel], lf.j0[sel]] = touch
            oi, oj = f.origins()
            tested = f.level == level
            contact[k][tested] = mark[oi, oj][tested]
            forests[k] = f.split(lf, flags)
    return [
        YarnForest(k, f.balance(), float(t_max[k]), float(length[k]), int(n_contact[k]), float(offset), contact[k])
        for k, f in enumerate(forests)
    ]


def _box(rve: RVE, shift=None, margin: float = 0.0):
    """The box of the surface stage: the RVE's, translated by ``shift`` and grown by ``margin``
    below and above in x3."""
    lo, hi = np.asarray(rve.lo, dtype=float).copy(), np.asarray(rve.hi, dtype=float).copy()
    if shift is not None:
        shift = np.asarray(shift, dtype=float)
        lo, hi = lo + shift, hi + shift
    lo[2] -= margin
    hi[2] += margin
    return lo, hi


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
    # the plane (:func:`_grazing`): those vertices stay where they are too.
    while True:
        full = on[tris].all(axis=1)
        if full.any():
            tt = tris[full]
            on[tt[np.arange(len(tt)), np.abs(d[tt]).argmax(axis=1)]] = False
            continue
        touch = _grazing(tris, np.where(on, 0.0, d), on)
        if not touch.any():
            break
        on[touch] = False
    points[on, axis] = value
    d[on] = 0.0
    dt = d[tris]
    keep = (dt >= 0).all(axis=1)
    cross = (dt > 0).any(axis=1) & (dt < 0).any(axis=1)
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


def _grazing(tris, d, on):
    """The snapped vertices (``on``, at ``d = 0``) where the clipped surface would touch the plane
    without crossing it: a vertex whose neighbours all lie on one side, and, of an edge in the
    plane whose two triangles lie on one side, the endpoint of larger index; or where the cut
    would pinch: a vertex at a saddle, with more than two branches of the cut through it. The
    rule does not depend on which side is kept, so the two copies of a yarn at opposite box faces
    agree."""
    n = len(d)
    e = _directed_edges(tris)
    pos = np.zeros(n, dtype=bool)
    neg = np.zeros(n, dtype=bool)
    np.logical_or.at(pos, e[:, 0], d[e[:, 1]] > 0)
    np.logical_or.at(neg, e[:, 0], d[e[:, 1]] < 0)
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


def _compact(points, tris):
    used, inv = np.unique(tris, return_inverse=True)
    return points[used], inv.reshape(-1, 3)


def _trimmed_yarn(rve: RVE, k: int, yf: YarnForest, snap: float, lo, hi):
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
            copies.append(_compact(p, t))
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


def _directed_edges(tris):
    """The three directed edges of every triangle, edge k of all triangles first: shape (3T, 2)."""
    return np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])


def _boundary_edges(tris):
    """Directed edges used once (the reverse edge absent): the boundary of an oriented surface."""
    e = _directed_edges(tris)
    n = int(tris.max()) + 1
    fwd = e[:, 0] * n + e[:, 1]
    rev = e[:, 1] * n + e[:, 0]
    return e[~np.isin(fwd, rev)]


# -- 4: box faces ----------------------------------------------------------------------------------
def _edge_points(lo, hi, h):
    """The discretisation of the box edges along each axis: coordinates including both ends."""
    return [np.linspace(lo[a], hi[a], max(2, int(np.ceil((hi[a] - lo[a]) / h)) + 1)) for a in range(3)]


_NOT_SIMPLE = (
    "surfaces: a trimmed yarn's boundary is not a set of simple curves (a box plane touching a yarn's"
    " surface, e.g. a trim plane at the flat top of a yarn): move the trim planes or the box"
)


def _face_paths(edges):
    """The yarn boundary edges lying in one box face (directed, as in the yarns' outward
    triangles) as paths: ``[(vertex ids, closed)]``. A closed path is a loop inside the face;
    an open one (a chain) starts and ends on the face's border, where the yarn crosses a box
    edge and its boundary goes on in the neighbouring face."""
    nxt = {}
    for a, b in edges:
        a, b = int(a), int(b)
        if a in nxt:
            raise SurfaceError(_NOT_SIMPLE)
        nxt[a] = b
    entered = set(nxt.values())
    if len(entered) != len(nxt):
        raise SurfaceError(_NOT_SIMPLE)
    paths, seen = [], set()
    for start in nxt:
        if start in entered:
            continue
        path = [start]
        while path[-1] in nxt:
            path.append(nxt[path[-1]])
        seen.update(path)
        paths.append((np.array(path), False))
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        paths.append((np.array(loop), True))
    return paths


def _face_border(points, a: int, value: float, lo, hi, edge_pts, ends, gap: float = 0.3):
    """The border of the box face ``x_a = value``, counter-clockwise in ``(x_b, x_c)``: its 2D
    points, and per point the yarn vertex it is (-1 for a point of the box edges'
    discretisation). ``ends`` are the yarn vertices on the border (the ends of the face's chains,
    where a yarn crosses a box edge): they go in, and the edge points closer than ``gap`` edge
    steps to one of them go out (the same rule on both faces of a box edge, so they share it).
    Also returns, per box edge of the border, ``(key, positions of the yarn vertices on it)``."""
    b, c = (a + 1) % 3, (a + 2) % 3
    ends = np.asarray(ends, dtype=np.int64)
    pe = points[ends]
    on_side = [pe[:, c] == lo[c], pe[:, b] == hi[b], pe[:, c] == hi[c], pe[:, b] == lo[b]]
    if len(ends) and not np.all(np.sum(on_side, axis=0) == 1):
        raise SurfaceError(
            f"surfaces: a yarn's boundary on the face x{a + 1} = {value:g} ends inside the face or at a box"
            " corner: move the box (shift) or the trim planes"
        )
    xy, who, keys = [], [], []
    sides = ((c, lo[c], b, False), (b, hi[b], c, False), (c, hi[c], b, True), (b, lo[b], c, True))
    for (fixed, fval, run, desc), on in zip(sides, on_side):
        base = edge_pts[run]
        ins = ends[on]
        t_ins = points[ins, run]
        keep = np.ones(len(base), dtype=bool)
        if len(ins):
            step = (base[-1] - base[0]) / (len(base) - 1)
            keep = np.abs(base[:, None] - t_ins[None, :]).min(axis=1) > gap * step
            keep[[0, -1]] = True
        t = np.concatenate([base[keep], t_ins])
        ids = np.concatenate([np.full(int(keep.sum()), -1), ins])
        order = np.argsort(t, kind="stable")
        if desc:
            order = order[::-1]
        t, ids = t[order][:-1], ids[order][:-1]  # the side's end corner starts the next side
        q = np.zeros((len(t), 3))
        q[:, a], q[:, fixed], q[:, run] = value, fval, t
        xy.append(q[:, [b, c]])
        who.append(ids)
        keys.append((frozenset({(a, float(value)), (fixed, float(fval))}), tuple(np.sort(t_ins).tolist())))
    return np.concatenate(xy), np.concatenate(who), keys


def _face_mesh(points, a: int, border_xy, border_ids, paths, owners, inside_left: bool, h_far, quality: float):
    """Triangulate one box face (Triangle): its border and the yarns' paths on it as
    constraints, no point added on them, graded from the paths outwards. Each triangle gets the
    region it bounds: yarn ``k + 1`` inside a path of ``owners = k``, 0 (resin) elsewhere, found
    by filling the triangles between constraints from the side of each path edge where the yarn
    is (left of its direction when ``inside_left``).

    Returns ``(vertices (V, 2), triangles (T, 3), region (T,), vertex map)``: the vertex map
    gives, per vertex, the yarn vertex id it is or -1 (the border's own points first, then the
    paths' vertices, then Triangle's inner points)."""
    import triangle

    b, c = (a + 1) % 3, (a + 2) % 3
    # A vertex may be on two yarns' paths (the edge of an interface that reaches the face).
    path_ids = np.unique(np.concatenate([ids for ids, _ in paths])) if paths else np.zeros(0, dtype=np.int64)
    new = border_ids < 0
    n_new = int(new.sum())
    border = np.cumsum(new) - 1
    border[~new] = n_new + np.searchsorted(path_ids, border_ids[~new])  # path_ids is sorted
    segs = [np.stack([border, np.roll(border, -1)], axis=1)]
    heads, tails, owner = [], [], []
    for (ids, closed), k in zip(paths, owners):
        loc = n_new + np.searchsorted(path_ids, ids)
        nxt = np.roll(loc, -1) if closed else loc[1:]
        heads.append(loc[: len(nxt)])
        tails.append(nxt)
        owner.append(np.full(len(nxt), k))
    verts = np.concatenate([border_xy[new], points[path_ids][:, [b, c]]])
    if heads:
        heads, tails, owner = np.concatenate(heads), np.concatenate(tails), np.concatenate(owner)
        segs.append(np.stack([heads, tails], axis=1))
    else:
        heads = tails = owner = np.zeros(0, dtype=np.int64)
    seg = np.concatenate(segs)
    seg = np.unique(np.sort(seg, axis=1), axis=0)
    area = np.sqrt(3) / 4 * h_far**2
    out = triangle.triangulate({"vertices": verts, "segments": seg}, f"pq{quality}YYa{area:.17g}Q")
    v, t = out["vertices"], out["triangles"].astype(np.int64)
    if len(v) < len(verts) or not np.array_equal(v[: len(verts)], verts):
        raise SurfaceError(f"surfaces: the face x{a + 1} could not be triangulated with the yarn boundaries kept")
    # Regions: the triangles connected through edges that are not constraints form components;
    # a component on the yarn's side of one of its boundary edges is that yarn's cap.
    nv = len(v)
    e = _directed_edges(t)
    key = e[:, 0] * nv + e[:, 1]
    barrier = np.isin(key, np.concatenate([seg[:, 0] * nv + seg[:, 1], seg[:, 1] * nv + seg[:, 0]]))
    comp = _components(t, open_edges=~barrier)
    region = np.zeros(comp.max() + 1, dtype=np.int64)
    if len(heads):
        order = np.argsort(key)
        tri_of = np.tile(np.arange(len(t)), 3)[order]
        left = tri_of[np.searchsorted(key[order], heads * nv + tails)]
        right = tri_of[np.searchsorted(key[order], tails * nv + heads)]
        inside, outside = (left, right) if inside_left else (right, left)
        region[comp[inside]] = owner + 1
        if np.any(region[comp[inside]] != owner + 1) or np.any(region[comp[outside]] == owner + 1):
            raise SurfaceError(f"surfaces: the yarn caps on the face x{a + 1} overlap")
    vmap = np.full(nv, -1, dtype=np.int64)
    vmap[n_new : n_new + len(path_ids)] = path_ids
    return v, t, region[comp], vmap


def build_surfaces(
    rve: RVE,
    ns: int = 4,
    levels: int = 2,
    offset: float | None = None,
    band: float = 1.0,
    snap: float = 0.2,
    quality: float = 28.0,
    shift="auto",
    x3_margin: float | None = None,
    conforming: bool = True,
) -> SurfaceMesh:
    """The assembled conforming surface of the RVE: trimmed yarn surfaces, their caps, the resin's
    box faces (the module doc gives the steps).

    Args:
        rve: the RVE, contact-free (``inflate_until_contact``) so that no two yarns overlap.
        ns, levels, offset, band: see :func:`adapt_forests`.
        snap: vertices closer than ``snap`` finest cell sizes to a box plane move onto it.
        quality: smallest angle (degrees) asked of Triangle on the box faces.
        shift: translation of the periodic box in x1, x2: ``"auto"`` (:func:`box_shift`, so that
            no yarn is cut along its length), ``None`` for the RVE's own box, or a 3-vector.
        x3_margin: resin layer added above and below the yarns (the RVE's x3 faces touch them);
            default the coarse cell size t_max. A box trimmed in x3 (``build_rve(...,
            trim_x3=...)``) is used as it is: its x3 planes cut the yarns (Figs. 23-25).
        conforming: make every contact a shared interface (Fig. 20, :func:`_conform_contacts`);
            ``False`` leaves the resin gap of the contact-free input at every contact.
    """
    if rve.trimmed and x3_margin not in (None, 0.0):
        raise ValueError(f"surfaces: x3_margin: the box is trimmed in x3 and used as it is, got {x3_margin}")
    t0 = time.perf_counter()
    if isinstance(shift, str):
        if shift != "auto":
            raise ValueError(f"surfaces: shift must be 'auto', None or a 3-vector, got {shift!r}")
        shift = box_shift(rve)
    if x3_margin is None:
        x3_margin = 0.0 if rve.trimmed else float(_coarse_sizes(rve, ns).min())
    if not np.isfinite(x3_margin) or x3_margin < 0:
        raise ValueError(f"surfaces: x3_margin must be a finite length >= 0, got {x3_margin}")
    lo, hi = _box(rve, shift, x3_margin)
    forests = adapt_forests(rve, ns, levels, offset, band, shift, x3_margin)
    t_adapt = time.perf_counter() - t0
    h_min = min(f.h_min for f in forests)
    t_coarse = min(f.t_max for f in forests)

    pts, tris, side_a, side_b, kind, contact = [], [], [], [], [], []
    off = 0
    z_extent = [np.inf, -np.inf]
    for yf in forests:
        p, t, (z0, z1) = _trimmed_yarn(rve, yf.index, yf, snap * yf.h_min, lo, hi)
        z_extent = [min(z_extent[0], z0), max(z_extent[1], z1)]
        if not len(t):
            continue
        pts.append(p)
        tris.append(t + off)
        side_a.append(np.full(len(t), yf.index + 1, dtype=np.int64))
        side_b.append(np.zeros(len(t), dtype=np.int64))
        kind.append(np.zeros(len(t), dtype=np.int64))
        off += len(p)
    if rve.periodic_x3 and z_extent[1] - z_extent[0] >= hi[2] - lo[2]:
        raise SurfaceError(
            f"surfaces: periodic_x3: the yarns span {z_extent[1] - z_extent[0]:.6g} in x3, not less than the"
            f" period {hi[2] - lo[2]:.6g}: the stacked copies would overlap (widen trim_x3)"
        )
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    contact = []
    n_interfaces = {"conforming": 0, "skipped": 0}
    if tris:
        own = np.concatenate(side_a) - 1
        contact.append(_tube_contacts(rve, forests[0].offset, points, np.concatenate(tris), own))
        if conforming:
            family = {k: fam for g in rve.groups for k, fam in zip(g.index, g.family)}
            t_all, b_all, c_all, a_all, k_all, n_interfaces = _conform_contacts(
                points, np.concatenate(tris), own, contact[0], family, lo, hi, _periodic_axes(rve)
            )
            tris, side_a, side_b, contact, kind = [t_all], [a_all], [b_all], [c_all], [k_all]
    edges_by_face = _cap_boundaries(rve, points, tris, side_a, side_b, lo, hi)
    t_trim = time.perf_counter() - t0 - t_adapt
    edge_pts = _edge_points(lo, hi, t_coarse)
    h_far = 2.0 * t_coarse
    face_sizes = {}
    edge_inserts = {}  # box edge -> the yarn vertices on it, as seen from each of its two faces
    for a in (0, 1, 2):
        b, c = (a + 1) % 3, (a + 2) % 3
        paths = {}
        for s_ in (0, 1):
            # Per yarn (two yarns meeting at an interface share its edge on the face).
            edges = edges_by_face[(a, s_)]
            found, owners = [], []
            for k in sorted({y for _, _, y in edges}):
                mine = _face_paths([(e0, e1) for e0, e1, y in edges if y == k])
                found += mine
                owners += [k] * len(mine)
            paths[s_] = (found, owners)
        # The x1 and x2 faces (and untrimmed x3 faces, which no yarn reaches): the hi face is the
        # lo face's triangulation moved by the period, its yarn vertices matched to the lo face's.
        periodic = a in _periodic_axes(rve) or not rve.trimmed
        if periodic:
            partner = _match_periodic(points, [ids for ids, _ in paths[0][0]], [ids for ids, _ in paths[1][0]], b, c)
        meshes = {}
        for s_, value in ((0, lo[a]), (1, hi[a])):
            if periodic and s_ == 1:
                continue
            found, owners = paths[s_]
            ends = np.unique([int(x) for ids, closed in found if not closed for x in (ids[0], ids[-1])])
            border_xy, border_ids, keys = _face_border(points, a, value, lo, hi, edge_pts, ends)
            meshes[s_] = _face_mesh(points, a, border_xy, border_ids, found, owners, s_ == 0, h_far, quality)
            for key, ins in keys:
                edge_inserts.setdefault(key, []).append(ins)
            if periodic:  # the same border on the hi face
                for key, ins in keys:
                    key = frozenset((ax, float(hi[a]) if ax == a else v) for ax, v in key)
                    edge_inserts.setdefault(key, []).append(ins)
        face_sizes[f"x{a + 1}"] = len(meshes[0][1])
        for s_, value in ((0, lo[a]), (1, hi[a])):
            v2, t2, region, vmap = meshes[0] if periodic else meshes[s_]
            if periodic and s_ == 1:
                vmap = np.where(vmap >= 0, partner[np.maximum(vmap, 0)], -1)
            fresh = vmap < 0
            new = np.zeros((int(fresh.sum()), 3))
            new[:, b], new[:, c] = v2[fresh, 0], v2[fresh, 1]
            new[:, a] = value
            ids = vmap.copy()
            ids[fresh] = off + np.arange(len(new))
            tt = ids[t2]
            if s_ == 0:
                tt = tt[:, ::-1]  # counter-clockwise in (x_b, x_c) is +x_a: outward on the hi face only
            points = np.concatenate([points, new])
            off += len(new)
            tris.append(tt)
            side_a.append(region)
            side_b.append(np.full(len(tt), -1))
            kind.append(np.where(region > 0, 1, 2))
            contact.append(np.zeros(len(tt), dtype=np.int64))
    # (Compared to a tolerance: a vertex on a box edge is on two faces, and the second face's
    # periodic match gives it its partner's coordinates, which may differ from the first's by
    # an ulp; the faces hold it by its index.)
    tol = 1e-9 * float(np.max(hi - lo))
    for seen in edge_inserts.values():
        if len(seen) != 2 or len(seen[0]) != len(seen[1]) or np.any(np.abs(np.subtract(*seen)) > tol):
            raise SurfaceError(
                "surfaces: a yarn touches a box edge without crossing it (the two faces of the edge disagree):"
                " move the box (shift) or the trim planes"
            )
    tris = np.concatenate(tris)
    points, tris = _weld(points, tris)
    info = {
        "ns": ns,
        "box": [[float(a), float(b)] for a, b in zip(lo, hi)],
        "shift": [float(x) for x in (shift if shift is not None else np.zeros(3))],
        "trimmed": bool(rve.trimmed),
        "periodic_x3": bool(rve.periodic_x3),
        "levels": levels,
        "h_min": h_min,
        "t_max": t_coarse,
        "contact_leaves": [f.n_contact_leaves for f in forests],
        "families": {k + 1: fam for g in rve.groups for k, fam in zip(g.index, g.family)},
        "face_triangles": face_sizes,
        "interfaces": n_interfaces,
        "timings_s": {"adapt": t_adapt, "trim": t_trim, "faces": time.perf_counter() - t0 - t_adapt - t_trim},
    }
    contact = np.concatenate(contact)
    side_a = np.concatenate(side_a)
    touch = contact > 0
    keys, where = np.unique(np.stack([side_a[touch], contact[touch]], axis=1), axis=0, return_inverse=True)
    area = np.bincount(where.ravel(), weights=triangle_areas(points, tris[touch]), minlength=len(keys))
    info["contact_area"] = dict(sorted((f"{a_}-{b_}", float(x)) for (a_, b_), x in zip(keys.tolist(), area)))
    return SurfaceMesh(
        points, tris, side_a, np.concatenate(side_b), np.concatenate(kind), lo, hi, contact, info,
        tuple(forests),
    )


def _periodic_axes(rve: RVE) -> tuple:
    """The axes along which the box is a period: x1, x2, and x3 in a box periodic in x3."""
    return (0, 1, 2) if rve.periodic_x3 else (0, 1)


def _cap_boundaries(rve: RVE, points, tris, side_a, side_b, lo, hi):
    """Per box face ``(axis, 0 lo / 1 hi)``, the edges ``(v0, v1, k)`` where yarn ``k``'s surface
    (its own triangles, and the interfaces it shares as slave, reversed) ends on that face,
    directed as in the yarn's outward triangles; a yarn surface whose boundary leaves the box
    planes, or runs along a box edge, raises :class:`SurfaceError`."""
    planes = (0, 1, 2) if rve.trimmed else (0, 1)
    out = {(a, s): [] for a in (0, 1, 2) for s in (0, 1)}
    if not tris:
        return out
    t, sa, sb = np.concatenate(tris), np.concatenate(side_a), np.concatenate(side_b)
    for k in range(rve.n_yarns):
        own = np.concatenate([t[sa == k + 1], t[sb == k + 1][:, ::-1]])
        if not len(own):
            continue
        e = _boundary_edges(own)
        on = {(a, s): (points[e[:, 0], a] == v) & (points[e[:, 1], a] == v)
              for a in planes for s, v in ((0, lo[a]), (1, hi[a]))}
        if len(e) and not np.all(np.sum(list(on.values()), axis=0) == 1):
            raise SurfaceError(
                f"surfaces: yarn {k + 1} is cut along a box edge (or its boundary leaves the box planes):"
                " move the box (shift) or the trim planes"
            )
        for face, mask in on.items():
            out[face] += [(int(e0), int(e1), k) for e0, e1 in e[mask]]
    return out


def triangle_areas(points, tris) -> np.ndarray:
    """Area of every triangle, shape (T,)."""
    p = points[tris]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _tube_contacts(rve, offset, points, tris, own_tri):
    """Per yarn surface triangle, the yarn (1-based) all three of its vertices touch on the offset
    geometry, else 0."""
    if not len(tris):
        return np.zeros(0, dtype=np.int64)
    own = np.full(len(points), -1, dtype=np.int64)
    own[tris.ravel()] = np.repeat(own_tri, 3)
    rho, other = contact_measure(enlarged(rve, offset), points, own)
    touch = np.where(rho <= 1.0, other + 1, 0)[tris]
    same = (touch[:, 0] == touch[:, 1]) & (touch[:, 1] == touch[:, 2])
    return np.where(same, touch[:, 0], 0)


def _face_partners(points, lo_ids, hi_ids, b: int, c: int):
    """For each vertex ``hi_ids`` on a hi box face, the nearest of ``lo_ids`` on the opposite lo
    face by the in-plane coordinates ``(x_b, x_c)``: its position in ``lo_ids`` and the distance."""
    from scipy.spatial import cKDTree

    dist, j = cKDTree(points[lo_ids][:, [b, c]]).query(points[hi_ids][:, [b, c]])
    return j, dist


def _match_periodic(points, lo_loops, hi_loops, b: int, c: int, rtol: float = 1e-9):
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


def _weld(points, tris):
    """Merge points with identical coordinates (box edges and corners shared by faces)."""
    uniq, inv = np.unique(points, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)[tris]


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
    if len(np.unique(key, axis=0)) != len(t):
        raise SurfaceError("surface check: a triangle is stored twice")
    n = len(p)
    for k in range(s.n_regions):
        e = _directed_edges(s.region_triangles(k))
        fwd = e[:, 0] * n + e[:, 1]
        uniq, count = np.unique(fwd, return_counts=True)
        if (count != 1).any():
            raise SurfaceError(f"surface check: region {k}: an edge is used twice in one direction")
        missing = ~np.isin(uniq, e[:, 1] * n + e[:, 0])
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


# -- conforming interfaces (Fig. 20) ----------------------------------------------------------------
def _components(tris, open_edges=None) -> np.ndarray:
    """Connected component of each triangle (through shared edges; only through the edges
    marked in ``open_edges``, a mask in :func:`_directed_edges` order, when given)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(tris)
    e = np.sort(_directed_edges(tris), axis=1)
    owner = np.tile(np.arange(n), 3)
    key = e[:, 0] * (int(tris.max()) + 1) + e[:, 1]
    if open_edges is not None:
        e, owner, key = e[open_edges], owner[open_edges], key[open_edges]
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = owner[order][:-1][same], owner[order][1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _smooth_patch(tris, candidates: np.ndarray, patch: np.ndarray, rounds: int = 4) -> np.ndarray:
    """Break the 90-degree steps of a patch contour (Fig. 19) by adding, a few rounds, every
    triangle that has two of its edges on the patch (a notch): the contour loses its staircase
    corners and no node of the patch is removed. ``candidates`` are the indices of the
    triangles that may join (the yarn's free ones), ``patch`` a mask over them. Returns the
    indices of the grown patch."""
    sub = tris[candidates]
    if not len(sub):
        return candidates[:0]
    e = np.sort(_directed_edges(sub), axis=1)
    n = int(sub.max()) + 1
    key = (e[:, 0] * n + e[:, 1]).reshape(3, -1).T  # (T, 3) undirected edge keys
    patch = patch.copy()
    for _ in range(rounds):
        add = (np.isin(key, key[patch].ravel()).sum(axis=1) >= 2) & ~patch
        if not add.any():
            break
        patch |= add
    return candidates[patch]


def _zip_loops(points, P, Q):
    """Triangulate the strip between two closed loops walked in the same direction: the
    triangles contain every edge ``P[i] -> P[i+1]`` and every edge ``Q[j+1] -> Q[j]``. Greedy: at
    each step advance the loop whose new diagonal is shorter."""
    n, m = len(P), len(Q)
    j0 = int(np.argmin(np.linalg.norm(points[Q] - points[P[0]], axis=1)))
    Q = np.roll(Q, -j0)
    out = []
    i = j = 0
    while i < n or j < m:
        pi, pn = P[i % n], P[(i + 1) % n]
        qj, qn = Q[j % m], Q[(j + 1) % m]
        if j == m or (i < n and np.linalg.norm(points[pn] - points[qj]) <= np.linalg.norm(points[qn] - points[pi])):
            out.append((pi, pn, qj))
            i += 1
        else:
            out.append((pi, qn, qj))
            j += 1
    return np.array(out, dtype=np.int64)


def _zip_chains(points, P, Q):
    """Triangulate the strip between two open chains walked in the same direction, from the
    segment ``P[0] Q[0]`` to the segment ``P[-1] Q[-1]``: the triangles contain every edge
    ``P[i] -> P[i+1]`` and every edge ``Q[j+1] -> Q[j]``. Greedy, as :func:`_zip_loops`."""
    out = []
    i = j = 0
    n, m = len(P) - 1, len(Q) - 1
    while i < n or j < m:
        if j == m or (i < n and np.linalg.norm(points[P[i + 1]] - points[Q[j]])
                      <= np.linalg.norm(points[Q[j + 1]] - points[P[i]])):
            out.append((P[i], P[i + 1], Q[j]))
            i += 1
        else:
            out.append((P[i], Q[j + 1], Q[j]))
            j += 1
    return np.array(out, dtype=np.int64)


def _planes_of(points, ids, lo, hi) -> list[set]:
    """The box planes ``(axis, 0 lo / 1 hi)`` each vertex lies on."""
    return [{(a, s_) for a in range(3) for s_, v in ((0, lo[a]), (1, hi[a])) if points[i, a] == v} for i in ids]


def _contour(points, patch_tris, cut_keys, lo, hi):
    """The contour of a contact patch: its boundary edges less those where the yarn ends on a
    box plane, as ``(paths, closed)``: one closed loop, or chains whose ends all lie on box
    planes (a patch cut by a plane: one chain where the plane cuts off one side of it, two
    where it cuts a band out of it); ``None`` otherwise."""
    e = _boundary_edges(patch_tris)
    n = len(points)
    e = e[~np.isin(e[:, 0] * n + e[:, 1], cut_keys)]
    try:
        paths = _face_paths(e)
    except SurfaceError:
        return None
    if not paths:
        return None
    if paths[0][1]:
        return ([paths[0][0]], True) if len(paths) == 1 else None
    if any(closed or not all(_planes_of(points, [ids[0], ids[-1]], lo, hi)) for ids, closed in paths):
        return None
    return [ids for ids, _ in paths], False


def _zip_contours(points, P, Q, lo, hi):
    """The strip from the slave's contour ``P`` to the master's ``Q`` (reversed, so that both run
    the same way), as :func:`_contour` gives them: between the two loops, or between each slave
    chain and the master chain whose ends are nearest (ends on the same box planes); ``None``
    where the chains do not pair up."""
    (P, closed), Q = P, [q[::-1] for q in Q[0]]
    if closed:
        return _zip_loops(points, P[0], Q[0])
    if len(P) != len(Q):
        return None
    out, used = [], set()
    for p in P:
        d = [np.linalg.norm(points[[p[0], p[-1]]] - points[[q[0], q[-1]]], axis=1).sum() for q in Q]
        j = int(np.argmin(d))
        q = Q[j]
        ends = _planes_of(points, [p[0], q[0], p[-1], q[-1]], lo, hi)
        if (j in used or d[j] > np.linalg.norm(points[[p[0], p[-1]]] - points[[q[-1], q[0]]], axis=1).sum()
                or not ends[0] & ends[1] or not ends[2] & ends[3]):
            return None
        used.add(j)
        out.append(_zip_chains(points, p, q))
    return np.concatenate(out)


def _periodic_pairs(points, tris, lo, hi, axes=(0, 1), rtol: float = 1e-9) -> np.ndarray:
    """Pairs ``(t, t')`` of yarn surface triangles on opposite periodic box faces (normal to one
    of ``axes``) that end on the same edge up to the period: ``t`` has an edge on the lo face,
    ``t'`` that edge moved by the period on the hi face (its vertices the lo edge's partners by
    :func:`_face_partners`; each yarn has vertices of its own, so the pair is of one yarn).
    Shape (P, 2)."""
    e = np.sort(_directed_edges(tris), axis=1)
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


def _periodic_agree(idx, pairs):
    """The triangles ``idx`` less those whose periodic partner (:func:`_periodic_pairs`) is not
    among them: of two triangles ending on the same periodic edge, both or neither remain."""
    if not len(pairs) or not len(idx):
        return idx
    mask = np.zeros(int(max(idx.max(), pairs.max())) + 1, dtype=bool)
    mask[idx] = True
    mask[pairs[mask[pairs[:, 0]] != mask[pairs[:, 1]]].ravel()] = False
    return np.nonzero(mask)[0]


def _plane_touches(tris, idx, at_plane, plane_v):
    """The slave triangles ``idx`` to remove, less those that touch a periodic plane at a vertex
    only where no removed triangle has an edge on the plane: the removed region then reaches a
    plane along its edges or not at all, and its contour does not zigzag along the plane (on it,
    off it, on it), which would give a strip with an edge in the plane, folded onto the box
    face. (The triangles kept are not paired across the period: only the edges on the plane
    are, so both faces stay alike.)"""
    if not len(idx):
        return idx
    edge_v = _plane_edge_vertices(tris, idx, at_plane, plane_v)
    lone = ~at_plane[idx] & (plane_v[idx] & ~edge_v[tris[idx]]).any(axis=1)
    return idx[~lone]


def _plane_edge_vertices(tris, idx, at_plane, plane_v):
    """Mask over the vertices: those on a periodic plane of the triangles ``idx`` that have an
    edge on it (``at_plane``), i.e. the ends of their plane edges."""
    mask = np.zeros(int(tris.max()) + 1, dtype=bool)
    sub = idx[at_plane[idx]]
    mask[tris[sub][plane_v[sub]]] = True
    return mask


def _improve_strip(points, strip, first_loop, passes: int = 8):
    """Lawson flips inside a zipped strip: an edge shared by two strip triangles is flipped when
    that raises the smaller of their smallest angles, keeps both normals on the same side (no
    fold) and leaves every triangle with nodes on both loops (a triangle of three nodes of one
    contour could lie on that contour's own surface). The strip's boundary edges, hence its
    orientation and neighbours, do not change. ``first_loop`` holds the nodes of one loop."""
    strip = [tuple(int(v) for v in t) for t in strip]
    on_first = set(int(v) for v in first_loop)

    def spans(t):
        k = sum(v in on_first for v in t)
        return 0 < k < 3

    def min_angle(t):
        return triangle_angles(points, np.array([t])).min()

    def normal(t):
        p = points[list(t)]
        return np.cross(p[1] - p[0], p[2] - p[0])

    for _ in range(passes):
        edges = {}
        for ti, t in enumerate(strip):
            for k in range(3):
                edges.setdefault((t[k], t[(k + 1) % 3]), ti)
        flipped = False
        for (u, v), ti in list(edges.items()):
            tj = edges.get((v, u))
            if tj is None or ti > tj:
                continue
            t1, t2 = strip[ti], strip[tj]
            if u not in t1 or v not in t1 or u not in t2 or v not in t2:
                continue  # changed by an earlier flip in this pass
            w1 = next(x for x in t1 if x not in (u, v))  # t1 has u -> v, t2 has v -> u
            w2 = next(x for x in t2 if x not in (u, v))
            if w1 == w2 or (w1, w2) in edges or (w2, w1) in edges:
                continue
            n1, n2 = (u, w2, w1), (v, w1, w2)
            if not (spans(n1) and spans(n2)):
                continue
            if np.dot(normal(n1), normal(n2)) <= 0 or np.dot(normal(n1), normal(t1) + normal(t2)) <= 0:
                continue
            if min(min_angle(n1), min_angle(n2)) > min(min_angle(t1), min_angle(t2)) + 1e-9:
                strip[ti], strip[tj] = n1, n2
                edges[(w2, w1)], edges[(w1, w2)] = ti, tj
                flipped = True
        if not flipped:
            break
    return np.array(strip, dtype=np.int64)


def _conform_contacts(points, tris, own, contact, family, lo, hi, axes=(0, 1)):
    """Make each contact a shared interface (Fig. 20). The master yarn keeps its contact patch,
    its contour smoothed (Fig. 19, :func:`_smooth_patch`), as the interface (side_a master,
    side_b slave); the slave's own patch is removed and the hole is closed by a strip zipped from
    its edge to the master patch's contour. The master of a pair is the yarn of the lower family
    code (warp, then weft, then binder), then of the lower index.

    A patch cut by a box plane has an open contour, chains from plane to plane, and the strip
    joins each slave chain to its master chain. At the periodic planes (normal to ``axes``: x1,
    x2, and x3 in a box periodic in x3) the piece at the lo face and its continuation at the hi
    face must agree where they meet the plane (the hi face is the lo face moved by the period):
    of two triangles ending on the same edge up to the period, both or neither are in a patch
    (:func:`_periodic_agree`; the slave's ring along the plane follows the same rule on both
    faces, and leaves the triangles that touch the plane at a lone vertex,
    :func:`_plane_touches`), and where one of the two pieces is skipped, the other is undone
    too. Patches next to an interface already made, or whose contours do not pair up, keep
    their resin gap (counted as skipped).

    Returns the tube triangles with ``side_b``, ``contact``, ``side_a`` and ``kind`` (all new
    arrays; the strips are :data:`STRIP`) and the counts ``{"conforming": n, "skipped": m}``."""
    side_b = np.zeros(len(tris), dtype=np.int64)
    drop = np.zeros(len(tris), dtype=bool)
    strips = {}  # piece number -> (slave, strip triangles)
    applied = {}  # piece number -> (master patch, slave patch): the interfaces made
    # The edges where a yarn surface ends on a box plane (its cap boundary): a patch cut by a
    # plane has an open contour, from the plane to the plane.
    cut = _boundary_edges(tris)
    cut_keys = np.concatenate([cut[:, 0] * len(points) + cut[:, 1], cut[:, 1] * len(points) + cut[:, 0]])
    periodic = _periodic_pairs(points, tris, lo, hi, axes)
    at_plane = np.zeros(len(tris), dtype=bool)  # the triangles with an edge on a periodic plane
    at_plane[periodic.ravel()] = True
    on = np.zeros(len(points), dtype=bool)
    for ax in axes:
        on |= (points[:, ax] == lo[ax]) | (points[:, ax] == hi[ax])
    plane_v = on[tris]  # (T, 3): which vertices of each triangle lie on a periodic plane
    counts = {"conforming": 0, "skipped": 0}
    touched = np.zeros(len(points), dtype=bool)
    pairs = {(int(o), int(c) - 1) for o, c in zip(own[contact > 0], contact[contact > 0])}
    n_pieces = 0
    for a, b in sorted(pairs):
        if (family[a], a) > (family[b], b) or (b, a) not in pairs:
            continue  # visit each pair once, from its master
        free = ~drop & (side_b == 0)
        cand_a, cand_b = np.nonzero((own == a) & free)[0], np.nonzero((own == b) & free)[0]
        ia = _periodic_agree(_smooth_patch(tris, cand_a, contact[cand_a] == b + 1), periodic)
        # The slave's nodes close to the contour go too (one ring of triangles around its
        # patch), so that the strip to the master's contour is not a wall as thin as the gap.
        # Along a periodic plane the ring is the triangles whose edge on the plane touches the
        # patch's own edges on it, the same rule on both faces.
        ib = _periodic_agree(_smooth_patch(tris, cand_b, contact[cand_b] == a + 1), periodic)
        edge_v = _plane_edge_vertices(tris, ib, at_plane, plane_v)
        ring = np.where(at_plane[cand_b], (edge_v[tris[cand_b]] & plane_v[cand_b]).any(axis=1),
                        np.isin(tris[cand_b], tris[ib]).any(axis=1))
        ib = _plane_touches(tris, np.union1d(ib, cand_b[ring]), at_plane, plane_v)
        if not len(ia) or not len(ib):
            counts["skipped"] += 1
            continue
        ca, cb = _components(tris[ia]), _components(tris[ib])
        cent_b = [points[tris[ib[cb == k]]].mean(axis=(0, 1)) for k in range(cb.max() + 1)]
        for k in range(ca.max() + 1):
            pa = ia[ca == k]
            centre = points[tris[pa]].mean(axis=(0, 1))
            kb = int(np.argmin([np.linalg.norm(c - centre) for c in cent_b]))
            pb = ib[cb == kb]
            # A patch next to an interface or hole already made (their contours would share
            # nodes) keeps its gap.
            if touched[tris[pa]].any() or touched[tris[pb]].any() or drop[pb].any():
                counts["skipped"] += 1
                continue
            contour_a = _contour(points, tris[pa], cut_keys, lo, hi)
            contour_b = _contour(points, tris[pb], cut_keys, lo, hi)
            if contour_a is None or contour_b is None or contour_a[1] != contour_b[1]:
                counts["skipped"] += 1
                continue
            strip = _zip_contours(points, contour_b, contour_a, lo, hi)
            if strip is None:
                counts["skipped"] += 1
                continue
            strips[n_pieces] = (b, _improve_strip(points, strip, np.concatenate(contour_b[0])))
            applied[n_pieces] = (pa, pb)
            side_b[pa] = b + 1
            drop[pb] = True
            touched[tris[pa]] = True
            touched[tris[pb]] = True
            n_pieces += 1
    # Two triangles that end on the same periodic edge must end up alike (both plain yarn
    # surface, both interface with the same yarn, or both replaced by a strip): otherwise undo
    # the interfaces that made them differ, until none does (each round undoes at least one).
    piece_of = np.full(len(tris), -1, dtype=np.int64)
    for k, (pa, pb) in applied.items():
        piece_of[pa] = piece_of[pb] = k
    while len(periodic):
        status = np.where(drop, -1, side_b)
        bad = periodic[status[periodic[:, 0]] != status[periodic[:, 1]]].ravel()
        undo = np.unique(piece_of[bad])
        undo = undo[undo >= 0]
        if not len(undo):
            if len(bad):
                raise AssertionError("surfaces: a periodic edge differs with no interface to undo")  # pragma: no cover
            break
        for k in undo.tolist():
            pa, pb = applied.pop(k)
            side_b[pa], drop[pb] = 0, False
            piece_of[pa] = piece_of[pb] = -1
            del strips[k]
            counts["skipped"] += 1
    counts["conforming"] = len(applied)
    keep = ~drop
    new_t = [tris[keep]] + [t for _, t in strips.values()]
    new_a = [own[keep] + 1] + [np.full(len(t), k + 1) for k, t in strips.values()]
    new_b = [side_b[keep]] + [np.zeros(len(t), dtype=np.int64) for _, t in strips.values()]
    new_c = [contact[keep]] + [np.zeros(len(t), dtype=np.int64) for _, t in strips.values()]
    new_k = [np.zeros(int(keep.sum()), dtype=np.int64)] + [np.full(len(t), STRIP) for _, t in strips.values()]
    return (
        np.concatenate(new_t), np.concatenate(new_b), np.concatenate(new_c), np.concatenate(new_a),
        np.concatenate(new_k), counts,
    )
