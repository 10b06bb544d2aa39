"""The surface stage as one call: :func:`build_surfaces`, steps 1 to 5 of :mod:`jaxweave.mesh.surface`.
"""

from __future__ import annotations

import time

import numpy as np

from ...rve import RVE
from .adapt import adapt_forests, box_shift, coarse_sizes
from .base import SurfaceError, SurfaceMesh, periodic_axes, rve_box, triangle_areas
from .check import match_periodic, weld
from .contacts import WEDGE_ANGLE, conform_contacts, open_wedges, tube_contacts
from .faces import cap_boundaries, edge_points, face_border, face_mesh, face_paths
from .trim import trimmed_yarn

__all__ = ["build_surfaces"]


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
    wedge_angle: float | None = WEDGE_ANGLE,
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
        conforming: make every contact a shared interface (Fig. 20, :func:`conform_contacts`);
            ``False`` leaves the resin gap of the contact-free input at every contact.
        wedge_angle: with ``conforming``, smooth the strips' slave loops and open the resin wedge
            along every contact contour to at least this angle (degrees, in (0, 45]) by moving
            the slave's strip nodes into the slave (:func:`open_wedges`; default
            :data:`WEDGE_ANGLE`, 25); ``None`` keeps the strips as they are zipped.
    """
    if rve.trimmed and x3_margin not in (None, 0.0):
        raise ValueError(f"surfaces: x3_margin: the box is trimmed in x3 and used as it is, got {x3_margin}")
    if wedge_angle is not None and not (np.isfinite(wedge_angle) and 0 < wedge_angle <= 45):
        raise ValueError(f"surfaces: wedge_angle must be an angle in (0, 45] degrees or None, got {wedge_angle}")
    t0 = time.perf_counter()
    if isinstance(shift, str):
        if shift != "auto":
            raise ValueError(f"surfaces: shift must be 'auto', None or a 3-vector, got {shift!r}")
        shift = box_shift(rve)
    if x3_margin is None:
        x3_margin = 0.0 if rve.trimmed else float(coarse_sizes(rve, ns).min())
    if not np.isfinite(x3_margin) or x3_margin < 0:
        raise ValueError(f"surfaces: x3_margin must be a finite length >= 0, got {x3_margin}")
    lo, hi = rve_box(rve, shift, x3_margin)
    forests = adapt_forests(rve, ns, levels, offset, band, shift, x3_margin)
    t_adapt = time.perf_counter() - t0
    h_min = min(f.h_min for f in forests)
    t_coarse = min(f.t_max for f in forests)

    pts, tris, side_a, side_b, kind, contact = [], [], [], [], [], []
    off = 0
    z_extent = [np.inf, -np.inf]
    for yf in forests:
        p, t, (z0, z1) = trimmed_yarn(rve, yf.index, yf, snap * yf.h_min, lo, hi)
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
    n_opened = 0
    if tris:
        own = np.concatenate(side_a) - 1
        contact.append(tube_contacts(rve, forests[0].offset, points, np.concatenate(tris), own))
        if conforming:
            family = {k: fam for g in rve.groups for k, fam in zip(g.index, g.family)}
            t_all, b_all, c_all, a_all, k_all, n_interfaces = conform_contacts(
                points, np.concatenate(tris), own, contact[0], family, lo, hi, periodic_axes(rve)
            )
            tris, side_a, side_b, contact, kind = [t_all], [a_all], [b_all], [c_all], [k_all]
            if wedge_angle is not None:
                points, t_all, n_opened = open_wedges(points, t_all, a_all, b_all, k_all, lo, hi, wedge_angle)
                tris = [t_all]
    edges_by_face = cap_boundaries(rve, points, tris, side_a, side_b, lo, hi)
    t_trim = time.perf_counter() - t0 - t_adapt
    edge_pts = edge_points(lo, hi, t_coarse)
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
                mine = face_paths([(e0, e1) for e0, e1, y in edges if y == k])
                found += mine
                owners += [k] * len(mine)
            paths[s_] = (found, owners)
        # The x1 and x2 faces (and untrimmed x3 faces, which no yarn reaches): the hi face is the
        # lo face's triangulation moved by the period, its yarn vertices matched to the lo face's.
        periodic = a in periodic_axes(rve) or not rve.trimmed
        if periodic:
            partner = match_periodic(points, [ids for ids, _ in paths[0][0]], [ids for ids, _ in paths[1][0]], b, c)
        meshes = {}
        for s_, value in ((0, lo[a]), (1, hi[a])):
            if periodic and s_ == 1:
                continue
            found, owners = paths[s_]
            ends = np.unique([int(x) for ids, closed in found if not closed for x in (ids[0], ids[-1])])
            border_xy, border_ids, keys = face_border(points, a, value, lo, hi, edge_pts, ends)
            meshes[s_] = face_mesh(points, a, border_xy, border_ids, found, owners, s_ == 0, h_far, quality)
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
    points, tris = weld(points, tris)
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
        "wedge_angle": wedge_angle,
        "wedge_nodes_moved": n_opened,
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
