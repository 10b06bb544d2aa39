"""Writing an RVE as a TexGen model (``.tg3``): the way back from jaxweave to TexGen.

Each yarn becomes a TexGen ``CYarn`` with

* master nodes at every knot of its spine and at the section and deformation stations where the
  contour changes (to ``tolerance`` smallest radii), with more in between where they are sparser
  than ``min_nodes`` per period,
  each with jaxweave's unit tangent ``e2`` and height axis ``e3`` (TexGen's ``Up``: its ``Side``,
  ``Tangent x Up``, is then jaxweave's width axis ``e1``);
* ``CInterpolationBezier`` through them (periodic): TexGen's Bezier between two nodes is the
  cubic whose end tangents have the chord's length, which is not jaxweave's Hermite segment
  unless its speed is the chord's; the nodes are dense enough that the two paths stay close, and
  :func:`texgen_document` reports the largest distance between them at matching parameters;
* ``CYarnSectionInterpNode`` with one ``CSectionPolygon`` per node: the section contour
  ``r(u, theta) (a cos theta, b sin theta)`` at ``n_theta`` uniform angles in TexGen's section
  coordinates, deformed sections and all (TexGen interpolates the polygons point by point
  between nodes);
* the box as a ``CDomainPlanes`` and the RVE's periods as the yarn's two ``Repeat`` vectors.

:func:`jaxweave.texgen.read_texgen` reads such a file back (its polygon sections as scale fields).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .export import atomic_path
from .rve import RVE

__all__ = ["texgen_document", "write_texgen"]


def _fmt(v) -> str:
    return ", ".join(f"{float(x):.10g}" for x in np.ravel(v))


def _candidates(yarn_host, i: int):
    """Yarn ``i``'s candidate node parameters in [0, 1) (its knots, section and deformation
    stations) and which of them are spine knots (always kept)."""
    sp, se = yarn_host.spine, yarn_host.section
    knots = np.mod(sp.knots[i][:-1], 1.0)
    us = [knots, se.stations[i]]
    if se.scale.shape[-1] > 1 or se.scale.shape[-2] > 1:
        us.append(se.scale_stations[i])
    u = np.unique(np.mod(np.concatenate(us), 1.0))
    u = u[np.concatenate([[True], np.diff(u) > 1e-12])]
    forced = np.min(np.abs(u[:, None] - knots[None]), axis=1) <= 1e-12
    return u, forced


def _decimate(u, contours, forced, tol: float) -> np.ndarray:
    """Which nodes to keep so that, between kept ones, TexGen's point-by-point linear
    interpolation of the contours reproduces every dropped node's contour to ``tol`` (Douglas-
    Peucker on the periodic sequence, the forced nodes always kept)."""
    n = len(u)
    keep = forced.copy()
    keep[0] |= not keep.any()
    uu, cc = np.concatenate([u, u + 1.0]), np.concatenate([contours, contours])
    starts = np.flatnonzero(keep)
    stack = [(int(s), int(starts[q + 1]) if q + 1 < len(starts) else int(starts[0]) + n) for q, s in enumerate(starts)]
    while stack:
        i, k = stack.pop()
        if k - i < 2:
            continue
        j = np.arange(i + 1, k)
        w = ((uu[j] - uu[i]) / (uu[k] - uu[i]))[:, None, None]
        err = np.max(np.linalg.norm(cc[j] - ((1 - w) * cc[i] + w * cc[k]), axis=-1), axis=1)
        worst = int(np.argmax(err))
        if err[worst] > tol:
            m = i + 1 + worst
            keep[m % n] = True
            stack += [(i, m), (m, k)]
    return keep


def _fill(u, min_nodes: int) -> np.ndarray:
    """``u`` with nodes added where two are more than ``1 / min_nodes`` of the period apart."""
    gaps = np.diff(np.concatenate([u, u[:1] + 1.0]))
    parts = np.maximum(1, np.ceil(gaps * min_nodes - 1e-9)).astype(int)
    return np.mod(np.concatenate([u[j] + gaps[j] * np.arange(parts[j]) / parts[j] for j in range(len(u))]), 1.0)


def _padded(rows, width: int) -> np.ndarray:
    out = np.zeros((len(rows), width))
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


@partial(jax.jit, static_argnums=(2,))
def _sample(yarns, us, n_theta: int):
    """Per yarn and parameter: the point, frame and section contour (in e1, e3 coordinates)."""
    theta = jnp.arange(n_theta) * (2 * jnp.pi / n_theta)

    def one(yarn, u):
        e1, e2, e3 = yarn.spine.frame(u)
        m = yarn.spine.evaluate(u)
        a, b = yarn.section.radii(u)
        r = jax.vmap(lambda t: yarn.section.scale_at(u, t))(theta)
        return m, e2, e3, jnp.stack([r * a * jnp.cos(theta), r * b * jnp.sin(theta)], axis=1)

    return jax.vmap(lambda y, uu: jax.vmap(lambda u: one(y, u))(uu))(yarns, us)


def _bezier(closed, tangents, t):
    """TexGen's Bezier path at segment parameters ``t`` (m,): points (K, m, 3)."""
    p1, p4 = closed[:-1, None], closed[1:, None]
    chord = np.linalg.norm(closed[1:] - closed[:-1], axis=1)[:, None, None]
    c1, c2 = p1 + tangents[:-1, None] * chord / 3, p4 - tangents[1:, None] * chord / 3
    s = t[None, :, None]
    return (1 - s) ** 3 * p1 + 3 * (1 - s) ** 2 * s * c1 + 3 * (1 - s) * s ** 2 * c2 + s ** 3 * p4


def _yarn_element(parent, k: int, m, tan, up, contour, period, lengths):
    el = ET.SubElement(parent, "Yarn", index=str(k), NumSlaveNodes=str(2 * len(m) + 1),
                       NumSectionPoints=str(contour.shape[1]), NeedsBuilding="7")  # 7: build all (TexGen)
    ET.SubElement(el, "Interpolation", Periodic="1", ForceInPlaneTangent="0", ForceMasterNodeTangent="0",
                  type="CInterpolationBezier")
    ys = ET.SubElement(el, "YarnSection", type="CYarnSectionInterpNode", Ramped="0", Polar="0")
    for j in range(len(m) + 1):  # the closing node repeats the first node's section
        ns = ET.SubElement(ys, "NodeSection", nodeindex=str(j))
        sec = ET.SubElement(ns, "Section", type="CSectionPolygon", RetainPoints="1")
        for p in contour[j % len(m)]:
            ET.SubElement(sec, "PolygonPoint", value=_fmt(p))
    for ax in (0, 1):
        ET.SubElement(el, "Repeat", value=_fmt(np.eye(3)[ax] * lengths[ax]))
    closed = np.concatenate([m, m[:1] + period])
    for j in range(len(closed)):
        ET.SubElement(el, "MasterNode", index=str(j), Position=_fmt(closed[j]), Tangent=_fmt(tan[j % len(m)]),
                      Up=_fmt(up[j % len(m)]), Angle="0")


def texgen_document(rve: RVE, name: str = "jaxweave", n_theta: int = 288, min_nodes: int = 32,
                    tolerance: float = 1e-4):
    """The TexGen XML document of ``rve`` and a report: ``(ElementTree, info)``; ``info`` holds
    the master node count per yarn and the largest distance, over 16 points per segment, between
    TexGen's Bezier path and jaxweave's spine at matching parameters (``path_deviation``).

    A section or deformation station is a master node only where TexGen's linear interpolation
    of the contours between the kept nodes would miss its contour by more than ``tolerance``
    smallest radii (the spine's knots are always nodes); then nodes are added where two are more
    than ``1 / min_nodes`` of the period apart."""
    if n_theta < 8:
        raise ValueError(f"n_theta: at least 8 section points, got {n_theta}")
    if min_nodes < 2:
        raise ValueError(f"min_nodes: at least 2 master nodes per period, got {min_nodes}")
    lo, hi = np.asarray(rve.lo, float), np.asarray(rve.hi, float)
    lengths = hi - lo
    root = ET.Element("TexGenModel", version="3.14.0")
    textile = ET.SubElement(root, "Textile", name=name, type="CTextile")
    dom = ET.SubElement(textile, "Domain", type="CDomainPlanes")
    for ax in range(3):
        n = np.eye(3)[ax]
        ET.SubElement(dom, "Plane", Normal=_fmt(n), d=f"{float(lo[ax]):.10g}")
        ET.SubElement(dom, "Plane", Normal=_fmt(-n), d=f"{float(-hi[ax]):.10g}")
    t = (np.arange(16) + 0.5) / 16
    tol = tolerance * rve.min_radius()
    elements, nodes, deviation = {}, [0] * rve.n_yarns, [0.0] * rve.n_yarns
    for g in rve.groups:
        host = jax.tree.map(np.asarray, g.yarns)
        # Pass 1: the contours at every candidate node, to keep only the nodes that matter.
        cands = [_candidates(host, i) for i in range(g.n)]
        contours = np.asarray(_sample(g.yarns, jnp.asarray(_padded([c[0] for c in cands], max(len(c[0]) for c in
                                                                                              cands))), n_theta)[3])
        per = [_fill(u[_decimate(u, contours[i, :len(u)], forced, tol)], min_nodes) for i, (u, forced) in
               enumerate(cands)]
        # Pass 2: the kept nodes and, per segment, 16 points between them (one compiled call).
        width = max(len(u) for u in per)
        between = [(u[:, None] + (np.append(u[1:], u[0] + 1.0) - u)[:, None] * t[None]).ravel() for u in per]
        us = np.concatenate([_padded(per, width), _padded(between, 16 * width)], axis=1)
        m_all, tan_all, up_all, contour_all = (np.asarray(x) for x in _sample(g.yarns, jnp.asarray(us), n_theta))
        for i, k in enumerate(g.index):
            n = len(per[i])
            m, tan, up, contour = m_all[i, :n], tan_all[i, :n], up_all[i, :n], contour_all[i, :n]
            period = host.spine.period[i]
            closed = np.concatenate([m, m[:1] + period])
            tangents = np.concatenate([tan, tan[:1]])
            path = _bezier(closed, tangents, t).reshape(-1, 3)
            deviation[k] = float(np.max(np.linalg.norm(path - m_all[i, width:width + 16 * n], axis=1)))
            nodes[k] = n + 1
            elements[k] = (m, tan, up, contour, period)
    for k in range(rve.n_yarns):
        _yarn_element(textile, k, *elements[k], lengths)
    info = {"n_yarns": rve.n_yarns, "master_nodes": nodes, "section_points": n_theta,
            "path_deviation": max(deviation), "path_deviation_per_yarn": deviation}
    return ET.ElementTree(root), info


def write_texgen(path: str, rve: RVE, name: str = "jaxweave", n_theta: int = 288, min_nodes: int = 32,
                 tolerance: float = 1e-4) -> dict:
    """Write ``rve`` as a TexGen ``.tg3`` (atomically; numbers to 10 significant digits, no
    indentation: the polygons make it large); returns :func:`texgen_document`'s info."""
    tree, info = texgen_document(rve, name, n_theta, min_nodes, tolerance)
    with atomic_path(path) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)
    return info
