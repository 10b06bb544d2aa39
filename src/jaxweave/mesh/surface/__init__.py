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
   the two yarns (:func:`.contacts.conform_contacts`), a contact cut by a box plane included (its pieces
   at opposite faces meet the plane along the same edges up to the period).

The result is one :class:`SurfaceMesh`: every triangle once, with the regions on its two sides
(``side_a`` -> ``side_b`` along its normal; 0 resin, k yarn k, -1 outside the box).

The package's modules, each importing only those before it in this list:

- :mod:`.base`: the types (:class:`SurfaceMesh`, :class:`YarnForest`, :class:`SurfaceError`) and
  triangle-soup helpers (edges, components, angles, areas);
- :mod:`.adapt`: the parameter-space forests, refined at contacts and near the box planes;
- :mod:`.trim`: each yarn's triangles repeated over the box and clipped by its planes;
- :mod:`.faces`: the box faces, triangulated with the yarns' boundaries as constraints;
- :mod:`.check`: watertightness, periodicity and self-intersection checks, periodic matching;
- :mod:`.contacts`: the conforming interfaces shared by touching yarns;
- :mod:`.build`: :func:`build_surfaces`, the whole stage.
"""

from .adapt import adapt_forests, box_shift
from .base import STRIP, SurfaceError, SurfaceMesh, YarnForest, triangle_angles, triangle_areas
from .build import build_surfaces
from .check import check_surface, find_intersections

__all__ = [
    "STRIP",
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
