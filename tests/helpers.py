import contextlib

import jax
import jax.monitoring
import numpy as np

from jaxweave.mesh import TetMesh, tet_volumes

# Jitted evaluations, the spine or yarn an argument (not a constant of the compiled code): run
# eagerly, a vmap goes op by op and compiles each small op of the spine for every new shape.
_spine_points = jax.jit(jax.vmap(lambda spine, u: spine.evaluate(u), in_axes=(None, 0)))
_surface_points = jax.jit(jax.vmap(lambda yarn, u, v: yarn.surface(u, v), in_axes=(None, 0, 0)))
_section_radii = jax.jit(jax.vmap(lambda section, u: jax.numpy.stack(section.radii(u)), in_axes=(None, 0)))
_section_measures = jax.jit(jax.vmap(lambda section, u, x1, x3: section.measure(u, x1, x3), in_axes=(None, None, 0, 0)))


def spine_points(spine, u) -> np.ndarray:
    """``M(u)`` (n, 3) at the parameters ``u`` (n,)."""
    return np.asarray(_spine_points(spine, np.asarray(u, dtype=float)))


def surface_points(yarn, u, v) -> np.ndarray:
    """Surface points (n, 3) at the parameters ``(u, v)`` (n,) each."""
    return np.asarray(_surface_points(yarn, np.asarray(u, dtype=float), np.asarray(v, dtype=float)))


def section_radii(section, u) -> tuple[np.ndarray, np.ndarray]:
    """The radii ``(a (n,), b (n,))`` of ``section`` at the parameters ``u`` (n,)."""
    a, b = np.asarray(_section_radii(section, np.asarray(u, dtype=float))).T
    return a, b


def section_measures(section, u, x1, x3) -> np.ndarray:
    """Eq. 5's measure (n,) of the in-plane points ``(x1, x3)`` (n,) each, in the section at ``u``."""
    return np.asarray(_section_measures(section, float(u), np.asarray(x1, dtype=float), np.asarray(x3, dtype=float)))


@contextlib.contextmanager
def backend_compiles():
    """The names of the programs XLA compiles inside the ``with`` block (a list, filled as they come)."""
    names = []

    def listener(event, duration, **kw):
        if event.endswith("backend_compile_duration"):
            names.append(kw.get("fun_name"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield names
    finally:
        jax._src.monitoring.unregister_event_duration_listener(listener)


def central_difference(f, x0: float, h: float = 1e-6) -> float:
    """Central finite difference of a scalar function of one float (float64)."""
    return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)


def assert_close_rel(a, b, rtol, atol=0.0, what=""):
    a, b = float(a), float(b)
    assert abs(a - b) <= rtol * max(abs(a), abs(b)) + atol, f"{what}: {a} vs {b}"


def dense_spine(spine, n=20001):
    u = np.linspace(0.0, 1.0, n)
    return spine_points(spine, u), u


def assert_valid_mesh(out, vf_rtol):
    """The validity checks of issue 5 on a :class:`MeshResult`; returns its report."""
    from jaxweave.mesh import boundary_faces, check_mesh

    m, r = out.mesh, out.report
    check_mesh(m)  # positive tets, faces in <= 2 tets, boundary on the box planes, volumes sum
    vol = m.volumes()
    box = float(np.prod(m.hi - m.lo))
    assert abs(m.region_volumes(out.rve.n_yarns + 1).sum() - box) <= 1e-9 * box
    f = boundary_faces(m.tets)
    p = m.points[f]
    on_plane = np.zeros(len(f), dtype=bool)
    for a in range(3):
        for side in (m.lo[a], m.hi[a]):
            on_plane |= np.all(p[:, :, a] == side, axis=1)
    assert on_plane.all()
    assert vol.min() > 0
    # every face in at most two tets, counted here from the tets alone (check_mesh counts too)
    faces = np.sort(m.tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    keys = (faces[:, 0] * m.n_points + faces[:, 1]) * m.n_points + faces[:, 2]
    assert np.unique(keys, return_counts=True)[1].max() <= 2
    vf = r["volume_fraction"]
    assert abs(vf["yarn_meshed"] / vf["yarn"] - 1) <= vf_rtol, vf
    yarn = m.region > 0
    np.testing.assert_allclose(np.linalg.norm(m.fibre_direction[yarn], axis=1), 1.0, atol=1e-12)
    assert np.all(m.fibre_direction[~yarn] == 0)
    warp = m.family == 1
    np.testing.assert_allclose(m.fibre_direction[warp], np.broadcast_to([1.0, 0.0, 0.0], (warp.sum(), 3)), atol=1e-6)
    assert set(np.unique(m.region)) == set(range(out.rve.n_yarns + 1)), "every yarn and the resin get tets"
    return r


def process_running(pid: int) -> bool:
    """Whether process ``pid`` runs (Linux /proc; a zombie nobody reaped yet counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# Kuhn subdivision of the unit cube into 6 positive tets (shared diagonal 0-7): conforming.
_KUHN = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]])


def box_mesh(n=(4, 3, 2), lo=(0.0, 0.0, 0.0), hi=(2.0, 1.5, 1.0), jitter=0.0, seed=0):
    """A conforming tet mesh of a box; ``jitter`` moves the nodes inside the hi-x1 and hi-x2
    faces within those faces, so that opposite faces do not match."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    axes = [np.linspace(lo[a], hi[a], n[a] + 1) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.arange(len(grid)).reshape(n[0] + 1, n[1] + 1, n[2] + 1)
    tets = []
    for i in range(n[0]):
        for j in range(n[1]):
            for k in range(n[2]):
                c = [idx[i + a, j + b, k + d] for d in (0, 1) for b in (0, 1) for a in (0, 1)]
                tets += [[c[t] for t in tet] for tet in _KUHN]
    tets = np.array(tets)
    vol = tet_volumes(grid, tets)
    tets[vol < 0] = tets[vol < 0][:, [0, 1, 3, 2]]
    pts = grid.copy()
    if jitter:
        rng = np.random.default_rng(seed)
        h = (hi - lo) / np.asarray(n)
        for a in (0, 1):
            others = [b for b in range(3) if b != a]
            on = np.isclose(pts[:, a], hi[a])
            inner = on & np.all([(pts[:, b] > lo[b] + 1e-9) & (pts[:, b] < hi[b] - 1e-9) for b in others], axis=0)
            for b in others:
                pts[inner, b] += jitter * h[b] * rng.uniform(-1, 1, inner.sum())
    region = np.zeros(len(tets), dtype=np.int32)
    return TetMesh(pts, tets, region, lo, hi)
