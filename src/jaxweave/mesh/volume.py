"""One conforming tetrahedral mesh of the whole RVE box, yarns and resin (paper 2.4.2), NumPy side.

The robust route: the closed yarn tubes of the contact-free geometry (with their periodic images,
reaching past the box) and the six box faces go to fTetWild (pytetwild) as one triangle soup.
fTetWild inserts every input triangle into its background mesh within an envelope of
``epsilon`` times the box diagonal, so every yarn/resin and yarn/yarn interface and the box faces
are sets of tet faces. Then, here:

- the tets whose centroid lies outside the box are dropped;
- every tet is put in positive orientation;
- the boundary vertices, which fTetWild leaves within its envelope of the box planes, are
  snapped exactly onto them (checked not to invert anything);
- each tet is labelled by the core's region test at its centroid (0 resin, k yarn k);
- the vertices of every yarn/resin interface are moved onto the exact yarn surface (the
  nearest point of the section contour in their section plane), then out along their normals
  by one distance per yarn so that every yarn's meshed volume equals its geometric volume
  (``fit="volume"``; each move halved or dropped where it would take a tet below quality
  0.2): fTetWild's interfaces follow the inscribed polygonal tubes within its envelope, which
  cuts the convex sections;
- the mesh is checked: positive volumes, each interior face in exactly two tets, boundary
  faces on the box planes, volumes summing to the box volume.

pytetwild is imported only in a child process (``_tetwild_worker``), so a run past its time
limit can be killed and a crash in C++ becomes a :class:`MeshError`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ._mesher_child import OUT_OF_MEMORY

__all__ = [
    "ALPHA",
    "DEFAULT_ENVELOPE",
    "DEFAULT_OPT_ITER",
    "DEFAULT_SIZE",
    "FIT_MODES",
    "MESH_OFFSET",
    "MESHERS",
    "MeshError",
    "TetMesh",
    "boundary_faces",
    "check_mesh",
    "quality_summary",
    "tet_quality",
    "tet_volumes",
    "tetrahedralize_box",
    "tetrahedralize_surface",
]

#: Where the yarn/resin interface vertices go after fTetWild (:func:`tetrahedralize_box`'s ``fit``).
FIT_MODES = ("volume", "surface", "none")

#: The volume meshers: fTetWild (robust, any input) and gmsh (keeps a conforming surface).
MESHERS = ("tetwild", "gmsh")

#: The robust route's defaults, size and envelope in smallest section radii: about the density of
#: the paper's example (90 yarns, 280k tets) and settings that mesh every preset, layer-to-layer-32
#: included (171k tets in 6.5 minutes on 2 cores), with q >= 0.2 (docs/mesh.md). Finer sizes and
#: envelopes are options; at 2 r and 0.04 r fTetWild did not finish layer-to-layer-32 in 18 minutes.
DEFAULT_SIZE = 4.0
DEFAULT_ENVELOPE = 0.4
DEFAULT_OPT_ITER = 20
#: The detection offset of the contact-free geometry that the robust route meshes, as a fraction
#: of the envelope (the paper ties the offset to the mesh size, 2.2): a resin gap at a contact much
#: thinner than fTetWild's envelope is what kept it from finishing.
MESH_OFFSET = 0.75

#: Eq. 6: q = ALPHA * r_in / h_max is 1 for the regular tetrahedron.
ALPHA = 2.0 * np.sqrt(6.0)

# The faces of tet (0, 1, 2, 3), each oriented outwards for a positive tet.
_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


class MeshError(RuntimeError):
    """The volume mesher failed, ran past its time limit, or produced an invalid mesh."""


@dataclass(frozen=True)
class TetMesh:
    """A labelled tetrahedral mesh of the box ``[lo, hi]``.

    Attributes:
        points: (N, 3) float64 node coordinates.
        tets: (M, 4) int64, positively oriented.
        region: (M,) int32: 0 resin, k for yarn k (1-based).
        lo, hi: (3,) the box.
        family: (M,) int32: 0 resin, 1 warp, 2 weft, 3 binder.
        frame: (M, 3, 3) per tet the fibre direction (row 0) and the section's two transverse
            axes (rows 1, 2); zero in the resin.
        material: (M,) int32 orientation bin (2.5), 1..m in yarns, 0 in the resin.
    """

    points: np.ndarray
    tets: np.ndarray
    region: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    family: np.ndarray | None = None
    frame: np.ndarray | None = None
    material: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got {self.points.shape}")
        if self.tets.ndim != 2 or self.tets.shape[1] != 4:
            raise ValueError(f"tets: expected shape (M, 4), got {self.tets.shape}")
        if self.region.shape != (len(self.tets),):
            raise ValueError(f"region: expected shape ({len(self.tets)},), got {self.region.shape}")

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def n_tets(self) -> int:
        return len(self.tets)

    @property
    def fibre_direction(self) -> np.ndarray:
        if self.frame is None:
            raise ValueError("fibre_direction: this mesh has no fibre frames (see jaxweave.mesh.material)")
        return self.frame[:, 0]

    def volumes(self) -> np.ndarray:
        return tet_volumes(self.points, self.tets)

    def quality(self) -> np.ndarray:
        return tet_quality(self.points, self.tets)

    def centroids(self) -> np.ndarray:
        return self.points[self.tets].mean(axis=1)

    def region_volumes(self, n_regions: int | None = None) -> np.ndarray:
        """Volume per region (index 0 resin, k yarn k)."""
        n = int(self.region.max()) + 1 if n_regions is None else n_regions
        return np.bincount(self.region, weights=self.volumes(), minlength=n)


def tet_volumes(points, tets) -> np.ndarray:
    """Signed volumes, positive for a tet whose vertex 3 lies on the side of (0, 1, 2)'s normal."""
    p = points[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def tet_quality(points, tets) -> np.ndarray:
    """Eq. 6: ``q = ALPHA * r_in / h_max`` (1 for a regular tet, 0 for a flat one)."""
    p = points[tets]
    f = p[:, _FACES]  # (M, 4, 3, 3)
    areas = 0.5 * np.linalg.norm(np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0]), axis=-1).sum(axis=1)
    r_in = 3.0 * np.abs(tet_volumes(points, tets)) / areas
    h_max = np.linalg.norm(p[:, _EDGES[:, 0]] - p[:, _EDGES[:, 1]], axis=-1).max(axis=1)
    return ALPHA * r_in / h_max


def quality_summary(q: np.ndarray, bins: int = 10) -> dict:
    """Minimum, 1st percentile, median, the count below 0.2 (the goal of issue 5) and a histogram
    over [0, 1] of the Eq. 6 quality."""
    counts, edges = np.histogram(q, bins=bins, range=(0.0, 1.0))
    return {
        "min": float(q.min()),
        "below_0.2": int(np.sum(q < 0.2)),
        "p01": float(np.percentile(q, 1)),
        "median": float(np.median(q)),
        "histogram": {"edges": [round(float(e), 6) for e in edges], "counts": [int(c) for c in counts]},
    }


def _faces(tets):
    """All tet faces (4 per tet, outward), their sorted keys and the count of each key."""
    f = tets[:, _FACES].reshape(-1, 3)
    key = np.sort(f, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return f, counts[inverse.ravel()]


def boundary_faces(tets) -> np.ndarray:
    """The faces that belong to one tet only, oriented outwards, shape (F, 3)."""
    f, count = _faces(tets)
    return f[count == 1]


def _plane_of_faces(points, faces, lo, hi):
    """For each face the box plane (axis, side) closest to all three vertices, and that distance."""
    p = points[faces]  # (F, 3, 3)
    d = np.stack([np.abs(p - lo).max(axis=1), np.abs(p - hi).max(axis=1)], axis=-1)  # (F, 3 axes, 2 sides)
    flat = d.reshape(len(faces), 6)
    best = flat.argmin(axis=1)
    return best // 2, best % 2, flat[np.arange(len(faces)), best]


def check_mesh(mesh: TetMesh, rtol: float = 1e-9) -> dict:
    """Validity of a box mesh: raises :class:`MeshError` naming the first failed check.

    Checks: every tet positive; every face in one or two tets (two inside, one on the box);
    every boundary face exactly on a box plane; tet volumes summing to the box volume to
    ``rtol``. Returns the figures."""
    vol = mesh.volumes()
    if not np.all(vol > 0):
        raise MeshError(f"mesh: {int(np.sum(vol <= 0))} tets are inverted or flat")
    f, count = _faces(mesh.tets)
    if np.any(count > 2):
        raise MeshError(f"mesh: {int(np.sum(count > 2) // 3)} faces are shared by more than two tets")
    bnd = f[count == 1]
    _, _, dist = _plane_of_faces(mesh.points, bnd, mesh.lo, mesh.hi)
    if np.any(dist > 0):
        raise MeshError(f"mesh: {int(np.sum(dist > 0))} boundary faces are off the box planes (max {dist.max():.3g})")
    box = float(np.prod(mesh.hi - mesh.lo))
    err = abs(float(vol.sum()) - box) / box
    if err > rtol:
        raise MeshError(f"mesh: tet volumes sum to {vol.sum():.12g}, box volume {box:.12g} (relative {err:.2e})")
    return {"n_boundary_faces": int(len(bnd)), "volume_error": err}


# -- the input soup -----------------------------------------------------------------------------
def _box_triangles(lo, hi):
    corners = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    tri = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return corners, np.array(tri)


def _yarn_soup(rve, lo, hi, margin: float, n_u: int, n_v: int):
    """Tube triangles of every yarn over a u range reaching ``margin`` past the box in its running
    direction, with the transverse periodic images (and the x3 ones in a box periodic in x3) that
    reach into the box, cropped to the box grown by ``margin``. Returns (points, triangles, yarn
    index per triangle, 0-based)."""
    from ..export import yarn_tubes

    u_lo, u_hi, reach = 0.0, 1.0, []
    for g in rve.groups:
        run = 1 - g.transverse_axis
        pts = np.asarray(g.yarns.spine.points)
        length = float(hi[run] - lo[run])
        x0 = pts[:, 0, run]
        u_lo = min(u_lo, float(np.min((lo[run] - margin - x0) / length)) - 0.02)
        u_hi = max(u_hi, float(np.max((hi[run] + margin - x0) / length)) + 0.02)
        sec = g.yarns.section
        r = np.maximum(np.asarray(sec.a).max(axis=1), np.asarray(sec.b).max(axis=1)) * np.asarray(sec.scale).max(
            axis=(1, 2)
        )
        t = g.transverse_axis
        for li, k in enumerate(g.index):
            reach.append((k, t, pts[li, :, t].min() - r[li], pts[li, :, t].max() + r[li]))
    n = max(8, int(np.ceil(n_u * (u_hi - u_lo))))
    points, tri, reg = yarn_tubes(rve, n, n_v, (u_lo, u_hi))
    reg = reg - 1
    period = hi - lo
    out_p, out_t, out_r, offset = [], [], [], 0
    for k, t, r_lo, r_hi in sorted(reach):
        mask = reg == k
        tk = tri[mask]
        used = np.unique(tk)
        pk = points[used]
        tk = np.searchsorted(used, tk)
        shifts = [0.0]
        if r_lo < lo[t] + margin:
            shifts.append(period[t])
        if r_hi > hi[t] - margin:
            shifts.append(-period[t])
        # A box periodic in x3: the copies one period above and below come into it too.
        shifts3 = (0.0, period[2], -period[2]) if rve.periodic_x3 else (0.0,)
        for s, s3 in ((s, s3) for s in shifts for s3 in shifts3):
            p = pk.copy()
            p[:, t] += s
            p[:, 2] += s3
            tb_lo, tb_hi = p[tk].min(axis=1), p[tk].max(axis=1)
            keep = np.all((tb_hi >= lo - margin) & (tb_lo <= hi + margin), axis=1)
            if not keep.any():
                continue
            out_p.append(p)
            out_t.append(tk[keep] + offset)
            out_r.append(np.full(int(keep.sum()), k))
            offset += len(p)
    return np.concatenate(out_p), np.concatenate(out_t), np.concatenate(out_r)


def default_memory_limit() -> float:
    """The mesher's default memory limit in GiB: 80% of this machine's physical memory."""
    return 0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30


# The child's own exit status for a MemoryError, and what a C++ allocation failure prints.
_OUT_OF_MEMORY = ("bad_alloc", "MemoryError", "Cannot allocate memory", "out of memory")
_HERE = os.path.dirname(os.path.abspath(__file__))
_WORKER = os.path.join(_HERE, "_tetwild_worker.py")
_GMSH_WORKER = os.path.join(_HERE, "_gmsh_worker.py")


def _envelope_length(envelope: float | None, r_min: float) -> float:
    """fTetWild's envelope as a length (``None``: :data:`DEFAULT_ENVELOPE` times ``r_min``), checked
    to lie in (0, r_min); also what :data:`MESH_OFFSET` scales for the contact gaps."""
    envelope = DEFAULT_ENVELOPE * r_min if envelope is None else float(envelope)
    if not np.isfinite(envelope) or not 0 < envelope < r_min:
        raise ValueError(f"envelope: must be in (0, smallest section radius {r_min:.4g}), got {envelope}")
    return envelope


def _run_child(worker: str, name: str, arrays: dict, time_limit: float, memory_limit: float | None,
               env: dict | None = None) -> dict:
    """Run a mesher worker script on ``arrays`` in a child process; its output arrays, or a
    :class:`MeshError` saying why there are none (time limit, memory limit, crash).

    The child runs in its own process group and never outlives this call: on its time limit, on
    any exception here (KeyboardInterrupt included) and on SIGTERM to this process (turned into
    ``SystemExit`` while the child runs, when called from the main thread with SIGTERM at its
    default) the group is killed and the temporary folder removed; if this process is killed
    outright, the child's tie to its parent (``_mesher_child.die_with_parent``) ends it. ``env``:
    the child's environment (default this process's)."""
    memory_limit = default_memory_limit() if memory_limit is None else float(memory_limit)
    with tempfile.TemporaryDirectory(prefix=f"jaxweave-{name}-") as tmp, _sigterm_as_exit():
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, memory_limit=memory_limit, **arrays)
        cmd = [sys.executable, worker, src, dst, str(os.getpid())]
        # cwd: fTetWild drops debug files (__tracked_surface.stl, ...) where it runs.
        with subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, start_new_session=True, env=env
        ) as proc:
            try:
                stdout, stderr = proc.communicate(timeout=time_limit)
            except subprocess.TimeoutExpired as exc:
                _kill_group(proc)
                raise MeshError(
                    f"{name}: ran past its time limit of {time_limit:g} s (raise time_limit, or coarsen the mesh size)"
                ) from exc
            except BaseException:
                _kill_group(proc)
                raise
        if proc.returncode != 0 or not os.path.exists(dst):
            text = (stderr or "") + (stdout or "")
            if proc.returncode == OUT_OF_MEMORY or any(word in text for word in _OUT_OF_MEMORY):
                raise MeshError(
                    f"{name}: ran out of its memory limit of {memory_limit:.3g} GiB (raise memory_limit, or "
                    f"coarsen the mesh: fewer surface triangles or a larger size give fewer tets)"
                )
            tail = text.strip().splitlines()[-3:]
            raise MeshError(f"{name}: failed with exit status {proc.returncode}: {' | '.join(tail)}")
        with np.load(dst) as out:
            return dict(out)


def _kill_group(proc: subprocess.Popen) -> None:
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


def _run_tetwild(points, triangles, edge_length, epsilon, time_limit, threads, stop_energy, simplify, bg=None,
                 opt_iter: int = 80, memory_limit: float | None = None):
    extra = {} if bg is None else {"bg_points": bg[0], "bg_tets": bg[1], "bg_values": bg[2]}
    arrays = dict(
        points=np.ascontiguousarray(points, dtype=np.float64),
        triangles=np.ascontiguousarray(triangles, dtype=np.int32),
        edge_length=edge_length,
        epsilon=epsilon,
        threads=threads,
        stop_energy=stop_energy,
        simplify=simplify,
        opt_iter=opt_iter,
        **extra,
    )
    from .seed import seeded_env

    env, pinned = seeded_env()  # fTetWild's random seeds fixed (jaxweave.mesh.seed)
    out = _run_child(_WORKER, "tetwild", arrays, time_limit, memory_limit, env=env)
    return out["points"], out["tets"].astype(np.int64), pinned


def _snap_to_box(points, tets, lo, hi, tol):
    """Move the boundary vertices exactly onto the box planes their faces lie on."""
    bnd = boundary_faces(tets)
    axis, side, dist = _plane_of_faces(points, bnd, lo, hi)
    if np.any(dist > tol):
        raise MeshError(
            f"tetwild: {int(np.sum(dist > tol))} boundary faces lie farther than {tol:.3g} from the box planes "
            f"(max {dist.max():.3g})"
        )
    snapped = points.copy()
    planes = np.where(side == 1, hi[axis], lo[axis])
    for c in range(3):
        snapped[bnd[:, c], axis] = planes
    moved = float(np.abs(snapped - points).max()) if len(bnd) else 0.0
    return snapped, moved


def _drop_flat_on_box(points, tets, lo, hi):
    """Drop the tets that snapping flattened into a box plane (all four vertices on it): slivers
    along the boundary whose removal leaves their inner faces, on the plane, as boundary."""
    vol = tet_volumes(points, tets)
    p = points[tets]
    flat_on = np.zeros(len(tets), dtype=bool)
    for a in range(3):
        flat_on |= np.all(p[:, :, a] == lo[a], axis=1) | np.all(p[:, :, a] == hi[a], axis=1)
    drop = flat_on & (vol <= 0)
    return tets[~drop], int(drop.sum())


def _improve(points, tets, lo, hi, max_move: float, threshold: float = 0.2, rounds: int = 10):
    """Repair what snapping did to the boundary layer: tets that are inverted or below
    ``threshold`` in Eq. 6 quality get their vertices moved towards the centroid of their
    neighbours, each move at most ``max_move`` (so interfaces stay within the mesher's envelope),
    accepted only when the worst tet around the vertex gets better. A vertex on one box plane
    moves within it; one on a box edge or corner stays. Returns (points, moved vertex count);
    raises :class:`MeshError` when an inverted tet is left."""
    flat = tets.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(len(points) + 1))
    ring_of = lambda v: order[starts[v] : starts[v + 1]] // 4  # noqa: E731
    on_plane = (points == lo) | (points == hi)  # (N, 3): exact after snapping
    n_planes = on_plane.sum(axis=1)
    moved = set()
    for _ in range(rounds):
        q = tet_quality(points, tets) * np.sign(tet_volumes(points, tets))
        bad = np.where(q < threshold)[0]
        candidates = [v for v in np.unique(tets[bad]) if n_planes[v] <= 1]
        changed = False
        for v in candidates:
            ring = ring_of(v)
            before = (tet_quality(points, tets[ring]) * np.sign(tet_volumes(points, tets[ring]))).min()
            step = points[tets[ring]].reshape(-1, 3).mean(axis=0) - points[v]
            step[on_plane[v]] = 0.0
            norm = np.linalg.norm(step)
            if norm == 0:
                continue
            step *= min(1.0, max_move / norm)
            start = points[v].copy()
            for scale in (1.0, 0.5, 0.25, 0.125):
                points[v] = start + scale * step
                after = (tet_quality(points, tets[ring]) * np.sign(tet_volumes(points, tets[ring]))).min()
                if after > before:
                    moved.add(int(v))
                    changed = True
                    break
            else:
                points[v] = start
        if not changed:
            break
    n_bad = int(np.sum(tet_volumes(points, tets) <= 0))
    if n_bad:
        raise MeshError(
            f"snap: moving the boundary vertices onto the box planes inverted {n_bad} tets that could not be repaired"
        )
    return points, len(moved)


def _signed_quality(points, tets):
    return tet_quality(points, tets) * np.sign(tet_volumes(points, tets))


def _interface_vertices(points, tets, region, lo, hi):
    """The vertices free to move onto a yarn surface: those whose tets are the resin and one yarn
    k only, and that lie on at most one box plane. Returns (vertices, k (1-based), on_plane (N, 3))."""
    flat = tets.ravel()
    pairs = np.unique(np.stack([flat, np.repeat(region, 4)], axis=1), axis=0)  # distinct (vertex, region)
    n_regions = np.bincount(pairs[:, 0], minlength=len(points))
    with_resin = np.zeros(len(points), dtype=bool)
    with_resin[pairs[pairs[:, 1] == 0, 0]] = True
    yarn_of = np.zeros(len(points), dtype=np.int64)
    yarn_pairs = pairs[pairs[:, 1] > 0]
    yarn_of[yarn_pairs[:, 0]] = yarn_pairs[:, 1]
    on_plane = (points == lo) | (points == hi)
    cand = np.flatnonzero((n_regions == 2) & with_resin & (on_plane.sum(axis=1) <= 1))
    return cand, yarn_of[cand], on_plane


def _safe_move(points, tets, verts, step, threshold: float, rounds: int):
    """``points[verts] += scale * step`` with the largest ``scale`` in {1, 1/2, ..., 2^-rounds, 0}
    per vertex that keeps every tet at or above ``min(threshold, its quality before)`` in Eq. 6
    (so nothing inverts). Moves are tried together; the vertices of a tet that falls below get
    their move halved, then dropped, until none does. Returns (points, scale)."""
    ring = np.flatnonzero(np.isin(tets, verts).any(axis=1))
    floor = np.minimum(threshold, _signed_quality(points, tets[ring]))
    slot = np.full(len(points), -1)
    slot[verts] = np.arange(len(verts))
    scale = np.ones(len(verts))
    it = 0
    while True:  # ends: after `rounds` halvings a hit move is dropped, so the moved set shrinks
        moved = points.copy()
        moved[verts] += scale[:, None] * step
        bad = _signed_quality(moved, tets[ring]) < floor
        if not bad.any():
            return moved, scale
        hit = slot[tets[ring][bad].ravel()]
        hit = np.unique(hit[hit >= 0])
        scale[hit] = 0.0 if it >= rounds else 0.5 * scale[hit]
        it += 1


def _fit_interfaces(rve, points, tets, region, lo, hi, max_move: float, threshold: float = 0.2, rounds: int = 6):
    """Move the yarn/resin interface vertices onto the exact yarn surfaces.

    fTetWild keeps the interfaces within its envelope of the input tubes, and the tubes are
    polygons inscribed in the sections: both cut the convex sections, so the meshed yarns come out
    smaller than the geometry. Each vertex of :func:`_interface_vertices` goes to the nearest
    point of its yarn's section contour in its section plane (within its box plane if it lies
    on one) through :func:`_safe_move`; moves longer than ``max_move`` are not made.
    Returns (points, info)."""
    from .sample import surface_feet

    cand, yarn, on_plane = _interface_vertices(points, tets, region, lo, hi)
    info = {"interface_vertices": int(len(cand)), "fitted_vertices": 0, "max_fit_move": 0.0}
    if len(cand) == 0:
        return points, info
    target, _ = surface_feet(rve, points[cand], yarn - 1)
    step = target - points[cand]
    step[on_plane[cand]] = 0.0
    length = np.linalg.norm(step, axis=1)
    keep = np.isfinite(length) & (length > 0) & (length <= max_move)
    moved, scale = _safe_move(points, tets, cand[keep], step[keep], threshold, rounds)
    info["fitted_vertices"] = int(np.sum(scale > 0))
    info["max_fit_move"] = float((scale * length[keep]).max(initial=0.0))
    return moved, info


def _interface_normals(points, tets, region):
    """Per vertex, one third of the area-weighted outward normals of its yarn/resin faces (the
    derivative of its yarn's volume with respect to the vertex position), shape (N, 3)."""
    f = tets[:, _FACES].reshape(-1, 3)
    side = np.repeat(region, 4)
    key = np.sort(f, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    shared = counts[inverse[order]] == 2
    first, second = order[shared][0::2], order[shared][1::2]  # the two sides of each interior face
    yarn_face = np.concatenate([first[(side[first] > 0) & (side[second] == 0)],
                                second[(side[second] > 0) & (side[first] == 0)]])
    tri = points[f[yarn_face]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) / 6.0  # (area x unit normal) / 3
    out = np.zeros_like(points)
    for c in range(3):
        np.add.at(out, f[yarn_face, c], n)
    return out


def _conserve_volume(points, tets, region, lo, hi, target, threshold: float = 0.2, rounds: int = 6, passes: int = 3):
    """Offset each yarn's interface vertices along their normals by one distance per yarn, so that
    its meshed volume equals ``target[k]`` (its geometric volume in the box; index 0 unused).

    The vertices fitted onto the exact surface bound a polyhedron inscribed in the convex yarn:
    it misses the segments between the chords (sag ~ h^2 / 8R per edge h). This moves them out
    by about a third of the sag, to the placement whose enclosed volume is the yarn's, as a
    volume-conserving discretisation does. The volume derivative is exact (a vertex's area
    normal), so a few Newton passes through :func:`_safe_move` reach it. Returns (points, info);
    ``info["volume_offset_max"]`` is the largest per-yarn offset asked (moves that
    :func:`_safe_move` cut back are covered by the next pass)."""
    n_reg = len(target)
    cand, yarn, on_plane = _interface_vertices(points, tets, region, lo, hi)
    offset = np.zeros(n_reg)
    for _ in range(passes):
        deficit = np.asarray(target) - np.bincount(region, weights=tet_volumes(points, tets), minlength=n_reg)
        normal = _interface_normals(points, tets, region)[cand]
        length = np.linalg.norm(normal, axis=1)
        direction = normal / np.where(length > 0, length, 1.0)[:, None]
        direction[on_plane[cand]] = 0.0
        rate = np.bincount(yarn, weights=np.einsum("ij,ij->i", normal, direction), minlength=n_reg)
        step_k = np.where(rate > 0, deficit / np.where(rate > 0, rate, 1.0), 0.0)
        step_k[0] = 0.0
        points, scale = _safe_move(points, tets, cand, step_k[yarn][:, None] * direction, threshold, rounds)
        offset += step_k
    return points, {"volume_offset_max": float(np.abs(offset[1:]).max(initial=0.0))}


def _geometric_volumes(rve, lo, hi) -> np.ndarray:
    """Each yarn's geometric volume in the box ``[lo, hi]``, index k for yarn k (0: unused)."""
    import jax.numpy as jnp

    from ..properties import yarn_volumes
    from ..rve import RVE

    box = RVE(jnp.asarray(lo), jnp.asarray(hi), rve.groups, trimmed=rve.trimmed, periodic_x3=rve.periodic_x3)
    return np.concatenate([[0.0], np.asarray(yarn_volumes(box))])


def _volume_error(points, tets, region, target) -> float:
    """(meshed - geometric) / geometric yarn volume, all yarns together."""
    meshed = np.bincount(region, weights=tet_volumes(points, tets), minlength=len(target))[1:]
    return float(meshed.sum() / np.sum(target[1:]) - 1.0)


def tetrahedralize_box(
    rve,
    size: float | None = None,
    envelope: float | None = None,
    x3_margin: float | None = None,
    n_u: int = 96,
    n_v: int = 48,
    time_limit: float = 600.0,
    threads: int = 1,
    stop_energy: float = 10.0,
    simplify: bool = False,
    sizing=None,
    opt_iter: int = DEFAULT_OPT_ITER,
    surface=None,
    memory_limit: float | None = None,
    fit: str = "volume",
    mesher: str = "tetwild",
) -> TetMesh:
    """The labelled tetrahedral mesh of the RVE box (robust route, pytetwild; or, with
    ``mesher="gmsh"``, the periodic route of :func:`tetrahedralize_surface`).

    Args:
        rve: the (contact-free) RVE.
        size: target tet edge length away from the surfaces (default :data:`DEFAULT_SIZE`, 4,
            times the smallest section radius; near the surfaces the envelope sets the size).
        envelope: fTetWild's envelope (a length): the mesh interfaces stay within this distance
            of the input surfaces (default :data:`DEFAULT_ENVELOPE`, 0.4, times the smallest
            section radius). The tet count grows as it shrinks; the yarn volume it costs is given
            back by ``fit="volume"``. The contact gaps of the RVE should not be much thinner
            (:func:`jaxweave.mesh.pipeline.mesh_weave` ties them to it: :data:`MESH_OFFSET`).
        x3_margin: resin layer above and below the yarns when the box is not trimmed in x3
            (default half the mesh size: a thinner layer over yarns that run along the box
            faces, as the binders and outer wefts of interlocks do, forces tets as thin as the
            layer over all of it); a trimmed box is used as it is.
        n_u, n_v: tube samples per period along the spine and around the section.
        time_limit: seconds before the mesher is stopped with a :class:`MeshError`.
        threads: fTetWild threads (default 1: with its seeds pinned, :mod:`jaxweave.mesh.seed`,
            fTetWild is deterministic on one thread; 0 takes all cores).
        stop_energy: fTetWild stops optimising when the AMIPS energy of every tet is below it.
        simplify: let fTetWild simplify the input surfaces first (faster, but it cuts corners
            of the convex yarn sections inside its envelope: about 1% of the yarn volume).
        sizing: optional background sizing field ``(points, tets, edge lengths)``.
        opt_iter: fTetWild's optimisation passes at most (default :data:`DEFAULT_OPT_ITER`, 20;
            fTetWild's own is 80); fewer passes bound
            the run time where the energy target is not reached (close contacts), and the
            boundary mending here takes the worst tets from there.
        surface: a :class:`jaxweave.mesh.surface.SurfaceMesh` of the RVE to mesh instead of the
            sampled tubes: its box (translated, with its own x3 layer) and its conforming
            surface, shared contact interfaces included, are the mesher's input; ``n_u``,
            ``n_v`` and ``x3_margin`` are then unused.
        memory_limit: GiB of address space the mesher child may take (default
            :func:`default_memory_limit`, 80% of the physical memory); past it the run stops with
            a :class:`MeshError` instead of exhausting the machine's memory.
        fit: where the yarn/resin interface vertices go (see :data:`FIT_MODES`): ``"volume"``
            (default) onto the exact yarn surfaces (the nearest point in the section plane),
            then out along their normals by one distance per yarn so that every yarn's meshed
            volume equals its geometric volume;
            ``"surface"`` onto the exact surfaces only (the mesh keeps the chords' deficit,
            about h^2 / 8R per edge h); ``"none"`` where fTetWild left them (within the envelope
            of the inscribed tubes: the meshed yarns come out about 1-3% small). No move takes
            a tet below Eq. 6 quality 0.2 (or below its quality before, if lower).
        mesher: ``"tetwild"`` (default, any input) or ``"gmsh"``: ``surface`` (required) is kept
            node for node, so opposite box faces match and the same input gives the same mesh;
            ``envelope``, ``stop_energy``, ``simplify``, ``sizing``, ``opt_iter`` and ``fit``
            are fTetWild's and unused.

    Returns a :class:`TetMesh` (region labels, no fibre frames yet) with ``info`` holding the
    counts, the largest snap distance and the seconds spent per step.
    """
    lo = np.asarray(rve.lo, dtype=float).copy()
    hi = np.asarray(rve.hi, dtype=float).copy()
    r_min = rve.min_radius()
    size = DEFAULT_SIZE * r_min if size is None else float(size)
    if not np.isfinite(size) or size <= 0:
        raise ValueError(f"size: must be a positive finite edge length, got {size}")
    if int(opt_iter) != opt_iter or opt_iter < 0:
        raise ValueError(f"opt_iter: must be an integer >= 0, got {opt_iter}")
    envelope = _envelope_length(envelope, r_min)
    if fit not in FIT_MODES:
        raise ValueError(f"fit: must be one of {', '.join(FIT_MODES)}, got {fit!r}")
    if memory_limit is not None and not (np.isfinite(memory_limit) and memory_limit > 0):
        raise ValueError(f"memory_limit: must be a positive number of GiB, got {memory_limit}")
    if mesher not in MESHERS:
        raise ValueError(f"mesher: must be one of {', '.join(MESHERS)}, got {mesher!r}")
    if mesher == "gmsh":
        if surface is None:
            raise ValueError("mesher: 'gmsh' keeps a given conforming surface; pass surface= (the surface stage)")
        return tetrahedralize_surface(surface, size, time_limit=time_limit, threads=threads, memory_limit=memory_limit)
    timings = {}
    t0 = time.perf_counter()
    if surface is not None:
        lo, hi = np.asarray(surface.lo, dtype=float).copy(), np.asarray(surface.hi, dtype=float).copy()
        soup_p, soup_t = surface.points, surface.triangles
    else:
        if not rve.trimmed:
            m3 = 0.5 * size if x3_margin is None else float(x3_margin)
            if not m3 > 0:
                raise ValueError(f"x3_margin: must be > 0 (a resin layer over the yarns), got {x3_margin}")
            lo[2] -= m3
            hi[2] += m3
        yp, yt, _ = _yarn_soup(rve, lo, hi, 2.0 * size, n_u, n_v)
        bp, bt = _box_triangles(lo, hi)
        soup_p = np.concatenate([yp, bp])
        soup_t = np.concatenate([yt, bt + len(yp)])
    timings["surfaces"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    threads = threads or (os.cpu_count() or 1)
    diag = float(np.linalg.norm(soup_p.max(axis=0) - soup_p.min(axis=0)))
    epsilon = envelope / diag
    points, tets, pinned = _run_tetwild(
        soup_p, soup_t, size, epsilon, time_limit, threads, stop_energy, simplify, sizing, int(opt_iter), memory_limit
    )
    timings["tetwild"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cen = points[tets].mean(axis=1)
    tets = tets[np.all((cen > lo) & (cen < hi), axis=1)]
    if len(tets) == 0:
        raise MeshError("tetwild: no tetrahedra inside the box")
    used, tets = np.unique(tets, return_inverse=True)
    tets = tets.reshape(-1, 4)
    points = points[used]
    neg = tet_volumes(points, tets) < 0
    tets[neg] = tets[neg][:, [0, 1, 3, 2]]
    # Near the lines where yarns cross the box faces, fTetWild's box faces stray farther than
    # the envelope: allow up to 10 envelopes, and let _improve mend the boundary layer.
    points, moved = _snap_to_box(points, tets, lo, hi, tol=10.0 * envelope)
    tets, n_flat = _drop_flat_on_box(points, tets, lo, hi)
    points, n_repaired = _improve(points, tets, lo, hi, max_move=envelope)
    used, tets = np.unique(tets, return_inverse=True)
    tets, points = tets.reshape(-1, 4), points[used]
    timings["cleanup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    region = label_points(rve, points[tets].mean(axis=1))
    timings["labels"] = time.perf_counter() - t0
    fit_info = {"fit": fit}
    if fit != "none":
        t0 = time.perf_counter()
        target = _geometric_volumes(rve, lo, hi)
        fit_info["yarn_volume_error_unfitted"] = _volume_error(points, tets, region, target)
        points, more = _fit_interfaces(rve, points, tets, region, lo, hi, max_move=4.0 * envelope + 0.1 * r_min)
        fit_info.update(more, yarn_volume_error_fitted=_volume_error(points, tets, region, target))
        if fit == "volume":
            points, more = _conserve_volume(points, tets, region, lo, hi, target)
            fit_info.update(more, yarn_volume_error=_volume_error(points, tets, region, target))
        timings["fit_interfaces"] = time.perf_counter() - t0
    info = {
        "size": size,
        "envelope": envelope,
        "epsilon": epsilon,
        "x3_margin": None if rve.trimmed else float(rve.lo[2] - lo[2]),
        "mesher": "tetwild",
        "threads": threads,
        # Reproducible: fTetWild's seeds pinned (a C++ compiler was found) and one thread.
        "seeds": "pinned" if pinned else "random (no C++ compiler for jaxweave.mesh.seed)",
        "deterministic": bool(pinned and threads == 1),
        "input": "tubes" if surface is None else "surface stage",
        "input_triangles": int(len(soup_t)),
        "max_snap": moved,
        "dropped_flat_tets": n_flat,
        "repaired_vertices": n_repaired,
        **fit_info,
        "timings_s": timings,
    }
    return TetMesh(points, tets, region.astype(np.int32), lo, hi, info=info)


def _row_index(rows: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """For each query row the index of the bit-identical row of ``rows`` (both (n, 3) of one
    8-byte dtype: float64 coordinates, or int64 grid keys), -1 if none."""
    view = lambda a: np.ascontiguousarray(a).view(np.dtype((np.void, 24))).ravel()
    keys = view(rows)
    order = np.argsort(keys, kind="stable")
    q = view(queries.astype(rows.dtype))
    pos = np.clip(np.searchsorted(keys[order], q), 0, len(keys) - 1)
    hit = keys[order][pos] == q
    return np.where(hit, order[pos], -1)


def tetrahedralize_surface(
    surface,
    size: float,
    time_limit: float = 600.0,
    threads: int = 1,
    memory_limit: float | None = None,
    optimize_thresholds=(0.3, 0.5),
) -> TetMesh:
    """The labelled tetrahedral mesh that keeps a conforming surface exactly (periodic route, gmsh).

    ``surface`` is a :class:`jaxweave.mesh.surface.SurfaceMesh` (the surface stage's output: every
    triangle once, with the regions on its two sides, periodic box faces). gmsh's HXT fills each
    region without adding or moving a surface node, so the yarn/resin and yarn/yarn interfaces
    are the surface's triangles, the region of every tet is the volume it fills (no inside test),
    and the nodes of opposite box faces match as the surface's do.

    Args:
        size: largest tet edge away from the surfaces (near them gmsh grades from the surface
            triangles).
        time_limit: seconds before the mesher is stopped with a :class:`MeshError`.
        threads: gmsh threads (default 1: the same surface then gives the same mesh).
        memory_limit: GiB of address space of the mesher child (see :func:`tetrahedralize_box`).
        optimize_thresholds: gmsh's ``Mesh.OptimizeThreshold`` of each pass: its optimiser works
            on the tets below it (in its own quality measure). The first pass meshes every
            region; each later one meshes again the yarns still holding a tet below Eq. 6
            quality 0.2. gmsh's default, 0.3, leaves a few zero-volume slivers inside straight
            yarn parts, whose section rings are translates of each other, so that their surface
            nodes are coplanar four by four; 0.5 removes them, at many times the run time
            (hence only where needed).

    Returns a :class:`TetMesh` whose ``info`` holds the counts and timings.
    """
    if not np.isfinite(size) or size <= 0:
        raise ValueError(f"size: must be a positive finite edge length, got {size}")
    thresholds = np.asarray(optimize_thresholds, dtype=float).ravel()
    if len(thresholds) == 0 or not np.all(np.isfinite(thresholds) & (thresholds > 0) & (thresholds < 1)):
        raise ValueError(f"optimize_thresholds: must be numbers in (0, 1), got {optimize_thresholds}")
    try:
        import gmsh  # noqa: F401  (imported here only to fail early with a clear message)
    except ImportError as exc:
        raise MeshError("gmsh: not installed; `pip install gmsh` (or jaxweave[gmsh]) for the periodic route") from exc
    t0 = time.perf_counter()
    lo, hi = np.asarray(surface.lo, dtype=float), np.asarray(surface.hi, dtype=float)
    exact = np.asarray(surface.points, dtype=np.float64)
    arrays = dict(
        points=exact,
        triangles=np.asarray(surface.triangles, dtype=np.int64),
        side_a=np.asarray(surface.side_a, dtype=np.int64),
        side_b=np.asarray(surface.side_b, dtype=np.int64),
        size_max=float(size),
        threads=int(threads or (os.cpu_count() or 1)),
        optimize_thresholds=thresholds,
        floor=0.2,
    )
    out = _run_child(_GMSH_WORKER, "gmsh", arrays, time_limit, memory_limit)
    t1 = time.perf_counter()

    points, tets, region = out["points"], out["tets"].astype(np.int64), out["region"].astype(np.int32)
    used = np.unique(surface.triangles)
    where = _row_index(points, exact[used])
    if np.any(where < 0):
        raise MeshError(f"gmsh: {int(np.sum(where < 0))} surface nodes are missing from its mesh")
    # Conformity: every surface triangle is a face of the tet mesh.
    node = np.full(len(exact), -1)
    node[used] = where
    tri_keys = np.sort(node[surface.triangles], axis=1)
    face_keys = np.unique(np.sort(tets[:, _FACES].reshape(-1, 3), axis=1), axis=0)
    both = np.concatenate([face_keys, tri_keys])
    _, first, counts = np.unique(both, axis=0, return_index=True, return_counts=True)
    n_kept = int(np.sum((counts > 1) & (first < len(face_keys))))
    if n_kept != len(tri_keys):
        raise MeshError(f"gmsh: {len(tri_keys) - n_kept} surface triangles are not faces of its mesh")
    neg = tet_volumes(points, tets) < 0
    tets[neg] = tets[neg][:, [0, 1, 3, 2]]
    info = {
        "mesher": "gmsh",
        "size": float(size),
        "input": "surface stage",
        "input_triangles": int(len(surface.triangles)),
        "surface_nodes": int(len(used)),
        "interior_nodes": int(len(points) - len(used)),
        "optimize_thresholds": thresholds.tolist(),
        "yarns_meshed_again": out["redone"].tolist(),
        "threads": arrays["threads"],
        "fit": "none",
        "timings_s": {"gmsh": t1 - t0, "cleanup": time.perf_counter() - t1},
    }
    return TetMesh(points, tets, region, lo.copy(), hi.copy(), info=info)


_CHUNK = 1 << 14


@functools.cache
@functools.cache
def _region_fn():
    """The jitted inside test, made once (jax imported lazily: this module is NumPy)."""
    import jax

    return jax.jit(lambda rve, points: rve.region(points))


def label_points(rve, points) -> np.ndarray:
    """Region of each point (0 resin, k yarn k) by the core's test, in fixed-size chunks so that
    it compiles once per RVE structure."""
    fn = _region_fn()
    out = []
    for s in range(0, len(points), _CHUNK):
        chunk = points[s : s + _CHUNK]
        pad = np.concatenate([chunk, np.repeat(chunk[:1], _CHUNK - len(chunk), axis=0)])
        out.append(np.asarray(fn(rve, pad))[: len(chunk)])
    return np.concatenate(out)
