"""Reading TexGen models (``.tg3``, TexGen's XML format) into a jaxweave :class:`RVE`.

What is read, per ``<Yarn>`` of the first ``<Textile>``:

* the ``<MasterNode Position="x, y, z">`` path of one period: the last node is the first plus the
  yarn's period (TexGen's periodic yarns), so the spine runs along x1 or x2 (the largest
  component of that period; a yarn running along x3 or obliquely is refused);
* ``<Interpolation type=...>``: TexGen's own ``CInterpolationBezier`` (nodes' ``Tangent``
  attributes where set, else TexGen's default tangents; ``ForceMasterNodeTangent``) and
  ``CInterpolationCubic``, periodic, with any number of master nodes per period
  (:func:`texgen_path`): the spine passes through TexGen's slave nodes at TexGen's segment
  parameters (``tests/data/texgen/slave_nodes.json``, written by TexGen); a straight path
  becomes a straight yarn;
* ``<YarnSection type=...>``: ``CYarnSectionConstant`` (one section) or ``CYarnSectionInterpNode``
  (one section per master node, and TexGen's mid-node sections within segments, linear between
  them: jaxweave's stations at the nodes and at the mid-node sections' segment parameters);
* ``<Section type=...>``: ellipses exact; power ellipses, polygons (what ``jaxweave
  export-texgen`` writes), rectangles, lenticular sections, rotated or scaled ones, and hybrid
  sections of curved pieces as an ellipse deformed by a radial scale field
  (:class:`jaxweave.EllipseSection`), the largest distance between a contour and its field in
  the notes (:mod:`jaxweave.texgen_sections`);
* ``<Repeat value=...>``: the repeat along the yarn's transverse in-plane axis sets the period;
* ``<Domain type="CDomainPlanes">`` with its six axis-aligned ``<Plane Normal d>``: the box (x3
  planes trim the yarns); without a domain the box is the repeats and the yarns' x3 extent.

A master node ``Angle`` (TexGen turns that node's section plane about its ``Up`` axis by it) is
taken as the normal cut of the turned section: its width times ``cos(Angle)``, exact where the
path is straight, with a note. Packing fractions are not
in a ``.tg3``; every yarn gets ``packing`` (default 0.7). Families: yarns along x1 are warp;
yarns along x2 are binders when their path climbs more than three section heights (a plain
weave's weft climbs about two), wefts otherwise.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from .rve import RVE, WIDTH_AXIS, stack_group
from .section import EllipseSection
from .spine import Spine, straight_spine
from .texgen_sections import _num, _vec, section_shape
from .yarn import Yarn

__all__ = ["TexGenModel", "read_texgen", "texgen_path"]

_INTERPOLATIONS = ("CInterpolationCubic", "CInterpolationBezier")


@dataclass
class TexGenModel:
    """The imported model: the RVE, one record per yarn and notes on approximations."""

    rve: RVE
    yarns: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    name: str = "texgen"
    source: str = ""

    @property
    def description(self) -> str:
        return f"TexGen model ({self.rve.n_yarns} yarns) read from {self.source or 'a .tg3 file'}"


def _yarn_record(el, k: int, n_theta: int, notes: list) -> dict:
    where = f"Yarn[{k}]"
    errors: list = []
    nodes = el.findall("MasterNode")
    if len(nodes) < 2:
        raise ValueError(f"{where}: needs at least 2 master nodes (one period, the last closing it), got {len(nodes)}")
    angles = np.array([_num(n, "Angle", f"{where}.MasterNode[{i}]", 0.0) for i, n in enumerate(nodes)])
    if np.any(np.abs(angles) >= np.radians(80)):
        i = int(np.argmax(np.abs(angles) >= np.radians(80)))
        raise ValueError(f"{where}.MasterNode[{i}].Angle: {angles[i]:g} rad turns the section plane within 10 "
                         "degrees of the path (|Angle| < 80 degrees)")
    pos = np.stack([_vec(n.get("Position"), f"{where}.MasterNode[{i}].Position") for i, n in enumerate(nodes)])
    period = pos[-1] - pos[0]
    axis = int(np.argmax(np.abs(period)))
    if axis == 2 or abs(period[axis]) <= 0 or np.linalg.norm(np.delete(period, axis)) > 1e-9 * abs(period[axis]):
        raise ValueError(
            f"{where}: the path from the first to the last master node, {period.tolist()}, is not a period along "
            "x1 or x2 (jaxweave needs periodic yarns running along a box axis)"
        )
    if period[axis] < 0:
        raise ValueError(f"{where}: master nodes run towards -x{axis + 1}; list them in increasing x{axis + 1}")
    interp = el.find("Interpolation")
    kind = interp.get("type") if interp is not None else "CInterpolationBezier"
    if kind not in _INTERPOLATIONS:
        raise ValueError(f"{where}.Interpolation: type {kind!r} is not supported ({', '.join(_INTERPOLATIONS)})")
    if interp is not None and interp.get("Periodic", "1") in ("0", "false"):
        raise ValueError(f"{where}.Interpolation: non-periodic yarns are not supported")
    if interp is not None and interp.get("ForceInPlaneTangent", "0") in ("1", "true"):
        notes.append(f"{where}: ForceInPlaneTangent: TexGen's sections stand upright (tangent made in-plane); "
                     "jaxweave's stay normal to the path")
    ys = el.find("YarnSection")
    if ys is None:
        raise ValueError(f"{where}: missing YarnSection")
    ys_kind = ys.get("type")
    if ys_kind == "CYarnSectionConstant":
        sec = ys.find("Section")
        if sec is None:
            raise ValueError(f"{where}.YarnSection: missing Section")
        sections = [section_shape(sec, f"{where}.YarnSection.Section", n_theta, errors)]
        slots = [(0, 0.0)]
    elif ys_kind == "CYarnSectionInterpNode":
        ns = ys.findall("NodeSection")
        if len(ns) != len(nodes):
            raise ValueError(f"{where}.YarnSection: {len(ns)} node sections for {len(nodes)} master nodes")
        # Node sections, and TexGen's mid-node sections at segment parameters t in (0, 1): each a
        # station (slot: node, t), linear between consecutive ones as TexGen interpolates them.
        sections, slots = [], []
        for i, n in enumerate(ns[:-1]):  # the last node closes the period: its section is the first's
            sec = n.find("Section")
            if sec is None:
                raise ValueError(f"{where}.YarnSection.NodeSection[{i}]: missing Section")
            sections.append(section_shape(sec, f"{where}.YarnSection.NodeSection[{i}].Section", n_theta, errors))
            slots.append((i, 0.0))
            last = 0.0
            for j, mid in enumerate(n.findall("MidNodeSection")):
                mwhere = f"{where}.YarnSection.NodeSection[{i}].MidNodeSection[{j}]"
                t = _num(mid, "t", mwhere)
                if not last < t < 1:
                    raise ValueError(f"{mwhere}.t: must increase within (0, 1) along the segment, got {t}")
                if mid.find("Section") is None:
                    raise ValueError(f"{mwhere}: missing Section")
                sections.append(section_shape(mid.find("Section"), f"{mwhere}.Section", n_theta, errors))
                slots.append((i, t))
                last = t
    else:
        raise ValueError(
            f"{where}.YarnSection: type {ys_kind!r} is not supported (CYarnSectionConstant, CYarnSectionInterpNode)"
        )
    if np.any(angles[:-1] != 0):
        # TexGen turns the section plane about Up by the node's Angle (its Side rotated towards the
        # tangent); jaxweave's sections stay normal to the path: the normal cut of the turned
        # section, exact on a straight path, is the section with its width scaled by cos(Angle).
        if len(sections) == 1:
            sections, slots = sections * (len(nodes) - 1), [(i, 0.0) for i in range(len(nodes) - 1)]
        turn = [angles[i] * (1 - t) + angles[i + 1] * t for i, t in slots]
        sections = [(a * np.cos(t), b, sc) for (a, b, sc), t in zip(sections, turn)]
        notes.append(f"{where}: master node Angle (sections turned about Up): taken as the normal cut of the turned "
                     "section, its width times cos(Angle) (exact where the path is straight)")
    repeats = [_vec(r.get("value"), f"{where}.Repeat[{i}]") for i, r in enumerate(el.findall("Repeat"))]
    tangents = np.stack([_vec(n.get("Tangent", "0, 0, 0"), f"{where}.MasterNode[{i}].Tangent")
                         for i, n in enumerate(nodes)])
    force = interp is not None and interp.get("ForceMasterNodeTangent", "0") in ("1", "true")
    return {"points": pos[:-1], "period": period, "axis": axis, "sections": sections, "slots": slots,
            "repeats": repeats,
            "tangents": tangents, "interpolation": kind, "force_tangent": force,
            "polygon_error": max(errors, default=None)}


def _transverse_period(rec: dict):
    tr = 1 - rec["axis"]
    for r in rec["repeats"]:
        if abs(r[tr]) > 0 and np.linalg.norm(np.delete(r, tr)) <= 1e-9 * abs(r[tr]):
            return abs(r[tr])
    return None


def _domain_box(textile):
    dom = textile.find("Domain")
    if dom is None:
        return None
    if dom.get("type") not in (None, "CDomainPlanes"):
        raise ValueError(f"Domain: type {dom.get('type')!r} is not supported (CDomainPlanes)")
    lo, hi = np.full(3, np.nan), np.full(3, np.nan)
    for i, p in enumerate(dom.findall("Plane")):
        n = _vec(p.get("Normal"), f"Domain.Plane[{i}].Normal")
        d = _num(p, "d", f"Domain.Plane[{i}]")
        ax = int(np.argmax(np.abs(n)))
        if np.count_nonzero(np.abs(n) > 1e-12) != 1:
            raise ValueError(f"Domain.Plane[{i}]: only planes normal to a box axis are supported, got {n.tolist()}")
        if n[ax] > 0:
            lo[ax] = d / n[ax]
        else:
            hi[ax] = d / n[ax]
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(hi <= lo):
        raise ValueError("Domain: expected six planes bounding a box (x1, x2, x3 min and max)")
    return lo, hi


def texgen_path(points, period, tangents, interpolation: str = "CInterpolationBezier",
                force_master_tangent: bool = False):
    """TexGen's own periodic path through one period of master nodes, as jaxweave's cubic
    Hermite form: ``(knots (K+1,), closed points (K+1, 3), derivatives dM/du (K+1, 3))``.

    Args:
        points: (K, 3) master node positions, K >= 1 (the closing node is ``points[0] + period``).
        period: (3,) the yarn's period.
        tangents: (K+1, 3) the nodes' ``Tangent`` attributes, the closing node's included; a zero
            row takes TexGen's default, the normalised chord from the previous node to the next.
        interpolation: ``CInterpolationBezier`` or ``CInterpolationCubic``.
        force_master_tangent: TexGen's ``ForceMasterNodeTangent`` (node tangents made in-plane:
            their x3 component set to 0).

    The two interpolations, as TexGen builds them (``Core/InterpolationBezier.cpp``,
    ``Core/InterpolationCubic.cpp``):

    * Bezier: between nodes ``P1`` and ``P4`` with tangents ``T1``, ``T2`` and chord
      ``L = |P4 - P1|``, the cubic Bezier ``P1, P1 + T1 L / 3, P4 - T2 L / 3, P4`` in TexGen's
      segment parameter ``t``. Its end derivatives in ``t`` are ``T1 L`` and ``T2 L``: chord-length
      knots (``h = L / total``) with ``dM/du = T * total`` are the same curve, and ``u = u_k + t h``
      is TexGen's ``t``.
    * Cubic: per coordinate the periodic C2 cubic spline in a uniform parameter (one unit per
      segment; the cyclic system ``D[i-1] + 4 D[i] + D[i+1] = 3 (x[i+1] - x[i-1])``): knots
      ``k / K`` with ``dM/du = K D``.
    """
    pts = np.asarray(points, dtype=float)
    period = np.asarray(period, dtype=float)
    k_pts = len(pts)
    closed = np.concatenate([pts, pts[:1] + period])
    prev = np.concatenate([closed[-2:-1] - period, closed[:-1]])
    nxt = np.concatenate([closed[1:], closed[1:2] + period])
    chords = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    zero = chords <= 1e-12 * np.linalg.norm(period)
    if zero.any():
        k = int(np.argmax(zero))
        raise ValueError(f"MasterNode[{k + 1}]: at the position of the node before it (a zero-length segment)")
    if interpolation == "CInterpolationCubic":
        idx = np.arange(k_pts)
        mat = 4.0 * np.eye(k_pts)
        np.add.at(mat, (idx, (idx - 1) % k_pts), 1.0)
        np.add.at(mat, (idx, (idx + 1) % k_pts), 1.0)
        d = np.linalg.solve(mat, 3.0 * (nxt[:-1] - prev[:-1]))
        return np.arange(k_pts + 1) / k_pts, closed, np.concatenate([d, d[:1]]) * k_pts
    if interpolation != "CInterpolationBezier":
        raise ValueError(f"Interpolation: type {interpolation!r} is not supported ({', '.join(_INTERPOLATIONS)})")
    tan = np.array(tangents, dtype=float)
    default = nxt - prev
    default /= np.linalg.norm(default, axis=1, keepdims=True)
    tan = np.where(np.any(tan != 0, axis=1, keepdims=True), tan, default)
    if force_master_tangent:
        tan[:, 2] = 0.0
    flat = np.linalg.norm(tan, axis=1) <= 1e-12
    if flat.any():
        k = int(np.argmax(flat))
        raise ValueError(f"MasterNode[{k}]: its tangent is zero (a vertical tangent made in-plane by "
                         "ForceMasterNodeTangent?): the path has no direction there")
    total = float(np.sum(chords))
    knots = np.concatenate([[0.0], np.cumsum(chords / total)])
    knots[-1] = 1.0
    return knots, closed, tan * total


def _is_straight(knots, closed, derivs, axis: int) -> bool:
    """Whether the Hermite path is the straight line along ``axis``, run at constant speed."""
    scale = abs(closed[-1, axis] - closed[0, axis])
    off_line = np.linalg.norm(np.delete(closed - closed[0], axis, axis=1), axis=1)
    speed = closed[-1] - closed[0]  # d/du of the line
    return bool(np.all(off_line <= 1e-9 * scale) and np.allclose(derivs, speed, rtol=0, atol=1e-9 * scale)
                and np.allclose(knots, (closed[:, axis] - closed[0, axis]) / scale, rtol=0, atol=1e-12))


def _hermite_monotone(knots, closed, derivs, axis: int) -> bool:
    """Whether the running coordinate increases strictly along every Hermite segment (its slope,
    a quadratic in the segment parameter, positive at both ends and at an interior extremum)."""
    h = np.diff(knots)
    dx = np.diff(closed[:, axis])
    s0, s1 = derivs[:-1, axis] * h, derivs[1:, axis] * h
    # x'(t) = s0 + b t + c t^2 on [0, 1], with x(1) - x(0) = dx.
    b, c = 6 * dx - 4 * s0 - 2 * s1, 3 * s0 + 3 * s1 - 6 * dx
    t = np.where(c > 0, np.clip(-b / np.where(c > 0, 2 * c, 1.0), 0.0, 1.0), 0.0)
    inner = s0 + b * t + c * t * t
    return bool(np.all(dx > 0) and np.all(s0 > 0) and np.all(s1 > 0) and np.all(inner > 0))


def _spine(rec: dict):
    pts, period, axis = rec["points"], rec["period"], rec["axis"]
    knots, closed, derivs = texgen_path(pts, period, rec["tangents"], rec["interpolation"], rec["force_tangent"])
    rec["knots"] = knots  # TexGen's segment t is u = knots[i] + t h on either spine below
    if _is_straight(knots, closed, derivs, axis):
        # A straight yarn (one node per period, or TexGen's straight warps of an orthogonal weave
        # with two): one linear segment; node sections at their fractions of the period.
        return straight_spine(pts[0], period, WIDTH_AXIS[axis], axis=axis)
    if len(pts) == 1:
        raise ValueError("one master node per period with a tangent off the yarn's period: give the tangent "
                         "along the period (a straight yarn) or more master nodes")
    ref = np.broadcast_to(np.asarray(WIDTH_AXIS[axis], dtype=float), closed.shape)
    return Spine(jnp.asarray(knots), jnp.asarray(closed), jnp.asarray(derivs), jnp.asarray(period, float),
                 jnp.asarray(ref), axis=axis, monotone=_hermite_monotone(knots, closed, derivs, axis))


def _deformed(rec: dict) -> bool:
    return any(s[2] is not None for s in rec["sections"])


def _group_key(rec: dict):
    """Yarns batch together when their arrays have one shape and their static fields agree."""
    spine = rec["spine"]
    return (rec["axis"], spine.n_segments, len(rec["sections"]), _deformed(rec), spine.monotone)


def read_texgen(path: str, packing: float = 0.7, n_theta: int = 72, textile: str | None = None) -> TexGenModel:
    """Read a ``.tg3`` file (see the module doc for what is supported)."""
    if not os.path.isfile(path):
        raise ValueError(f"texgen: no such file {path!r}")
    if not 0 < packing <= 1:
        raise ValueError(f"packing: must lie in (0, 1], got {packing}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"texgen: {path} is not valid XML ({err})") from None
    textiles = root.findall("Textile") if root.tag != "Textile" else [root]
    if textile is not None:
        textiles = [t for t in textiles if t.get("name") == textile]
    if not textiles:
        raise ValueError(f"texgen: no <Textile> {'named ' + repr(textile) + ' ' if textile else ''}in {path}")
    tx = textiles[0]
    notes: list = []
    # Polygon sections are sampled at as many angles as their largest has points, at least n_theta.
    n_theta = max([n_theta] + [len(s.findall("PolygonPoint")) for s in tx.iter("Section")
                               if s.get("type") == "CSectionPolygon"])
    yarn_els = tx.findall("Yarn")
    if not yarn_els:
        raise ValueError(f"texgen: the textile in {path} has no yarns")
    records = []
    for k, el in enumerate(yarn_els):
        try:
            rec = _yarn_record(el, k, n_theta, notes)
            rec["spine"] = _spine(rec)
        except ValueError as err:
            msg = str(err)
            raise ValueError(msg if msg.startswith("Yarn[") else f"Yarn[{k}]: {msg}") from None
        records.append(rec)
    errors = [r["polygon_error"] for r in records if r["polygon_error"] is not None]
    if errors:
        r_min = min(min(s[0], s[1]) for r in records for s in r["sections"])
        worst = max(errors)
        notes.append(f"polygon, rectangle, lenticular or hybrid sections: sampled at {n_theta} angles (a scale field "
                     f"on an ellipse); largest distance to their contours {worst:.3g} ({worst / r_min:.2g} of the "
                     "smallest radius)")
    box = _domain_box(tx)
    lengths = np.zeros(3)
    for rec in records:
        lengths[rec["axis"]] = max(lengths[rec["axis"]], rec["period"][rec["axis"]])
        tp = _transverse_period(rec)
        if tp is not None:
            lengths[1 - rec["axis"]] = max(lengths[1 - rec["axis"]], tp)
    if box is None:
        if np.any(lengths[:2] <= 0):
            raise ValueError("texgen: no Domain and no repeats to give the box period in x1 and x2")
        z = []
        for rec in records:
            r = max(max(s[0], s[1]) * (1 if s[2] is None else float(np.max(s[2]))) for s in rec["sections"])
            z += [rec["points"][:, 2].min() - r, rec["points"][:, 2].max() + r]
        lo = np.array([0.0, 0.0, min(z)])
        hi = np.array([lengths[0], lengths[1], max(z)])
        trimmed = False
    else:
        lo, hi = box
        trimmed = True
        for ax in (0, 1):
            if lengths[ax] > 0 and abs((hi[ax] - lo[ax]) - lengths[ax]) > 1e-9 * lengths[ax]:
                raise ValueError(
                    f"Domain: its x{ax + 1} length {hi[ax] - lo[ax]:g} is not the yarns' period {lengths[ax]:g} "
                    "(jaxweave's box is one periodic cell)"
                )
    # Families: along x1 warp; along x2 binder if the path climbs more than three section heights.
    for rec in records:
        if rec["axis"] == 0:
            rec["family"] = "warp"
        else:
            climb = np.ptp(rec["points"][:, 2]) if len(rec["points"]) > 1 else 0.0
            height = 2 * min(s[1] for s in rec["sections"])
            rec["family"] = "binder" if climb > 3.0 * height else "weft"
    groups = []
    order = sorted(range(len(records)), key=lambda k: (_group_key(records[k]), k))
    keys = sorted({_group_key(r) for r in records}, key=str)
    for key in keys:
        members = [k for k in order if _group_key(records[k]) == key]
        groups.append(stack_group([_yarn(records[k]) for k in members], [packing] * len(members), members,
                                  [records[k]["family"] for k in members], 1 - key[0]))
    rve = RVE(jnp.asarray(lo, float), jnp.asarray(hi, float), tuple(groups), trimmed=trimmed)
    info = [{"index": k, "family": r["family"], "axis": r["axis"], "n_nodes": int(len(r["points"]) + 1),
             "n_sections": len(r["sections"])} for k, r in enumerate(records)]
    return TexGenModel(rve, info, notes, name=tx.get("name", "texgen"), source=os.path.abspath(path))


def _yarn(rec: dict) -> Yarn:
    secs = rec["sections"]
    n = len(secs)
    a = jnp.asarray([s[0] for s in secs], float)
    b = jnp.asarray([s[1] for s in secs], float)
    if n == 1:
        stations = jnp.zeros(1)
    else:
        # Node sections sit at the master nodes, mid-node ones at their segment parameters.
        knots = rec["knots"]
        stations = jnp.asarray([knots[i] + t * (knots[i + 1] - knots[i]) for i, t in rec["slots"]], float)
    if not _deformed(rec):
        return Yarn(rec["spine"], EllipseSection(stations, a, b))
    n_theta = next(len(s[2]) for s in secs if s[2] is not None)
    scale = jnp.asarray(np.stack([np.ones(n_theta) if s[2] is None else s[2] for s in secs]), float)
    return Yarn(rec["spine"], EllipseSection(stations, a, b, stations, scale))
