"""Gradient-safe numerics shared by the geometry core.

Every function here is differentiable everywhere it is finite: the double-``where`` pattern keeps
NaNs out of gradients at the singular points (zero vectors, zero denominators).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

_TINY = 1e-300


def safe_norm(x: Float[Array, "... d"], axis: int = -1) -> Float[Array, ...]:
    """Euclidean norm with a zero (not NaN) gradient at the zero vector."""
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > 0
    safe_sq = jnp.where(nonzero, sq, 1.0)
    return jnp.where(nonzero, jnp.sqrt(safe_sq), 0.0)


def safe_normalise(x: Float[Array, "... d"], axis: int = -1) -> Float[Array, "... d"]:
    """``x / |x|``; the zero vector maps to zero with a finite gradient."""
    n = safe_norm(x, axis=axis)
    n = jnp.expand_dims(n, axis)
    return x / jnp.where(n > 0, n, 1.0)


def cross2(a: Float[Array, "... 2"], b: Float[Array, "... 2"]) -> Float[Array, ...]:
    """z-component of the cross product of two 2D vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def periodic_linear(u, stations, values):
    """Periodic piecewise-linear interpolation on [0, 1).

    Args:
        u: parameters, any shape (any real value; wrapped into [0, 1)).
        stations: sorted station parameters in [0, 1), shape (n,).
        values: values at the stations, shape (n,), or (n, ...) rows for a scalar ``u``.

    Returns:
        values interpolated at ``u`` (same shape as ``u``, or a row); constant when ``n == 1``.
    """
    n = stations.shape[0]
    if n == 1:
        return jnp.broadcast_to(values[0], jnp.shape(u) + values.shape[1:]).astype(values.dtype)
    uw = u - jnp.floor(u)
    # Extend by one period on each side so every u has a bracketing pair.
    s_ext = jnp.concatenate([stations[-1:] - 1.0, stations, stations[:1] + 1.0])
    v_ext = jnp.concatenate([values[-1:], values, values[:1]])
    k = jnp.clip(jnp.searchsorted(s_ext, uw, side="right") - 1, 0, n)
    s0, s1 = s_ext[k], s_ext[k + 1]
    w = (uw - s0) / (s1 - s0)
    return v_ext[k] * (1.0 - w) + v_ext[k + 1] * w


def require_x64(where: str) -> None:
    """Raise if JAX is not running in float64: the geometry's tolerances assume it."""
    if jax.dtypes.canonicalize_dtype(np.float64) != np.float64:
        raise RuntimeError(
            f"{where}: jaxweave's geometry needs float64; call "
            "jax.config.update('jax_enable_x64', True) before building (the CLI and studies do)."
        )


def padded_indices(mask) -> np.ndarray:
    """The indices of the True entries along the last axis of a boolean array, in order, padded
    with -1 to the longest row (at least 1): shape ``mask.shape[:-1] + (L,)``."""
    mask = np.asarray(mask, dtype=bool)
    width = max(1, int(mask.sum(axis=-1).max(initial=0)))
    # A stable sort of "not kept" puts each row's kept indices first, in order.
    order = np.argsort(~mask, axis=-1, kind="stable")[..., :width]
    return np.where(np.take_along_axis(mask, order, axis=-1), order, -1)


def rows_any(mask) -> np.ndarray:
    """``mask.any(axis=1)`` of a 2-D boolean NumPy array with few columns (a triangle's three
    vertices, a point's three coordinates), column by column: NumPy's reduction over a short last
    axis costs several times more (1.7 s of the 32-yarn surface stage's clipping)."""
    out = mask[:, 0].copy()
    for j in range(1, mask.shape[1]):
        out |= mask[:, j]
    return out


def rows_all(mask) -> np.ndarray:
    """``mask.all(axis=1)`` of a 2-D boolean NumPy array with few columns, column by column (as
    :func:`rows_any`)."""
    out = mask[:, 0].copy()
    for j in range(1, mask.shape[1]):
        out &= mask[:, j]
    return out
