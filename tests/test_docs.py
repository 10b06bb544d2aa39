"""Generated documentation pages are up to date with the code they describe."""

import importlib
import importlib.util
import inspect
import pathlib

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs"


def _script(name):
    spec = importlib.util.spec_from_file_location(name, DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_api_reference_is_up_to_date_and_complete():
    """docs/api.md is generated from the modules' __all__ (docs/make_api_reference.py); every
    public function and class has a docstring, and every module of the package is listed."""
    module = _script("make_api_reference")
    page = pathlib.Path(module.PAGE).read_text()
    assert page == module.render(), "docs/api.md is stale: run python docs/make_api_reference.py"
    assert "(no docstring)" not in page
    assert " at 0x" not in page  # no object addresses: the page is deterministic
    listed = {m for m, _ in module.MODULES}
    src = DOCS.parent / "src" / "jaxweave"
    public = {"jaxweave." + ".".join(p.relative_to(src).with_suffix("").parts) for p in src.rglob("*.py")
              if not any(part.startswith("_") for part in p.relative_to(src).parts)}
    assert public - listed <= {"jaxweave.cli", "jaxweave.mesh"}, public - listed  # the CLI: docs/cli.md
    for name in listed:
        mod = importlib.import_module(name)
        for attr in mod.__all__:
            obj = getattr(mod, attr)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                assert inspect.getdoc(obj), f"{name}.{attr} has no docstring"
