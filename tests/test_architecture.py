"""The package's shape (docs/architecture.md): no import cycle, each layer importing only the layers
below it, no module over 600 lines, argparse in the CLI only."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "jaxweave"

#: The layers, lowest first: a module may import its own layer and the layers below it only.
LAYERS = (
    ("core", ("_numerics", "_cache", "_programs", "_jit_memory", "_timing", "buffers", "_query", "frame", "spine",
              "section", "yarn", "weave", "clearance", "rve", "projection", "neighbours", "properties", "contact",
              "inflate", "texgen", "export", "materials", "spectral", "rve_file", "texgen_sections", "texgen_write")),
    ("mesh", ("mesh",)),
    ("output", ("io", "plot", "homogenise")),
    ("chain", ("pipeline", "batch", "config")),
    ("cli", ("cli", "_progress", "_cli_base", "_cli_texgen")),
)


def _modules() -> dict:
    """Module name (dotted, without the ``jaxweave.`` prefix; a package by its ``__init__``) -> path."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking_only(node, parents) -> bool:
    return any(isinstance(p, ast.If) and "TYPE_CHECKING" in ast.unparse(p.test) for p in parents)


def _imports(name: str, path: Path, modules: dict) -> set:
    """The package modules ``name`` imports, at module level or inside functions (a lazy import
    is still a dependency), leaving out ``if TYPE_CHECKING:`` blocks."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if name else []
    base = here if is_package else here[:-1]
    found = set()

    def visit(node, parents):
        if isinstance(node, ast.ImportFrom) and not _type_checking_only(node, parents):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                target = anchor + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "jaxweave":
                target = node.module.split(".")[1:]
            else:
                target = None
            if target is not None:
                dotted = ".".join(target)
                subs = [f"{dotted}.{a.name}" if dotted else a.name for a in node.names]
                hits = [s for s in subs if s in modules]
                found.update(hits if hits else [dotted])
        elif isinstance(node, ast.Import) and not _type_checking_only(node, parents):
            for a in node.names:
                if a.name.split(".")[0] == "jaxweave":
                    found.add(".".join(a.name.split(".")[1:]))
        for child in ast.iter_child_nodes(node):
            visit(child, parents + [node])

    visit(ast.parse(path.read_text()), [])
    return {m for m in found if m in modules and m != name}


def _graph() -> dict:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict) -> list:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _layer(module: str) -> int:
    top = module.split(".")[0] if module else ""
    for rank, (_, tops) in enumerate(LAYERS):
        if top in tops:
            return rank
    if top == "":
        return len(LAYERS)  # the package's __init__: the public API, above everything
    raise AssertionError(f"module {module!r} has no layer in tests/test_architecture.py LAYERS")


def test_the_graph_sees_lazy_imports_and_packages():
    graph = _graph()
    assert "pipeline" in graph["cli"]  # imported inside the commands
    assert "inflate.stop_rule" in graph["inflate.driver"]
    assert {"mesh.volume", "mesh.volume.fit"} <= graph["pipeline"]
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def test_each_layer_imports_only_the_layers_below():
    wrong = [(a, b) for a, deps in _graph().items() for b in deps if _layer(b) > _layer(a)]
    assert wrong == []


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_over_600_lines(path):
    assert len(path.read_text().splitlines()) <= 600


def test_argparse_only_in_the_cli():
    users = [str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if "argparse" in p.read_text()]
    assert users == ["cli.py"]


def test_no_module_beside_a_worker_script_shadows_what_the_worker_imports():
    """A mesher worker runs as a script, its folder first on sys.path: a sibling module named
    like a package it imports (a ``gmsh.py`` beside ``_gmsh_worker.py``) would be imported
    instead of that package."""
    workers = sorted(PACKAGE.rglob("_*_worker.py"))
    assert len(workers) == 2
    for worker in workers:
        siblings = {p.stem for p in worker.parent.glob("*.py")}
        siblings |= {p.name for p in worker.parent.iterdir() if p.is_dir()}
        imported = set()
        for node in ast.walk(ast.parse(worker.read_text())):
            if isinstance(node, ast.Import):
                imported.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                imported.add(node.module.split(".")[0])
        assert "gmsh" in imported or "pytetwild" in imported
        own = {"_mesher_child", "_improve"}  # the workers' shared siblings, meant to be found there
        assert (imported - own) & siblings == set(), worker.name
