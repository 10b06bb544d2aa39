"""Moving frames along a spine (paper Eq. 1, Fig. 8).

* Planar spines (every weft spine of 2.1) use the Frenet-Serret frame with the binormal fixed to
  the plane normal ``B = x1`` (Eq. 1 with torsion 0): ``T = e2``, ``N = B x T = e3``. The sign of
  ``N`` does not flip at inflection points, unlike the textbook Frenet normal, so the section
  never turns over along an S-shaped path.
* General 3D spines (2.6) use a rotation-minimising frame (double reflection, Wang et al. 2008),
  closed over one period by spreading the holonomy angle linearly in ``u``. The Frenet frame is
  undefined where the curvature vanishes (every straight piece), which is why it is not used there.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ._numerics import safe_normalise

if TYPE_CHECKING:  # spine builds its frames with this module: no import back at run time
    from .spine import Spine

__all__ = ["frenet_frame", "signed_curvature", "rotation_minimising_refs"]


def frenet_frame(spine: Spine, u):
    """``(T, N, B)`` at ``u`` for a planar spine: ``B`` the constant plane normal, ``N = B x T``.

    In the paper's notation ``e1 = B``, ``e2 = T``, ``e3 = N``."""
    e1, e2, e3 = spine.frame(u)
    return e2, e3, e1


def signed_curvature(spine: Spine, u):
    """Curvature ``kappa`` of Eq. 1 with sign, ``dT/ds = kappa N``, for a planar spine."""
    t, n, _ = frenet_frame(spine, u)
    _, d1, d2 = spine.point_and_derivatives(u)
    speed2 = jnp.dot(d1, d1)
    # dT/ds = (d2 - (d2.t) t) / |d1|^2
    return jnp.dot(d2 - jnp.dot(d2, t) * t, n) / speed2


@functools.partial(jax.jit, static_argnames="substeps")
def rotation_minimising_refs(spine: Spine, substeps: int = 8):
    """Rotation-minimising reference vectors at the spine's knots, shape (K+1, 3).

    The double-reflection method is applied on ``substeps`` sub-intervals of every segment; the
    frame is then made periodic by rotating it back about the tangent by ``angle * u``, where
    ``angle`` is the frame's rotation after one period."""
    k1 = spine.knots.shape[0]
    us = jnp.concatenate(
        [
            jnp.linspace(spine.knots[i], spine.knots[i + 1], substeps, endpoint=False)
            for i in range(k1 - 1)
        ]
        + [spine.knots[-1:]]
    )
    xs = jax.vmap(spine.evaluate)(us)
    ts = jax.vmap(spine.tangent)(us)
    t0 = ts[0]
    trial = jnp.where(jnp.abs(t0[2]) < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    r0 = safe_normalise(jnp.cross(trial, t0))

    def step(r, inp):
        x0, x1, ta, tb = inp
        v1 = x1 - x0
        c1 = jnp.dot(v1, v1)
        rl = r - 2 * jnp.dot(v1, r) / c1 * v1
        tl = ta - 2 * jnp.dot(v1, ta) / c1 * v1
        v2 = tb - tl
        c2 = jnp.dot(v2, v2)
        rn = jnp.where(c2 > 0, rl - 2 * jnp.dot(v2, rl) / jnp.where(c2 > 0, c2, 1.0) * v2, rl)
        rn = safe_normalise(rn - jnp.dot(rn, tb) * tb)
        return rn, rn

    _, rs = jax.lax.scan(step, r0, (xs[:-1], xs[1:], ts[:-1], ts[1:]))
    rs = jnp.concatenate([r0[None], rs], axis=0)
    # Holonomy: angle from r0 to the transported end frame, about the (periodic) tangent t0.
    r_end = rs[-1]
    angle = jnp.arctan2(jnp.dot(jnp.cross(r0, r_end), t0), jnp.dot(r0, r_end))

    def unwind(r, t, u):
        c, s = jnp.cos(-angle * u), jnp.sin(-angle * u)
        return r * c + jnp.cross(t, r) * s + t * jnp.dot(t, r) * (1 - c)

    rs = jax.vmap(unwind)(rs, ts, us)
    return rs[::substeps]
