import numpy as np


def central_difference(f, x0: float, h: float = 1e-6) -> float:
    """Central finite difference of a scalar function of one float (float64)."""
    return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)


def assert_close_rel(a, b, rtol, atol=0.0, what=""):
    a, b = float(a), float(b)
    assert abs(a - b) <= rtol * max(abs(a), abs(b)) + atol, f"{what}: {a} vs {b}"


def dense_spine(spine, n=20001):
    import jax
    import jax.numpy as jnp

    u = jnp.linspace(0.0, 1.0, n)
    return np.asarray(jax.vmap(spine.evaluate)(u)), np.asarray(u)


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
