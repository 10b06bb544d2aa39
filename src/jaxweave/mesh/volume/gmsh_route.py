"""The periodic route (the paper's 2.3-2.4): gmsh fills the surface stage's conforming surface node for
node, so opposite box faces match and the same input gives the same mesh. :class:`Gmsh` holds its
options.
"""

from __future__ import annotations

import concurrent.futures
import importlib.util
import os
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from . import _improve
from .child import GMSH_WORKER, canonical_env, kill_group, run_child
from .fit import conserve_volume, geometric_volumes, volume_error
from .tetmesh import (
    FACES,
    MeshError,
    MeshLimitError,
    TetMesh,
    boundary_faces,
    row_index,
    tet_quality,
    tet_volumes,
    triple_keys,
)

__all__ = [
    "GMSH_FIT_MODES", "MESH_SURFACE", "Gmsh", "gmsh_missing", "tetrahedralize_surface", "keep_yarn_volumes",
    "lift_poor_tets",
]

#: What the periodic route does to the nodes gmsh was given (:attr:`Gmsh.fit`).
GMSH_FIT_MODES = ("volume", "none")

#: The surface stage's options when it is meshed (``jaxweave mesh``, :func:`jaxweave.pipeline.mesh_weave`):
#: a quarter section in 2^3 segments, one quadtree split at contacts and box planes. Coarser than
#: :func:`jaxweave.mesh.surface.build_surfaces`' own defaults (ns 4, levels 2: the geometry
#: command's surfaces.vtu), whose plain weave gmsh filled at q min 0.13; every preset met q >= 0.2
#: at these (docs/mesh.md).
MESH_SURFACE = {"ns": 3, "levels": 1}


@dataclass(frozen=True)
class Gmsh:
    """The periodic route's options: gmsh's HXT fills the surface stage's conforming surface
    without adding or moving a surface node (:func:`tetrahedralize_surface`).

    Attributes:
        optimize_thresholds: gmsh's ``Mesh.OptimizeThreshold`` of each pass (see
            :func:`tetrahedralize_surface`).
        fit: ``"volume"`` (default): each yarn's yarn/resin nodes off the box planes are offset
            along their normals, one distance per yarn, so that its meshed volume is its
            geometric one (:func:`keep_yarn_volumes`; the surface stage's polygons are inscribed
            in the sections, 2.6 % short at ns 2); the box faces and the yarn/yarn interfaces keep
            their nodes, so the faces still match node for node. ``"none"``: every node where
            the surface stage put it (see :data:`GMSH_FIT_MODES`).
    """

    optimize_thresholds: tuple = (0.3,)
    fit: str = "volume"

    name: ClassVar[str] = "gmsh"

    def __post_init__(self):
        th = tuple(self.optimize_thresholds)
        if not th or not all(0 < x < 1 for x in th):
            raise ValueError(f"optimize_thresholds: need one or more values in (0, 1), got {self.optimize_thresholds}")
        object.__setattr__(self, "optimize_thresholds", th)
        if self.fit not in GMSH_FIT_MODES:
            raise ValueError(f"fit: must be one of {', '.join(GMSH_FIT_MODES)} for the gmsh route (its surface "
                             f"nodes lie on the exact yarn surfaces already), got {self.fit!r}")


def gmsh_missing() -> str | None:
    """Why the periodic route cannot run here (gmsh is not installed), or ``None``."""
    if importlib.util.find_spec("gmsh") is None:
        return "gmsh is not installed (`pip install gmsh`, or jaxweave[gmsh], for the periodic route)"
    return None


def tetrahedralize_surface(
    surface,
    size: float,
    time_limit: float = 600.0,
    threads: int = 1,
    memory_limit: float | None = None,
    optimize_thresholds=(0.3,),
) -> TetMesh:
    """The labelled tetrahedral mesh that keeps a conforming surface exactly (periodic route, gmsh).

    ``surface`` is a :class:`jaxweave.mesh.surface.SurfaceMesh` (the surface stage's output: every
    triangle once, with the regions on its two sides, periodic box faces). gmsh's HXT fills each
    region without adding or moving a surface node, so the yarn/resin and yarn/yarn interfaces
    are the surface's triangles, the region of every tet is the volume it fills (no inside test),
    and the nodes of opposite box faces match as the surface's do.

    Each region is meshed alone, by a gmsh child of its own on one thread, from its own
    triangles only; ``threads`` children run at once, the largest regions first. A region's tets
    then depend on its own surface only (gmsh keeps state from one mesh to the next within a
    process, even across its finalize), so the same surface gives the same mesh for any number of
    threads. The few tets a region still holds below Eq. 6 quality 0.2 after gmsh are then
    replaced, each with some neighbours, by the tets that join an inserted interior point to the
    boundary of that cavity (the surface kept node for node; ``info["points_inserted"]``: how
    many, per region). Netgen's optimiser, tried on a yarn still below 0.2 after the last
    threshold, runs in a fork of its child: it has crashed in its C++ and has run forever, and
    either costs only its try (a CPU-time limit stops the fork; ``info["netgen"]``: per yarn
    tried, ``kept``, ``refused``, ``crashed`` or ``timed out``).

    Args:
        size: largest tet edge away from the surfaces (near them gmsh grades from the surface
            triangles).
        time_limit: seconds before the mesher is stopped with a :class:`MeshError`.
        threads: gmsh children run at once (0 or None: one per core); the mesh does not depend on it.
        memory_limit: GiB of address space of each mesher child (see :func:`tetrahedralize_box`).
        optimize_thresholds: gmsh's ``Mesh.OptimizeThreshold`` of each pass: its optimiser works
            on the tets below it (in its own quality measure). The first pass meshes every
            region; each later one meshes again the yarns still holding a tet below Eq. 6
            quality 0.2. gmsh's default, 0.3 (the default here, alone), leaves a few zero-volume
            slivers inside straight yarn parts, whose section rings are translates of each
            other, so that their surface nodes are coplanar four by four; Netgen's optimiser and
            the last step (inserted points, moved free nodes) then lift them: every preset met
            the floor so (docs/mesh.md). A second threshold, 0.5 (``(0.3, 0.5)``), removes them
            in gmsh itself, at 2-5 times gmsh's run time.

    Returns a :class:`TetMesh` whose ``info`` holds the counts and timings.
    """
    if not np.isfinite(size) or size <= 0:
        raise ValueError(f"size: must be a positive finite edge length, got {size}")
    thresholds = np.asarray(optimize_thresholds, dtype=float).ravel()
    if len(thresholds) == 0 or not np.all(np.isfinite(thresholds) & (thresholds > 0) & (thresholds < 1)):
        raise ValueError(f"optimize_thresholds: must be numbers in (0, 1), got {optimize_thresholds}")
    missing = gmsh_missing()
    if missing:
        raise MeshError(missing)
    t0 = time.perf_counter()
    lo, hi = np.asarray(surface.lo, dtype=float), np.asarray(surface.hi, dtype=float)
    exact = np.asarray(surface.points, dtype=np.float64)
    tris = np.asarray(surface.triangles, dtype=np.int64)
    side_a, side_b = np.asarray(surface.side_a, dtype=np.int64), np.asarray(surface.side_b, dtype=np.int64)
    threads = int(threads or (os.cpu_count() or 1))
    regions = _regions_largest_first(surface, size)

    deadline, started = t0 + time_limit, []
    env = canonical_env()  # the same mesh whatever the user's shell sets
    late = f"gmsh: ran past its time limit of {time_limit:g} s (raise time_limit, or coarsen the mesh size)"

    def mesh_region(r):
        mine = (side_a == r) | (side_b == r)
        used, local = np.unique(tris[mine], return_inverse=True)
        arrays = dict(points=exact[used], triangles=local.reshape(-1, 3), side_a=side_a[mine], side_b=side_b[mine],
                      region=r, size_max=float(size),
                      optimize_thresholds=thresholds, floor=0.2)
        left = deadline - time.perf_counter()
        if left <= 0:
            raise MeshLimitError(late)
        try:
            return run_child(GMSH_WORKER, "gmsh", arrays, left, memory_limit, env=env, started=started)
        except MeshError as e:
            if time.perf_counter() >= deadline:
                raise MeshLimitError(late) from None
            where = "the resin" if r == 0 else f"yarn {r} (0-based {r - 1})"
            raise type(e)(f"{e} [region {r}: {where}]") from None

    # One time limit for them all; the first failure (or an interrupt) ends the children still
    # running and those not started.
    with concurrent.futures.ThreadPoolExecutor(max(1, min(threads, len(regions)))) as pool:
        futures = [pool.submit(mesh_region, r) for r in regions]
        try:
            outs = dict(zip(regions, (f.result() for f in futures)))
        except BaseException:
            for f in futures:
                f.cancel()
            for proc in list(started):
                if proc.poll() is None:
                    kill_group(proc)
            raise
    # The regions' nodes merged: a surface node comes once per region it bounds, with the same
    # coordinates bit for bit (sorted, so that the order depends on the mesh alone).
    order = sorted(outs)
    offsets = np.cumsum([0] + [len(outs[r]["points"]) for r in order])
    points, inverse = np.unique(np.concatenate([outs[r]["points"] for r in order]), axis=0, return_inverse=True)
    tets = inverse.ravel()[np.concatenate([outs[r]["tets"].astype(np.int64) + o for r, o in zip(order, offsets)])]
    region = np.concatenate([np.full(len(outs[r]["tets"]), r, dtype=np.int32) for r in order])
    redone = [r for r in order if outs[r]["meshed_again"]]
    t1 = time.perf_counter()

    used = np.unique(surface.triangles)
    where = row_index(points, exact[used])
    if np.any(where < 0):
        raise MeshError(f"gmsh: {int(np.sum(where < 0))} surface nodes are missing from its mesh")
    # Conformity: every surface triangle is a face of the tet mesh.
    node = np.full(len(exact), -1)
    node[used] = where
    tri_keys = np.sort(node[surface.triangles], axis=1)
    faces = np.sort(tets[:, FACES].reshape(-1, 3), axis=1)
    keys = triple_keys(np.concatenate([faces, tri_keys]))
    n_kept = int(np.isin(keys[len(faces):], keys[: len(faces)]).sum())
    if n_kept != len(tri_keys):
        raise MeshError(f"gmsh: {len(tri_keys) - n_kept} surface triangles are not faces of its mesh")
    neg = tet_volumes(points, tets) < 0
    tets[neg] = tets[neg][:, [0, 1, 3, 2]]
    info = {
        "mesher": "gmsh",
        "size": float(size),
        "input": "surface stage",
        "input_triangles": int(len(surface.triangles)),
        "surface_nodes": int(len(used)),
        "interior_nodes": int(len(points) - len(used)),
        "optimize_thresholds": thresholds.tolist(),
        "yarns_meshed_again": redone,
        "points_inserted": {str(r): int(outs[r]["inserted"]) for r in order if outs[r]["inserted"]},
        # Netgen's optimiser, on the yarns still below the floor after the last threshold: its
        # mesh "kept", "refused" (not better, or not the same surface), "timed out" or "crashed" (in a fork of
        # the child; the mesh before it kept).
        "netgen": {str(r): str(outs[r]["netgen"]) for r in order if str(outs[r]["netgen"]) != "not run"},
        # the regions HXT refused ("HXT 3D mesh failed"), filled by gmsh's own Delaunay instead
        "delaunay_regions": [r for r in order if str(outs[r]["algorithm"]) == "delaunay"],
        "threads": threads,
        "deterministic": True,  # each region in a fresh process on one gmsh thread
        "fit": "none",
        "timings_s": {"gmsh": t1 - t0, "cleanup": time.perf_counter() - t1},
    }
    return TetMesh(points, tets, region, lo.copy(), hi.copy(), info=info)


def keep_yarn_volumes(rve, mesh: TetMesh) -> TetMesh:
    """``mesh`` (from :func:`tetrahedralize_surface`) with every yarn's meshed volume made its
    geometric volume in the box (:attr:`Gmsh.fit` ``"volume"``).

    The surface stage puts its nodes on the exact yarn surfaces, so each meshed yarn is a
    polyhedron inscribed in the yarn and misses the segments between the chords. Each yarn's
    yarn/resin nodes that lie on no box plane move out along their area normals by one distance
    per yarn (:func:`jaxweave.mesh.volume.fit.conserve_volume`, a few Newton passes), no move
    taking a tet below Eq. 6 quality 0.2 (or below its quality before, if lower). The nodes on
    the box faces and on the yarn/yarn interfaces stay, so opposite faces still match node for
    node and the contact mid-surfaces are the surface stage's; the tets are the same."""
    t0 = time.perf_counter()
    target = geometric_volumes(rve, mesh.lo, mesh.hi)
    unfitted = volume_error(mesh.points, mesh.tets, mesh.region, target)
    points, more = conserve_volume(mesh.points, mesh.tets, mesh.region, mesh.lo, mesh.hi, target,
                                  keep_planes=True)
    info = dict(mesh.info, fit="volume")
    info.update(
        fitted_vertices=int(np.sum(np.any(points != mesh.points, axis=1))),
        yarn_volume_error_unfitted=unfitted,
        yarn_volume_error=volume_error(points, mesh.tets, mesh.region, target),
        **more,
    )
    info["timings_s"] = dict(mesh.info["timings_s"], fit_volume=time.perf_counter() - t0)
    return TetMesh(points, mesh.tets, mesh.region, mesh.lo, mesh.hi, info=info)


def lift_poor_tets(mesh: TetMesh, floor: float = 0.2) -> TetMesh:
    """``mesh`` with the gmsh worker's last step (:mod:`jaxweave.mesh.volume._improve`: a poor
    tet's cavity refilled from one new interior point, or a free node moved) run again on each
    region still holding tets below ``floor``, after the fit moved its nodes: the cavities stay
    inside the region, whose boundary nodes (the surface, the faces, the contacts) are fixed.
    ``info["points_inserted_after_fit"]``: the count per region; nodes left unused are dropped."""
    regions = np.unique(mesh.region[tet_quality(mesh.points, mesh.tets) < floor])
    if not len(regions):
        return mesh
    t0 = time.perf_counter()
    points, tets, region, added = mesh.points, mesh.tets, mesh.region, {}
    for r in regions.tolist():
        mine = region == r
        used, local = np.unique(tets[mine], return_inverse=True)
        local = local.reshape(-1, 4)
        fixed = np.zeros(len(used), dtype=bool)
        fixed[boundary_faces(local).ravel()] = True  # the region's boundary
        new_points, new_tets, inserted = _improve.improve(points[used], local, floor, fixed=fixed)
        if not inserted:
            continue
        node = np.concatenate([used, len(points) + np.arange(inserted)])
        points = np.vstack([points, new_points[len(used):]])
        tets = np.concatenate([tets[~mine], node[new_tets]])
        region = np.concatenate([region[~mine], np.full(len(new_tets), r, dtype=region.dtype)])
        added[str(r)] = int(inserted)
    keep, tets = np.unique(tets, return_inverse=True)
    tets = tets.reshape(-1, 4)
    info = dict(mesh.info, points_inserted_after_fit=added)
    info["timings_s"] = dict(mesh.info["timings_s"], lift_after_fit=time.perf_counter() - t0)
    return TetMesh(points[keep], tets, region, mesh.lo, mesh.hi, info=info)


def _regions_largest_first(surface, size: float) -> list:
    """The surface's regions in the order of their expected tet count (the volume over that of a
    tet of edge ``size``, plus two per bounding triangle), largest first (ties: the lower region)."""
    sides = np.concatenate([surface.side_a, surface.side_b])
    regions = np.unique(sides[sides >= 0])
    n_tris = np.bincount(sides[sides >= 0], minlength=surface.n_regions)
    cost = np.abs(surface.region_volumes()) / (size**3 / (6 * np.sqrt(2))) + 2 * n_tris
    return [int(r) for r in regions[np.argsort(-cost[regions], kind="stable")]]
