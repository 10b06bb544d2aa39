"""Writing geometry to files (NumPy and meshio; the one JAX-to-NumPy bridge for surfaces).

Every file is written to a temporary name in the target folder and renamed into place, so a
failed run never leaves a half-written file behind."""

from __future__ import annotations

import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from ._programs import cached_jit
from .rve import RVE

__all__ = ["yarn_tubes", "write_yarns_vtu", "atomic_path"]


class atomic_path:
    """Context manager giving a temporary path beside ``path`` that replaces it on success.

    The file gets the permissions a plain ``open`` would give it (0666 less the umask), not the
    0600 of a temporary file."""

    def __init__(self, path: str, suffix: str = ""):
        self.path = os.path.abspath(path)
        self.suffix = suffix or os.path.splitext(path)[1]

    def __enter__(self) -> str:
        fd, self.tmp = tempfile.mkstemp(dir=os.path.dirname(self.path), prefix=".tmp-", suffix=self.suffix)
        os.close(fd)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(self.tmp, 0o666 & ~mask)
            os.replace(self.tmp, self.path)
        elif os.path.exists(self.tmp):
            os.remove(self.tmp)
        return False


@cached_jit(static_argnums=(1, 2))
def _tube_points(rve: RVE, n_u: int, n_v: int, u_range):
    """Every group's surface on the closed (u, v) grid over ``u_range`` (an array (2,)) and the
    spine's end points: a saved program (its trace had been 0.6 s of every warm ``geometry``)."""
    u = u_range[0] + (u_range[1] - u_range[0]) * jnp.arange(n_u + 1) / n_u
    v = jnp.arange(n_v) / n_v

    def group(g):
        def one(y):
            surf = jax.vmap(lambda uu: jax.vmap(lambda vv: y.surface(uu, vv))(v))(u)  # (n_u+1, n_v, 3)
            ends = jnp.stack([y.spine.evaluate(u[0]), y.spine.evaluate(u[-1])])
            return surf, ends

        return jax.vmap(one)(g.yarns)

    return [group(g) for g in rve.groups]


def yarn_tubes(rve: RVE, n_u: int = 256, n_v: int = 48, u_range=(0.0, 1.0)):
    """Closed triangulated tubes of one period of every yarn (untrimmed), sampled on an
    ``n_u x n_v`` grid in (u, theta) and capped at both ends by fans to the spine point.
    ``u_range`` (default one period) may reach past [0, 1]: the spines and sections are periodic.

    Returns ``(points (P, 3), triangles (T, 3), region (T,))`` with ``region`` the 1-based yarn
    number, triangles oriented outwards."""
    if n_u < 4 or n_v < 8:
        raise ValueError(f"n_u, n_v: need n_u >= 4 and n_v >= 8 samples, got {n_u}, {n_v}")
    pts_all, tri_all, reg_all = [], [], []
    offset = 0
    order = []
    for g, (surf, ends) in zip(rve.groups, _tube_points(rve, n_u, n_v, np.asarray(u_range, dtype=float))):
        surf, ends = np.asarray(surf), np.asarray(ends)
        for li, k in enumerate(g.index):
            order.append((k, surf[li], ends[li]))
    i = np.arange(n_u)[:, None]
    j = np.arange(n_v)[None, :]
    a = i * n_v + j
    b = (i + 1) * n_v + j
    c = (i + 1) * n_v + (j + 1) % n_v
    d = i * n_v + (j + 1) % n_v
    side = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    n_ring = (n_u + 1) * n_v
    jj = np.arange(n_v)
    # Caps run each end ring against the side triangles' direction, so every edge is used once
    # each way (a consistently oriented closed surface).
    cap0 = np.stack([np.full(n_v, n_ring), jj, (jj + 1) % n_v], -1)
    cap1 = np.stack([np.full(n_v, n_ring + 1), n_u * n_v + (jj + 1) % n_v, n_u * n_v + jj], -1)
    local = np.concatenate([side, cap0, cap1])
    for k, surf, ends in sorted(order, key=lambda x: x[0]):
        p = np.concatenate([surf.reshape(-1, 3), ends])
        tri = local
        if signed_volume(p, tri) < 0:  # e1 x e3 may point inwards: make every tube outward
            tri = tri[:, ::-1]
        pts_all.append(p)
        tri_all.append(tri + offset)
        reg_all.append(np.full(len(tri), k + 1))
        offset += len(p)
    return np.concatenate(pts_all), np.concatenate(tri_all), np.concatenate(reg_all)


def signed_volume(points, triangles) -> float:
    """Volume enclosed by a closed, consistently oriented triangle surface (divergence theorem)."""
    p = points[triangles]
    return float(np.sum(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))) / 6.0)


def write_yarns_vtu(path: str, rve: RVE, n_u: int = 256, n_v: int = 48) -> str:
    """Write :func:`yarn_tubes` to ``path`` (VTU, cell data ``region``), atomically."""
    import meshio

    points, triangles, region = yarn_tubes(rve, n_u, n_v)
    mesh = meshio.Mesh(points, [("triangle", triangles)], cell_data={"region": [region.astype(np.int32)]})
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
    return path
