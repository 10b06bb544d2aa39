"""Mesh files: VTU and Gmsh through meshio, Abaqus .inp written here, the JSON report.

The Abaqus file is written by jaxweave because meshio's Abaqus writer drops cell data: here it
carries one element set per yarn, per family, per material bin and for the resin, the per-element
fibre frames as an ``*ORIENTATION`` over a ``*DISTRIBUTION``, and optionally the periodic
``*EQUATION`` constraints with their reference nodes.

:func:`write_mesh_dir` writes the whole output folder (docs/mesh.md) into a staging
folder and moves the files into place only when every one of them is complete."""

from __future__ import annotations

import json
import os
import shutil
import tempfile

import numpy as np

from .mesh.periodic import PeriodicConstraints
from .mesh.volume import TetMesh

__all__ = [
    "write_vtu",
    "write_msh",
    "write_inp",
    "write_mesh_dir",
    "read_mesh_vtu",
    "read_inp",
    "write_surface_vtu",
    "read_surface_vtu",
    "FAMILY_NAMES",
]

FAMILY_NAMES = {0: "RESIN", 1: "WARP", 2: "WEFT", 3: "BINDER"}


def _cell_data(mesh: TetMesh, quality: np.ndarray) -> dict:
    return {
        "region": [mesh.region.astype(np.int32)],
        "family": [mesh.family.astype(np.int32)],
        "fibre_direction": [mesh.frame[:, 0].astype(np.float64)],
        "material": [mesh.material.astype(np.int32)],
        "quality": [quality.astype(np.float64)],
    }


def write_vtu(path: str, mesh: TetMesh, quality: np.ndarray) -> None:
    """``rve.vtu``: the tets with cell data ``region``, ``family``, ``fibre_direction``,
    ``material`` and ``quality``, through meshio."""
    import meshio

    meshio.write(
        path, meshio.Mesh(mesh.points, [("tetra", mesh.tets)], cell_data=_cell_data(mesh, quality)), file_format="vtu"
    )


def read_mesh_vtu(path: str) -> tuple[TetMesh, np.ndarray]:
    """Read back an ``rve.vtu`` written by :func:`write_mesh_dir`: the labelled :class:`TetMesh`
    (region, family, fibre direction as the first frame row, material; the box from the
    extreme nodes, which lie exactly on the box planes) and the per-tet quality."""
    import meshio

    m = meshio.read(path)
    if "tetra" not in m.cells_dict:
        raise ValueError(f"{path}: no tetrahedra in this file (expected a jaxweave rve.vtu)")
    data = m.cell_data_dict
    missing = [k for k in ("region", "family", "fibre_direction", "material", "quality") if k not in data]
    if missing:
        raise ValueError(f"{path}: missing cell data {', '.join(missing)} (expected a jaxweave rve.vtu)")
    tets = m.cells_dict["tetra"].astype(np.int64)
    frame = np.zeros((len(tets), 3, 3))
    frame[:, 0] = data["fibre_direction"]["tetra"]
    mesh = TetMesh(
        np.asarray(m.points, dtype=float), tets, data["region"]["tetra"].astype(np.int32),
        m.points.min(axis=0), m.points.max(axis=0), family=data["family"]["tetra"].astype(np.int32), frame=frame,
        material=data["material"]["tetra"].astype(np.int32),
    )
    return mesh, np.asarray(data["quality"]["tetra"], dtype=float)


def write_surface_vtu(path: str, surface) -> str:
    """Write a :class:`jaxweave.mesh.surface.SurfaceMesh` as VTU triangles with cell data
    ``side_a``, ``side_b`` (the regions on either side: 0 resin, k yarn k, -1 outside) and
    ``kind`` (0 yarn surface, 1 cap, 2 resin box face, 3 interface strip) and ``contact`` (the yarn a yarn surface
    triangle touches on the offset geometry, 0 none), atomically."""
    import meshio

    from .export import atomic_path

    mesh = meshio.Mesh(
        surface.points,
        [("triangle", surface.triangles)],
        cell_data={
            "side_a": [surface.side_a.astype(np.int32)],
            "side_b": [surface.side_b.astype(np.int32)],
            "kind": [surface.kind.astype(np.int32)],
            "contact": [surface.contact.astype(np.int32)],
        },
    )
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
    return path


def read_surface_vtu(path: str) -> dict:
    """Read back :func:`write_surface_vtu`: points, triangles, side_a, side_b, kind, contact."""
    import meshio

    m = meshio.read(path)
    out = {"points": m.points, "triangles": m.cells_dict["triangle"]}
    for name in ("side_a", "side_b", "kind", "contact"):
        out[name] = m.cell_data_dict[name]["triangle"]
    return out


def write_msh(path: str, mesh: TetMesh, quality: np.ndarray, n_yarns: int) -> None:
    """Gmsh 2.2, binary: physical group ``region + 1`` per tet (1 resin, k + 1 yarn k), named
    ``resin`` / ``yarn_k``, and the other cell data as element data. (Format 2.2 keeps the
    physical tag on every element, which meshio's 4.1 reader drops; binary because meshio
    cannot read its own ASCII element data back.)"""
    import meshio

    data = _cell_data(mesh, quality)
    tag = (mesh.region + 1).astype(np.int32)
    data["gmsh:physical"] = [tag]
    data["gmsh:geometrical"] = [tag]
    names = {"resin": np.array([1, 3])} | {f"yarn_{k}": np.array([k + 1, 3]) for k in range(1, n_yarns + 1)}
    m = meshio.Mesh(mesh.points, [("tetra", mesh.tets)], cell_data=data, field_data=names)
    meshio.write(path, m, file_format="gmsh22", binary=True)


def _id_lines(ids, per_line: int = 16):
    ids = np.asarray(ids) + 1
    return [", ".join(map(str, ids[i : i + per_line])) for i in range(0, len(ids), per_line)]


def write_inp(path: str, mesh: TetMesh, n_yarns: int, periodic: PeriodicConstraints | None = None) -> None:
    """Abaqus input: nodes, C3D4 elements, element sets, per-element orientations, sections
    (materials ``RESIN`` and ``YARN_M<i>`` per orientation bin, to be defined by the user) and
    the periodic equations (reference nodes ``RP_X1``, ``RP_X2``, ``RP_X3``)."""
    n = mesh.n_points
    lines = ["*HEADING", "jaxweave RVE mesh: C3D4, per-element fibre frames; define materials RESIN, YARN_M<i>"]
    lines.append("*NODE")
    lines += [f"{i + 1}, {x:.17g}, {y:.17g}, {z:.17g}" for i, (x, y, z) in enumerate(mesh.points)]
    ref_ids = {}
    if periodic is not None:
        for a in periodic.axes:
            ref_ids[a] = n + 1 + len(ref_ids)
            c = mesh.hi.copy()
            c[a] += 0.1 * float(np.max(mesh.hi - mesh.lo))
            lines.append(f"{ref_ids[a]}, {c[0]:.17g}, {c[1]:.17g}, {c[2]:.17g}")
    lines.append("*ELEMENT, TYPE=C3D4, ELSET=ALL")
    lines += [f"{i + 1}, {a + 1}, {b + 1}, {c + 1}, {d + 1}" for i, (a, b, c, d) in enumerate(mesh.tets)]
    sets = {"RESIN": np.where(mesh.region == 0)[0]}
    for k in range(1, n_yarns + 1):
        sets[f"YARN_{k}"] = np.where(mesh.region == k)[0]
    for f, name in FAMILY_NAMES.items():
        if f:
            sets[name] = np.where(mesh.family == f)[0]
    n_bins = int(mesh.material.max())
    for i in range(1, n_bins + 1):
        sets[f"YARN_M{i}"] = np.where(mesh.material == i)[0]
    for name, ids in sets.items():
        if len(ids):
            lines.append(f"*ELSET, ELSET={name}")
            lines += _id_lines(ids)
    yarn = np.where(mesh.region > 0)[0]
    lines += [
        "*DISTRIBUTION TABLE, NAME=FIBRE_FRAME_TABLE",
        "COORD3D, COORD3D",
        "*DISTRIBUTION, NAME=FIBRE_FRAME, LOCATION=ELEMENT, TABLE=FIBRE_FRAME_TABLE",
        ", 1., 0., 0., 0., 1., 0.",
    ]
    fr = mesh.frame
    lines += [f"{e + 1}, " + ", ".join(f"{v:.17g}" for v in np.concatenate([fr[e, 0], fr[e, 1]])) for e in yarn]
    lines += [
        "*ORIENTATION, NAME=FIBRE_ORIENTATION, DEFINITION=COORDINATES, SYSTEM=RECTANGULAR",
        "FIBRE_FRAME",
        "1, 0.",
    ]
    if len(sets["RESIN"]):
        lines.append("*SOLID SECTION, ELSET=RESIN, MATERIAL=RESIN")
        lines.append(",")
    for i in range(1, n_bins + 1):
        if len(sets[f"YARN_M{i}"]):
            lines.append(f"*SOLID SECTION, ELSET=YARN_M{i}, MATERIAL=YARN_M{i}, ORIENTATION=FIBRE_ORIENTATION")
            lines.append(",")
    if periodic is not None:
        for a, rid in ref_ids.items():
            lines += [f"*NSET, NSET=RP_X{a + 1}", str(rid)]
        for e in range(len(periodic.slave)):
            terms = [(int(periodic.slave[e]) + 1, 1.0)]
            terms += [(int(m) + 1, -float(w)) for m, w in zip(periodic.master[e], periodic.weight[e]) if m >= 0]
            terms += [(ref_ids[a], -float(periodic.shift[e, a])) for a in periodic.axes if periodic.shift[e, a] != 0]
            for dof in (1, 2, 3):
                lines += ["*EQUATION", str(len(terms))]
                cells = [f"{node}, {dof}, {w:.17g}" for node, w in terms]
                lines += [", ".join(cells[i : i + 4]) for i in range(0, len(cells), 4)]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def read_inp(path: str) -> dict:
    """A small reader for the files :func:`write_inp` writes (for round-trip checks): nodes,
    elements, element sets, the orientation distribution and the equations."""
    out = {"nodes": {}, "elements": {}, "elsets": {}, "distribution": {}, "equations": []}
    block, name, pending, eq_terms = None, None, 0, []
    with open(path) as f:
        for raw in f:
            line = raw.strip()
            if not line or line.startswith("**"):
                continue
            if line.startswith("*"):
                key = line.split(",")[0].upper()
                opts = dict(
                    (p.split("=")[0].strip().upper(), p.split("=")[1].strip()) for p in line.split(",")[1:] if "=" in p
                )
                block = {"*NODE": "node", "*ELEMENT": "element", "*ELSET": "elset", "*EQUATION": "equation"}.get(key)
                if key == "*DISTRIBUTION":
                    block = "distribution"
                if block == "elset":
                    name = opts["ELSET"]
                    out["elsets"][name] = []
                if block == "equation":
                    pending = -1
                continue
            cells = [c.strip() for c in line.split(",")]
            if block == "node":
                out["nodes"][int(cells[0])] = [float(c) for c in cells[1:4]]
            elif block == "element":
                out["elements"][int(cells[0])] = [int(c) for c in cells[1:5]]
            elif block == "elset":
                out["elsets"][name] += [int(c) for c in cells if c]
            elif block == "distribution" and cells[0]:
                out["distribution"][int(cells[0])] = [float(c) for c in cells[1:7]]
            elif block == "equation":
                if pending == -1:
                    pending, eq_terms = int(cells[0]), []
                    continue
                eq_terms += [(int(cells[i]), int(cells[i + 1]), float(cells[i + 2])) for i in range(0, len(cells), 3)]
                if len(eq_terms) == pending:
                    out["equations"].append(eq_terms)
                    pending = -1
    return out


def write_mesh_dir(
    out_dir: str,
    mesh: TetMesh,
    quality: np.ndarray,
    report: dict,
    n_yarns: int,
    periodic: PeriodicConstraints | None = None,
    formats=("vtu", "msh", "inp"),
) -> dict:
    """Write ``rve.vtu``, ``rve.msh``, ``rve.inp`` (those of ``formats``) and ``report.json``
    into ``out_dir``: all of them into a staging folder beside ``out_dir`` first (hidden, same
    file system), moved into place once every one is complete, so that a run that fails or is
    killed while writing leaves nothing half-written inside ``out_dir``."""
    writers = {
        "vtu": lambda path: write_vtu(path, mesh, quality),
        "msh": lambda path: write_msh(path, mesh, quality, n_yarns),
        "inp": lambda path: write_inp(path, mesh, n_yarns, periodic),
    }
    unknown = [f for f in formats if f not in writers]
    if unknown or not formats:
        raise ValueError(f"formats: expected some of {', '.join(writers)}, got {list(formats)}")
    out_dir = os.path.abspath(out_dir)
    parent = os.path.dirname(out_dir)
    if not os.path.isdir(parent):
        raise ValueError(f"out: parent folder {parent!r} does not exist")
    stage = tempfile.mkdtemp(prefix=f".{os.path.basename(out_dir)}.staging-", dir=parent)
    try:
        names = {f: f"rve.{f}" for f in writers if f in formats}
        for what, name in names.items():
            writers[what](os.path.join(stage, name))
        names["report"] = "report.json"
        with open(os.path.join(stage, names["report"]), "w") as f:
            json.dump(report, f, indent=2)
        files = {}
        os.makedirs(out_dir, exist_ok=True)
        for what, name in names.items():
            os.replace(os.path.join(stage, name), os.path.join(out_dir, name))
            files[what] = os.path.join(out_dir, name)
        return files
    finally:
        shutil.rmtree(stage, ignore_errors=True)
