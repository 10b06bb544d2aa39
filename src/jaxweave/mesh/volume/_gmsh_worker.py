"""Fills a conforming surface with tetrahedra through gmsh, in a child process:
``python .../_gmsh_worker.py IN OUT PARENT_PID``.

IN is an ``.npz`` with ``points`` (N, 3), ``triangles`` (T, 3), ``side_a``/``side_b`` (T,) (the
regions on either side of each triangle, -1 outside), ``region`` (the one this child meshes: the
triangles are its boundary), ``size_max``, ``optimize_thresholds``, ``floor`` and optionally
``memory_limit`` (GiB) and ``insert_tries`` (the poor tets the last step tries at most: default
200, 0 turns it off); one gmsh thread. (gmsh keeps state from one mesh to the next within a
process, even across ``finalize``, so the caller runs a child per region, given that region's
triangles only: its mesh then depends on its own surface alone, however many children run at
once.) Every (side_a, side_b) pair of the region's triangles becomes discrete gmsh
surfaces carrying them as given (one per connected piece); the region one volume per connected
piece (shell) of them, with the shells inside it as holes (a box trimmed in x3 cuts the resin
and the yarns into pieces).
gmsh's HXT Delaunay (``Mesh.Algorithm3D = 10``) fills the volumes without touching the surface
mesh (where HXT refuses a region, "HXT 3D mesh failed", gmsh's own Delaunay, ``Mesh.Algorithm3D =
1``, fills it instead); its optimiser (on the tets below the first of ``optimize_thresholds``, in its own measure)
and its vertex relocation then improve the tets; a yarn left with a tet below ``floor`` (Eq. 6) is
meshed again with the next threshold, and after the last, Netgen's optimiser is tried on it. A
region (resin or yarn) still holding tets below ``floor`` then has them replaced, with a few
neighbours each, by the tets joining an inserted point to their cavity's boundary
(``_improve.py``; the surface is kept node for node).
OUT receives the region's ``points``, its ``tets`` (into them), ``meshed_again`` (whether a
later threshold was needed), ``inserted`` (the points the last step added) and ``netgen`` (what
became of Netgen's try: ``not run``, ``kept``, ``refused``, ``crashed`` or ``timed out``) and ``algorithm``
(``hxt`` or ``delaunay``: the one that filled it). gmsh renumbers
nodes, so the caller merges the regions' surface nodes by their coordinates, which gmsh keeps
bit for bit. Run as a file, like ``_tetwild_worker``, so that the child does not import jax; a
crash or a hang in C++ stays in the child."""

from __future__ import annotations

import sys

import _improve
import _mesher_child as child

# gmsh could not fill a volume (it logs why: an open or self-intersecting surface, usually).
FAILED = child.FAILED

# gmsh's 3D algorithms (Mesh.Algorithm3D): HXT first, its own Delaunay where HXT refuses a region.
HXT, DELAUNAY = 10, 1
ALGORITHMS = {HXT: "hxt", DELAUNAY: "delaunay"}


def main(argv: list[str]) -> int:
    src, dst = child.start(argv)
    import gmsh
    import numpy as np

    data = child.load_input(np, src)
    try:
        return _mesh(gmsh, np, data, dst)
    except MemoryError:
        return child.out_of_memory()
    except Exception as exc:  # gmsh raises a bare Exception carrying its last error
        print(f"gmsh: {exc}", file=sys.stderr)
        return FAILED


def _quality(np, p):
    """Eq. 6 quality of tets given as (M, 4, 3) corners, unsigned (as jaxweave.mesh.volume.tet_quality,
    which this child cannot import without importing jax)."""
    return np.abs(_improve.quality(p))


def _volume_tets(gmsh, np, volumes):
    """Nodes and, per region, its tets as indices into the nodes (``volumes``: region -> its gmsh
    volume tags)."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.zeros(int(node_tags.max()) + 1, dtype=np.int64)
    index[node_tags] = np.arange(len(node_tags))
    tets = {}
    for r, tags in volumes.items():
        got = []
        for tag in tags:
            types, _, nodes = gmsh.model.mesh.getElements(3, tag)
            for etype, en in zip(types, nodes):
                if etype != 4:  # 4-node tetrahedra only
                    raise RuntimeError(f"volume of region {r}: unexpected element type {etype}")
                got.append(index[np.asarray(en, dtype=np.int64).reshape(-1, 4)])
        tets[r] = np.concatenate(got) if got else np.zeros((0, 4), dtype=np.int64)
    return coords.reshape(-1, 3), tets


def _pieces(np, tris, groups):
    """Connected pieces (through shared edges) of triangle sets: ``groups`` gives a label per
    triangle, and only triangles of the same label connect. Returns a piece index per triangle,
    numbered in the order of the pieces' first triangles. (Plain NumPy: importing scipy here
    changes how gmsh orders its output from run to run.)"""
    n = len(tris)
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(n), 3)
    key = np.stack([groups[owner], e[:, 0], e[:, 1]], axis=1)
    order = np.lexsort(key.T[::-1])
    same = np.all(key[order][1:] == key[order][:-1], axis=1)
    a, b = owner[order][:-1][same], owner[order][1:][same]
    label = np.arange(n)
    while True:  # smallest label over each edge, then pointer jumping, until nothing changes
        before = label.copy()
        low = np.minimum(label[a], label[b])
        np.minimum.at(label, a, low)
        np.minimum.at(label, b, low)
        while True:
            nxt = label[label]
            if np.array_equal(nxt, label):
                break
            label = nxt
        if np.array_equal(label, before):
            break
    return np.unique(label, return_inverse=True)[1].ravel()


def _shells(np, points, tris, side_a, side_b, r):
    """Region ``r``'s boundary as shells: ``(triangle mask, signed volume)`` per connected
    piece, the volume positive for an outer shell and negative for a hole."""
    mine = (side_a == r) | (side_b == r)
    t = np.where((side_b == r)[mine][:, None], tris[mine][:, ::-1], tris[mine])  # normals out of r
    piece = _pieces(np, t, np.zeros(len(t), dtype=np.int64))
    p = points[t]
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0
    out = []
    for k in range(piece.max() + 1):
        mask = np.zeros(len(tris), dtype=bool)
        mask[np.nonzero(mine)[0][piece == k]] = True
        out.append((mask, float(vol[piece == k].sum())))
    return out


def _netgen_if_better(gmsh, np, volumes, r, coords, t, points, tris):
    """Region ``r``'s mesh after Netgen's optimiser (swaps and smoothing; it removed most of the
    slivers that HXT's leaves between the nearly coplanar surface nodes of a thin yarn part), or
    ``(coords, t)`` as they were where it moved or lost a surface node or a surface triangle, left
    tets of both orientations or a volume other than the region's (overlapping tets: seen on a
    twill yarn, 1.7e-4 too much), or did not raise the smallest quality."""
    gmsh.model.mesh.optimize("Netgen", force=True)
    gmsh.model.mesh.optimize("Relocate3D")
    c2, tets2 = _volume_tets(gmsh, np, volumes)
    t2 = tets2[r]
    signed = _improve.quality(c2[t2])
    if not len(t2) or np.abs(signed).min() <= _quality(np, coords[t]).min():
        return coords, t
    if not (np.all(signed > 0) or np.all(signed < 0)):
        return coords, t
    volume = [np.abs(_improve.signed_volumes(c[tt])).sum() for c, tt in ((c2, t2), (coords, t))]
    if not np.isclose(volume[0], volume[1], rtol=1e-9, atol=0.0):
        return coords, t
    # The surface kept: every input node at its coordinates, every input triangle a tet face.
    keys = _row_keys(np, c2)
    order = np.argsort(keys)
    node = order[np.clip(np.searchsorted(keys[order], _row_keys(np, points)), 0, len(keys) - 1)]
    if not np.array_equal(c2[node], points):
        return coords, t
    faces = np.sort(t2[:, _improve.FACES].reshape(-1, 3), axis=1)
    faces = np.unique(faces, axis=0)
    want = np.unique(np.sort(node[tris], axis=1), axis=0)
    both = np.concatenate([faces, want])
    if len(np.unique(both, axis=0)) != len(faces):
        return coords, t
    return c2, t2


def _in_a_fork(np, fn, cpu_seconds=None):
    """``fn()`` (a dict of arrays) run in a forked copy of this process. Returns ``(arrays,
    None)``, or ``(None, code)`` where the copy failed: ``code`` its exit code as
    ``subprocess`` gives it (negative: the signal that ended it, a crash in gmsh's C++, or
    SIGXCPU past ``cpu_seconds`` of CPU time when given; :data:`FAILED` where ``fn`` raised,
    after printing why; the memory limit's status)."""
    import os
    import resource
    import tempfile

    fd, path = tempfile.mkstemp(suffix=".npz", dir=".")
    os.close(fd)
    try:
        pid = os.fork()
        if pid == 0:  # the copy: its result to the file, then out without any cleanup
            code = FAILED
            try:
                child.die_with_parent(os.getppid())
                if cpu_seconds is not None:  # CPU time, not wall time: the same outcome under any load
                    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
                    resource.setrlimit(resource.RLIMIT_CPU, (int(cpu_seconds), int(cpu_seconds) + 1))
                out = fn()
                with open(path, "wb") as f:
                    np.savez(f, **out)
                code = 0
            except MemoryError:
                code = child.out_of_memory()
            except Exception as exc:  # gmsh raises a bare Exception carrying its last error
                print(f"gmsh: {exc}", file=sys.stderr, flush=True)
            finally:
                sys.stderr.flush()
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            return None, code
        with np.load(path) as got:
            return {k: got[k] for k in got.files}, None
    finally:
        os.unlink(path)


def _netgen_in_a_fork(gmsh, np, volumes, r, coords, t, points, tris):
    """:func:`_netgen_if_better` in a forked copy of this process: Netgen's optimiser has crashed
    (SIGSEGV, layer-to-layer-32's yarn 12 at ns 2 with the single threshold 0.3) and has run
    forever (that preset's yarn 11 at ns 2, levels 0, its tets compiled at LLVM -O0), and either
    must cost only its try, not the region's mesh: the fork is stopped past
    :func:`netgen_cpu_seconds` of CPU time. Returns ``(coords, t, outcome)``, ``outcome``
    ``"kept"``, ``"refused"`` (Netgen's mesh not better or not the same surface), ``"crashed"``
    or ``"timed out"`` (the mesh as it was)."""
    import signal

    def netgen():
        c2, t2 = _netgen_if_better(gmsh, np, volumes, r, coords, t, points, tris)
        return {"coords": c2, "tets": t2}

    got, code = _in_a_fork(np, netgen, cpu_seconds=netgen_cpu_seconds(len(t)))
    if got is None:
        how = child.exit_status(code)
        print(f"gmsh: region {r}: Netgen's optimiser failed ({how}); its mesh before kept", file=sys.stderr)
        return coords, t, "timed out" if code == -signal.SIGXCPU else "crashed"
    c2, t2 = got["coords"], got["tets"]
    same = c2.shape == coords.shape and t2.shape == t.shape and np.array_equal(c2, coords) and np.array_equal(t2, t)
    return c2, t2, "refused" if same else "kept"


def netgen_cpu_seconds(n_tets: int) -> int:
    """CPU seconds Netgen's optimiser may take on a region of ``n_tets`` tets: 30 s plus 1 ms per
    tet, far above its usual run (well under a second on a yarn of 4,000 tets)."""
    return 30 + n_tets // 1000


def _one_pass(gmsh, np, volumes, r, threshold, floor, last, points, tris, algorithm=None):
    """One meshing of the built (unmeshed) model by gmsh's 3D ``algorithm`` (:data:`HXT` or
    :data:`DELAUNAY`; None: as set) with its optimiser at ``threshold``: the
    region's ``coords`` and ``tets``, and (on the ``last`` threshold, for a yarn still below
    ``floor``) Netgen's try, ``netgen`` its outcome. Each pass runs in a fork of the same unmeshed
    state (:func:`_in_a_fork`): meshing again in the process that meshed once (``mesh.clear``)
    gave one of two meshes at random on the same input (the plain weave's yarn 2: 3,220 or
    3,224 tets), while a first mesh is the same on every run."""
    gmsh.option.setNumber("Mesh.OptimizeThreshold", threshold)
    if algorithm is not None:
        gmsh.option.setNumber("Mesh.Algorithm3D", algorithm)
    gmsh.model.mesh.generate(3)
    gmsh.model.mesh.optimize("Relocate3D")
    coords, tets = _volume_tets(gmsh, np, volumes)
    t, netgen = tets[r], "not run"
    if r != 0 and last and len(t) and _quality(np, coords[t]).min() < floor:
        _step("Netgen's optimiser")
        coords, t, netgen = _netgen_in_a_fork(gmsh, np, volumes, r, coords, t, points, tris)
    return {"coords": coords, "tets": t, "netgen": np.array(netgen)}


def _step(what: str) -> None:
    """Say on stderr what the child does now: where it crashes (a signal in gmsh's or Netgen's
    C++), the parent's error names the last step begun."""
    print(f"step: {what}", file=sys.stderr, flush=True)


def _row_keys(np, a):
    """Each row of ``a`` as one opaque (bytewise-ordered) key, to sort and search rows exactly."""
    a = np.ascontiguousarray(a)
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


def _mesh(gmsh, np, data, dst) -> int:
    r = int(data["region"])
    tries = int(data["insert_tries"]) if "insert_tries" in data else 200
    got = _mesh_region(gmsh, np, data["points"], data["triangles"], data["side_a"], data["side_b"], r,
                       float(data["size_max"]), [float(t) for t in data["optimize_thresholds"]], float(data["floor"]),
                       tries)
    if isinstance(got, int):
        return got
    coords, tets, again, inserted, netgen, algorithm = got
    with open(dst, "wb") as f:
        np.savez(f, points=coords, tets=tets, meshed_again=again, inserted=inserted, netgen=netgen,
                 algorithm=algorithm)
    return 0


def _mesh_region(gmsh, np, points, tris, side_a, side_b, r, size_max, thresholds, floor, tries):
    """Region ``r``'s tets, from the triangles that bound it. Returns ``(nodes, tets, meshed
    again, points inserted)`` or an exit status."""
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.option.setNumber("Mesh.Algorithm3D", HXT)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size_max)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.model.add(f"region{r}")
        # One discrete surface per (side_a, side_b) pair; where the region's boundary comes in
        # several shells, one per connected piece of each pair's triangles.
        pairs, pair_of = np.unique(np.stack([side_a, side_b], axis=1), axis=0, return_inverse=True)
        pair_of = pair_of.ravel()
        shells = _shells(np, points, tris, side_a, side_b, r)
        piece = pair_of if len(shells) == 1 else _pieces(np, tris, pair_of)
        tags = np.arange(1, len(points) + 1)
        placed = np.zeros(len(points), dtype=bool)
        for k in range(piece.max() + 1):
            sel = tris[piece == k]
            gmsh.model.addDiscreteEntity(2, k + 1)
            nodes = np.unique(sel)
            new = nodes[~placed[nodes]]
            placed[new] = True
            gmsh.model.mesh.addNodes(2, k + 1, tags[new].tolist(), points[new].ravel().tolist())
            gmsh.model.mesh.addElementsByType(k + 1, 2, [], tags[sel].ravel().tolist())
        outer = [m for m, v in shells if v > 0]
        holes = [m for m, v in shells if v <= 0]
        if holes and len(outer) != 1:
            print(f"gmsh: region {r} has {len(outer)} pieces and {len(holes)} holes", file=sys.stderr)
            return FAILED
        volumes = {r: []}
        for m in outer:
            loops = [gmsh.model.geo.addSurfaceLoop((np.unique(piece[mm]) + 1).tolist()) for mm in [m] + holes]
            volumes[r].append(gmsh.model.geo.addVolume(loops))
        gmsh.model.geo.synchronize()
        # gmsh's default threshold first (fast); a yarn still holding a tet below the quality floor
        # is meshed again with the next, stricter, threshold (slower; the resin is not), and
        # after the last one, Netgen's optimiser is tried on it (kept if it keeps the surface and
        # raises the smallest quality).
        again, netgen, algorithms = False, "not run", (HXT, DELAUNAY)
        for i, threshold in enumerate(thresholds):
            last = i == len(thresholds) - 1
            # Where HXT refuses the region (an error, not a crash: e.g. "HXT 3D mesh failed"),
            # gmsh's own Delaunay, which recovers the boundary its own way, fills it instead, and
            # the later passes keep it.
            for algorithm in algorithms:
                _step(f"gmsh's {ALGORITHMS[algorithm]} and optimiser, threshold {threshold:g}")
                got, code = _in_a_fork(np, lambda: _one_pass(gmsh, np, volumes, r, threshold, floor, last, points, tris,
                                                             algorithm))
                if got is not None or code != FAILED:
                    break
            algorithms = (algorithm,)
            if got is None:
                if code < 0:
                    print(f"gmsh: region {r}: gmsh failed ({child.exit_status(code)})", file=sys.stderr)
                return FAILED if code < 0 else code
            coords, t, netgen = got["coords"], got["tets"], str(got["netgen"])
            if not len(t):
                print(f"gmsh: no tetrahedra in region {r}", file=sys.stderr)
                return FAILED
            # below the floor (a yarn only); Netgen was tried only on such a yarn, after the last pass
            below = netgen != "not run" or (r != 0 and _quality(np, coords[t]).min() < floor)
            again = again or below
            if not below:
                break
        inserted = 0
        if tries and _quality(np, coords[t]).min() < floor:
            _step("inserting points (_improve)")
            fixed = np.isin(_row_keys(np, coords), _row_keys(np, points))  # the surface's nodes stay
            coords, t, inserted = _improve.improve(coords, t, floor, fixed=fixed, max_tries=tries)
        used = np.unique(t)
        local = np.full(len(coords), -1, dtype=np.int64)
        local[used] = np.arange(len(used))
        return coords[used], local[t], again, inserted, netgen, ALGORITHMS[algorithm]
    finally:
        gmsh.finalize()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
