"""Runs fTetWild (pytetwild) in a child process: ``python .../_tetwild_worker.py IN OUT PARENT_PID``.

fTetWild is C++ that cannot be interrupted from Python; in a child process a run past its time
limit can be killed, and a crash becomes an error message instead of taking the caller down.
IN is an ``.npz`` with ``points``, ``triangles`` and the options; OUT receives ``points`` and
``tets``. Run as a file, not as a module of the package, so that the child does not import jax
(``_mesher_child`` holds what both workers share: the tie to the parent, the memory limit).
With ``memory_limit`` (GiB) in IN, the child caps its address space once its imports are done;
an allocation past it ends the run with exit status 3 and ``MemoryError`` on stderr."""

from __future__ import annotations

import sys

import _mesher_child as child


def main(argv: list[str]) -> int:
    src, dst = child.start(argv)
    import numpy as np
    import pytetwild

    data = child.load_input(np, src)
    try:
        return _mesh(np, pytetwild, data, dst)
    except MemoryError:
        return child.out_of_memory()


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
