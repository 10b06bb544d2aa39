"""The public point queries of :class:`jaxweave.rve.RVE` (``inside``, ``signed_distances``,
``radial_measures``, ``region``) as compiled programs reused across point counts.

Run op by op, a query compiled some 50 small operations (and its solver loop) again for every
new number of points; here each query is one program per solver, RVE structure and size of
:data:`QUERY_SIZES`, the points padded on the host up to the next size."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .buffers import padded_size

__all__ = ["QUERY_SIZES", "run_query"]

#: The point counts a public query is compiled for: a call pads its points to the next one (at
#: most 8 times the points: a query's compile costs seconds, its run on 2,000 points 30-80 ms warm, plain);
#: a larger call goes in steps of the largest (the RVE's ``POINT_CHUNK``, which bounds memory).
QUERY_SIZES = (256, 2048)


@eqx.filter_jit
def _compiled_query(rve, points, kind: str, solver):
    return getattr(rve, "_" + kind)(points, solver)


def run_query(rve, points, kind: str, solver, chunk: int):
    """``rve._<kind>(points, solver)`` with the points on the last axis of the result: concrete
    points padded (with their last row) to the next of :data:`QUERY_SIZES` or ``chunk``, more
    than ``chunk`` of them in steps of that many; under a trace (``jit``, ``grad``, ``vmap``) the
    query is traced in place."""
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((rve, points)))
    if traced or np.ndim(points) != 2:
        return _compiled_query(rve, jnp.asarray(points), kind, solver)
    points = np.asarray(points)
    sizes = tuple(m for m in QUERY_SIZES if m < chunk) + (chunk,)
    parts = []
    for start in range(0, max(1, len(points)), chunk):
        part = points[start:start + chunk]
        m = len(part)
        last = part[-1:] if m else np.asarray(rve.lo, dtype=points.dtype)[None]  # no points: a box corner
        padded = np.concatenate([part, np.repeat(last, padded_size(m, sizes) - m, axis=0)])
        parts.append(np.asarray(_compiled_query(rve, padded, kind, solver))[..., :m])
    return jax.device_put(np.concatenate(parts, axis=-1))  # jnp.asarray would compile a copy per shape
