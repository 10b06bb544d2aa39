"""Runs fTetWild (pytetwild) in a child process: ``python .../_tetwild_worker.py IN OUT``.

fTetWild is C++ that cannot be interrupted from Python; in a child process a run past its time
limit can be killed, and a crash becomes an error message instead of taking the caller down.
IN is an ``.npz`` with ``points``, ``triangles`` and the options; OUT receives ``points`` and
``tets``. Run as a file, not as a module of the package, so that the child does not import jax.
With ``memory_limit`` (GiB) in IN, the child caps its address space once its imports are done;
an allocation past it ends the run with exit status 3 and ``MemoryError`` on stderr."""

from __future__ import annotations

import resource
import sys

OUT_OF_MEMORY = 3


def main(argv: list[str]) -> int:
    import numpy as np
    import pytetwild

    src, dst = argv
    data = np.load(src)
    if "memory_limit" in data:
        limit = int(float(data["memory_limit"]) * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    try:
        return _mesh(np, pytetwild, data, dst)
    except MemoryError:
        print("MemoryError: the mesher ran out of its memory limit", file=sys.stderr)
        return OUT_OF_MEMORY


def _mesh(np, pytetwild, data, dst) -> int:
    kwargs = {}
    if "bg_points" in data:
        kwargs = {"bg_vertices": data["bg_points"], "bg_tets": data["bg_tets"], "bg_values": data["bg_values"]}
    points, tets = pytetwild.tetrahedralize(
        data["points"],
        data["triangles"].astype(np.int32),
        edge_length_abs=float(data["edge_length"]),
        epsilon=float(data["epsilon"]),
        num_threads=int(data["threads"]),
        stop_energy=float(data["stop_energy"]),
        simplify=bool(data["simplify"]),
        num_opt_iter=int(data["opt_iter"]) if "opt_iter" in data else 80,
        disable_filtering=True,
        quiet=True,
        **kwargs,
    )
    with open(dst, "wb") as f:
        np.savez(f, points=points, tets=tets)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
