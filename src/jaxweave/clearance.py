"""The weft paths' clearance of the straight warp yarns (the check of the paper's 2.1 offset
construction): dense samples of every weft spine against the warp ellipses in its plane,
independent of the projection (Eq. 4)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ._programs import cached_jit
from .section import ellipse_signed_distance

if TYPE_CHECKING:
    from .rve import RVE
    from .weave import Weave

__all__ = ["weft_warp_clearance", "check_clearance"]


@cached_jit(static_argnums=1)
def weft_warp_clearance(rve: RVE, n_samples: int = 2048, samples=None):
    """For every weft yarn, the smallest ``distance(spine, warp ellipse) - b_weft(u)`` over dense
    samples of its spine against every warp section in its plane (and their x2 images).

    Independent of Eq. 4: the warp is straight, so its section in the weft's plane is exactly its
    ellipse. ``samples`` (n_weft, n_warp, L), indices of the ``n_samples`` spine samples padded
    with -1, limits each (weft, warp) to those (the batch's, near the warp in any of its
    states); ``None`` measures them all. Returns ``(clearance (n_weft,), warp index of the
    minimum (n_weft,))``."""
    warp, weft = rve.groups
    l2 = rve.lengths[1]
    wc = warp.yarns.spine.points[:, 0, 1:]  # (n_warp, 2): x2, x3 of each warp centre
    if samples is None:
        # One row shared by every warp (broadcast below): each spine sample evaluated once.
        samples = np.broadcast_to(np.arange(n_samples), (weft.yarns.spine.knots.shape[0], 1, n_samples))
    samples = jnp.asarray(samples)
    u = jnp.maximum(samples, 0) / n_samples

    def one(yarn, u, valid):
        pts = jax.vmap(jax.vmap(yarn.spine.evaluate))(u)[..., 1:]  # (n_warp or 1, L, 2)
        # The warp sections in the weft's plane (warp spines run along x1 with u = x1 / l1).
        u_plane = (yarn.spine.points[0, 0] - rve.lo[0]) / rve.lengths[0]
        wa, wb = jax.vmap(lambda s: s.radii(u_plane))(warp.yarns.section)
        d = pts - wc[:, None, :]
        d = d.at[..., 0].add(-l2 * jnp.round(d[..., 0] / l2))
        dist = ellipse_signed_distance(d[..., 0], d[..., 1], wa[:, None], wb[:, None])
        b = jax.vmap(lambda uu: yarn.section.radii(uu)[1])(u)
        per_warp = jnp.min(jnp.where(valid, dist - b, jnp.inf), axis=-1)
        return jnp.min(per_warp), jnp.argmin(per_warp)

    return jax.vmap(one)(weft.yarns, u, samples >= 0)


def check_clearance(rve: RVE, weave: Weave, rtol: float = 1e-7) -> None:
    """Raise ``ValueError`` if a weft path goes through a warp yarn (beyond ``rtol`` of its height)."""
    clear, worst = weft_warp_clearance(rve)
    clear, worst = np.asarray(clear), np.asarray(worst)
    for i in range(weave.n_weft):
        tol = rtol * weave.weft_height[i]
        if clear[i] < -tol:
            layer, col = divmod(int(worst[i]), weave.n_columns)
            raise ValueError(
                f"coding[{i}]: the {weave.weft_family[i]} path goes through warp yarn "
                f"(layer {layer}, column {col}) by {-clear[i]:.3g}; change its coding or the spacings"
            )
