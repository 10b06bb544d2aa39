"""Contact-free yarn surfaces: shrink, then inflate until contact (paper 2.2 and 2.6).

Each yarn's surface is carried by a quadrangular grid of nodes ``(u_i, theta_k)``; a node moves on
its radial ray ``P(s) = M(u_i) + s (a cos theta_k e1 + b sin theta_k e3)``, and its final ``s`` is
the value of the section's radial scale field ``r(u_i, theta_k)`` (a deformed section,
:class:`jaxweave.section.EllipseSection`).

The algorithm, vectorised over all (node, neighbour yarn) pairs of the candidate pairs:

1. **Threshold.** All radii are scaled by common factors ``s`` on the grid ``min_shrink, ...,
   1`` (steps of ``increment``, 10% by default). A node of yarn i at factor s meets yarn j at the
   same factor when ``rho_j(P(s)) <= s``, with ``rho_j`` the radial measure of Eq. 5 on j's
   section *enlarged by the offset* (2.2). The threshold is the largest grid factor below which no
   node meets any yarn; if even ``min_shrink`` leaves an intersection, the weave is too dense and
   a ``ValueError`` names the worst pair.
2. **Growth.** From the threshold every node grows by ``increment`` and stops at the first
   increment where it meets a neighbour (the paper's "stopping the increase for the nodes in
   contact").
3. **Mid-surface.** Within that last increment the meeting point is solved exactly (a bracketed
   root of ``rho_j(P(s)) - s``): the point where both yarns, grown at the same rate, touch. That
   is the mid-surface of the paper's Fig. 34 in the radial measure: a point of the interface is
   equally deep, relative to its radial projection, in both yarns, so two equal cylinders meet on
   their mid-plane (Fig. 32). With a *master* family (Fig. 33 b), the others stop on the master's
   full-size surface instead (``rho_master(P(s)) <= 1``) and the master keeps its nominal shape.

Because each yarn stops at the interface defined by the nominal (enlarged) neighbours, the result
does not depend on the order of the nodes, and touching yarns leave a gap of about the offset
between them (Fig. 12), which is what keeps flat elements out of the volume mesh (Fig. 4).

The same solve is differentiable (implicit function theorem at the root), and
:func:`smooth_contact_free` replaces the stop rule by a smooth penalised least-squares problem
per node, solved with optimistix, for gradient-based studies.

The package's modules, each importing only those above it:

- :mod:`.options`: :class:`InflateOptions`, the tuning constants (buffer guesses, chunk sizes);
- :mod:`.grid`: the node grid, its stations and rays, and the node fields built from limits;
- :mod:`.broadphase`: which stations and rays of a source yarn may reach a neighbour (boxes);
- :mod:`.stop_rule`: the meeting function and the stop rule of one ordered pair (jitted kernel);
- :mod:`.driver`: :func:`inflate_until_contact`, batching the pairs with buffers that fit;
- :mod:`.smooth`: :func:`smooth_contact_free` and :func:`contact_area`, for gradients.
"""

from .driver import InflateResult, inflate_until_contact, surface_penetration
from .grid import NodeGrid, node_grid
from .options import InflateOptions
from .smooth import contact_area, smooth_contact_free

__all__ = [
    "NodeGrid",
    "InflateOptions",
    "InflateResult",
    "inflate_until_contact",
    "smooth_contact_free",
    "node_grid",
    "contact_area",
    "surface_penetration",
]
