"""The persistent XLA compilation cache: what a process compiled, the next one reads from disk.

On by default at jaxweave's boundaries (the CLI, the studies, the test suite), never by importing
the library. The folder is ``$JAXWEAVE_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxweave/xla``, else
``~/.cache/jaxweave/xla``; ``JAXWEAVE_CACHE_DIR=off`` (or the CLI's ``--no-cache``) turns it off.
The cache is bounded (``$JAXWEAVE_CACHE_MAX_MB``, default 2048 MB; least recently used entries
go first) and shared safely by concurrent processes: with a bound set, JAX reads and writes it
under a file lock (the ``filelock`` package). Its subfolder ``programs/`` holds the traced programs
of :mod:`jaxweave._programs`, so that a warm process skips tracing the heaviest kernels too
where ``JAXWEAVE_PROGRAMS=on`` (opt-in: a cold run pays for exporting and writing each program)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "enable_compilation_cache", "DEFAULT_MAX_MB"]

DEFAULT_MAX_MB = 2048
#: Compiles shorter than this are not written. Every compile is: the small ones add up (``show
#: plain`` with a warm cache spent 1.5 s compiling the eager operations that 0.2 s left out).
MIN_COMPILE_SECONDS = 0.0


def cache_dir() -> Path | None:
    """The cache folder from the environment, or ``None`` where it is turned off."""
    env = os.environ.get("JAXWEAVE_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxweave" / "xla"


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`cache_dir`).

    Returns the folder in use, or ``None`` where the cache is off. A folder that cannot be
    created leaves the cache off (a read-only home must not stop a run)."""
    import jax

    from . import _programs

    folder = Path(path) if path is not None else cache_dir()
    if folder is None:
        _programs.set_folder(None)
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        _programs.set_folder(None)
        return None
    max_mb = int(os.environ.get("JAXWEAVE_CACHE_MAX_MB", DEFAULT_MAX_MB))
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_compilation_cache_max_size", max_mb * 1024 * 1024)
    # Opt-in: exporting and writing each program costs a cold run (the test suite starts cold).
    programs = os.environ.get("JAXWEAVE_PROGRAMS", "off").strip().lower() in ("on", "1", "yes")
    _programs.set_folder(folder / "programs" if programs else None)
    return folder
