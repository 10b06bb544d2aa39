"""The whole chain, weave -> RVE -> contact-free -> surfaces -> volume mesh, as the CLI, the batch
runner and the studies call it.

Each stage lives in its own module and knows nothing of the others' callers: :func:`jaxweave.build_rve`
(geometry), :func:`jaxweave.inflate.inflate_until_contact` (contact-free, 2.6),
:func:`jaxweave.mesh.surface.build_surfaces` (the surface stage, 2.3-2.4.1) and
:func:`jaxweave.mesh.volume.tetrahedralize_box` (tetrahedra, 2.4.2). This module chains them and
gathers what each reports; writing files is left to :mod:`jaxweave.io` and the CLI.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace

import numpy as np

from ._timing import StageTimes
from .contact import detect_contacts
from .inflate import InflateResult, inflate_until_contact, surface_penetration
from .mesh.material import fibre_frames
from .mesh.periodic import PeriodicConstraints, node_partners, periodic_constraints
from .mesh.surface import SurfaceError, SurfaceMesh, build_surfaces, check_surface
from .mesh.volume import (
    MESH_OFFSET,
    MESH_SURFACE,
    Auto,
    Gmsh,
    MeshError,
    MeshLimitError,
    TetMesh,
    TetWild,
    as_mesher,
    check_mesh,
    quality_summary,
    tetrahedralize_box,
)
from .mesh.volume.fit import geometric_volumes
from .mesh.volume.gmsh_route import gmsh_missing
from .mesh.volume.tetwild import envelope_length, mesh_box
from .properties import fibre_volume_fraction, yarn_volume_fraction
from .rve import build_rve, default_path
from .texgen import TexGenModel

__all__ = ["ContactFree", "Geometry", "MeshResult", "TexGenImport", "contact_free", "geometry", "import_texgen",
           "mesh_rve", "mesh_weave", "homogenise_weave_fft", "nominal_rve"]


def nominal_rve(source, params=None, path: str | None = None, trim_x3=None, periodic_x3: bool = False):
    """The nominal RVE of a source: a :class:`jaxweave.Weave` built by :func:`build_rve` (with these
    options), or a :class:`jaxweave.texgen.TexGenModel` as it was read (its yarns, box and trim are
    the file's: ``path``, ``trim_x3`` and ``periodic_x3`` do not apply). ``path=None`` is the
    weave's default (:func:`jaxweave.rve.default_path`)."""
    if isinstance(source, TexGenModel):
        if params is not None:
            raise ValueError("params: a TexGen model has no weave parameters to vary")
        return source.rve
    return build_rve(source, params, path=path, trim_x3=trim_x3, periodic_x3=periodic_x3)


def _weave(source):
    """The weave of a source (its contacts are classified by the coding), None for a TexGen model."""
    return None if isinstance(source, TexGenModel) else source


@dataclass
class ContactFree:
    """Inflate until contact (2.6) and its check: the result, and per candidate pair the deepest
    penetration and the smallest distance found by random surface sampling."""

    result: InflateResult
    depth: np.ndarray
    min_distance: np.ndarray


def contact_free(rve, offset=None, master=None, samples: int = 2000) -> ContactFree:
    """Inflate until contact (2.6) and check the result by random surface sampling (``samples``
    per yarn)."""
    res = inflate_until_contact(rve, offset=offset, master=master)
    depth, dmin = surface_penetration(res.rve, res.pairs, n_samples=samples)
    return ContactFree(res, depth, dmin)


@dataclass
class Geometry:
    """The geometry stage of a weave: the nominal RVE, its contact-free version, the surface
    stage's mesh (or None) and the summary that ``geometry.json`` holds."""

    rve: object
    contact_free: ContactFree
    surface: SurfaceMesh | None
    info: dict


def _noop(stage: str) -> None:
    pass


def geometry(weave, path: str | None = None, offset=None, master=None, samples: int = 4000, trim_x3=None,
             periodic_x3: bool = False, surfaces: dict | None = None, progress=_noop) -> Geometry:
    """Build the RVE of ``weave`` (a weave or a TexGen model: :func:`nominal_rve`), make it
    contact-free and check it, count the nominal contacts, and (with ``surfaces``, the options of
    :func:`build_surfaces`) run the surface stage."""
    times = StageTimes()
    progress("geometry")
    with times.stage("build"):
        rve = nominal_rve(weave, path=path, trim_x3=trim_x3, periodic_x3=periodic_x3)
    progress("contact-free geometry (inflate until contact)")
    with times.stage("inflate"):
        cf = contact_free(rve, offset, master, samples)
    res, depth, dmin = cf.result, cf.depth, cf.min_distance
    progress("contacts of the nominal geometry")
    with times.stage("contacts"):
        nominal = detect_contacts(rve, _weave(weave))
    r_min = rve.min_radius()
    info = {
        "preset": weave.name,
        "path": "texgen" if isinstance(weave, TexGenModel) else path or default_path(weave),
        "n_yarns": rve.n_yarns,
        "box": [[float(a), float(b)] for a, b in zip(rve.lo, rve.hi)],
        "nominal": {
            "yarn_volume_fraction": float(yarn_volume_fraction(rve)),
            "fibre_volume_fraction": float(fibre_volume_fraction(rve)),
            "max_penetration": nominal.to_dict()["max_penetration"],
            "contacts": nominal.counts,
        },
        "contact_free": {
            "yarn_volume_fraction": float(yarn_volume_fraction(res.rve)),
            "fibre_volume_fraction": float(fibre_volume_fraction(res.rve)),
            "max_penetration": float(depth.max()) if len(depth) else 0.0,
            "max_penetration_over_min_radius": float(depth.max() / r_min) if len(depth) else 0.0,
            "min_distance": float(dmin.min()) if len(dmin) else None,
            "check_samples_per_yarn": samples,
        },
        "inflate": res.to_dict(),
        "contacts": nominal.to_dict()["pairs"],
    }
    surf = None
    if surfaces is not None:
        progress("surface meshes")
        with times.stage("surfaces"):
            surf = build_surfaces(res.rve, **surfaces)
            stats = check_surface(surf)
        info["surfaces"] = {**surf.info, **stats}
    stages = times.to_dict()
    info["timings_s"] = {k: stages[k]["wall"] for k in ("build", "inflate", "surfaces") if k in stages}
    info["stages_s"] = stages
    return Geometry(rve, cf, surf, info)


class MeshResult:
    """The mesh, its per-tet quality, the periodic constraints (or None), the report and the
    (contact-free) RVE it was made from."""

    def __init__(self, mesh: TetMesh, quality: np.ndarray, periodic: PeriodicConstraints | None, report: dict, rve):
        self.mesh, self.quality, self.periodic, self.report, self.rve = mesh, quality, periodic, report, rve


def mesh_rve(rve, n_bins: int = 8, periodic: bool = True, progress=_noop, **volume_options) -> MeshResult:
    """Mesh a (contact-free) RVE: :func:`tetrahedralize_box`, fibre frames and material bins,
    quality, validity checks, periodic constraints. ``volume_options`` are
    :func:`tetrahedralize_box`'s (``size``, ``mesher``, ``surface``, ``time_limit``, ``threads``,
    ``memory_limit``). ``progress(stage)`` is called before each stage. Returns a
    :class:`MeshResult` whose ``report`` is what ``report.json`` holds (docs/mesh.md)."""
    timings = {}
    times = StageTimes()
    progress("tetrahedra")
    with times.stage("tetrahedra"):
        mesh = tetrahedralize_box(rve, **volume_options)
    timings.update(mesh.info["timings_s"])
    progress("fibre frames")
    with times.stage("fibre_frames"):
        family, frame, material = fibre_frames(rve, mesh.centroids(), mesh.region, n_bins)
    mesh = replace(mesh, family=family, frame=frame, material=material)
    progress("checks")
    with times.stage("checks_and_periodic"):
        checks = check_mesh(mesh)
        quality = mesh.quality()
        axes = (0, 1, 2) if rve.periodic_x3 else (0, 1)
        constraints = periodic_constraints(mesh, axes) if periodic else None
    stages = times.to_dict()
    timings["fibre_frames"] = stages["fibre_frames"]["wall"]
    timings["checks_and_periodic"] = stages["checks_and_periodic"]["wall"]

    box = float(np.prod(mesh.hi - mesh.lo))
    geo = geometric_volumes(rve, mesh.lo, mesh.hi)[1:]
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
        "quality": quality_summary(quality, mesh=mesh),
        "checks": checks,
        "periodic_equations": 0 if constraints is None else int(len(constraints.slave)),
        "periodic_node_partners": node_partners(mesh, axes),
        "material_bins": int(n_bins),
        "mesher": {k: v for k, v in mesh.info.items() if k != "timings_s"},
        "timings_s": {k: round(float(v), 3) for k, v in timings.items()},
        "stages_s": stages,
    }
    return MeshResult(mesh, quality, constraints, report, rve)


def mesh_weave(
    weave,
    params=None,
    path: str | None = None,
    offset=None,
    master=None,
    trim_x3=None,
    periodic_x3: bool = False,
    check_samples: int = 2000,
    progress=_noop,
    surfaces: dict | None = None,
    **mesh_options,
) -> MeshResult:
    """Build the RVE of ``weave`` (a weave or a TexGen model: :func:`nominal_rve`), make it
    contact-free (2.6), mesh it; the report also holds the
    contact counts, the contact-free penetration check and the geometry stage timings.

    ``mesher`` (in ``mesh_options``) picks the route: :class:`Auto` (``None`` or ``"auto"``, the
    default) runs the periodic route (gmsh on the surface stage's conforming surface) and, where
    it refuses (gmsh missing, a surface the surface stage cannot build, a region gmsh cannot
    fill), the robust route (fTetWild, the geometry made contact-free again with its offset);
    the report's ``route`` says which ran and why. ``"gmsh"`` / ``Gmsh(...)`` or ``"tetwild"`` /
    ``TetWild(...)`` run that route alone.

    ``offset`` is the detection offset of the contact-free geometry (2.2), the resin gap left at
    each contact. Default: for fTetWild :data:`MESH_OFFSET` (0.75) times its envelope, since a gap
    much thinner than the envelope is what fTetWild cannot resolve in reasonable time; for gmsh
    the contact-free default (2% of the smallest radius).

    ``surfaces`` (options of :func:`jaxweave.mesh.surface.build_surfaces`, e.g. ``{"ns": 2,
    "levels": 0}``) meshes the surface stage's conforming surface, shared contact interfaces
    included, instead of the sampled tubes; the options not given are
    :data:`jaxweave.mesh.volume.MESH_SURFACE`'s (ns 3, levels 1), as for ``jaxweave mesh``. The gmsh route implies it
    (the fTetWild fallback of :class:`Auto` meshes the tubes). ``mesh_options`` are those of
    :func:`mesh_rve`."""
    mesher = as_mesher(mesh_options.pop("mesher", None), default=Auto)
    chain = dict(params=params, path=path, offset=offset, master=master, trim_x3=trim_x3, periodic_x3=periodic_x3,
                 check_samples=check_samples, progress=progress, **mesh_options)
    if not isinstance(mesher, Auto):
        return _route(_mesh_weave(weave, mesher=mesher, surfaces=surfaces, **chain), mesher.name, None)
    t0 = time.perf_counter()
    reason = gmsh_missing()
    if reason is None:
        try:
            out = _mesh_weave(weave, mesher=mesher.gmsh, surfaces=surfaces, **chain)
        except MeshLimitError:
            raise
        except (MeshError, SurfaceError) as exc:
            reason = f"{type(exc).__name__}: {exc}"
        else:
            return _route(out, "auto", None)
    progress("the periodic route refused; falling back to fTetWild")
    spent = time.perf_counter() - t0
    out = _mesh_weave(weave, mesher=mesher.tetwild, surfaces=None, **chain)
    return _route(out, "auto", reason, seconds_before_fallback=round(spent, 3))


def _route(out: MeshResult, asked: str, fallback: str | None, **extra) -> MeshResult:
    """``out`` with its report's ``route``: the mesher asked for, the route that ran, why the
    periodic route was left (or None) and whether the same input gives the same mesh."""
    used = out.report["mesher"].get("mesher", "tetwild")
    out.report["route"] = {"mesher": asked, "used": used, "fallback": fallback,
                           "reproducible": bool(out.report["mesher"].get("deterministic", False)), **extra}
    return out


def _mesh_weave(weave, params, path, offset, master, trim_x3, periodic_x3, check_samples, progress, surfaces,
                mesher, **mesh_options) -> MeshResult:
    """:func:`mesh_weave` on one route (``mesher``: :class:`TetWild` or :class:`Gmsh`)."""
    times = StageTimes()
    progress("geometry")
    mesh_options["mesher"] = mesher
    with times.stage("build"):
        rve = nominal_rve(weave, params, path=path, trim_x3=trim_x3, periodic_x3=periodic_x3)
    if offset is None and isinstance(mesher, TetWild):
        offset = MESH_OFFSET * envelope_length(mesher.envelope, rve.min_radius())
    progress("contact-free geometry")
    with times.stage("inflate"):
        res = inflate_until_contact(rve, offset=offset, master=master)
    progress("contacts")
    with times.stage("contacts"):
        contacts = detect_contacts(rve, _weave(weave))
        depth, _ = surface_penetration(res.rve, res.pairs, n_samples=check_samples)
    if isinstance(mesher, Gmsh) and surfaces is None:
        surfaces = {}
    if surfaces is not None:  # the mesh's own surface settings, not the geometry command's
        surfaces = {**MESH_SURFACE, **surfaces}
    surface_info = None
    with times.stage("surface_stage"):
        if surfaces is not None:
            progress("surface stage")
            surf = build_surfaces(res.rve, **surfaces)
            check_surface(surf)
            mesh_options["surface"] = surf
            surface_info = {k: surf.info[k] for k in ("ns", "levels", "box", "shift", "interfaces", "timings_s")}
            surface_info["n_triangles"] = int(len(surf.triangles))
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
    stages = times.to_dict()
    out.report["timings_s"] = {
        **{k: stages[k]["wall"] for k in ("build", "inflate", "contacts", "surface_stage")},
        **out.report["timings_s"],
    }
    out.report["stages_s"] = {**stages, **out.report["stages_s"]}
    return out


def homogenise_weave_fft(weave, materials, shape=None, voxel: float | None = None, path: str | None = None, offset=None,
                         master=None, trim_x3=None, periodic_x3: bool = False, envelope: float | None = None,
                         size: float | None = None, rtol: float = 1e-6, progress=_noop) -> dict:
    """The effective stiffness of the geometry that ``jaxweave mesh`` meshes with these options
    (robust route), by the FFT scheme (:func:`jaxweave.spectral.homogenise_fft`) instead of a
    mesh: the contact-free RVE with the route's contact gap (``offset``, default :data:`MESH_OFFSET`
    times the envelope, ``envelope`` and ``size`` in smallest radii) in the mesher's box
    (:func:`jaxweave.mesh.volume.tetwild.mesh_box`), on ``shape`` voxels (default
    :func:`jaxweave.spectral.grid_shape` with voxels of ``voxel`` smallest radii, default
    :data:`jaxweave.spectral.DEFAULT_VOXEL_SIDE`).
    ``rtol``: the conjugate-gradient tolerance (1e-6 gives the constants of the 1e-10 solve,
    which gradients need, to 3e-8 on the orthogonal preset, in 40 % fewer iterations).
    Returns the stiffness, engineering constants, volume fractions and timings as a dict."""
    import jax

    from .materials import engineering_constants
    from .spectral import DEFAULT_VOXEL_SIDE, effective_stiffness, grid_shape, voxelise

    if shape is not None and voxel is not None:
        raise ValueError("shape, voxel: give the grid or the voxel side, not both")
    times = StageTimes()
    progress("geometry")
    with times.stage("build"):
        rve = nominal_rve(weave, path=path, trim_x3=trim_x3, periodic_x3=periodic_x3)
    r_min = rve.min_radius()
    if offset is None:
        offset = MESH_OFFSET * envelope_length(None if envelope is None else envelope * r_min, r_min)
    progress("contact-free geometry")
    with times.stage("inflate"):
        free = inflate_until_contact(rve, offset=offset, master=master).rve
    lo, hi = mesh_box(free, None if size is None else size * r_min)
    if shape is None:
        shape = grid_shape(lo, hi, (DEFAULT_VOXEL_SIDE if voxel is None else voxel) * r_min)
    progress(f"voxels ({'x'.join(map(str, shape))})")
    with times.stage("voxelise"):
        field = voxelise(free, materials, shape, lo, hi)
        fraction = float(field.fraction.mean())
    progress("six load cases (FFT)")
    with times.stage("solve"):
        c, iterations = jax.block_until_ready(effective_stiffness(field.stiffness, hi - lo, rtol=rtol, info=True))
        c = np.asarray(c)
    box_share = float(np.prod(free.hi - free.lo) / np.prod(hi - lo))
    stages = times.to_dict()
    return {
        "preset": weave.name,
        "method": "fft",
        "n_yarns": rve.n_yarns,
        "shape": list(shape),
        "n_voxels": int(np.prod(shape)),
        "box": [[float(a), float(b)] for a, b in zip(lo, hi)],
        "offset": float(offset),
        "stiffness": c.tolist(),
        "engineering_constants": engineering_constants(c),
        "solver": {"rtol": rtol, "cg_iterations": int(iterations)},
        "volume_fraction": {"yarn_voxels": fraction, "resin": 1.0 - fraction,
                            "yarn_exact": float(yarn_volume_fraction(free)) * box_share},
        "timings_s": {k: stages[k]["wall"] for k in stages},
        "stages_s": stages,
    }


@dataclass
class TexGenImport:
    """A TexGen model read and made contact-free: the model, its contact-free check and the summary
    that ``geometry.json`` holds."""

    model: object
    contact_free: ContactFree
    info: dict


def import_texgen(path: str, packing: float = 0.7, samples: int = 4000, envelope: float | None = None,
                  progress=_noop) -> TexGenImport:
    """Read a TexGen ``.tg3`` model, check its contacts and make it contact-free (2.6). ``envelope``
    (fTetWild's, in smallest radii) when it is to be meshed: the contact gaps are then tied to it,
    as ``jaxweave mesh`` ties them."""
    from .texgen import read_texgen

    times = StageTimes()
    with times.stage("read"):
        model = read_texgen(path, packing=packing)
    rve = model.rve
    progress("contacts of the TexGen geometry")
    with times.stage("contacts"):
        nominal = detect_contacts(rve)
    progress("contact-free geometry")
    r_min = rve.min_radius()
    offset = None if envelope is None else MESH_OFFSET * envelope_length(envelope * r_min, r_min)
    with times.stage("inflate"):
        cf = contact_free(rve, offset, None, samples)
    res, depth = cf.result, cf.depth
    info = {
        "model": os.path.abspath(path),
        "textile": model.name,
        "n_yarns": rve.n_yarns,
        "families": rve.families(),
        "box": [[float(a), float(b)] for a, b in zip(rve.lo, rve.hi)],
        "notes": model.notes,
        "texgen": {"yarn_volume_fraction": float(yarn_volume_fraction(rve)),
                   "max_penetration": nominal.to_dict()["max_penetration"], "contacts": nominal.counts},
        "contact_free": {"yarn_volume_fraction": float(yarn_volume_fraction(res.rve)),
                         "max_penetration": float(depth.max()) if len(depth) else 0.0},
        "inflate": res.to_dict(),
        "stages_s": times.to_dict(),
    }
    return TexGenImport(model, cf, info)


def mesh_imported(imp: TexGenImport, size: float, envelope: float, progress=_noop, **options) -> MeshResult:
    """Mesh a contact-free TexGen import (``size`` and ``envelope`` in smallest radii; ``options`` as
    for :func:`mesh_rve`), adding the mesh's summary to ``imp.info``. A mesh of yarns still
    overlapping after inflate would be wrong: that raises ``MeshError`` and meshes nothing."""
    from .mesh.volume import MeshError

    r_min = imp.model.rve.min_radius()
    left = imp.info["contact_free"]["max_penetration"]
    if left > 1e-6 * r_min:
        raise MeshError(f"contact-free check: {left:.3g} of penetration left after inflate until contact "
                        f"(tolerance {1e-6 * r_min:.3g}); not meshing this model (yarns.vtu shows the surfaces)")
    out = mesh_rve(imp.contact_free.result.rve, progress=progress, size=size * r_min,
                   mesher=TetWild(envelope=envelope * r_min), **options)
    imp.info["mesh"] = {k: out.report[k] for k in ("n_tets", "quality") if k in out.report}
    imp.info["mesh"]["stages_s"] = out.report["stages_s"]
    return out
