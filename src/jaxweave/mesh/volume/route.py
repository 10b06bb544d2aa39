"""The choice of volume mesher: :func:`tetrahedralize_box` checks the common arguments and runs the
route that the mesher options object names (:class:`TetWild` or :class:`Gmsh`). :class:`Auto`, the
default of the whole chain (:func:`jaxweave.pipeline.mesh_weave`, ``jaxweave mesh``), holds both:
the periodic route first, the robust one where it refuses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .gmsh_route import Gmsh, keep_yarn_volumes, lift_poor_tets, tetrahedralize_surface
from .tetmesh import TetMesh
from .tetwild import DEFAULT_SIZE, TetWild, tetrahedralize_tubes

__all__ = ["MESHERS", "Auto", "as_mesher", "tetrahedralize_box"]


@dataclass(frozen=True)
class Auto:
    """The default route of the chain (:func:`jaxweave.pipeline.mesh_weave`, ``jaxweave mesh``):
    the periodic route (:attr:`gmsh`: the surface stage's conforming surface filled node for node)
    and, where that route refuses, the robust one (:attr:`tetwild`: fTetWild on the yarn tubes,
    the geometry made contact-free again with its own wider contact gaps).

    The periodic route refuses when gmsh is not installed (it is GPL, an optional dependency), when
    the surface stage cannot build a valid surface (:class:`jaxweave.mesh.surface.SurfaceError`),
    or when gmsh cannot fill a region (a :class:`MeshError`, e.g. "HXT 3D mesh failed"). A run
    stopped at its time or memory limit (:class:`MeshLimitError`) is not a refusal: it is raised,
    as the other route would need the same budget. The report's ``route`` says which route ran
    and why."""

    gmsh: Gmsh = field(default_factory=Gmsh)
    tetwild: TetWild = field(default_factory=TetWild)

    name: ClassVar[str] = "auto"


#: The volume meshers by name: fTetWild (robust, any input), gmsh (keeps a conforming surface)
#: and auto (gmsh, else fTetWild: the chain's default, :class:`Auto`).
MESHERS = {"tetwild": TetWild, "gmsh": Gmsh, "auto": Auto}


def as_mesher(mesher, default=TetWild) -> TetWild | Gmsh | Auto:
    """A mesher options object from ``mesher``: one already (returned as it is), a name of
    :data:`MESHERS` (its defaults), or ``None`` (``default()``: fTetWild's defaults for
    :func:`tetrahedralize_box`; the chain passes :class:`Auto`)."""
    if mesher is None:
        return default()
    if isinstance(mesher, (TetWild, Gmsh, Auto)):
        return mesher
    if isinstance(mesher, str) and mesher in MESHERS:
        return MESHERS[mesher]()
    raise ValueError(f"mesher: must be one of {', '.join(MESHERS)} or a TetWild(...) / Gmsh(...) / Auto(...) "
                     f"object, got {mesher!r}")


def tetrahedralize_box(
    rve,
    size: float | None = None,
    mesher: TetWild | Gmsh | str | None = None,
    surface=None,
    time_limit: float = 600.0,
    threads: int = 1,
    memory_limit: float | None = None,
) -> TetMesh:
    """The labelled tetrahedral mesh of the RVE box.

    Args:
        rve: the (contact-free) RVE.
        size: target tet edge length away from the surfaces (default :data:`DEFAULT_SIZE`, 4,
            times the smallest section radius; near the surfaces the envelope, or the surface
            triangles, set the size).
        mesher: the route and its options: :class:`TetWild` (default; the robust route, any
            input) or :class:`Gmsh` (the periodic route: ``surface``, required, is kept node for
            node, so opposite box faces match and the same input gives the same mesh; its
            yarn/resin nodes are then offset to keep each yarn's volume, :attr:`Gmsh.fit`); a name of
            :data:`MESHERS` takes that route's defaults.
        surface: a :class:`jaxweave.mesh.surface.SurfaceMesh` of the RVE (the surface stage) to
            mesh instead of sampled yarn tubes: its box and its conforming surface, shared contact
            interfaces included, are the mesher's input.
        time_limit: seconds before the mesher is stopped with a :class:`MeshError`.
        threads: mesher threads (default 1: fTetWild with its seeds pinned,
            :mod:`jaxweave.mesh.seed`, is deterministic on one thread; gmsh, one child per region,
            on any number; 0 takes all cores).
        memory_limit: GiB of address space the mesher child may take (default
            :func:`default_memory_limit`, 80% of the physical memory); past it the run stops with
            a :class:`MeshError` instead of exhausting the machine's memory.

    Returns a :class:`TetMesh` (region labels, no fibre frames yet) with ``info`` holding the
    counts, the route's settings and the seconds spent per step.
    """
    options = as_mesher(mesher)
    if isinstance(options, Auto):
        raise ValueError("mesher: 'auto' chooses the route for the whole chain (jaxweave.pipeline.mesh_weave: the "
                         "fallback makes the geometry contact-free again with fTetWild's contact gaps); pass "
                         "'gmsh' or 'tetwild' here")
    size = DEFAULT_SIZE * rve.min_radius() if size is None else float(size)
    if not np.isfinite(size) or size <= 0:
        raise ValueError(f"size: must be a positive finite edge length, got {size}")
    if memory_limit is not None and not (np.isfinite(memory_limit) and memory_limit > 0):
        raise ValueError(f"memory_limit: must be a positive number of GiB, got {memory_limit}")
    if isinstance(options, Gmsh):
        if surface is None:
            raise ValueError("mesher: 'gmsh' keeps a given conforming surface; pass surface= (the surface stage)")
        mesh = tetrahedralize_surface(surface, size, time_limit=time_limit, threads=threads, memory_limit=memory_limit,
                                      optimize_thresholds=options.optimize_thresholds)
        return lift_poor_tets(keep_yarn_volumes(rve, mesh) if options.fit == "volume" else mesh)
    return tetrahedralize_tubes(rve, size, options, surface=surface, time_limit=time_limit, threads=threads,
                                memory_limit=memory_limit)
