"""From a weave to a labelled, oriented, checked tetrahedral mesh and its report."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .material import fibre_frames
from .periodic import PeriodicConstraints, node_partners, periodic_constraints
from .volume import (
    MESH_OFFSET,
    TetMesh,
    _envelope_length,
    _geometric_volumes,
    check_mesh,
    quality_summary,
    tetrahedralize_box,
)

__all__ = ["MeshResult", "mesh_rve", "mesh_weave"]


class MeshResult:
    """The mesh, its per-tet quality, the periodic constraints (or None), the report and the
    (contact-free) RVE it was made from."""

    def __init__(self, mesh: TetMesh, quality: np.ndarray, periodic: PeriodicConstraints | None, report: dict, rve):
        self.mesh, self.quality, self.periodic, self.report, self.rve = mesh, quality, periodic, report, rve


def _noop(stage: str) -> None:
    pass


def mesh_rve(rve, n_bins: int = 8, periodic: bool = True, progress=_noop, **volume_options) -> MeshResult:
    """Mesh a (contact-free) RVE: :func:`tetrahedralize_box`, fibre frames and material bins,
    quality, validity checks, periodic constraints. ``progress(stage)`` is called before each
    stage. Returns a :class:`MeshResult` whose ``report`` follows DESIGN.md section 3."""
    timings = {}
    progress("tetrahedra")
    mesh = tetrahedralize_box(rve, **volume_options)
    timings.update(mesh.info["timings_s"])
    t0 = time.perf_counter()
    progress("fibre frames")
    family, frame, material = fibre_frames(rve, mesh.centroids(), mesh.region, n_bins)
    mesh = replace(mesh, family=family, frame=frame, material=material)
    timings["fibre_frames"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    progress("checks")
    checks = check_mesh(mesh)
    quality = mesh.quality()
    axes = (0, 1, 2) if rve.periodic_x3 else (0, 1)
    constraints = periodic_constraints(mesh, axes) if periodic else None
    timings["checks_and_periodic"] = time.perf_counter() - t0

    box = float(np.prod(mesh.hi - mesh.lo))
    geo = _geometric_volumes(rve, mesh.lo, mesh.hi)[1:]
    packing = np.zeros(rve.n_yarns)
    for g in rve.groups:
        packing[list(g.index)] = np.asarray(g.packing)
    meshed = mesh.region_volumes(rve.n_yarns + 1)[1:]
    report = {
        "box": [[float(a), float(b)] for a, b in zip(mesh.lo, mesh.hi)],
        "n_points": mesh.n_points,
        "n_tets": mesh.n_tets,
        "n_tets_per_region": np.bincount(mesh.region, minlength=rve.n_yarns + 1).tolist(),
        "volume_fraction": {
            "yarn": float(geo.sum() / box),
            "fibre": float((packing * geo).sum() / box),
            "yarn_meshed": float(meshed.sum() / box),
            "fibre_meshed": float((packing * meshed).sum() / box),
        },
        "yarn_volume": {"geometric": geo.tolist(), "meshed": meshed.tolist()},
        "quality": quality_summary(quality),
        "checks": checks,
        "periodic_equations": 0 if constraints is None else int(len(constraints.slave)),
        "periodic_node_partners": node_partners(mesh, axes),
        "material_bins": int(n_bins),
        "mesher": {k: v for k, v in mesh.info.items() if k != "timings_s"},
        "timings_s": {k: round(float(v), 3) for k, v in timings.items()},
    }
    return MeshResult(mesh, quality, constraints, report, rve)


def mesh_weave(
    weave,
    params=None,
    path: str = "offset",
    offset=None,
    master=None,
    trim_x3=None,
    periodic_x3: bool = False,
    check_samples: int = 2000,
    progress=_noop,
    surfaces: dict | None = None,
    **mesh_options,
) -> MeshResult:
    """Build the RVE of ``weave``, make it contact-free (2.6), mesh it; the report also holds the
    contact counts, the contact-free penetration check and the geometry stage timings.

    ``offset`` is the detection offset of the contact-free geometry (2.2), the resin gap left at
    each contact. Default: for fTetWild (``mesher="tetwild"``, the default) :data:`MESH_OFFSET`
    (0.75) times the envelope, since a gap much thinner than the envelope is what fTetWild
    cannot resolve in reasonable time; for gmsh the contact-free default (2% of the smallest
    radius).

    ``surfaces`` (options of :func:`jaxweave.mesh.surface.build_surfaces`, e.g. ``{"ns": 3,
    "levels": 1}``) meshes the surface stage's conforming surface, shared contact interfaces
    included, instead of the sampled tubes; ``{}`` takes its defaults. ``mesher="gmsh"`` (the
    periodic route: the surface kept node for node) implies it."""
    from ..contact import detect_contacts
    from ..inflate import inflate_until_contact, surface_penetration
    from ..rve import build_rve

    t0 = time.perf_counter()
    progress("geometry")
    rve = build_rve(weave, params, path=path, trim_x3=trim_x3, periodic_x3=periodic_x3)
    if offset is None and mesh_options.get("mesher", "tetwild") == "tetwild":
        offset = MESH_OFFSET * _envelope_length(mesh_options.get("envelope"), rve.min_radius())
    t1 = time.perf_counter()
    progress("contact-free geometry")
    res = inflate_until_contact(rve, offset=offset, master=master)
    t2 = time.perf_counter()
    progress("contacts")
    contacts = detect_contacts(rve, weave)
    depth, _ = surface_penetration(res.rve, res.pairs, n_samples=check_samples)
    t3 = time.perf_counter()
    if mesh_options.get("mesher") == "gmsh" and surfaces is None:
        surfaces = {}
    surface_info = None
    if surfaces is not None:
        from .surface import build_surfaces, check_surface

        progress("surface stage")
        surf = build_surfaces(res.rve, **surfaces)
        check_surface(surf)
        mesh_options["surface"] = surf
        surface_info = {k: surf.info[k] for k in ("ns", "levels", "box", "shift", "interfaces", "timings_s")}
        surface_info["n_triangles"] = int(len(surf.triangles))
    t4 = time.perf_counter()
    out = mesh_rve(res.rve, progress=progress, **mesh_options)
    out.report = {
        "preset": weave.name,
        "n_yarns": rve.n_yarns,
        "families": rve.families(),
        **out.report,
        "contacts": contacts.counts,
        "max_penetration": float(depth.max()) if len(depth) else 0.0,
        "inflate": res.to_dict(),
    }
    if surface_info is not None:
        out.report["surfaces"] = surface_info
    out.report["timings_s"] = {
        "build": round(t1 - t0, 3),
        "inflate": round(t2 - t1, 3),
        "contacts": round(t3 - t2, 3),
        "surface_stage": round(t4 - t3, 3),
        **out.report["timings_s"],
    }
    return out
