"""jaxweave: a differentiable JAX geometry engine for mesoscale models of 3D woven composites."""

from importlib import metadata as _metadata

from .clearance import check_clearance
from .frame import frenet_frame, rotation_minimising_refs, signed_curvature
from .inflate import InflateResult, contact_area, inflate_until_contact, smooth_contact_free, surface_penetration
from .projection import DEFAULT_SOLVER, inside, local_coordinates, project, signed_distance
from .rve import RVE, WeaveParams, YarnGroup, build_rve, default_params
from .section import EllipseSection, ellipse_signed_distance
from .spectral import homogenise_fft
from .spine import Spine, spline_spine, straight_spine, weft_spine
from .weave import PRESETS, Weave, preset, preset_names
from .yarn import Yarn

try:
    __version__ = _metadata.version("jaxweave")
except _metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    "DEFAULT_SOLVER",
    "EllipseSection",
    "InflateResult",
    "PRESETS",
    "RVE",
    "Spine",
    "Weave",
    "WeaveParams",
    "Yarn",
    "YarnGroup",
    "build_rve",
    "check_clearance",
    "contact_area",
    "default_params",
    "ellipse_signed_distance",
    "frenet_frame",
    "homogenise_fft",
    "inflate_until_contact",
    "inside",
    "local_coordinates",
    "preset",
    "preset_names",
    "project",
    "rotation_minimising_refs",
    "signed_curvature",
    "signed_distance",
    "smooth_contact_free",
    "spline_spine",
    "straight_spine",
    "surface_penetration",
    "weft_spine",
]
