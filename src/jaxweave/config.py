"""Configuration files (TOML): a weave (a preset plus overrides, or a full coding matrix), the
RVE options, the contact-free geometry and the mesh, validated with errors that name the key.

A complete example (every key optional except a ``preset`` or a ``coding``)::

    [weave]
    preset = "layer-to-layer"      # start from a preset; or give coding (and n_layers, ...)
    name = "my-interlock"
    # coding = [["0+", "0-"], ["0-", "0+"]]   # one row per weft/binder yarn
    # n_layers = 1
    # weft_stack = [0, 1]                     # x1 stack of every row
    # weft_family = ["weft", "weft"]          # "weft" or "binder" per row
    warp_spacing = 1.0
    weft_spacing = 1.0
    layer_spacing = 0.4
    modulus = 1.0

    [weave.warp]
    width = 0.8
    height = 0.2
    packing = 0.7

    [weave.weft]                   # the rows of family "weft"; a list gives one value per row
    width = 0.8
    height = 0.2
    packing = 0.7

    [weave.binder]                 # the rows of family "binder"
    width = 0.4
    height = 0.1
    packing = 0.7

    [rve]
    path = "offset"                # or "spline" (TexGen-style paths, then made contact-free)
    # trim_x3 = [-0.1, 1.0]

    [contact]
    # offset = 0.001               # default: 2% of the smallest radius
    # master = "warp"

    [mesh]
    size = 2.0                     # in smallest section radii
    envelope = 0.04                # in smallest section radii
    bins = 8
    threads = 1
    time_limit = 1800.0
    periodic = true
    opt_iter = 80                  # fTetWild optimisation passes at most
    # memory_limit = 16.0          # GiB for the mesher (default: 80% of the physical memory)

:func:`load_config` reads a file, :func:`parse_config` a dict; both return a :class:`Config`
whose :meth:`Config.to_dict` is the fully resolved configuration (``jaxweave show --config FILE
--dump``). Every error is a ``ValueError`` whose message starts with the key path, e.g.
``weave.binder.height: must be > 0, got -0.1``.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field

import numpy as np

from .weave import Weave, format_code, parse_code, preset, preset_names

__all__ = ["Config", "load_config", "parse_config", "dump_config", "resolve"]

_WEAVE_KEYS = {"preset", "name", "description", "coding", "n_layers", "weft_stack", "n_stacks", "weft_family",
               "warp_spacing", "weft_spacing", "layer_spacing", "modulus", "warp", "weft", "binder"}
_FAMILY_KEYS = {"width", "height", "packing"}
_SECTIONS = {"weave", "rve", "contact", "mesh"}
_RVE_KEYS = {"path", "trim_x3"}
_CONTACT_KEYS = {"offset", "master"}
_MESH_DEFAULTS = {"size": 2.0, "envelope": 0.04, "bins": 8, "threads": 1, "time_limit": 1800.0, "periodic": True,
                  "opt_iter": 80, "memory_limit": None}
# Weave's own field names in its error messages -> the config key paths.
_WEAVE_FIELD_KEYS = {
    "warp_width": "weave.warp.width",
    "warp_height": "weave.warp.height",
    "weft_width": "weave.weft.width",
    "weft_height": "weave.weft.height",
    "packing.warp": "weave.warp.packing",
    "packing.weft": "weave.weft.packing",
    "packing.binder": "weave.binder.packing",
}


@dataclass(frozen=True)
class Config:
    """A resolved configuration: the :class:`Weave` and the options of the later stages."""

    weave: Weave
    path: str = "offset"
    trim_x3: tuple | None = None
    offset: float | None = None
    master: str | None = None
    mesh: dict = field(default_factory=lambda: dict(_MESH_DEFAULTS))

    def to_dict(self) -> dict:
        """The fully resolved configuration, in the file's layout (every key explicit)."""
        w = self.weave
        fam = np.asarray(w.weft_family)
        weave = {
            "name": w.name,
            "description": w.description,
            "coding": [[format_code(int(c)) for c in row] for row in w.coding],
            "n_layers": int(w.n_layers),
            "weft_stack": [int(s) for s in w.weft_stack],
            "n_stacks": int(w.n_stacks),
            "weft_family": list(w.weft_family),
            "warp_spacing": float(w.warp_spacing),
            "weft_spacing": float(w.weft_spacing),
            "layer_spacing": float(w.layer_spacing),
            "modulus": float(w.modulus),
            "warp": {"width": float(w.warp_width), "height": float(w.warp_height),
                     "packing": float(w.packing.get("warp", 0.7))},
        }
        for name in ("weft", "binder"):
            rows = np.flatnonzero(fam == name)
            if len(rows):
                weave[name] = {"width": [float(x) for x in w.weft_width[rows]],
                               "height": [float(x) for x in w.weft_height[rows]],
                               "packing": float(w.packing.get(name, 0.7))}
        mesh = {k: v for k, v in self.mesh.items() if v is not None}  # TOML has no null
        out = {"weave": weave, "rve": {"path": self.path}, "contact": {}, "mesh": mesh}
        if self.trim_x3 is not None:
            out["rve"]["trim_x3"] = list(self.trim_x3)
        if self.offset is not None:
            out["contact"]["offset"] = self.offset
        if self.master is not None:
            out["contact"]["master"] = self.master
        return out


# ------------------------------------------------------------------------------------------
# Typed getters: each names the key path in its error
# ------------------------------------------------------------------------------------------
def _table(d, key: str) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{key}: expected a table, got {type(d).__name__} {d!r}")
    return d


def _check_keys(d: dict, allowed: set, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise ValueError(f"{prefix}{k}: unknown key (expected one of {', '.join(sorted(allowed))})")


def _number(v, key: str, positive: bool = True, integer: bool = False):
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{key}: expected a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"{key}: must be finite, got {v}")
    if integer and int(v) != v:
        raise ValueError(f"{key}: expected an integer, got {v}")
    if positive and v <= 0:
        raise ValueError(f"{key}: must be > 0, got {v}")
    return int(v) if integer else float(v)


def _string(v, key: str, choices=None) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{key}: expected a string, got {type(v).__name__} {v!r}")
    if choices is not None and v not in choices:
        raise ValueError(f"{key}: expected one of {', '.join(choices)}, got {v!r}")
    return v


def _list(v, key: str) -> list:
    if not isinstance(v, list):
        raise ValueError(f"{key}: expected a list, got {type(v).__name__} {v!r}")
    return v


def _per_row(v, key: str, n: int, positive: bool = True) -> np.ndarray:
    """A number for every one of ``n`` rows: a scalar broadcast, or a list of exactly ``n``."""
    if isinstance(v, list):
        if len(v) != n:
            raise ValueError(f"{key}: expected {n} values (one per row of this family), got {len(v)}")
        return np.array([_number(x, f"{key}[{i}]", positive) for i, x in enumerate(v)])
    return np.full(n, _number(v, key, positive))


# ------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------
def _parse_weave(d: dict) -> Weave:
    _check_keys(d, _WEAVE_KEYS, "weave.")
    if "preset" in d:
        name = _string(d["preset"], "weave.preset")
        if name not in preset_names():
            raise ValueError(f"weave.preset: unknown preset {name!r}; choose one of {', '.join(preset_names())}")
        base = preset(name)
    elif "coding" in d:
        base = None
    else:
        raise ValueError("weave: give a preset (weave.preset) or a coding matrix (weave.coding)")
    kw = {}
    if "coding" in d:
        rows = _list(d["coding"], "weave.coding")
        for i, row in enumerate(rows):
            row = _list(row, f"weave.coding[{i}]")
            for j, c in enumerate(row):
                if isinstance(c, bool) or not isinstance(c, str | int):
                    raise ValueError(f"weave.coding[{i}][{j}]: expected a code such as '0+' or an int, got {c!r}")
                try:
                    parse_code(c)
                except ValueError:
                    raise ValueError(
                        f"weave.coding[{i}][{j}]: expected 'LAYER+' or 'LAYER-' (e.g. '0+'), got {c!r}"
                    ) from None
        kw["coding"] = rows
    elif base is not None:
        kw["coding"] = base.coding
    n_rows = len(kw["coding"])
    same_rows = base is not None and "coding" not in d
    if "n_layers" in d:
        kw["n_layers"] = _number(d["n_layers"], "weave.n_layers", integer=True)
    elif base is not None:
        kw["n_layers"] = base.n_layers
    if "weft_stack" in d:
        kw["weft_stack"] = [_number(x, f"weave.weft_stack[{i}]", positive=False, integer=True)
                            for i, x in enumerate(_list(d["weft_stack"], "weave.weft_stack"))]
    elif same_rows:
        kw["weft_stack"] = base.weft_stack
    if "n_stacks" in d:
        kw["n_stacks"] = _number(d["n_stacks"], "weave.n_stacks", integer=True)
    elif same_rows and "weft_stack" not in d:
        kw["n_stacks"] = base.n_stacks
    if "weft_family" in d:
        fam = [_string(x, f"weave.weft_family[{i}]", ("weft", "binder"))
               for i, x in enumerate(_list(d["weft_family"], "weave.weft_family"))]
    elif same_rows:
        fam = list(base.weft_family)
    else:
        fam = ["weft"] * n_rows
    if len(fam) != n_rows:
        raise ValueError(f"weave.weft_family: expected {n_rows} entries (one per coding row), got {len(fam)}")
    kw["weft_family"] = tuple(fam)
    for key in ("warp_spacing", "weft_spacing", "layer_spacing", "modulus"):
        if key in d:
            kw[key] = _number(d[key], f"weave.{key}")
        elif base is not None:
            kw[key] = getattr(base, key)
    for key in ("name", "description"):
        if key in d:
            kw[key] = _string(d[key], f"weave.{key}")
        elif base is not None:
            kw[key] = getattr(base, key)
    kw.setdefault("name", "custom")
    # Sections and packing by family.
    packing = dict(base.packing) if base is not None else {"warp": 0.7, "weft": 0.7, "binder": 0.7}
    warp = _table(d.get("warp", {}), "weave.warp")
    _check_keys(warp, _FAMILY_KEYS, "weave.warp.")
    for key, attr in (("width", "warp_width"), ("height", "warp_height")):
        if key in warp:
            kw[attr] = _number(warp[key], f"weave.warp.{key}")
        elif base is not None:
            kw[attr] = getattr(base, attr)
    if "packing" in warp:
        packing["warp"] = _number(warp["packing"], "weave.warp.packing")
    fam_arr = np.asarray(fam)
    widths = np.array(base.weft_width, float) if same_rows else np.full(n_rows, 0.8)
    heights = np.array(base.weft_height, float) if same_rows else np.full(n_rows, 0.2)
    for name in ("weft", "binder"):
        t = _table(d.get(name, {}), f"weave.{name}")
        _check_keys(t, _FAMILY_KEYS, f"weave.{name}.")
        rows = np.flatnonzero(fam_arr == name)
        if t and not len(rows) and set(t) - {"packing"}:
            raise ValueError(f"weave.{name}: no coding row is of family {name!r} (see weave.weft_family)")
        if "width" in t:
            widths[rows] = _per_row(t["width"], f"weave.{name}.width", len(rows))
        if "height" in t:
            heights[rows] = _per_row(t["height"], f"weave.{name}.height", len(rows))
        if "packing" in t:
            packing[name] = _number(t["packing"], f"weave.{name}.packing")
    kw.update(weft_width=widths, weft_height=heights, packing=packing)
    try:
        return Weave(**kw)
    except ValueError as err:
        raise ValueError(_weave_error(str(err), fam)) from None


def _weave_error(msg: str, fam) -> str:
    """Weave's message with its field name turned into the config key path (a weft row's
    index becomes the family's table and the row within it)."""
    head, sep, rest = msg.partition(":")
    base, _, index = head.partition("[")
    if base in ("weft_width", "weft_height") and index:
        row = int(index.rstrip("]"))
        name = fam[row]
        within = sum(1 for f in fam[:row] if f == name)
        return f"weave.{name}.{base.split('_')[1]}[{within}] (coding row {row}){sep}{rest}"
    if head in _WEAVE_FIELD_KEYS:
        return _WEAVE_FIELD_KEYS[head] + sep + rest
    return "weave." + msg


def parse_config(d: dict) -> Config:
    """A :class:`Config` from a parsed TOML document (a dict)."""
    _table(d, "config")
    _check_keys(d, _SECTIONS, "")
    if "weave" not in d:
        raise ValueError("weave: missing table [weave] (a preset or a coding matrix)")
    weave = _parse_weave(_table(d["weave"], "weave"))
    rve = _table(d.get("rve", {}), "rve")
    _check_keys(rve, _RVE_KEYS, "rve.")
    path = _string(rve.get("path", "offset"), "rve.path", ("offset", "spline"))
    trim = None
    if "trim_x3" in rve:
        t = _list(rve["trim_x3"], "rve.trim_x3")
        if len(t) != 2:
            raise ValueError(f"rve.trim_x3: expected [z_lo, z_hi], got {t!r}")
        trim = tuple(_number(x, f"rve.trim_x3[{i}]", positive=False) for i, x in enumerate(t))
        if not trim[0] < trim[1]:
            raise ValueError(f"rve.trim_x3: expected z_lo < z_hi, got {list(trim)}")
    contact = _table(d.get("contact", {}), "contact")
    _check_keys(contact, _CONTACT_KEYS, "contact.")
    offset = _number(contact["offset"], "contact.offset", positive=False) if "offset" in contact else None
    if offset is not None and offset < 0:
        raise ValueError(f"contact.offset: must be >= 0, got {offset}")
    master = _string(contact["master"], "contact.master", ("warp", "weft", "binder")) if "master" in contact else None
    mesh_in = _table(d.get("mesh", {}), "mesh")
    _check_keys(mesh_in, set(_MESH_DEFAULTS), "mesh.")
    mesh = dict(_MESH_DEFAULTS)
    for key in ("size", "envelope", "time_limit", "memory_limit"):
        if key in mesh_in:
            mesh[key] = _number(mesh_in[key], f"mesh.{key}")
    if "bins" in mesh_in:
        mesh["bins"] = _number(mesh_in["bins"], "mesh.bins", integer=True)
    if "opt_iter" in mesh_in:
        mesh["opt_iter"] = _number(mesh_in["opt_iter"], "mesh.opt_iter", positive=False, integer=True)
        if mesh["opt_iter"] < 0:
            raise ValueError(f"mesh.opt_iter: must be >= 0, got {mesh['opt_iter']}")
    if "threads" in mesh_in:
        mesh["threads"] = _number(mesh_in["threads"], "mesh.threads", positive=False, integer=True)
        if mesh["threads"] < 0:
            raise ValueError(f"mesh.threads: must be >= 0 (0: all cores), got {mesh['threads']}")
    if "periodic" in mesh_in:
        if not isinstance(mesh_in["periodic"], bool):
            raise ValueError(f"mesh.periodic: expected true or false, got {mesh_in['periodic']!r}")
        mesh["periodic"] = mesh_in["periodic"]
    if not mesh["envelope"] < 1.0:
        raise ValueError(f"mesh.envelope: must be below 1 smallest radius, got {mesh['envelope']}")
    return Config(weave, path, trim, offset, master, mesh)


def load_config(path: str) -> Config:
    """Read and validate a TOML configuration file."""
    if not os.path.isfile(path):
        raise ValueError(f"config: no such file {path!r}")
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"config: {path} is not valid TOML ({err})") from None
    return parse_config(doc)


def dump_config(config: Config) -> str:
    """The resolved configuration as TOML text (reads back to the same :class:`Config`)."""
    import tomli_w

    return tomli_w.dumps(config.to_dict())


def resolve(spec: str) -> Config:
    """A preset name or the path of a ``.toml`` file, as the command line takes them."""
    if spec.endswith(".toml") or os.path.sep in spec or os.path.isfile(spec):
        return load_config(spec)
    return Config(preset(spec))
