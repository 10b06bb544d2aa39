"""Fills a conforming surface with tetrahedra through gmsh, in a child process:
``python .../_gmsh_worker.py IN OUT PARENT_PID``.

IN is an ``.npz`` with ``points`` (N, 3), ``triangles`` (T, 3), ``side_a``/``side_b`` (T,) (the
regions on either side of each triangle, -1 outside), ``size_max``, ``threads``,
``optimize_thresholds``, ``floor`` and optionally ``memory_limit`` (GiB). Every (side_a, side_b)
pair becomes one discrete gmsh surface carrying its triangles as given; every region >= 0 one
volume bounded by the surfaces that name it. gmsh's HXT Delaunay (``Mesh.Algorithm3D = 10``)
fills the volumes without touching the surface mesh; its optimiser (on the tets below the first
of ``optimize_thresholds``, in its own measure) and its vertex relocation then improve the tets,
and the yarns left with a tet below ``floor`` (Eq. 6) are meshed again with the next threshold.
OUT receives ``points``, ``tets`` and ``region`` (per tet). gmsh renumbers nodes, so the caller
maps the surface nodes back by their coordinates, which gmsh keeps bit for bit. Run as a file,
like ``_tetwild_worker``, so that the child does not import jax; a crash or a hang in C++ stays in the child."""

from __future__ import annotations

import sys

import _mesher_child as child

# gmsh could not fill a volume (it logs why: an open or self-intersecting surface, usually).
FAILED = child.FAILED


def main(argv: list[str]) -> int:
    src, dst = child.start(argv)
    import gmsh
    import numpy as np

    data = child.load_input(np, src)
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        return _mesh(gmsh, np, data, dst)
    except MemoryError:
        return child.out_of_memory()
    except Exception as exc:  # gmsh raises a bare Exception carrying its last error
        print(f"gmsh: {exc}", file=sys.stderr)
        return FAILED
    finally:
        gmsh.finalize()


def _quality(np, p):
    """Eq. 6 quality (2 sqrt(6) r_in / h_max) of tets given as (M, 4, 3) corner coordinates (as
    jaxweave.mesh.volume.tet_quality, which this child cannot import without importing jax)."""
    d = p[:, 1:] - p[:, :1]
    vol = np.abs(np.einsum("ij,ij->i", np.cross(d[:, 0], d[:, 1]), d[:, 2])) / 6.0
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]
    area = sum(np.linalg.norm(np.cross(p[:, j] - p[:, i], p[:, k] - p[:, i]), axis=1) / 2 for i, j, k in faces)
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    h = np.max([np.linalg.norm(p[:, i] - p[:, j], axis=1) for i, j in edges], axis=0)
    return 2.0 * np.sqrt(6.0) * (3.0 * vol / area) / h


def _volume_tets(gmsh, np, regions):
    """Nodes and, per region, its tets as indices into the nodes."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.zeros(int(node_tags.max()) + 1, dtype=np.int64)
    index[node_tags] = np.arange(len(node_tags))
    tets = {}
    for r in regions:
        types, _, nodes = gmsh.model.mesh.getElements(3, r + 1)
        got = []
        for etype, en in zip(types, nodes):
            if etype != 4:  # 4-node tetrahedra only
                raise RuntimeError(f"volume of region {r}: unexpected element type {etype}")
            got.append(index[np.asarray(en, dtype=np.int64).reshape(-1, 4)])
        tets[r] = np.concatenate(got) if got else np.zeros((0, 4), dtype=np.int64)
    return coords.reshape(-1, 3), tets


def _mesh(gmsh, np, data, dst) -> int:
    points, tris = data["points"], data["triangles"]
    side_a, side_b = data["side_a"], data["side_b"]
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.option.setNumber("General.NumThreads", int(data["threads"]))
    gmsh.option.setNumber("Mesh.Algorithm3D", 10)
    gmsh.option.setNumber("Mesh.MeshSizeMax", float(data["size_max"]))
    gmsh.option.setNumber("Mesh.Optimize", 1)
    gmsh.model.add("rve")

    pairs = sorted(set(zip(side_a.tolist(), side_b.tolist())))
    tags = np.arange(1, len(points) + 1)
    placed = np.zeros(len(points), dtype=bool)
    surface_of = {}
    for tag, (a, b) in enumerate(pairs, start=1):
        sel = tris[(side_a == a) & (side_b == b)]
        gmsh.model.addDiscreteEntity(2, tag)
        nodes = np.unique(sel)
        new = nodes[~placed[nodes]]
        placed[new] = True
        gmsh.model.mesh.addNodes(2, tag, tags[new].tolist(), points[new].ravel().tolist())
        gmsh.model.mesh.addElementsByType(tag, 2, [], tags[sel].ravel().tolist())
        surface_of[(a, b)] = tag
    regions = sorted({r for pair in pairs for r in pair if r >= 0})
    for r in regions:
        loop = gmsh.model.geo.addSurfaceLoop([t for pair, t in surface_of.items() if r in pair])
        gmsh.model.geo.addVolume([loop], r + 1)
    gmsh.model.geo.synchronize()

    # gmsh's default threshold first (fast); then the yarns that still hold tets below the
    # quality floor are meshed again with the next, stricter, threshold (slower, done per yarn).
    thresholds = [float(t) for t in data["optimize_thresholds"]]
    floor = float(data["floor"])
    redone = []
    for i, threshold in enumerate(thresholds):
        gmsh.option.setNumber("Mesh.OptimizeThreshold", threshold)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.optimize("Relocate3D")
        coords, tets = _volume_tets(gmsh, np, regions)
        poor = [r for r in regions if r > 0 and len(tets[r]) and _quality(np, coords[tets[r]]).min() < floor]
        if not poor or i == len(thresholds) - 1:
            break
        redone.append(poor)
        gmsh.model.mesh.clear([(3, r + 1) for r in poor])
        gmsh.option.setNumber("Mesh.MeshOnlyEmpty", 1)
    missing = [r for r in regions if len(tets[r]) == 0]
    if missing:
        print(f"gmsh: no tetrahedra in region(s) {missing}", file=sys.stderr)
        return FAILED
    region = np.concatenate([np.full(len(tets[r]), r, dtype=np.int32) for r in regions])
    with open(dst, "wb") as f:
        np.savez(f, points=coords, tets=np.concatenate([tets[r] for r in regions]), region=region,
                 redone=np.array([len(p) for p in redone], dtype=np.int64))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
