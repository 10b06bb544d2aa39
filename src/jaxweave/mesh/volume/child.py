"""The mesher child-process supervisor: a worker script run on ``.npz`` input with a time and a memory
limit, killed with its process group when it overruns or when the parent goes; a crash in C++
becomes a :class:`MeshError`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading

import numpy as np

from ._mesher_child import OUT_OF_MEMORY, exit_status
from .tetmesh import MeshError, MeshLimitError

__all__ = [
    "default_memory_limit", "TETWILD_WORKER", "GMSH_WORKER", "run_child", "canonical_env", "run_program", "kill_group",
]


def default_memory_limit() -> float:
    """The mesher's default memory limit in GiB: 80% of this machine's physical memory."""
    return 0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30


# The child's own exit status for a MemoryError, and what a C++ allocation failure prints.
_OUT_OF_MEMORY = ("bad_alloc", "MemoryError", "Cannot allocate memory", "out of memory")


_HERE = os.path.dirname(os.path.abspath(__file__))


TETWILD_WORKER = os.path.join(_HERE, "_tetwild_worker.py")


GMSH_WORKER = os.path.join(_HERE, "_gmsh_worker.py")


#: The variables of this process's environment that a child given :func:`canonical_env` still
#: sees, where they are set: what its interpreter may need to find its modules and libraries.
PASSED_ON = ("PYTHONPATH", "LD_LIBRARY_PATH")


def canonical_env() -> dict:
    """The environment for a mesher child whose output must not depend on the user's shell: a
    fixed set of variables (the C locale, Python's hash seed, one BLAS thread, the default PATH)
    and :data:`PASSED_ON` from this process where set. gmsh's mesh depends on the allocations its
    process made before it, and Python copies its whole environment at start-up:
    ``XDG_CACHE_HOME`` set or not gave layer-to-layer-32 at ns 2 / levels 0 in 259,483 or 259,355
    tets from a surface equal bit for bit (docs/mesh.md)."""
    env = {
        "PATH": os.defpath,
        "LC_ALL": "C",
        "PYTHONHASHSEED": "0",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    env.update({name: os.environ[name] for name in PASSED_ON if name in os.environ})
    return env


def run_child(worker: str, name: str, arrays: dict, time_limit: float, memory_limit: float | None,
               env: dict | None = None, started: list | None = None) -> dict:
    """Run a mesher worker script on ``arrays`` in a child process; its output arrays, or a
    :class:`MeshError` saying why there are none (time limit, memory limit, crash).

    The child runs in its own process group and never outlives this call: on its time limit, on
    any exception here (KeyboardInterrupt included) and on SIGTERM to this process (turned into
    ``SystemExit`` while the child runs, when called from the main thread with SIGTERM at its
    default) the group is killed and the temporary folder removed; if this process is killed
    outright, the child's tie to its parent (``_mesher_child.die_with_parent``) ends it. ``env``:
    the child's environment (default this process's). ``started``: a list the child's
    ``Popen`` is appended to, so that a caller running several at once from threads can end them
    (:func:`kill_group`)."""
    memory_limit = default_memory_limit() if memory_limit is None else float(memory_limit)
    with tempfile.TemporaryDirectory(prefix=f"jaxweave-{name}-") as tmp, _sigterm_as_exit():
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, memory_limit=memory_limit, **arrays)
        # The child's command line is the same on every run of this install (in its own
        # folder, files by their fixed names, the parent's pid at a fixed width): gmsh's mesh
        # depends on the allocations its process made before it, and a parent pid one digit
        # longer, or the temporary folder's path, changed the mesh of a yarn (docs/mesh.md).
        cmd = [sys.executable, worker, os.path.basename(src), os.path.basename(dst), f"{os.getpid():010d}"]
        # cwd: fTetWild drops debug files (__tracked_surface.stl, ...) where it runs.
        with subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, start_new_session=True, env=env
        ) as proc:
            if started is not None:
                started.append(proc)
            stdout, stderr = _communicate(
                proc, time_limit, MeshLimitError,
                f"{name}: ran past its time limit of {time_limit:g} s (raise time_limit, or coarsen the mesh size)",
            )
        if proc.returncode != 0 or not os.path.exists(dst):
            text = (stderr or "") + (stdout or "")
            if proc.returncode == OUT_OF_MEMORY or any(word in text for word in _OUT_OF_MEMORY):
                raise MeshLimitError(
                    f"{name}: ran out of its memory limit of {memory_limit:.3g} GiB (raise memory_limit, or "
                    f"coarsen the mesh: fewer surface triangles or a larger size give fewer tets)"
                )
            tail = text.strip().splitlines()[-3:]
            raise MeshError(f"{name}: failed with {exit_status(proc.returncode)}: {' | '.join(tail)}")
        with np.load(dst) as out:
            return dict(out)


def run_program(cmd: list, name: str, cwd: str, time_limit: float, env: dict | None = None,
                error=MeshError) -> str:
    """Run an external program (``cmd``) in ``cwd`` in its own process group, killed with the group
    on its time limit, on any exception here and on SIGTERM to this process (as
    :func:`run_child`); its output (stdout then stderr), or ``error`` saying why it failed."""
    with _sigterm_as_exit(), subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd, start_new_session=True, env=env
    ) as proc:
        output, _ = _communicate(proc, time_limit, error,
                                 f"{name}: ran past its time limit of {time_limit:g} s (raise the time limit)")
    if proc.returncode != 0:
        tail = (output or "").strip().splitlines()[-3:]
        raise error(f"{name}: failed with {exit_status(proc.returncode)}: {' | '.join(tail)}")
    return output or ""


def _communicate(proc: subprocess.Popen, time_limit: float, error, message: str):
    """``proc.communicate()`` within ``time_limit``; on the limit (``error(message)``) or on any
    exception, the child's process group is killed first."""
    try:
        return proc.communicate(timeout=time_limit)
    except subprocess.TimeoutExpired as exc:
        kill_group(proc)
        raise error(message) from exc
    except BaseException:
        kill_group(proc)
        raise


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the child's process group (the mesher and anything it started) and reap it."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@contextlib.contextmanager
def _sigterm_as_exit():
    """While a mesher child runs, SIGTERM to this process raises ``SystemExit(143)`` instead of
    ending it on the spot, so that the child is killed and the temporary folder removed on the
    way out. Only from the main thread and only over the default action: a handler the
    application installed itself is left alone."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def _exit(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
