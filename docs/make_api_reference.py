"""Write docs/api.md, the API reference, from the modules' ``__all__`` and docstrings.

    .venv/bin/python docs/make_api_reference.py

Generated, never edited by hand: tests/test_docs.py checks that the committed page is what this
script writes, and that every public name has a docstring."""

from __future__ import annotations

import importlib
import inspect
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
PAGE = os.path.join(HERE, "api.md")

#: (module, what it is for), in reading order: the geometry core first, then the stages.
MODULES = (
    ("jaxweave.weave", "weaves: the coding matrix, the nominal dimensions, the presets"),
    ("jaxweave.rve", "the RVE: differentiable parameters, yarn groups, the periodic box, queries"),
    ("jaxweave.clearance", "the weft paths' clearance of the straight warp yarns (2.1)"),
    ("jaxweave.spine", "spines: straight, weft paths of 2.1 (Eqs. 2-3), periodic splines"),
    ("jaxweave.frame", "moving frames (Eq. 1)"),
    ("jaxweave.section", "elliptic sections with radii varying between stations, deformed sections"),
    ("jaxweave.yarn", "a yarn: spine, section, surface map, volume"),
    ("jaxweave.projection", "point-to-spine projection (Eq. 4) and the inside/distance tests (Eq. 5)"),
    ("jaxweave.properties", "volume fractions, crimp, gaps"),
    ("jaxweave.contact", "contact detection and classification"),
    ("jaxweave.neighbours", "the broad phase shared by the contact check, inflate and the surface stage"),
    ("jaxweave.buffers", "fixed-size buffers and chunked loops for data-dependent kernels"),
    ("jaxweave.inflate", "the contact-free geometry: shrink, then inflate until contact (2.6)"),
    ("jaxweave.inflate.options", "the tuning constants of the stop rule"),
    ("jaxweave.inflate.grid", "the node grid, its stations and rays, node fields from limits"),
    ("jaxweave.inflate.broadphase", "the stations and rays that may reach a neighbour"),
    ("jaxweave.inflate.stop_rule", "the stop rule of one pair and its compiled batch kernels"),
    ("jaxweave.inflate.driver", "inflate until contact over every candidate pair"),
    ("jaxweave.inflate.smooth", "the smooth variant and the contact area, for gradients"),
    ("jaxweave.config", "TOML configuration files and their schema"),
    ("jaxweave.pipeline", "the whole chain: geometry, contact-free, surfaces, tetrahedral mesh"),
    ("jaxweave.mesh.sample", "surface sampling in parameter space and contact measures"),
    ("jaxweave.mesh.quadtree", "the multi-quadtree forests of the surface stage (2:1 balanced)"),
    ("jaxweave.mesh.surface", "surface meshes in parameter space (2.3-2.4.1)"),
    ("jaxweave.mesh.surface.base", "the surface stage's types and triangle-soup helpers"),
    ("jaxweave.mesh.surface.adapt", "the parameter-space forests, refined at contacts and box planes"),
    ("jaxweave.mesh.surface.trim", "yarn triangles clipped by the box planes"),
    ("jaxweave.mesh.surface.faces", "the box faces, triangulated with the yarns' boundaries"),
    ("jaxweave.mesh.surface.check", "checks of an assembled surface, periodic matching"),
    ("jaxweave.mesh.surface.contacts", "conforming interfaces at contacts"),
    ("jaxweave.mesh.surface.build", "the surface stage as one call"),
    ("jaxweave.mesh.volume", "the tetrahedral mesh, quality (Eq. 6)"),
    ("jaxweave.mesh.volume.tetmesh", "the mesh type, its metrics, checks and labels"),
    ("jaxweave.mesh.volume.child", "the mesher child-process supervisor"),
    ("jaxweave.mesh.volume.fit", "boundary repair and interface fit of the fTetWild route"),
    ("jaxweave.mesh.volume.gmsh_route", "the periodic route (gmsh)"),
    ("jaxweave.mesh.volume.tetwild", "the robust route (fTetWild)"),
    ("jaxweave.mesh.volume.route", "the choice of mesher"),
    ("jaxweave.mesh.seed", "fTetWild's random seeds pinned in the mesher child (determinism)"),
    ("jaxweave.mesh.material", "fibre directions and material bins (2.5)"),
    ("jaxweave.mesh.periodic", "periodic constraints between opposite faces"),
    ("jaxweave.io", "mesh files: VTU, Gmsh, Abaqus, the output folder"),
    ("jaxweave.export", "yarn surfaces as VTU, atomic writes"),
    ("jaxweave.plot", "pictures (matplotlib)"),
    ("jaxweave.materials", "elastic constants, stiffness matrices, rotations, bounds"),
    ("jaxweave.homogenise", "effective stiffness of a meshed RVE (CalculiX)"),
    ("jaxweave.spectral", "differentiable effective stiffness of the voxelised RVE (FFT, JAX)"),
    ("jaxweave.texgen", "reading TexGen .tg3 models"),
    ("jaxweave.texgen_sections", "TexGen's section shapes as jaxweave sections"),
    ("jaxweave.texgen_write", "writing an RVE as a TexGen .tg3 model"),
    ("jaxweave.rve_file", "an RVE as a JSON file (rve.json)"),
    ("jaxweave.batch", "batched evaluation and meshing of parameter samples"),
)


def _default(value) -> str:
    """A default as source would show it; object reprs (with addresses) become the type name."""
    text = repr(value)
    if " at 0x" in text or len(text) > 60:
        return type(value).__name__ + "(...)"
    return text


def _signature(obj) -> str:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return "(...)"
    params = []
    for p in sig.parameters.values():
        text = p.name
        if p.kind is p.VAR_POSITIONAL:
            text = "*" + text
        elif p.kind is p.VAR_KEYWORD:
            text = "**" + text
        if p.default is not p.empty:
            text += "=" + _default(p.default)
        params.append(text)
    return "(" + ", ".join(params) + ")"


def _doc(obj) -> str:
    """The docstring, with reStructuredText roles and double backticks as Markdown code."""
    text = inspect.cleandoc(obj.__doc__ or "").strip()
    text = re.sub(r":(?:func|class|meth|data|attr|mod):`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _is_constant(obj) -> bool:
    return not (inspect.isclass(obj) or callable(obj))


def _members(cls) -> list[str]:
    """Public methods and properties defined by the class itself, with their first doc line."""
    lines = []
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            first = _doc(member.fget).split("\n")[0] if member.fget else ""
            lines.append(f"- `{name}` (property){': ' + first if first else ''}")
        elif inspect.isfunction(member) or isinstance(member, staticmethod | classmethod):
            fn = member.__func__ if isinstance(member, staticmethod | classmethod) else member
            sig = _signature(fn).replace("(self, ", "(").replace("(self)", "()")
            first = _doc(fn).split("\n")[0]
            lines.append(f"- `{name}{sig}`{': ' + first if first else ''}")
    return lines


def _entry(module_name: str, name: str, obj) -> list[str]:
    out = []
    if _is_constant(obj):
        out += [f"### `{name}`", "", f"Constant of type `{type(obj).__name__}`."]
        return out + [""]
    kind = "class" if inspect.isclass(obj) else "function"
    sig = _signature(obj)
    out += [f"### `{name}{sig}`", "", f"*{kind}*", "", _doc(obj) or "(no docstring)", ""]
    if inspect.isclass(obj):
        members = _members(obj)
        if members:
            out += ["Members:", "", *members, ""]
    return out


def render() -> str:
    sys.path.insert(0, os.path.join(HERE, "..", "src"))
    import jaxweave

    lines = [
        "# API reference",
        "",
        "Generated from the docstrings by `docs/make_api_reference.py` (do not edit by hand). The",
        "names re-exported by `import jaxweave` are listed first; every module's public names",
        "(its `__all__`) follow. Geometry functions take and return float64 JAX arrays and are",
        "differentiable with respect to `WeaveParams`; the mesh stage is NumPy.",
        "",
        "## `jaxweave`",
        "",
        ", ".join(f"`{n}`" for n in jaxweave.__all__),
        "",
        "## Modules",
        "",
        *(f"- [`{m}`](#{m.replace('.', '')}): {what}" for m, what in MODULES),
        "",
    ]
    for module_name, what in MODULES:
        module = importlib.import_module(module_name)
        lines += [f"## {module_name}", "", what[0].upper() + what[1:] + ".", ""]
        for name in module.__all__:
            lines += _entry(module_name, name, getattr(module, name))
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    text = render()
    with open(PAGE, "w") as fh:
        fh.write(text)
    print(PAGE, f"{len(text.splitlines())} lines")
