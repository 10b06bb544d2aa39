"""Which stations and rays of a source yarn may reach a neighbour: the broad phase of the stop rule.

A neighbour is covered by the boxes of the other broad phases
(:func:`jaxweave.neighbours.spine_chunk_boxes`: a few consecutive spine segments each, grown by the
section's extent along each world axis); a source station's section box (which holds all its rays) is tested
against them in the nearest periodic image, and only the rays of the stations that meet a box go
on to the exact (narrow) phase of :mod:`.stop_rule`, so that the cost follows the contact, not
the length of the yarns.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import projection as _proj
from ..buffers import chunked, compact_indices
from ..neighbours import section_extent, spine_chunk_boxes
from ..rve import take_rows as _take
from .grid import station_rays
from .options import DEFAULT_OPTIONS

__all__ = [
    "box_images",
    "box_shift",
    "boxes_meet",
    "box_counts",
    "near_rays",
    "station_boxes",
    "near_stations",
    "near_candidates",
    "node_stations",
]


def box_images(dst):
    """``dst``'s grown spine-chunk boxes (:func:`jaxweave.neighbours.spine_chunk_boxes`) and their images one period of
    its run either way: (3 n_boxes, 2, 3)."""
    n_seg = dst.spine.points.shape[0] - 1
    boxes = spine_chunk_boxes(dst, 0.0, chunk=max(1, min(8, n_seg // 16)))  # short spines: box per segment
    step = jnp.zeros(3).at[dst.spine.axis].set(dst.spine.period[dst.spine.axis])
    return jnp.concatenate([boxes, boxes - step, boxes + step])


def box_shift(m, dst, ref, axis, period):
    """(N, 3): the shift that brings a query box around the spine point ``m`` (N, 3) to the
    images :func:`box_images` covers: the nearest transverse image, and along ``dst``'s run the
    period that starts at its first spine point. One shift for every box around ``m`` (a
    station's and its rays')."""
    run = dst.spine.axis
    run_period = dst.spine.period[run]
    shift = jax.vmap(lambda q: _proj.wrap_transverse(q, ref, axis, period))(m) - m
    start = dst.spine.points[0, run]
    return shift.at[:, run].add(-run_period * jnp.floor((m[:, run] + shift[:, run] - start) / run_period))


def boxes_meet(lo, hi, boxes):
    """(K,) bool: the box ``[lo, hi]`` (3,) meets each of ``boxes`` (K, 2, 3)."""
    return jnp.all((lo <= boxes[:, 1, :]) & (boxes[:, 0, :] <= hi), axis=-1)


def box_counts(lo, hi, m, dst, ref, axis, period, chunk: int = DEFAULT_OPTIONS.chunk):
    """(N,) int: how many of ``dst``'s box images (:func:`box_images`) the boxes ``[lo, hi]``
    (around the spine points ``m``) meet; 0: the box cannot reach ``dst``."""
    boxes = box_images(dst)
    shift = box_shift(m, dst, ref, axis, period)
    return chunked(lambda lo_i, hi_i: jnp.sum(boxes_meet(lo_i, hi_i, boxes)), chunk=chunk)(lo + shift, hi + shift)


def near_rays(m, d, dst, ref, axis, period, chunk: int = DEFAULT_OPTIONS.chunk):
    """(N,) bool: the ray segment ``[M, M + d]`` may reach ``dst`` (its bounding box meets one
    of ``dst``'s grown spine-chunk boxes, in the nearest periodic images)."""
    return box_counts(jnp.minimum(m, m + d), jnp.maximum(m, m + d), m, dst, ref, axis, period, chunk) > 0


def station_boxes(yarn, frames):
    """The section boxes of the stations ``frames`` (:func:`station_frames`): the section's extent
    along each world axis, ``sqrt((a e1_c)^2 + (b e3_c)^2)`` times the largest nominal scale,
    around the spine point; they hold every ray of their station. ``(lo, hi)``, (S, 3) each."""
    m, e1, e3, a, b = frames
    grow = jnp.max(yarn.section.scale) * section_extent(e1, e3, a, b)
    return m - grow, m + grow


def near_stations(yarn, frames, dst, ref, axis, period, chunk: int = DEFAULT_OPTIONS.chunk):
    """(S,) int: per spine station, how many of ``dst``'s box images its section box meets
    (:func:`station_boxes`); a station with none has no ray that may reach ``dst``."""
    return box_counts(*station_boxes(yarn, frames), frames[0], dst, ref, axis, period, chunk)


def near_candidates(src, u, frames, st, n_angles, dst, ref, axis, period, cap_st: int, cap_box: int,
                    chunk: int = DEFAULT_OPTIONS.chunk):
    """The rays of the near stations ``st`` only (at most ``cap_st`` of them; ``u``, ``frames``
    from :func:`station_frames`), so that the cost follows the contact, not the length of the source
    yarn. Returns ``(ist, m, d, nominal, near)``: the near stations' indices (padded with the
    station count), their rays (cap_st T, 3) each and nominal scales (cap_st T,), and per ray
    whether its box meets ``dst`` (the rays of padding stations never do).

    A ray's box lies in its station's box, so it is tested against the boxes that its station's
    box meets only (at most ``cap_box``; a station that meets more has all its rays near: more
    work, the same fields, see :func:`pair_scales`)."""
    n_st = u.shape[0]
    ist = compact_indices(st, cap_st)
    valid = ist < n_st
    pick = jnp.minimum(ist, n_st - 1)
    fr = _take(frames, pick)
    m, d, nominal = station_rays(src, u[pick], fr, n_angles)
    boxes = box_images(dst)
    cap_box = min(cap_box, boxes.shape[0])
    shift = box_shift(fr[0], dst, ref, axis, period)
    lo, hi = (x + shift for x in station_boxes(src, fr))
    empty = jnp.stack([jnp.full(3, jnp.inf), jnp.full(3, -jnp.inf)])[None]  # the list's padding meets nothing
    listed = jnp.concatenate([boxes, empty])

    def station(m_s, d_s, shift_s, lo_s, hi_s):
        hit = boxes_meet(lo_s, hi_s, boxes)
        own = listed[compact_indices(hit, cap_box)]
        ray_lo, ray_hi = jnp.minimum(m_s, m_s + d_s) + shift_s, jnp.maximum(m_s, m_s + d_s) + shift_s
        rays = jax.vmap(lambda lo_r, hi_r: jnp.any(boxes_meet(lo_r, hi_r, own)))(ray_lo, ray_hi)
        return rays | (jnp.sum(hit) > cap_box)

    near = chunked(station, count=jnp.sum(valid), chunk=max(1, chunk // n_angles))(m, d, shift, lo, hi)
    near = near & valid[:, None]
    return ist, m.reshape(-1, 3), d.reshape(-1, 3), nominal.reshape(-1), near.reshape(-1)


def node_stations(st, refine: int):
    """(n_u,) bool: the node stations that carry a near refined station ``st`` (n_u R,) in one
    of their two cells (the refined stations within ``refine - 1`` of them)."""
    near = st
    for k in range(1, refine):
        near = near | jnp.roll(st, k) | jnp.roll(st, -k)
    return near[::refine]
