"""What every ``jaxweave`` command shares: float64 and the compilation cache, the ``--out``
check, atomic text files and the summary JSON."""

from __future__ import annotations

import json
import os


def enable_x64():
    """float64 for the geometry, and the persistent compilation cache (``jaxweave._cache``)."""
    import jax

    from ._cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()


def _write_atomic(path: str, text: str) -> None:
    from .export import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(text)


def check_out(path: str) -> None:
    """``--out DIR`` may be created, but its parent folder must exist (a typo is an error)."""
    if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise ValueError(f"--out: parent folder of {path!r} does not exist")


def _finish(info: dict, files: dict, summary_path: str, as_json: bool) -> bool:
    """Record ``files`` in ``info``, write it to ``summary_path`` (if given) and print it as JSON
    when asked; True when the JSON was printed (the caller is done)."""
    if summary_path is not None:
        files["summary"] = summary_path
        info["files"] = files
        _write_atomic(summary_path, json.dumps(info, indent=2) + "\n")
    if as_json:
        print(json.dumps(info, indent=2))
    return as_json
