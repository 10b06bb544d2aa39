"""Fixed-size buffers for jitted kernels whose real work is data-dependent.

The neighbour-list pattern (as in jax-md): sizes are chosen in Python from counts, rounded up to a
few :func:`bucket` sizes so that similar inputs share compiled code; a kernel fills buffers of
:func:`compact_indices` (real entries first, padding after) and reports its true counts, and a
caller whose counts overflowed runs again with buffers that fit. :func:`chunked` evaluates a
vmapped function a cache-sized chunk of rows at a time, skipping the padding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["chunked", "in_blocks", "in_passes", "take_padded", "compact_indices", "bucket", "padded_size",
           "even_chunks"]


def chunked(fn, valid=None, count=None, chunk: int = 256):
    """``jax.vmap(fn)`` evaluated ``chunk`` rows at a time (a loop over the chunks).

    With ``valid`` (N,) bool, a chunk without a valid row is skipped and its rows hold zeros.
    With ``count`` (a traced int) instead, the valid rows are the first ``count`` (the buffers of
    :func:`compact_indices` keep their padding at the end): the loop stops after the chunk that holds
    the last of them, the rows after it hold zeros. That loop is a ``while_loop``: forward-mode
    differentiable only (the smooth variant runs the hard rule on inputs without gradients)."""

    def run(*args):
        n = args[0].shape[0]
        n_chunks = -(-n // chunk)
        pad = n_chunks * chunk - n
        cut = lambda x: jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1), mode="edge").reshape(  # noqa: E731
            (n_chunks, chunk) + x.shape[1:]
        )
        flat = lambda out: jax.tree.map(lambda x: x.reshape((n_chunks * chunk,) + x.shape[2:])[:n], out)  # noqa: E731
        rows = jax.tree.map(cut, args)
        shapes = jax.eval_shape(jax.vmap(fn), *jax.tree.map(lambda x: x[0], rows))
        zeros = lambda lead=(): jax.tree.map(lambda z: jnp.zeros(lead + z.shape, z.dtype), shapes)  # noqa: E731
        if count is not None:
            n_run = (jnp.minimum(count, n) + chunk - 1) // chunk

            def body(i, out):
                res = jax.vmap(fn)(*jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, i, keepdims=False), rows))
                return jax.tree.map(lambda o, r: jax.lax.dynamic_update_index_in_dim(o, r, i, 0), out, res)

            return flat(jax.lax.fori_loop(0, n_run, body, zeros((n_chunks,))))
        ok = cut(jnp.ones(n, bool) if valid is None else valid)

        def step(chunk_rows):
            part, part_ok = chunk_rows
            return jax.lax.cond(jnp.any(part_ok), lambda: jax.vmap(fn)(*part), zeros)

        return flat(jax.lax.map(step, (rows, ok)))

    return run


def in_blocks(fn, x, block: int):
    """``fn(x)`` for ``x`` (N, ...) at most ``block`` rows at a time (``lax.map``, the last block
    padded by repeating the last row), where ``fn`` maps a set of rows to an array whose axis 1
    runs over them (an (n_yarns, N, ...) query): so its memory is that of one block. Unlike
    :func:`chunked`, ``fn`` sees a whole block, not one row; ``N <= block`` is one plain call."""
    n = x.shape[0]
    if n <= block:
        return fn(x)
    steps = -(-n // block)
    rows = jnp.pad(x, [(0, steps * block - n)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    rows = rows.reshape((steps, block) + x.shape[1:])
    out = jnp.moveaxis(jax.lax.map(fn, rows), 0, 1)  # (lead, steps, block, ...)
    return out.reshape((out.shape[0], steps * block) + out.shape[3:])[:, :n]


def in_passes(step, init, count, size: int, n_pass: int):
    """``acc = step(start, acc)`` for ``start = 0, size, 2 size, ...`` (``n_pass`` passes), each pass
    skipped (a ``lax.cond``) once ``start`` reaches ``count`` (traced): a buffer of ``size`` slots
    run over as many of ``n_pass`` fillings as ``count`` entries need, with one copy of ``step`` in
    the compiled code (a ``lax.cond`` between a small and a full buffer holds two). Differentiable
    in both modes (a ``fori_loop`` with static bounds)."""

    def one(j, acc):
        start = j * size
        return jax.lax.cond(start < count, lambda a: step(start, a), lambda a: a, acc)

    return jax.lax.fori_loop(0, n_pass, one, init)


def take_padded(x, idx, fill=0.0):
    """``x[idx]`` along the first axis, ``fill`` where an index is past the end (the padding
    of :func:`compact_indices`)."""
    return jnp.take(x, idx, axis=0, mode="fill", fill_value=fill)


def compact_indices(mask, cap: int):
    """Indices of the first ``cap`` true entries of ``mask``, padded with ``len(mask)``."""
    return jnp.nonzero(mask, size=cap, fill_value=mask.shape[0])[0]


def bucket(n: int, minimum: int = 8, halves: bool = True) -> int:
    """Buffer size for ``n`` entries, at least ``minimum`` (a power of two): the next power of two
    or, with ``halves``, 1.5 times a power of two (few distinct compiled shapes; at most a third
    of the buffer is padding, half without ``halves``)."""
    p = 1 << int(np.ceil(np.log2(max(n, minimum))))
    return 3 * p // 4 if halves and 3 * p // 4 >= max(n, minimum) and p > minimum else p


def padded_size(n: int, sizes: tuple) -> int:
    """The first of the ascending ``sizes`` that holds ``n`` entries (a fixed set of compiled
    shapes: the caller cuts its input into chunks of at most ``sizes[-1]``)."""
    for m in sizes:
        if n <= m:
            return m
    raise ValueError(f"padded_size: {n} entries do not fit the largest size {sizes[-1]}")


def even_chunks(n_rows: int, per_call: int):
    """Row selections of one size covering ``range(n_rows)`` in as few chunks of at most
    ``per_call`` rows as that allows, the size as small as those chunks allow (so the last one,
    padded by repeating its last row, wastes little), and how many of each are real."""
    n_chunks = -(-n_rows // max(1, per_call))
    size = -(-n_rows // n_chunks)
    for start in range(0, n_rows, size):
        yield np.arange(start, start + size).clip(max=n_rows - 1), min(size, n_rows - start)
