"""Runs fTetWild (pytetwild) in a child process: ``python -m jaxweave.mesh._tetwild_worker IN OUT``.

fTetWild is C++ that cannot be interrupted from Python; in a child process a run past its time
limit can be killed, and a crash becomes an error message instead of taking the caller down.
IN is an ``.npz`` with ``points``, ``triangles`` and the options; OUT receives ``points`` and
``tets``."""

from __future__ import annotations

import sys


def main(argv: list[str]) -> int:
    import numpy as np
    import pytetwild

    src, dst = argv
    data = np.load(src)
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
