"""Deterministic fTetWild: its random seeds pinned in the mesher child.

fTetWild draws seeds from ``std::random_device`` (three draws per run in pytetwild 0.4.2), so the
same input gives a different mesh on every run, on one thread too (upstream
wildmeshing/fTetWild#72). The draws go through libstdc++'s ``std::random_device::_M_getval``,
an exported symbol: a three-line library loaded first in the child (``LD_PRELOAD``) answers them
with a fixed sequence, and fTetWild on one thread is then deterministic (checked: the same input,
two runs, identical points and tets; without it, 18,042 and 17,606 tets). Nothing else in the
child uses ``std::random_device`` (the child never imports jax).

The library is compiled once, with the C++ compiler found (``$CXX``, ``c++``, ``g++``,
``clang++``), into ``$XDG_CACHE_HOME/jaxweave`` (default ``~/.cache/jaxweave``), atomically.
Without a compiler, or off Linux, :func:`seed_library` returns ``None`` and the mesh is not
reproducible; the mesh report says which (``mesher.seeds``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile

__all__ = ["seed_library", "seeded_env"]

_SOURCE = """\
// jaxweave: fixed answers to std::random_device in the fTetWild child (see jaxweave/mesh/seed.py).
#include <random>
static unsigned long jaxweave_draws = 0;
unsigned int std::random_device::_M_getval() { return 0x9E3779B9u * (unsigned)(++jaxweave_draws) + 12345u; }
"""

_CACHE: dict[str, str | None] = {}


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxweave")


def seed_library() -> str | None:
    """Path of the compiled seed library (built on first use), or ``None`` where it cannot be
    had (not Linux, no C++ compiler, or the compile failed)."""
    if not sys.platform.startswith("linux"):
        return None
    cxx = _compiler()
    if cxx is None:
        return None
    if cxx in _CACHE:
        return _CACHE[cxx]
    tag = hashlib.sha1((_SOURCE + cxx).encode()).hexdigest()[:12]
    folder = _cache_dir()
    path = os.path.join(folder, f"fixed_random_device-{tag}.so")
    if not os.path.exists(path):
        try:
            os.makedirs(folder, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src, lib = os.path.join(tmp, "seed.cpp"), os.path.join(tmp, "seed.so")
                with open(src, "w") as fh:
                    fh.write(_SOURCE)
                done = subprocess.run([cxx, "-O2", "-shared", "-fPIC", "-o", lib, src], capture_output=True,
                                      timeout=120)
                if done.returncode != 0 or not os.path.exists(lib):
                    _CACHE[cxx] = None
                    return None
                os.replace(lib, path)  # atomic: a concurrent build loses nothing
        except (OSError, subprocess.SubprocessError):
            _CACHE[cxx] = None
            return None
    _CACHE[cxx] = path
    return path


def seeded_env(env: dict | None = None) -> tuple[dict, bool]:
    """``(environment for the mesher child, whether its seeds are pinned)``."""
    env = dict(os.environ if env is None else env)
    lib = seed_library()
    if lib is None:
        return env, False
    env["LD_PRELOAD"] = lib + (" " + env["LD_PRELOAD"] if env.get("LD_PRELOAD") else "")
    return env, True
