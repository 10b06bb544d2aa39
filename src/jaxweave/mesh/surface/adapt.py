"""Step 2: each yarn's parameter-space forest, refined where it meets a neighbour or nears a box plane
(Figs. 15-17), then 2:1 balanced.
"""

from __future__ import annotations

import numpy as np

from ...inflate.grid import group_lengths
from ...rve import RVE
from ..quadtree import uniform_forest
from ..sample import contact_measure, enlarged, perimeter, surface_points
from .base import SurfaceError, YarnForest, rve_box

__all__ = ["box_shift", "coarse_sizes", "adapt_forests"]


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


#: A box plane meets a yarn that runs across it at more than this angle from square (degrees) only
#: where no other place is free: such a cut runs along the yarn (the section it leaves on the face
#: is over twice as long as the yarn is thick), in thin slivers of yarn and resin. The way out, a
#: plane through a parallel yarn's centre line, costs thin cap and face triangles at the box edges
#: (4.9 degrees on the layer-to-layer preset at ns 4, against 28), so it is kept for the steep cuts
#: (the orthogonal preset's binder legs: 83 degrees; layer-to-layer's binders: 56, left as they are).
STEEP_CUT = 60.0


def _radius(g) -> np.ndarray:
    sec = g.yarns.section
    r = np.maximum(np.asarray(sec.a).max(axis=1), np.asarray(sec.b).max(axis=1))
    return r * np.asarray(sec.scale).max(axis=(1, 2))


def _steep_spans(g, ax: int) -> list:
    """The ``x_ax`` extents (grown by the yarn's radius) of the parts of the group's yarns, which
    run along ``ax``, that a plane ``x_ax = const`` would cut at more than :data:`STEEP_CUT` from
    square: each spine chord, or tangent at its ends, tilted that far from ``e_ax``."""
    pts, der = np.asarray(g.yarns.spine.points), np.asarray(g.yarns.spine.derivs)
    cos = np.cos(np.radians(STEEP_CUT))

    def steep(v):
        return np.abs(v[..., ax]) < cos * np.linalg.norm(v, axis=-1)

    chord = np.diff(pts, axis=1)
    bad = steep(chord) | steep(der[:, :-1]) | steep(der[:, 1:])
    r = _radius(g)
    k, j = np.nonzero(bad)
    x0, x1 = np.minimum(pts[k, j, ax], pts[k, j + 1, ax]), np.maximum(pts[k, j, ax], pts[k, j + 1, ax])
    return list(zip(x0 - r[k], x1 + r[k]))


def _free_arcs(spans, lo: float, L: float) -> list:
    """The gaps ``(width, start)`` left on the circle ``[lo, lo + L)`` by the intervals ``spans``
    (none when they cover it all)."""
    if not spans:
        return [(L, 0.0)]
    ivs = sorted(((a - lo) % L, (a - lo) % L + (b - a)) for a, b in spans)
    merged = [list(ivs[0])]
    for a, b in ivs[1:]:
        if a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    gaps = [(merged[i + 1][0] - merged[i][1], merged[i][1]) for i in range(len(merged) - 1)]
    gaps.append((merged[0][0] + L - merged[-1][1], merged[-1][1]))
    return [(w, s) for w, s in gaps if w > 0]


def _clearance(x: float, spans, L: float) -> float:
    """How far ``x`` lies from the nearest of the intervals ``spans`` on a circle of length ``L``
    (negative inside one; infinite with none)."""
    out = np.inf
    for a, b in spans:
        d = (x - a) % L
        out = min(out, -1.0 if d <= b - a else min(d - (b - a), L - d))
    return out


def box_shift(rve: RVE) -> np.ndarray:
    """A translation of the periodic box in x1 and x2 after which the box planes cut the yarns
    square where they can: each plane goes, in this order of preference,

    1. into the middle of the widest gap between the transverse extents of the yarns running
       parallel to it and the steep parts (:data:`STEEP_CUT`) of the yarns running across it,
       such as a binder's through-thickness leg;
    2. through the centre line of a parallel yarn outside those steep parts (a lengthwise cut,
       but square to the yarn's surface), the one farthest from them;
    3. into the widest gap between the parallel yarns alone;
    4. through the centre line of the first parallel yarn.

    (The cell stays a valid RVE: any translate of a period is one.) Raises
    :class:`SurfaceError` when a yarn spans the whole period."""
    lo, hi = np.asarray(rve.lo, dtype=float), np.asarray(rve.hi, dtype=float)
    L = hi - lo
    shift = np.zeros(3)
    for ax in (0, 1):
        spans, centres, steep = [], [], []
        for g in rve.groups:
            if g.transverse_axis != ax:
                steep += _steep_spans(g, ax)
                continue
            pts = np.asarray(g.yarns.spine.points)[:, :, ax]
            centres += list(pts.mean(axis=1))
            r = _radius(g)
            spans += list(zip(pts.min(axis=1) - r, pts.max(axis=1) + r))
        if not spans:
            continue
        if any(b - a >= L[ax] for a, b in spans):
            raise SurfaceError(f"surfaces: a yarn spans the whole period along x{ax + 1}: no box plane avoids it")
        gaps = _free_arcs(spans + steep, lo[ax], L[ax])
        clear = [_clearance(c, steep, L[ax]) for c in centres]
        if gaps:
            width, start = max(gaps)
            shift[ax] = (start + width / 2) % L[ax]
        elif max(clear) > 0:
            shift[ax] = (centres[int(np.argmax(clear))] - lo[ax]) % L[ax]
        elif gaps := _free_arcs(spans, lo[ax], L[ax]):
            width, start = max(gaps)
            shift[ax] = (start + width / 2) % L[ax]
        else:
            shift[ax] = (centres[0] - lo[ax]) % L[ax]
    return shift


def coarse_sizes(rve: RVE, ns: int) -> np.ndarray:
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
    lo, hi = rve_box(rve, shift, margin)
    yarns = [rve.yarn(k) for k in range(rve.n_yarns)]
    t_max = coarse_sizes(rve, ns)
    length = np.zeros(rve.n_yarns)
    for g, lg in zip(rve.groups, group_lengths(rve)):
        length[np.asarray(g.index)] = np.asarray(lg)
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
