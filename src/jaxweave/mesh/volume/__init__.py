"""One conforming tetrahedral mesh of the whole RVE box, yarns and resin (paper 2.4.2), NumPy side.

The robust route: the closed yarn tubes of the contact-free geometry (with their periodic images,
reaching past the box) and the six box faces go to fTetWild (pytetwild) as one triangle soup.
fTetWild inserts every input triangle into its background mesh within an envelope of
``epsilon`` times the box diagonal, so every yarn/resin and yarn/yarn interface and the box faces
are sets of tet faces. Then, here:

- the tets whose centroid lies outside the box are dropped;
- every tet is put in positive orientation;
- the boundary vertices, which fTetWild leaves within its envelope of the box planes, are
  snapped exactly onto them (checked not to invert anything);
- each tet is labelled by the core's region test at its centroid (0 resin, k yarn k);
- the vertices of every yarn/resin interface are moved onto the exact yarn surface (the
  nearest point of the section contour in their section plane), then out along their normals
  by one distance per yarn so that every yarn's meshed volume equals its geometric volume
  (``fit="volume"``; each move halved or dropped where it would take a tet below quality
  0.2): fTetWild's interfaces follow the inscribed polygonal tubes within its envelope, which
  cuts the convex sections;
- the mesh is checked: positive volumes, each interior face in exactly two tets, boundary
  faces on the box planes, volumes summing to the box volume.

pytetwild is imported only in a child process (:mod:`.child` runs ``_tetwild_worker.py``), so a run past its time
limit can be killed and a crash in C++ becomes a :class:`MeshError`.

The periodic route (``mesher="gmsh"``, :mod:`.gmsh_route`) fills the surface stage's conforming surface
node for node instead.

The package's modules, each importing only those before it in this list:

- :mod:`.tetmesh`: :class:`TetMesh`, its metrics (volumes, Eq. 6 quality), checks and labels;
- :mod:`.child`: the child-process supervisor that runs a mesher worker script;
- :mod:`.fit`: the boundary snap and repair, and the interface and volume fits (both routes);
- :mod:`.gmsh_route`: the periodic route, :class:`Gmsh`, :func:`tetrahedralize_surface` and
  :func:`keep_yarn_volumes` (its fit);
- :mod:`.tetwild`: the robust route, :class:`TetWild`;
- :mod:`.route`: :func:`tetrahedralize_box`, which runs the route its mesher options name.
"""

from .child import default_memory_limit
from .gmsh_route import MESH_SURFACE, Gmsh, keep_yarn_volumes, tetrahedralize_surface
from .route import MESHERS, Auto, as_mesher, tetrahedralize_box
from .tetmesh import (
    ALPHA,
    MeshError,
    MeshLimitError,
    TetMesh,
    boundary_faces,
    check_mesh,
    label_points,
    quality_summary,
    tet_quality,
    tet_volumes,
)
from .tetwild import (
    DEFAULT_ENVELOPE,
    DEFAULT_OPT_ITER,
    DEFAULT_SIZE,
    FIT_MODES,
    MESH_OFFSET,
    TetWild,
)

__all__ = [
    "ALPHA",
    "DEFAULT_ENVELOPE",
    "DEFAULT_OPT_ITER",
    "DEFAULT_SIZE",
    "FIT_MODES",
    "MESH_OFFSET",
    "MESH_SURFACE",
    "MESHERS",
    "Auto",
    "Gmsh",
    "MeshError",
    "MeshLimitError",
    "TetMesh",
    "TetWild",
    "as_mesher",
    "boundary_faces",
    "check_mesh",
    "default_memory_limit",
    "label_points",
    "quality_summary",
    "tet_quality",
    "tet_volumes",
    "tetrahedralize_box",
    "tetrahedralize_surface",
    "keep_yarn_volumes",
]
