"""What the mesher workers (``_tetwild_worker``, ``_gmsh_worker``) share, on the child's side.

A worker runs as a file, ``python .../WORKER.py IN OUT PARENT_PID``, so that the child imports
neither jax nor the package; this sibling module is found next to it on ``sys.path``. It must
stay free of package imports for the same reason.

- :func:`die_with_parent` asks the kernel to kill the child when the jaxweave process that
  started it dies (Linux ``prctl(PR_SET_PDEATHSIG)``), so that a mesher is not left running
  after its parent was killed, even by SIGKILL. The parent also kills the child's process group
  on its own way out (``jaxweave.mesh.volume.child.run_child``); this covers what the parent cannot.
- :func:`exit_status` says how a process ended (``exit status N`` or ``signal SIGSEGV``), for
  the parent's errors and for a worker's own forks.
- :func:`load_input` reads IN and caps the address space at ``memory_limit`` (GiB), after the
  mesher's own imports, so that an allocation past it ends the run with :data:`OUT_OF_MEMORY`.
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
import sys

# Exit statuses the parent reads: out of the memory limit; the mesher could not mesh the input.
OUT_OF_MEMORY = 3
FAILED = 4
# Exit status when the parent was already gone before the child could tie itself to it.
ORPHANED = 5

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Have this process SIGKILLed when its parent dies; exit at once if it already has."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):  # no prctl here: the parent's own kill still applies
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(ORPHANED)


def start(argv: list[str]) -> tuple[str, str]:
    """Tie the child to its parent (first thing, before the slow imports); (IN, OUT) paths."""
    src, dst, parent = argv
    die_with_parent(int(parent))
    return src, dst


def exit_status(code: int) -> str:
    """``exit status N`` for a return code ``N``, or for a process ended by a signal (a negative
    code, as ``subprocess`` gives it) its name: ``signal SIGSEGV``, a crash in a mesher's C++."""
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"exit status {code}"


def load_input(np, src: str):
    """IN's arrays, with the address space capped at its ``memory_limit`` (GiB) when it has one."""
    data = np.load(src)
    if "memory_limit" in data:
        limit = int(float(data["memory_limit"]) * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    return data


def out_of_memory() -> int:
    print("MemoryError: the mesher ran out of its memory limit", file=sys.stderr)
    return OUT_OF_MEMORY
