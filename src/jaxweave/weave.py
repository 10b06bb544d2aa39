"""Weave coding (paper 2.1, Fig. 9) and presets.

The straight yarns ("warp", along x1) sit on a grid: ``n_columns`` columns along x2 at
``x2 = j * warp_spacing`` and ``n_layers`` layers along x3 at ``x3 = l * layer_spacing``. Every
other yarn ("weft" or "binder") lies in a plane ``x1 = stack * weft_spacing`` and is described by a
coding row: at each warp column, the half-section it passes, written ``"l+"`` (above the section of
layer ``l``) or ``"l-"`` (below it), the paper's A+ / B- notation. Internally a half-section is the
integer ``2 * l + 1`` (above) or ``2 * l`` (below).

The RVE box puts the warp centres and the weft planes on its faces (2.3): the weft spine crosses
the planes ``x2 = 0`` and ``x2 = L2`` at a passage point with a horizontal tangent, so the cell is
periodic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Weave",
    "parse_code",
    "format_code",
    "transition_kinds",
    "PRESETS",
    "preset",
    "preset_names",
]

FAMILIES = {"warp": 1, "weft": 2, "binder": 3}
#: The values of :attr:`Weave.crimp`.
CRIMPS = ("weft", "both")
#: The largest ratio between two lengths of a weave (spacings against yarn sizes).
MAX_SCALE_RATIO = 1e6


def parse_code(code) -> int:
    """``"3+"`` -> 7, ``"0-"`` -> 0; integers pass through."""
    if isinstance(code, (int, np.integer)):
        return int(code)
    s = str(code).strip()
    if len(s) < 2 or s[-1] not in "+-" or not s[:-1].isdigit():
        raise ValueError(f"coding: entry {code!r} is not of the form 'LAYER+' or 'LAYER-' (e.g. '0+')")
    return 2 * int(s[:-1]) + (1 if s[-1] == "+" else 0)


def format_code(code: int) -> str:
    """7 -> ``"3+"``, 0 -> ``"0-"``: the inverse of :func:`parse_code`."""
    return f"{code // 2}{'+' if code % 2 else '-'}"


def transition_kinds(coding: np.ndarray) -> np.ndarray:
    """Kind of each path between consecutive half-sections, per weft row (index into
    :data:`jaxweave.spine.TRANSITION_KINDS`: 0 wrap both, 1 wrap A, 2 wrap B, 3 Hermite).

    The path wraps a section's offset curve when it turns towards that section: over A and then
    down (A+ descending), under A and then up, or arriving under B from above / over B from
    below. The direction is fixed by the coding alone, given that a weft between two layers fits
    the gap (checked by :class:`Weave`)."""
    coding = np.atleast_2d(np.asarray(coding))
    la, sa = coding // 2, np.where(coding % 2 == 1, 1, -1)
    lb, sb = np.roll(la, -1, axis=1), np.roll(sa, -1, axis=1)
    kinds = np.full(coding.shape, 3, dtype=np.int32)
    same = sa == sb
    down = same & (la > lb)
    up = same & (la < lb)
    kinds[down & (sa > 0)] = 1
    kinds[down & (sa < 0)] = 2
    kinds[up & (sa > 0)] = 2
    kinds[up & (sa < 0)] = 1
    kinds[(sa > 0) & (sb < 0) & (lb <= la)] = 0
    kinds[(sa < 0) & (sb > 0) & (lb >= la)] = 0
    return kinds


def _positive(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return v


def _check_profile(family: str, profile) -> dict:
    """A section profile, validated: ``{"u": (...), "width": (...), "height": (...)}`` as tuples."""
    where = f"profiles.{family}"
    if family not in FAMILIES:
        raise ValueError(f"{where}: unknown family {family!r} (expected warp, weft or binder)")
    if not isinstance(profile, dict) or "u" not in profile:
        raise ValueError(f"{where}: expected a table with the stations u and width and/or height factors")
    unknown = set(profile) - {"u", "width", "height"}
    if unknown:
        raise ValueError(f"{where}.{sorted(unknown)[0]}: unknown key (expected u, width, height)")
    u = np.asarray(profile["u"], dtype=float).reshape(-1)
    if len(u) < 1 or not np.all(np.isfinite(u)) or np.any(u < 0) or np.any(u >= 1) or np.any(np.diff(u) <= 0):
        raise ValueError(f"{where}.u: expected stations increasing strictly within [0, 1), got {u.tolist()}")
    out = {"u": tuple(float(x) for x in u)}
    for key in ("width", "height"):
        f = np.asarray(profile.get(key, np.ones(len(u))), dtype=float).reshape(-1)
        if f.shape != u.shape:
            raise ValueError(f"{where}.{key}: expected {len(u)} factors (one per station u), got {len(f)}")
        if not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(f > 1):
            raise ValueError(
                f"{where}.{key}: factors must lie in (0, 1] (the nominal size is the yarn's largest), got {f.tolist()}"
            )
        out[key] = tuple(float(x) for x in f)
    return out


def profile_factors(profile: dict | None, u) -> tuple[np.ndarray, np.ndarray]:
    """The (width, height) factors of ``profile`` at the parameters ``u`` (ones without one)."""
    u = np.asarray(u, dtype=float)
    if not profile:
        return np.ones_like(u), np.ones_like(u)
    st = np.asarray(profile["u"])
    return tuple(np.interp(u, st, np.asarray(profile[k]), period=1.0) for k in ("width", "height"))


@dataclass(frozen=True)
class Weave:
    """A weave: the coding matrix and the nominal dimensions (lengths in any consistent unit).

    Attributes:
        coding: half-section codes, shape (n_weft, n_columns) (strings ``"l+"``/``"l-"`` or ints).
        n_layers: number of warp layers.
        weft_stack: x1 stack index of every weft yarn, shape (n_weft,); stacks repeat with
            period ``n_stacks`` (default: one stack per yarn).
        weft_family: ``"weft"`` or ``"binder"`` per weft yarn.
        warp_spacing, weft_spacing, layer_spacing: grid pitches along x2, x1, x3.
        warp_width, warp_height: warp section (full width along x2, full height along x3).
        weft_width, weft_height: per weft yarn (scalar broadcast).
        packing: fibre packing fraction inside yarns per family (fibre volume / yarn volume).
        modulus: tangent modulus factor of the Eq. 3 Hermite joins.
        crimp: which families crimp. ``"weft"`` (default): the warp yarns are straight and the weft
            and binder paths go round them (2.1). ``"both"``, for one warp layer and one weft per
            stack (2D fabrics): warp and weft both lie on periodic splines through their crossings,
            each crossing yarn's centre its own half-height above or below the fabric's mid-plane
            ``x3 = 0`` (the way TexGen's 2D weaves sit), so that a balanced plain weave is
            balanced; those paths meet, and are made contact-free by
            :func:`jaxweave.inflate.inflate_until_contact` (``build_rve`` takes ``path="spline"``).
        profiles: optional section laws a(u), b(u) per family (paper 2.1, Fig. 7):
            ``{family: {"u": stations, "width": factors, "height": factors}}``. ``u`` are sorted
            spine parameters in [0, 1) (the fraction of the yarn's length over one period); the
            factors, in (0, 1], multiply the family's width and height at each station (one list
            may be left out: all ones), linear between stations and periodic. The nominal width
            and height are thus each yarn's largest, which is what the path construction and the
            fit checks use, so a profile never makes yarns meet.
    """

    coding: np.ndarray
    n_layers: int = 1
    weft_stack: np.ndarray | None = None
    n_stacks: int | None = None
    weft_family: tuple = ()
    warp_spacing: float = 1.0
    weft_spacing: float = 1.0
    layer_spacing: float | None = None
    warp_width: float = 0.8
    warp_height: float = 0.2
    weft_width: np.ndarray | float = 0.8
    weft_height: np.ndarray | float = 0.2
    packing: dict = field(default_factory=lambda: {"warp": 0.7, "weft": 0.7, "binder": 0.7})
    modulus: float = 1.0
    name: str = "custom"
    description: str = ""
    profiles: dict = field(default_factory=dict)
    crimp: str = "weft"

    def __post_init__(self):
        raw = self.coding
        rows = [raw] if isinstance(raw, str) else raw
        try:
            parsed = [[parse_code(c) for c in row] for row in rows]
        except TypeError as err:
            raise ValueError(f"coding: expected a matrix (rows of codes), got {raw!r}") from err
        for i, row in enumerate(parsed):
            if len(row) != len(parsed[0]):
                raise ValueError(
                    f"coding[{i}]: row of length {len(row)}, expected {len(parsed[0])} (one code per warp column)"
                )
        coding = np.array(parsed, dtype=np.int64)
        if coding.ndim != 2 or coding.shape[0] < 1 or coding.shape[1] < 1:
            raise ValueError(f"coding: expected shape (n_weft >= 1, n_columns >= 1), got {coding.shape}")
        n_weft, n_col = coding.shape
        object.__setattr__(self, "coding", coding)
        n_layers = int(self.n_layers)
        if n_layers < 1:
            raise ValueError(f"n_layers: must be >= 1, got {self.n_layers}")
        object.__setattr__(self, "n_layers", n_layers)
        bad = np.argwhere((coding < 0) | (coding >= 2 * n_layers))
        if len(bad):
            i, j = bad[0]
            raise ValueError(
                f"coding[{i}][{j}]: layer {coding[i, j] // 2} out of range for {n_layers} warp layer(s)"
            )
        stack = np.arange(n_weft) if self.weft_stack is None else np.asarray(self.weft_stack, dtype=np.int64)
        if stack.shape != (n_weft,):
            raise ValueError(f"weft_stack: expected {n_weft} entries (one per coding row), got shape {stack.shape}")
        n_stacks = int(stack.max()) + 1 if self.n_stacks is None else int(self.n_stacks)
        if np.any(stack < 0) or np.any(stack >= n_stacks):
            raise ValueError(f"weft_stack: indices must lie in [0, {n_stacks}), got {stack.tolist()}")
        object.__setattr__(self, "weft_stack", stack)
        object.__setattr__(self, "n_stacks", n_stacks)
        fam = tuple(self.weft_family) if self.weft_family else ("weft",) * n_weft
        if len(fam) != n_weft or any(f not in ("weft", "binder") for f in fam):
            raise ValueError(f"weft_family: expected {n_weft} entries of 'weft' or 'binder', got {fam}")
        object.__setattr__(self, "weft_family", fam)
        for name in ("warp_spacing", "weft_spacing", "warp_width", "warp_height", "modulus"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in ("weft_width", "weft_height"):
            arr = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (n_weft,)).copy()
            for i, v in enumerate(arr):
                _positive(f"{name}[{i}]", v)
            object.__setattr__(self, name, arr)
        lay = self.layer_spacing
        if lay is None:
            lay = self.warp_height + float(self.weft_height.max())
        object.__setattr__(self, "layer_spacing", _positive("layer_spacing", lay))
        for fam_name in ("warp", "weft", "binder"):
            phi = float(self.packing.get(fam_name, 0.7))
            if not (0 < phi <= 1):
                raise ValueError(f"packing.{fam_name}: must lie in (0, 1], got {phi}")
        object.__setattr__(self, "profiles", {f: _check_profile(f, p) for f, p in dict(self.profiles).items()})
        self._check_crimp()
        self._check_fit()

    def _check_crimp(self):
        if self.crimp not in CRIMPS:
            raise ValueError(f"crimp: expected one of {', '.join(map(repr, CRIMPS))}, got {self.crimp!r}")
        if self.crimp == "weft":
            return
        why = ""
        if self.n_layers != 1:
            why = f"the weave has {self.n_layers} warp layers"
        elif self.n_stacks != self.n_weft or sorted(self.weft_stack.tolist()) != list(range(self.n_weft)):
            why = f"weft_stack {self.weft_stack.tolist()} puts more than one yarn in a stack"
        elif "binder" in self.weft_family:
            why = "binder yarns need the warp layers they bind straight"
        if why:
            raise ValueError(f"crimp: 'both' is for 2D fabrics (one warp layer, one weft per stack): {why}")

    # -- validation of the dimensions against the coding --------------------------------------
    def _check_fit(self):
        tol = 1e-12
        # Lengths spanning more than MAX_SCALE_RATIO overflow or lose the float64 tolerances of the
        # geometry (squared lengths of 1e300 are inf): refuse them, naming the one further from 1.
        sizes = {"warp_width": self.warp_width, "warp_height": self.warp_height,
                 "weft_width": float(self.weft_width.min()), "weft_height": float(self.weft_height.min())}
        lengths = {"warp_spacing": self.warp_spacing, "weft_spacing": self.weft_spacing,
                   "layer_spacing": self.layer_spacing, "warp_width": self.warp_width,
                   "weft_width": float(self.weft_width.max())}
        small, large = min(sizes, key=sizes.get), max(lengths, key=lengths.get)
        if lengths[large] > MAX_SCALE_RATIO * sizes[small]:
            name = large if abs(math.log10(lengths[large])) >= abs(math.log10(sizes[small])) else small
            raise ValueError(
                f"{name}: the lengths span more than {MAX_SCALE_RATIO:.0e} ({large} {lengths[large]:.6g} against "
                f"{small} {sizes[small]:.6g}); give them in a unit that keeps them within that range"
            )
        if self.warp_width >= self.warp_spacing:
            raise ValueError(
                f"warp_width: warp yarns wider than their spacing "
                f"({self.warp_width} >= warp_spacing {self.warp_spacing})"
            )
        for i, w in enumerate(self.weft_width):
            if w >= self.weft_spacing:
                raise ValueError(
                    f"weft_width[{i}]: weft yarns wider than their spacing ({w} >= weft_spacing {self.weft_spacing})"
                )
        if self.n_layers > 1 and self.layer_spacing < self.warp_height - tol:
            raise ValueError(
                f"layer_spacing: warp layers overlap ({self.layer_spacing} < warp_height {self.warp_height})"
            )
        layer, above = self.coding // 2, self.coding % 2 == 1
        between = (above & (layer < self.n_layers - 1)) | (~above & (layer > 0))
        for i, j in np.argwhere(between):
            need = self.warp_height + self.weft_height[i]
            if self.layer_spacing < need - tol:
                raise ValueError(
                    f"coding[{i}][{j}] = '{format_code(self.coding[i, j])}': the {self.weft_family[i]} passes "
                    f"between two warp layers, but the gap leaves {self.layer_spacing - self.warp_height:.6g} "
                    f"for a yarn {self.weft_height[i]:.6g} high (raise layer_spacing to >= {need:.6g})"
                )
        z = self.passage_heights()
        for s in np.unique(self.weft_stack):
            rows = np.flatnonzero(self.weft_stack == s)
            for ia, ib in [(p, q) for p in rows for q in rows if p < q]:
                clash = np.abs(z[ia] - z[ib]) < (self.weft_height[ia] + self.weft_height[ib]) / 2 - tol
                if np.any(clash):
                    j = int(np.flatnonzero(clash)[0])
                    raise ValueError(
                        f"coding[{ia}] and coding[{ib}]: yarns of stack {s} overlap at column {j} "
                        f"('{format_code(self.coding[ia, j])}' and '{format_code(self.coding[ib, j])}')"
                    )
        if self.crimp == "both":
            return  # no offset paths: the splines of both families are made contact-free
        # Wrapped paths need the symmetry centre outside the offset curve (Fig. 10).
        kinds = transition_kinds(self.coding)
        aa = self.warp_width / 2
        bw = self.warp_height / 2
        for i, j in np.argwhere(kinds != 3):
            off = self.weft_height[i] / 2
            q = self._wrap_centre_offset(i, j, kinds[i, j])
            r = math.hypot(q[0] / (aa + off), q[1] / (bw + off))
            if r <= 1.0 + 1e-9:
                raise ValueError(
                    f"coding[{i}][{j}]: the path from column {j} to {(j + 1) % self.n_columns} would have to go "
                    f"through a warp yarn (warp_spacing {self.warp_spacing} too small for the yarn sizes)"
                )

    def _wrap_centre_offset(self, i, j, kind):
        nc = self.n_columns
        code_a, code_b = self.coding[i, j], self.coding[i, (j + 1) % nc]
        c = self.warp_height / 2 + self.weft_height[i] / 2
        oa = np.array([0.0, (code_a // 2) * self.layer_spacing])
        ob = np.array([self.warp_spacing, (code_b // 2) * self.layer_spacing])
        a1 = oa + [0.0, c if code_a % 2 else -c]
        b1 = ob + [0.0, c if code_b % 2 else -c]
        if kind == 0:
            return (oa + ob) / 2 - oa
        if kind == 1:
            return (a1 + b1) / 2 - oa
        return ob - (a1 + b1) / 2  # kind 2: reflected B seen from the symmetry centre

    # -- derived facts -------------------------------------------------------------------------
    @property
    def n_columns(self) -> int:
        return self.coding.shape[1]

    @property
    def n_weft(self) -> int:
        return self.coding.shape[0]

    @property
    def n_warp(self) -> int:
        return self.n_columns * self.n_layers

    @property
    def n_yarns(self) -> int:
        return self.n_warp + self.n_weft

    @property
    def sides(self) -> np.ndarray:
        return np.where(self.coding % 2 == 1, 1, -1)

    @property
    def layers(self) -> np.ndarray:
        return self.coding // 2

    def passage_heights(self) -> np.ndarray:
        """x3 of every weft spine at every column, shape (n_weft, n_columns): over or under the
        warp section by the two half-heights, or (``crimp="both"``) by its own half-height off
        the mid-plane."""
        if self.crimp == "both":
            return self.sides * self.weft_height[:, None] / 2
        c = self.warp_height / 2 + self.weft_height[:, None] / 2
        return self.layers * self.layer_spacing + self.sides * c

    def warp_passage_heights(self) -> np.ndarray:
        """x3 of every warp spine at every weft stack, shape (n_warp, n_stacks), in stack order:
        its layer's height for straight warps, and for ``crimp="both"`` the warp's half-height on
        the side of the mid-plane away from the weft that crosses it there."""
        if self.crimp != "both":
            layer_z = np.repeat(np.arange(self.n_layers) * self.layer_spacing, self.n_columns)
            return np.broadcast_to(layer_z[:, None], (self.n_warp, self.n_stacks)).copy()
        order = np.argsort(self.weft_stack)
        return -self.sides[order].T * self.warp_height / 2

    def families(self) -> dict[str, int]:
        fam = {"warp": self.n_warp, "weft": 0, "binder": 0}
        for f in self.weft_family:
            fam[f] += 1
        return fam

    def coding_strings(self) -> list[list[str]]:
        return [[format_code(c) for c in row] for row in self.coding]

    def to_dict(self) -> dict:
        """A JSON-friendly description (the input, fully resolved)."""
        return {
            "name": self.name,
            "description": self.description,
            "coding": self.coding_strings(),
            "n_layers": self.n_layers,
            "weft_stack": self.weft_stack.tolist(),
            "n_stacks": self.n_stacks,
            "weft_family": list(self.weft_family),
            "warp_spacing": self.warp_spacing,
            "weft_spacing": self.weft_spacing,
            "layer_spacing": self.layer_spacing,
            "warp_width": self.warp_width,
            "warp_height": self.warp_height,
            "weft_width": self.weft_width.tolist(),
            "weft_height": self.weft_height.tolist(),
            "packing": dict(self.packing),
            "modulus": self.modulus,
            "profiles": {f: {k: list(v) for k, v in p.items()} for f, p in self.profiles.items()},
            "crimp": self.crimp,
        }


# ------------------------------------------------------------------------------------------
# Presets
# ------------------------------------------------------------------------------------------
def _roll(row, k):
    return list(np.roll(np.asarray(row, dtype=object), k))


_FABRIC = dict(warp_width=0.7, warp_height=0.15, weft_width=0.7, weft_height=0.15)


def _plain():
    return Weave(
        **_FABRIC,
        coding=[["0+", "0-"], ["0-", "0+"]],
        name="plain",
        description="Plain weave (1/1): each weft alternately over and under every warp yarn.",
    )


def _twill():
    row = ["0+", "0+", "0-", "0-"]
    return Weave(
        **_FABRIC,
        coding=[_roll(row, k) for k in range(4)],
        name="twill",
        description="2/2 twill: each weft over two warps and under two, shifted by one per weft.",
    )


def _satin():
    rows = []
    for k in range(5):
        row = ["0+"] * 5
        row[(2 * k) % 5] = "0-"
        rows.append(row)
    return Weave(
        **_FABRIC,
        coding=rows,
        name="satin",
        description="5-harness satin: each weft over four warps and under one, step 2.",
    )


def _orthogonal():
    stuffers = [["0-"] * 2, ["0+"] * 2, ["1+"] * 2, ["2+"] * 2]
    return Weave(
        coding=stuffers + [["2+", "0-"]] + stuffers + [["0-", "2+"]],
        n_layers=3,
        weft_stack=[0] * 4 + [1] + [2] * 4 + [3],
        weft_family=("weft",) * 4 + ("binder",) + ("weft",) * 4 + ("binder",),
        weft_height=[0.2] * 4 + [0.1] + [0.2] * 4 + [0.1],
        weft_width=[0.8] * 4 + [0.4] + [0.8] * 4 + [0.4],
        layer_spacing=0.4,
        name="orthogonal",
        description="3D orthogonal: 3 warp layers, straight weft stuffers above, between and below "
        "them, and binders running straight through the thickness over the top and under the bottom.",
    )


def _layer_to_layer(n_layers, n_stacks_pairs, name, description):
    top = n_layers - 1
    binder = [f"{top}+", f"{top - 1}+", f"{top - 2}+", f"{top - 1}+"]
    stuffers = [[f"{lay}+"] * 4 for lay in range(n_layers - 1)]
    coding, stack, fam, width, height = [], [], [], [], []
    for p in range(n_stacks_pairs):
        for row in stuffers:
            coding.append(row)
            stack.append(2 * p)
            fam.append("weft")
            width.append(0.8)
            height.append(0.2)
        coding.append(_roll(binder, 2 * (p % 2)))
        stack.append(2 * p + 1)
        fam.append("binder")
        width.append(0.4)
        height.append(0.1)
    return Weave(
        coding=coding,
        n_layers=n_layers,
        weft_stack=stack,
        weft_family=tuple(fam),
        weft_width=width,
        weft_height=height,
        layer_spacing=0.4,
        name=name,
        description=description,
    )


def _angle_interlock():
    binder = ["2+", "2-", "1-", "0-", "0+", "1+"]
    stuffers = [["0+"] * 6, ["1+"] * 6]
    coding = [binder] + stuffers + [_roll(binder, 3)] + stuffers
    return Weave(
        coding=coding,
        n_layers=3,
        weft_stack=[0, 1, 1, 2, 3, 3],
        weft_family=("binder", "weft", "weft", "binder", "weft", "weft"),
        weft_width=[0.4, 0.8, 0.8, 0.4, 0.8, 0.8],
        weft_height=[0.1, 0.2, 0.2, 0.1, 0.2, 0.2],
        layer_spacing=0.4,
        name="angle-interlock",
        description="Through-thickness angle interlock: binders descend from the top to the bottom "
        "of 3 warp layers over 3 columns and climb back over the next 3; stuffer wefts between layers.",
    )


PRESETS = {
    "plain": _plain,
    "twill": _twill,
    "satin": _satin,
    "orthogonal": _orthogonal,
    "layer-to-layer": lambda: _layer_to_layer(
        3, 2, "layer-to-layer",
        "Layer-to-layer interlock, 4 columns x 3 warp layers: binders dip one layer and return, "
        "stuffer wefts between the layers.",
    ),
    "angle-interlock": _angle_interlock,
    "layer-to-layer-32": lambda: _layer_to_layer(
        4, 4, "layer-to-layer-32",
        "TexGen's layer-to-layer case: 4 x 4 straight yarns 0.8 x 0.2; 8 stacks at spacing 1.0, "
        "alternately 3 straight stuffers between the layers and one binder 0.4 x 0.1 walking "
        "top, 1, 2, 1 layers down over 4 columns, neighbouring binders half a period apart.",
    ),
}


def preset_names() -> list[str]:
    """The names of the presets, in the order ``jaxweave presets`` lists them."""
    return list(PRESETS)


def preset(name: str) -> Weave:
    """The preset weave called ``name`` (see :data:`PRESETS`)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"preset: unknown name {name!r}; choose one of {', '.join(PRESETS)}") from None
