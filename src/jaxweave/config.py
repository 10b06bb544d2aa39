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
    crimp = "weft"                 # or "both": 2D fabrics with warp and weft crimped (then made contact-free)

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

    [weave.binder.profile]         # a(u), b(u): factors of width/height at stations u (2.1)
    u = [0.0, 0.25, 0.5, 0.75]
    width = [1.0, 0.9, 1.0, 0.9]
    height = [1.0, 0.8, 1.0, 0.8]

    [rve]
    path = "offset"                # or "spline" (TexGen-style paths, then made contact-free; crimp "both": the default)
    # trim_x3 = [-0.1, 1.0]
    # periodic_x3 = true           # with trim_x3: the box is one x3 period of a stack of plies

    [contact]
    # offset = 0.001               # default: 2% of the smallest radius (mesh, fTetWild: 0.75 x envelope)
    # master = "warp"

    [mesh]
    size = 4.0                     # in smallest section radii
    envelope = 0.4                 # in smallest section radii
    bins = 8
    threads = 1
    time_limit = 1800.0
    periodic = true
    opt_iter = 20                  # fTetWild optimisation passes at most
    fit = "volume"                 # interface vertices onto the yarn surfaces, yarn volumes kept
    mesher = "auto"                # gmsh (the surface stage kept node for node), fTetWild where it refuses
    from_surfaces = false          # fTetWild: mesh the conforming surface stage instead of the tubes
    surface_ns = 3                 # its coarse size: a quarter section in 2^ns segments
    surface_levels = 1             # its quadtree splits at contacts and box planes
    # memory_limit = 16.0          # GiB for the mesher (default: 80% of the physical memory)

    [output]
    formats = ["vtu", "msh", "inp"]  # the mesh files written (report.json always)

Every key, its type, default and meaning is in :data:`SCHEMA` (the reference in docs/config.md is
generated from it).

:func:`load_config` reads a file, :func:`parse_config` a dict; both return a :class:`Config`
whose :meth:`Config.to_dict` is the fully resolved configuration (``jaxweave show --config FILE
--dump``). Every error is a ``ValueError`` whose message starts with the key path, e.g.
``weave.binder.height: must be > 0, got -0.1``.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .mesh.volume import DEFAULT_ENVELOPE, DEFAULT_OPT_ITER, DEFAULT_SIZE, MESH_SURFACE
from .rve import default_path
from .weave import CRIMPS, Weave, format_code, parse_code, preset, preset_names

__all__ = ["Config", "Key", "SCHEMA", "load_config", "parse_config", "dump_config", "resolve"]

FAMILY = "<family>"  # stands for warp, weft and binder in a key path


@dataclass(frozen=True)
class Key:
    """One configuration key: its path, how the reference shows its type and default, what it
    means, and (for the keys read generically) the function that validates a value.

    ``check(value, path)`` returns the parsed value or raises ``ValueError`` naming ``path``;
    ``default`` is the parsed value when the key is absent (``None``: none, or worked out from the
    other keys, as ``shown_default`` says). The keys of ``[weave]`` have ``check = None``: they
    are read together by ``_parse_weave`` (a preset's values are their defaults)."""

    path: str
    type: str
    doc: str
    default: object = None
    shown_default: str | None = None
    check: Callable | None = None


def _num(low: float | None = 0.0, closed: bool = False, high: float | None = None, integer: bool = False):
    """A checker for a number > low (>= low when ``closed``) and < high."""

    def check(v, key):
        x = _number(v, key, positive=False, integer=integer)
        if low is not None and (x < low if closed else x <= low):
            raise ValueError(f"{key}: must be {'>=' if closed else '>'} {low:g}, got {x}")
        if high is not None and not x < high:
            raise ValueError(f"{key}: must be below {high:g}, got {x}")
        return x

    return check


def _choice(*choices):
    return lambda v, key: _string(v, key, choices)


def _boolean(v, key):
    if not isinstance(v, bool):
        raise ValueError(f"{key}: expected true or false, got {v!r}")
    return v


def _trim(v, key):
    t = _list(v, key)
    if len(t) != 2:
        raise ValueError(f"{key}: expected [z_lo, z_hi], got {t!r}")
    trim = tuple(_number(x, f"{key}[{i}]", positive=False) for i, x in enumerate(t))
    if not trim[0] < trim[1]:
        raise ValueError(f"{key}: expected z_lo < z_hi, got {list(trim)}")
    return trim


MESH_FORMATS = ("vtu", "msh", "inp")


def check_formats(v, key):
    """The mesh formats of a list such as ``["vtu", "inp"]``, in the list's order, once each."""
    names = [_string(x, f"{key}[{i}]", MESH_FORMATS) for i, x in enumerate(_list(v, key))]
    if not names:
        raise ValueError(f"{key}: give at least one of {', '.join(MESH_FORMATS)}")
    return tuple(dict.fromkeys(names))


#: Every key of a configuration file, in the order of the reference (docs/config.md).
SCHEMA = (
    Key("weave.preset", "string", "start from this preset (`jaxweave presets`); the other keys override it"),
    Key("weave.coding", "list of rows of codes",
        'one row per weft/binder yarn, one code `"LAYER+"`/`"LAYER-"` per warp column (above/below '
        "that warp layer); replaces the preset's", shown_default="the preset's"),
    Key("weave.n_layers", "integer >= 1", "warp layers", shown_default="1 or the preset's"),
    Key("weave.weft_stack", "list of integers", "x1 stack of every coding row", shown_default="one stack per row"),
    Key("weave.n_stacks", "integer", "stacks per period along x1", shown_default="largest stack + 1"),
    Key("weave.weft_family", 'list of `"weft"`/`"binder"`', "family of every coding row",
        shown_default='all `"weft"`'),
    Key("weave.warp_spacing", "number > 0", "pitch of the warp columns along x2", shown_default="1.0"),
    Key("weave.weft_spacing", "number > 0", "pitch of the weft stacks along x1", shown_default="1.0"),
    Key("weave.layer_spacing", "number > 0", "pitch of the warp layers along x3",
        shown_default="warp height + largest weft height"),
    Key("weave.modulus", "number > 0", "tangent modulus of the Eq. 3 Hermite joins (1: the chord)",
        shown_default="1.0"),
    Key("weave.crimp", '`"weft"` or `"both"`', "which families crimp: the weft and binders round straight warp "
        'yarns (2.1), or, for 2D fabrics (one warp layer, one weft per stack), both on splines through their '
        "crossings, each yarn its own half-height off the mid-plane, made contact-free (2.6)",
        shown_default='`"weft"` or the preset\'s'),
    Key("weave.name", "string", "name used in reports and pictures", shown_default='the preset\'s or "custom"'),
    Key("weave.description", "string", "one line shown by `jaxweave show`", shown_default="the preset's"),
    Key("weave.warp.width", "number > 0", "full width (along x2) of the warp sections", shown_default="0.8"),
    Key("weave.warp.height", "number > 0", "full height (along x3) of the warp sections", shown_default="0.2"),
    Key("weave.weft.width", "number > 0, or a list", "full width of the rows of family weft (a list: one per such "
        "row, in coding order)", shown_default="0.8"),
    Key("weave.weft.height", "number > 0, or a list", "full height of the rows of family weft",
        shown_default="0.2"),
    Key("weave.binder.width", "number > 0, or a list", "full width of the rows of family binder",
        shown_default="0.8"),
    Key("weave.binder.height", "number > 0, or a list", "full height of the rows of family binder",
        shown_default="0.2"),
    Key(f"weave.{FAMILY}.packing", "number in (0, 1]", "fibre packing fraction inside the yarns of the family",
        shown_default="0.7"),
    Key(f"weave.{FAMILY}.profile.u", "list of numbers in [0, 1), increasing",
        "section stations along the yarns of the family, as spine parameters (the fraction of the "
        "yarn's length over one period; x1 / period for warp yarns): a(u), b(u) linear between "
        "them, periodic (2.1, Fig. 7)", shown_default="none (constant sections)"),
    Key(f"weave.{FAMILY}.profile.width", "list of numbers in (0, 1]",
        "width at each station as a fraction of the family's width (which is thus the largest)",
        shown_default="all 1"),
    Key(f"weave.{FAMILY}.profile.height", "list of numbers in (0, 1]",
        "height at each station as a fraction of the family's height", shown_default="all 1"),
    Key("rve.path", '`"offset"` or `"spline"`',
        "weft paths: the 2.1 construction (offset curves and Hermite joins), or TexGen-style splines "
        'through the passage points, made contact-free (2.6); `crimp = "both"` takes `"spline"` only',
        shown_default='`"offset"`; `"spline"` with `crimp = "both"`', check=_choice("offset", "spline")),
    Key("rve.trim_x3", "`[z_lo, z_hi]`", "trim planes normal to x3 (2.3, Fig. 23)", shown_default="none",
        check=_trim),
    Key("rve.periodic_x3", "boolean", "with `trim_x3`: the box is one x3 period of a stack of the fabric's copies "
        "(yarn parts cut off by a trim plane come back through the other, Fig. 23b); the period z_hi - z_lo must "
        "exceed the fabric's thickness", False, check=_boolean),
    Key("contact.offset", "number >= 0", "detection offset of the contact-free geometry (2.2)",
        shown_default="2% of the smallest radius; `jaxweave mesh` with fTetWild: 0.75 x the envelope",
        check=_num(closed=True)),
    Key("contact.master", '`"warp"`, `"weft"` or `"binder"`', "family kept at nominal size where yarns meet "
        "(Fig. 33)", shown_default="none (balanced)", check=_choice("warp", "weft", "binder")),
    Key("mesh.size", "number > 0", "tet edge length away from surfaces, in smallest section radii", DEFAULT_SIZE,
        check=_num()),
    Key("mesh.envelope", "number in (0, 1)", "fTetWild envelope, in smallest section radii", DEFAULT_ENVELOPE,
        check=_num(high=1.0)),
    Key("mesh.bins", "integer > 0", "material bins by fibre angle (2.5)", 8, check=_num(integer=True)),
    Key("mesh.threads", "integer >= 0", "mesher threads (0: all cores)", 1, check=_num(closed=True, integer=True)),
    Key("mesh.time_limit", "number > 0", "seconds before the mesher is stopped", 1800.0, check=_num()),
    Key("mesh.periodic", "boolean", "write the periodic `*EQUATION`s into rve.inp", True, check=_boolean),
    Key("mesh.opt_iter", "integer >= 0", "fTetWild optimisation passes at most", DEFAULT_OPT_ITER,
        check=_num(closed=True, integer=True)),
    Key("mesh.memory_limit", "number > 0", "GiB of address space for the mesher; past it the run stops with an "
        "error naming the limit", shown_default="80% of the physical memory", check=_num()),
    Key("mesh.fit", '`"volume"`, `"surface"` or `"none"`', "interface vertices moved onto the exact yarn "
        "surfaces, then offset so each yarn's meshed volume is its geometric one (volume); onto the surfaces only "
        "(surface, fTetWild only); left where the mesher put them (none). With gmsh, volume offsets the yarn/resin "
        "nodes off the box faces", "volume", check=_choice("volume", "surface", "none")),
    Key("mesh.mesher", '`"auto"`, `"gmsh"` or `"tetwild"`', "gmsh filling the surface stage's conforming surface "
        "without changing it (opposite faces match node for node, the same input gives the same mesh), or fTetWild "
        "on the yarn tubes (robust); auto: gmsh, and fTetWild where gmsh is missing or the surface route refuses "
        "(report.json `route` says which ran)", "auto", check=_choice("auto", "gmsh", "tetwild")),
    Key("mesh.from_surfaces", "boolean", "mesh the surface stage's conforming surface (contact interfaces shared "
        "node for node) instead of the yarn tubes", False, check=_boolean),
    Key("mesh.surface_ns", "integer >= 1", "with from_surfaces or gmsh: a quarter section in 2^ns segments (the coarse "
        "surface size, 2.4.1)", MESH_SURFACE["ns"], check=_num(low=1, closed=True, integer=True)),
    Key("mesh.surface_levels", "integer >= 0", "with from_surfaces or gmsh: quadtree splits at contacts and box planes "
        "(Figs. 15-18)", MESH_SURFACE["levels"], check=_num(closed=True, integer=True)),
    Key("output.formats", 'list of `"vtu"`, `"msh"`, `"inp"`', "mesh files `jaxweave mesh` writes besides "
        "report.json", MESH_FORMATS, check=check_formats),
)


def _expand(path: str) -> list[str]:
    return [path.replace(FAMILY, f) for f in ("warp", "weft", "binder")] if FAMILY in path else [path]


_PATHS = [p for key in SCHEMA for p in _expand(key.path)]


def _children(prefix: str) -> set:
    """The keys allowed right below ``prefix`` (``""``: the tables)."""
    return {p[len(prefix):].split(".")[0] for p in _PATHS if p.startswith(prefix)}


_SECTIONS = _children("")
_WEAVE_KEYS = _children("weave.")
_FAMILY_KEYS = _children("weave.warp.") | _children("weave.weft.")
_PROFILE_KEYS = _children("weave.warp.profile.")
_GENERIC = {key.path: key for key in SCHEMA if key.check is not None}


def _section_defaults(name: str) -> dict:
    return {k: _GENERIC[f"{name}.{k}"].default for k in sorted(_children(name + "."))}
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
    """A resolved configuration: the :class:`Weave` (or a TexGen model read from a ``.tg3``) and
    the options of the later stages."""

    weave: Weave
    path: str | None = None
    trim_x3: tuple | None = None
    offset: float | None = None
    master: str | None = None
    mesh: dict = field(default_factory=lambda: _section_defaults("mesh"))
    output: dict = field(default_factory=lambda: _section_defaults("output"))
    periodic_x3: bool = False

    def __post_init__(self):
        if self.path is None:  # the weave's own construction
            object.__setattr__(self, "path", default_path(self.weave))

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
            "crimp": w.crimp,
            "warp": {"width": float(w.warp_width), "height": float(w.warp_height),
                     "packing": float(w.packing.get("warp", 0.7))},
        }
        for name in ("weft", "binder"):
            rows = np.flatnonzero(fam == name)
            if len(rows):
                weave[name] = {"width": [float(x) for x in w.weft_width[rows]],
                               "height": [float(x) for x in w.weft_height[rows]],
                               "packing": float(w.packing.get(name, 0.7))}
        for name, profile in w.profiles.items():
            if name in weave:
                weave[name]["profile"] = {k: list(v) for k, v in profile.items()}
        mesh = {k: v for k, v in self.mesh.items() if v is not None}  # TOML has no null
        output = {"formats": list(self.output["formats"])}
        out = {"weave": weave, "rve": {"path": self.path}, "contact": {}, "mesh": mesh, "output": output}
        if self.trim_x3 is not None:
            out["rve"]["trim_x3"] = list(self.trim_x3)
        if self.periodic_x3:
            out["rve"]["periodic_x3"] = True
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
    if "crimp" in d:
        kw["crimp"] = _string(d["crimp"], "weave.crimp", CRIMPS)
    elif base is not None:
        kw["crimp"] = base.crimp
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
    profiles = dict(base.profiles) if base is not None else {}
    if "profile" in warp:
        profiles["warp"] = _parse_profile(warp["profile"], "weave.warp.profile")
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
        if "profile" in t:
            profiles[name] = _parse_profile(t["profile"], f"weave.{name}.profile")
        elif name in profiles and not len(rows):
            del profiles[name]  # the preset's profile of a family this coding no longer has
    kw.update(weft_width=widths, weft_height=heights, packing=packing, profiles=profiles)
    try:
        return Weave(**kw)
    except ValueError as err:
        raise ValueError(_weave_error(str(err), fam)) from None


def _parse_profile(v, key: str) -> dict:
    """``[weave.FAMILY.profile]``: stations ``u`` and the ``width``/``height`` factors (lists of
    numbers; the ranges are checked by :class:`Weave`)."""
    t = _table(v, key)
    _check_keys(t, _PROFILE_KEYS, key + ".")
    if "u" not in t:
        raise ValueError(f"{key}.u: missing (the stations, spine parameters in [0, 1))")
    return {k: [_number(x, f"{key}.{k}[{i}]", positive=False) for i, x in enumerate(_list(t[k], f"{key}.{k}"))]
            for k in t}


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
    if head.startswith("profiles."):
        _, family, *leaf = head.split(".")
        return ".".join(["weave", family, "profile", *leaf]) + sep + rest
    return "weave." + msg


def parse_config(d: dict) -> Config:
    """A :class:`Config` from a parsed TOML document (a dict)."""
    _table(d, "config")
    _check_keys(d, _SECTIONS, "")
    if "weave" not in d:
        raise ValueError("weave: missing table [weave] (a preset or a coding matrix)")
    weave = _parse_weave(_table(d["weave"], "weave"))
    rve, contact, mesh, output = (_parse_section(d, name) for name in ("rve", "contact", "mesh", "output"))
    if rve["path"] == "offset" and weave.crimp == "both":
        raise ValueError('rve.path: "offset" builds weft paths round straight warp yarns; weave.crimp = "both" puts '
                         'both families on splines through their crossings: use "spline" (its default)')
    if rve["periodic_x3"] and rve["trim_x3"] is None:
        raise ValueError("rve.periodic_x3: needs rve.trim_x3 = [z_lo, z_hi] (their distance is the x3 period)")
    return Config(weave, rve["path"], rve["trim_x3"], contact["offset"], contact["master"], mesh, output,
                  rve["periodic_x3"])


def _parse_section(d: dict, name: str) -> dict:
    """A table read generically from :data:`SCHEMA`: every key checked, absent ones defaulted."""
    t = _table(d.get(name, {}), name)
    allowed = _children(name + ".")
    _check_keys(t, allowed, name + ".")
    out = {}
    for k in sorted(allowed):
        key = _GENERIC[f"{name}.{k}"]
        out[k] = key.check(t[k], key.path) if k in t else key.default
    return out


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
    if not isinstance(config.weave, Weave):
        raise ValueError("--dump: a TexGen model is not a weave config (its geometry is the .tg3 file's)")
    import tomli_w

    return tomli_w.dumps(config.to_dict())


def resolve(spec: str) -> Config:
    """A preset name, the path of a ``.toml`` file or of a TexGen ``.tg3`` model, as the command
    line takes them. A ``.tg3`` gives a config whose ``weave`` is the
    :class:`jaxweave.texgen.TexGenModel` read (every yarn at packing 0.7) and the other options at
    their defaults."""
    if spec.lower().endswith(".tg3"):
        from .texgen import read_texgen

        return Config(read_texgen(spec))
    if spec.endswith(".toml") or os.path.sep in spec or os.path.isfile(spec):
        return load_config(spec)
    return Config(preset(spec))
