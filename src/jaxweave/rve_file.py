"""An RVE as a JSON file (``rve.json``): every yarn's spine, section law and packing, the box.

``jaxweave geometry`` writes the contact-free RVE this way beside ``geometry.json``, so that later
commands (``jaxweave export-texgen``) and other tools take the geometry as it was made, without
running inflate again. The file is self-describing, plain JSON, and reads back to the same
arrays (full float64 precision: Python's ``repr`` of a float round-trips)::

    {"format": "jaxweave-rve", "version": 1, "lo": [3], "hi": [3], "trimmed": bool,
     "periodic_x3": bool,
     "yarns": [{"index": k, "family": "warp" | "weft" | "binder", "packing": f,
                "transverse_axis": 0 | 1,
                "spine": {"knots", "points", "derivs", "period", "frame_ref", "axis", "monotone"},
                "section": {"stations", "a", "b", "scale_stations", "scale"}}, ...]}
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from .export import atomic_path
from .rve import RVE, stack_group
from .section import EllipseSection
from .spine import Spine
from .weave import FAMILIES
from .yarn import Yarn

__all__ = ["rve_to_dict", "rve_from_dict", "write_rve_json", "read_rve_json"]

FORMAT, VERSION = "jaxweave-rve", 1
_SPINE = ("knots", "points", "derivs", "period", "frame_ref")
_SECTION = ("stations", "a", "b", "scale_stations", "scale")
_NAMES = {v: k for k, v in FAMILIES.items()}


def rve_to_dict(rve: RVE) -> dict:
    """The RVE as plain lists and numbers (see the module doc for the layout)."""
    yarns = []
    for g in rve.groups:
        host = jax.tree.map(np.asarray, g.yarns)
        packing = np.asarray(g.packing)
        for i, k in enumerate(g.index):
            spine = {f: getattr(host.spine, f)[i].tolist() for f in _SPINE}
            spine.update(axis=int(g.yarns.spine.axis), monotone=bool(g.yarns.spine.monotone))
            yarns.append({
                "index": int(k),
                "family": _NAMES[g.family[i]],
                "packing": float(packing[i]),
                "transverse_axis": int(g.transverse_axis),
                "spine": spine,
                "section": {f: getattr(host.section, f)[i].tolist() for f in _SECTION},
            })
    yarns.sort(key=lambda y: y["index"])
    return {"format": FORMAT, "version": VERSION, "lo": np.asarray(rve.lo).tolist(),
            "hi": np.asarray(rve.hi).tolist(), "trimmed": bool(rve.trimmed), "periodic_x3": bool(rve.periodic_x3),
            "yarns": yarns}


def _array(rec: dict, key: str, where: str, ndim: int) -> np.ndarray:
    if key not in rec:
        raise ValueError(f"{where}.{key}: missing")
    try:
        v = np.asarray(rec[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key}: expected numbers") from None
    if v.ndim != ndim or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}.{key}: expected a finite array of {ndim} dimension(s), got shape {v.shape}")
    return v


def _yarn(rec: dict, where: str) -> Yarn:
    sp, se = rec.get("spine"), rec.get("section")
    if not isinstance(sp, dict) or not isinstance(se, dict):
        raise ValueError(f"{where}: expected tables 'spine' and 'section'")
    s = {k: _array(sp, k, f"{where}.spine", 1 if k in ("knots", "period") else 2) for k in _SPINE}
    c = {k: _array(se, k, f"{where}.section", 2 if k == "scale" else 1) for k in _SECTION}
    if not (np.all(c["a"] > 0) and np.all(c["b"] > 0)):
        raise ValueError(f"{where}.section: radii a and b must be > 0")
    if sp.get("axis") not in (0, 1):
        raise ValueError(f"{where}.spine.axis: expected 0 or 1, got {sp.get('axis')!r}")
    spine = Spine(*(jnp.asarray(s[k]) for k in _SPINE), axis=int(sp["axis"]), monotone=bool(sp.get("monotone")))
    return Yarn(spine, EllipseSection(*(jnp.asarray(c[k]) for k in _SECTION)))


def _key(yarn: Yarn, rec: dict) -> tuple:
    """Yarns stack into one group when their arrays have one shape and their static fields agree."""
    shapes = tuple(x.shape for x in jax.tree.leaves(yarn))
    return (yarn.spine.axis, yarn.spine.monotone, int(rec["transverse_axis"]), shapes)


def rve_from_dict(d: dict) -> RVE:
    """The RVE of :func:`rve_to_dict`'s layout; a ``ValueError`` names the field when it is not."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"rve: not a {FORMAT} document (its 'format' field)")
    if d.get("version") != VERSION:
        raise ValueError(f"rve.version: expected {VERSION}, got {d.get('version')!r}")
    lo, hi = _array(d, "lo", "rve", 1), _array(d, "hi", "rve", 1)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
        raise ValueError("rve.lo, rve.hi: expected two corners of a box, hi > lo on every axis")
    recs = d.get("yarns")
    if not isinstance(recs, list) or not recs:
        raise ValueError("rve.yarns: expected a non-empty list")
    if sorted(r.get("index") for r in recs) != list(range(len(recs))):
        raise ValueError("rve.yarns: the indices must be 0 ... n - 1, each once")
    yarns, groups = {}, {}
    for r in recs:
        where = f"rve.yarns[{r['index']}]"
        if r.get("family") not in FAMILIES:
            raise ValueError(f"{where}.family: expected one of {', '.join(FAMILIES)}, got {r.get('family')!r}")
        if r.get("transverse_axis") not in (0, 1):
            raise ValueError(f"{where}.transverse_axis: expected 0 or 1, got {r.get('transverse_axis')!r}")
        if not 0 < float(r.get("packing", 0)) <= 1:
            raise ValueError(f"{where}.packing: must lie in (0, 1], got {r.get('packing')!r}")
        yarns[r["index"]] = _yarn(r, where)
        groups.setdefault(_key(yarns[r["index"]], r), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: min(r["index"] for r in groups[k])):
        members = sorted(groups[key], key=lambda r: r["index"])
        out.append(stack_group([yarns[r["index"]] for r in members], [float(r["packing"]) for r in members],
                               [r["index"] for r in members], [r["family"] for r in members], key[2]))
    return RVE(jnp.asarray(lo), jnp.asarray(hi), tuple(out), trimmed=bool(d.get("trimmed")),
               periodic_x3=bool(d.get("periodic_x3")))


def write_rve_json(path: str, rve: RVE) -> str:
    """Write ``rve`` to ``path`` (atomically); returns the path."""
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        json.dump(rve_to_dict(rve), fh)
        fh.write("\n")
    return path


def read_rve_json(path: str) -> RVE:
    """Read an ``rve.json`` written by :func:`write_rve_json`."""
    if not os.path.isfile(path):
        raise ValueError(f"rve: no such file {path!r}")
    try:
        with open(path) as fh:
            d = json.load(fh)
    except json.JSONDecodeError as err:
        raise ValueError(f"rve: {path} is not valid JSON ({err})") from None
    return rve_from_dict(d)
