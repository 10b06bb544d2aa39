"""Fibre orientation and material bins per tetrahedron (paper 2.5).

The fibres of a yarn follow its spine: a yarn tet's centroid is projected on the spine (Eq. 4),
and the tangent there is the fibre direction. With the section's e1 axis it makes a full local
frame (fibre axis, in-section axis, their cross product). Materials are assigned by angle as in
the paper (Fig. 30): for each yarn, the largest angle between its spine tangent and the yarn's
running axis is Delta theta; the tet whose fibre makes the angle theta with that axis gets
material i when (i - 1) Delta theta / m <= |theta| < i Delta theta / m (theta and -theta share a
material)."""

from __future__ import annotations

import functools
import math

import numpy as np

from ..buffers import bucket

__all__ = ["fibre_frames", "angle_ranges", "orientation_sets"]

#: Tet centroids per compiled call of the fibre frames (a group's yarns together): a bigger
#: mesh is cut into chunks of this size (the projection's work arrays grow with the points: 38 GB
#: at once for a 3D weave of several million tets).
FRAME_CHUNK = 1 << 18


@functools.cache
def _frames_fn():
    import jax
    import jax.numpy as jnp

    from ..projection import project, wrap_transverse

    @functools.partial(jax.jit, static_argnums=(2,))
    def frames(yarns, refs, axis, period, points):
        run = jnp.zeros(3).at[1 - axis].set(1.0)

        def one_yarn(yarn, ref, pts):
            def one(p):
                q = wrap_transverse(p, ref, axis, period)
                u, _ = project(yarn, q)
                e1, t, _ = yarn.spine.frame(u)
                sign = jnp.where(jnp.dot(t, run) < 0, -1.0, 1.0)
                t, e1 = sign * t, sign * e1  # fibres point along +running axis; frame stays right-handed
                return jnp.stack([t, e1, jnp.cross(t, e1)])

            return jax.vmap(one)(pts)

        return jax.vmap(one_yarn)(yarns, refs, points)

    return frames


@functools.cache
def _tangent_fn():
    import jax
    import jax.numpy as jnp

    @functools.partial(jax.jit, static_argnums=(1, 2))
    def max_angle(yarns, axis, n):
        u = (jnp.arange(n) + 0.5) / n
        run = jnp.zeros(3).at[1 - axis].set(1.0)

        def one(yarn):
            t = jax.vmap(lambda uu: yarn.spine.frame(uu)[1])(u)
            return jnp.max(jnp.arccos(jnp.clip(jnp.abs(t @ run), 0.0, 1.0)))

        return jax.vmap(one)(yarns)

    return max_angle


def angle_ranges(rve, n_samples: int = 1024) -> np.ndarray:
    """Delta theta per yarn (radians, global yarn order): the largest angle between the spine
    tangent and the running axis, by dense sampling of the spine."""
    out = np.zeros(rve.n_yarns)
    for g in rve.groups:
        out[list(g.index)] = np.asarray(_tangent_fn()(g.yarns, g.transverse_axis, n_samples))
    return out


def fibre_frames(rve, centroids: np.ndarray, region: np.ndarray, n_bins: int = 8):
    """Per tet: ``family`` (0 resin, 1 warp, 2 weft, 3 binder), ``frame`` (M, 3, 3) with rows the
    fibre direction and two transverse unit axes (zero in the resin), and ``material`` (the
    orientation bin 1..n_bins in yarns, 0 in the resin)."""
    if int(n_bins) < 1:
        raise ValueError(f"n_bins: need at least one material bin, got {n_bins}")
    m = len(centroids)
    family = np.zeros(m, dtype=np.int32)
    frame = np.zeros((m, 3, 3))
    material = np.zeros(m, dtype=np.int32)
    dtheta = angle_ranges(rve)
    for g in rve.groups:
        members = [np.where(region == k + 1)[0] for k in g.index]
        cap = bucket(max(len(x) for x in members), minimum=16, halves=False)
        idx = np.stack([np.concatenate([x, np.full(cap - len(x), x[0] if len(x) else 0)]) for x in members])
        period = float(rve.hi[g.transverse_axis] - rve.lo[g.transverse_axis])
        pts = centroids[idx]  # (in a box periodic in x3: moved to their yarn's copy)
        pts = pts + rve.x3_moves(pts, np.repeat(g.index, cap)).reshape(pts.shape)
        step = cap  # a power of two, as the chunk: columns of the yarns' point arrays per call
        while step > 16 and len(members) * step > FRAME_CHUNK:
            step //= 2
        fr = np.concatenate([np.asarray(_frames_fn()(g.yarns, g.transverse_reference(), g.transverse_axis, period,
                                                     pts[:, i:i + step])) for i in range(0, cap, step)], axis=1)
        run = 1 - g.transverse_axis
        for li, (k, x) in enumerate(zip(g.index, members)):
            if len(x) == 0:
                continue
            frame[x] = fr[li, : len(x)]
            family[x] = g.family[li]
            theta = np.arccos(np.clip(np.abs(frame[x, 0, run]), 0.0, 1.0))
            if dtheta[k] > 1e-12:
                material[x] = np.clip(np.floor(theta / dtheta[k] * n_bins).astype(np.int32) + 1, 1, n_bins)
            else:
                material[x] = 1
    return family, frame, material


def orientation_sets(direction: np.ndarray, family: np.ndarray, tolerance_deg: float = 1.0):
    """Group the yarn tets into sets of nearly equal fibre direction, one solver orientation each.

    A fibre direction and its opposite are one axis. Each axis is mapped onto the face of the cube
    it points at (gnomonic projection) and rounded to a grid of step ``tan(tolerance)`` there; the
    set's axis is the grid point's direction, so every tet's fibre lies within about
    ``tolerance / sqrt(2)`` of its set's axis (a straight yarn along a box axis exactly on it).
    Sets never mix families. Returns ``(label, axes, set_family)``: per tet the set index (-1 in
    the resin, ``family == 0``), the (n_sets, 3) unit axes and each set's family, sets in a fixed
    order (by family, then cube face, then grid point), so the same mesh gives the same sets."""
    tolerance = float(tolerance_deg)
    if not (math.isfinite(tolerance) and 0.0 < tolerance <= 45.0):
        raise ValueError(f"orientation_tolerance: expected degrees in (0, 45], got {tolerance_deg!r}")
    family = np.asarray(family)
    label = np.full(len(family), -1, dtype=np.int64)
    yarn = np.where(family > 0)[0]
    if len(yarn) == 0:
        return label, np.zeros((0, 3)), np.zeros(0, dtype=np.int32)
    d = np.asarray(direction, dtype=float)[yarn]
    face = np.argmax(np.abs(d), axis=1)
    lead = d[np.arange(len(d)), face]
    if np.any(~np.isfinite(d)) or np.any(np.abs(lead) < 1e-12):
        raise ValueError("direction: a yarn tet has no fibre direction (zero or NaN)")
    others = np.array([[1, 2], [0, 2], [0, 1]])[face]
    uv = np.take_along_axis(d, others, axis=1) / lead[:, None]
    step = math.tan(math.radians(tolerance))
    grid = np.rint(uv / step).astype(np.int64)
    keys = np.column_stack([family[yarn], face, grid])
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    label[yarn] = inverse.reshape(-1)
    axes = np.zeros((len(unique), 3))
    rows = np.arange(len(unique))
    axes[rows, unique[:, 1]] = 1.0
    other = np.array([[1, 2], [0, 2], [0, 1]])[unique[:, 1]]
    axes[rows, other[:, 0]] = unique[:, 2] * step
    axes[rows, other[:, 1]] = unique[:, 3] * step
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return label, axes, unique[:, 0].astype(np.int32)
