"""Contact-free yarn surfaces: shrink, then inflate until contact (paper 2.2 and 2.6).

Each yarn's surface is carried by a quadrangular grid of nodes ``(u_i, theta_k)``; a node moves on
its radial ray ``P(s) = M(u_i) + s (a cos theta_k e1 + b sin theta_k e3)``, and its final ``s`` is
the value of the section's radial scale field ``r(u_i, theta_k)`` (a deformed section,
:class:`jaxweave.section.EllipseSection`).

The algorithm, vectorised over all (node, neighbour yarn) pairs of the candidate pairs:

1. **Threshold.** All radii are scaled by common factors ``s`` on the grid ``min_shrink, ...,
   1`` (steps of ``increment``, 10% by default). A node of yarn i at factor s meets yarn j at the
   same factor when ``rho_j(P(s)) <= s``, with ``rho_j`` the radial measure of Eq. 5 on j's
   section *enlarged by the offset* (2.2). The threshold is the largest grid factor below which no
   node meets any yarn; if even ``min_shrink`` leaves an intersection, the weave is too dense and
   a ``ValueError`` names the worst pair.
2. **Growth.** From the threshold every node grows by ``increment`` and stops at the first
   increment where it meets a neighbour (the paper's "stopping the increase for the nodes in
   contact").
3. **Mid-surface.** Within that last increment the meeting point is solved exactly (a bracketed
   root of ``rho_j(P(s)) - s``): the point where both yarns, grown at the same rate, touch. That
   is the mid-surface of the paper's Fig. 34 in the radial measure: a point of the interface is
   equally deep, relative to its radial projection, in both yarns, so two equal cylinders meet on
   their mid-plane (Fig. 32). With a *master* family (Fig. 33 b), the others stop on the master's
   full-size surface instead (``rho_master(P(s)) <= 1``) and the master keeps its nominal shape.

Because each yarn stops at the interface defined by the nominal (enlarged) neighbours, the result
does not depend on the order of the nodes, and touching yarns leave a gap of about the offset
between them (Fig. 12), which is what keeps flat elements out of the volume mesh (Fig. 4).

The same solve is differentiable (implicit function theorem at the root), and
:func:`smooth_contact_free` replaces the stop rule by a smooth penalised least-squares problem
per node, solved with optimistix, for gradient-based studies.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import _jit_memory
from . import projection as _proj
from .contact import candidate_pairs
from .rve import RVE, pair_batches
from .rve import take_rows as _take
from .section import EllipseSection
from .weave import FAMILIES

__all__ = [
    "NodeGrid",
    "InflateResult",
    "inflate_until_contact",
    "smooth_contact_free",
    "node_grid",
    "contact_area",
    "surface_penetration",
]

_FAMILY_NAMES = {v: k for k, v in FAMILIES.items()}


@dataclass(frozen=True)
class NodeGrid:
    """Node counts of the scale fields: ``n_u[g]`` stations along the spine for group ``g`` and
    ``n_theta`` angles around every section."""

    n_u: tuple
    n_theta: int


def node_grid(rve: RVE, n_theta: int = 24, cell: float | None = None) -> NodeGrid:
    """Square-ish cells: ``n_theta`` angles, and stations along each group's longest spine
    spaced by ``cell`` (default, per group: its smallest section's perimeter over ``n_theta``)."""
    if n_theta < 8:
        raise ValueError(f"n_theta: need at least 8 angles around a section, got {n_theta}")
    if cell is not None and not cell > 0:
        raise ValueError(f"cell: must be > 0, got {cell}")
    n_u = []
    for g, lengths in zip(rve.groups, _group_lengths(rve)):
        if cell is None:
            a = float(np.asarray(g.yarns.section.a).min())
            b = float(np.asarray(g.yarns.section.b).min())
            step = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b))) / n_theta  # Ramanujan
        else:
            step = cell
        n_u.append(int(max(8, np.ceil(float(np.max(np.asarray(lengths))) / step))))
    return NodeGrid(tuple(n_u), int(n_theta))


@jax.jit
def _group_lengths(rve: RVE):
    return [jax.vmap(lambda y: y.spine.length())(g.yarns) for g in rve.groups]


def _stations(yarn, n_u, refine: int = 1):
    """Per spine station of the node grid refined ``refine`` times: its parameter and
    ``(M, e1, e3, a, b)`` (spine point, section axes, radii), shapes (S,) and (S, 3) x 3, (S,) x 2."""
    u = jnp.arange(n_u * refine) / (n_u * refine)

    def one(ui):
        e1, _, e3 = yarn.spine.frame(ui)
        a, b = yarn.section.radii(ui)
        return yarn.spine.evaluate(ui), e1, e3, a, b

    return u, jax.vmap(one)(u)


def _station_rays(yarn, u, frames, n_angles: int):
    """Spine points and nominal radial vectors of the stations ``u`` (with their ``frames`` from
    :func:`_stations`) at ``n_angles`` uniform angles, (S, T, 3) each, and the nominal scale
    field there (S, T) (1 on an ellipse; a nominal section deformed already, e.g. a power
    ellipse, otherwise: the vectors include it)."""
    m, e1, e3, a, b = frames
    th = 2 * jnp.pi * jnp.arange(n_angles) / n_angles
    r0 = jax.vmap(lambda ui: yarn.section.scale_at(ui, th))(u)
    d = r0[:, :, None] * (
        (a[:, None] * jnp.cos(th)[None, :])[:, :, None] * e1[:, None, :]
        + (b[:, None] * jnp.sin(th)[None, :])[:, :, None] * e3[:, None, :]
    )
    return jnp.broadcast_to(m[:, None, :], d.shape), d, r0


def _rays(yarn, n_u, n_theta, refine: int = 1):
    """Spine points, nominal radial vectors and nominal scales on the node grid refined
    ``refine`` times in each direction: (n_u * refine, n_theta * refine, 3) x 2 and (.., ..)."""
    u, frames = _stations(yarn, n_u, refine)
    return _station_rays(yarn, u, frames, n_theta * refine)


def _upsample(scale, refine: int):
    """Bilinear, periodic values of node fields (n, n_u, n_t) on the refined grid."""
    w = jnp.arange(refine) / refine
    nxt_u = jnp.roll(scale, -1, axis=1)
    su = scale[:, :, None, :] * (1 - w)[None, None, :, None] + nxt_u[:, :, None, :] * w[None, None, :, None]
    su = su.reshape(scale.shape[0], -1, scale.shape[2])  # (n, n_u R, n_t)
    nxt_t = jnp.roll(su, -1, axis=2)
    st = su[:, :, :, None] * (1 - w) + nxt_t[:, :, :, None] * w
    return st.reshape(scale.shape[0], su.shape[1], -1)


def _corner_min(lam, refine: int):
    """Each node's smallest factor over the refined samples it carries weight for: lam
    (n, n_u R, n_t R) -> (n, n_u, n_t)."""
    n, nu_r, nt_r = lam.shape
    x = lam.reshape(n, nu_r // refine, refine, nt_r // refine, refine)
    out = x.min(axis=(2, 4))  # the lower-left corner weighs every sample of its cell
    if refine > 1:
        out = jnp.minimum(out, jnp.roll(x[:, :, 1:, :, :].min(axis=(2, 4)), 1, axis=1))
        out = jnp.minimum(out, jnp.roll(x[:, :, :, :, 1:].min(axis=(2, 4)), 1, axis=2))
        out = jnp.minimum(out, jnp.roll(x[:, :, 1:, :, 1:].min(axis=(2, 4)), (1, 1), axis=(1, 2)))
    return out


def _enlarged(yarns, offset):
    """The nominal sections of ``yarns`` grown by ``offset`` in both radii (a nominal scale
    field, if any, kept)."""
    return eqx.tree_at(lambda y: (y.section.a, y.section.b), yarns,
                       (yarns.section.a + offset, yarns.section.b + offset))


def _meet_terms(dst, ref, axis, period, master_dst):
    """The meeting function ``f(M, d, s) = rho_dst(P(s)) - g(s)``, ``g = s`` (balanced) or 1
    (dst is the master), with ``P(s)`` in the periodic image nearest to the ray's origin ``M``
    (one image for the whole ray), in two forms that also return the foot parameter ``u`` of
    ``P(s)`` on dst's spine: ``full(M, d, s)`` solves the projection (Eq. 4) from scratch;
    ``warm(M, d, s, u0, lower, upper)`` takes Newton steps from a close guess ``u0`` kept in
    ``[lower, upper]`` (:func:`jaxweave.projection.project_near`)."""

    def value(p, u, s):
        return _proj.radial_measure_at(dst, p, u) - jnp.where(master_dst, 1.0, s)

    def full(m, d, s):
        p = _proj.wrap_transverse(m, ref, axis, period) + s * d
        u, _ = _proj.project(dst, p)
        return value(p, u, s), u

    def warm(m, d, s, u0, lower, upper):
        p = _proj.wrap_transverse(m, ref, axis, period) + s * d
        u = _proj.project_near(dst, p, u0, lower, upper)
        return value(p, u, s), u

    return full, warm


def _meet_function(dst, ref, axis, period, master_dst):
    """``f(M, d, s)``: the value of :func:`_meet_terms`'s full form."""
    full, _ = _meet_terms(dst, ref, axis, period, master_dst)
    return lambda m, d, s: full(m, d, s)[0]


def _root_in_bracket(f, lo, hi, f_lo, f_hi, u_lo, u_hi, max_iter: int = 16, tol: float = 1e-13):
    """Root of ``f`` in ``[lo, hi]`` with ``f(lo) > 0 >= f(hi)``, where ``f(s, u)`` returns the
    value at ``s`` and the foot parameter found from the guess ``u`` (the warm form of
    :func:`_meet_terms`; ``u_lo``, ``u_hi`` are the feet at the bracket's ends, solved in full).

    Illinois iterations without gradients, each guess interpolated between the feet at the
    current ends, until the smallest ``|f|`` found or the bracket's width is below ``tol`` (at most
    ``max_iter``; under ``vmap`` the loop runs until the slowest lane is done, but an iteration
    costs about a quarter of a full evaluation); then one differentiable Newton step from the
    root's converged foot (the implicit-function derivative). A fixed six iterations were not
    enough: on the layer-to-layer weave with spline paths some binder rays were still 6e-3 off."""

    def done(state):
        # f_lo, f_hi are Illinois's halved values: the test uses the best true value. An
        # invalid bracket (a padding lane) is done from the start.
        _, lo, hi, f_lo, f_hi, _, _, _, best = state
        return (jnp.abs(best[2]) < tol) | (hi - lo < tol) | ~(f_lo > 0) | ~(f_hi <= 0)

    def body(state):
        i, lo, hi, f_lo, f_hi, u_lo, u_hi, side, best = state
        denom = f_hi - f_lo  # < 0 on a valid bracket
        ok = denom < 0
        s = jnp.where(ok, (lo * f_hi - hi * f_lo) / jnp.where(ok, denom, -1.0), (lo + hi) / 2)
        s = jnp.clip(s, lo, hi)
        w = (s - lo) / jnp.where(hi > lo, hi - lo, 1.0)
        # No derivative through the loop (the Newton step after it carries it).
        fs, us = jax.lax.stop_gradient(f(s, u_lo + w * (u_hi - u_lo)))
        left = fs > 0  # the root is right of s
        f_hi = jnp.where(left & (side == 1), f_hi / 2, f_hi)
        f_lo = jnp.where(~left & (side == -1), f_lo / 2, f_lo)
        new = (
            i + 1,
            jnp.where(left, s, lo),
            jnp.where(left, hi, s),
            jnp.where(left, fs, f_lo),
            jnp.where(left, f_hi, fs),
            jnp.where(left, us, u_lo),
            jnp.where(left, u_hi, us),
            jnp.where(left, 1, -1),
            jax.tree.map(lambda x, y: jnp.where(jnp.abs(fs) < jnp.abs(best[2]), x, y), (s, us, fs), best),
        )
        return jax.tree.map(lambda x, y: jnp.where(done(state), x, y), state, new)

    at_hi = f_hi < -f_lo
    best = (jnp.where(at_hi, hi, lo), jnp.where(at_hi, u_hi, u_lo), jnp.where(at_hi, f_hi, f_lo))
    state = (jnp.zeros((), int), lo, hi, f_lo, f_hi, u_lo, u_hi, jnp.zeros((), int), best)
    state = jax.lax.while_loop(lambda st: (st[0] < max_iter) & ~done(st), body, jax.lax.stop_gradient(state))
    _, lo, hi, _, _, _, _, _, (s, u, _) = state
    # The Newton step from the evaluated point nearest to the root (smallest |f|).
    val, slope = jax.jvp(lambda x: f(x, u)[0], (s,), (jnp.ones_like(s),))
    slope = jnp.where(slope < 0, slope, -1.0)
    return jnp.clip(s - val / slope, lo - 1e-3, hi + 1e-3), u


def _bracket_root(warm, m, d, lo, hi, f_lo, f_hi, u_lo, u_hi, gap):
    """The meeting point of the ray ``(m, d)`` in ``[lo, hi]`` (``f(lo) > 0 >= f(hi)``, feet
    ``u_lo``, ``u_hi`` there) on warm-started projections, their feet kept within the ends'
    feet widened by their spread and a knot gap ``gap`` (a guard only). Returns the root and
    its foot."""
    spread = jnp.abs(u_hi - u_lo) + gap
    lower, upper = jnp.minimum(u_lo, u_hi) - spread, jnp.maximum(u_lo, u_hi) + spread
    return _root_in_bracket(lambda s, u: warm(m, d, s, u, lower, upper), lo, hi, f_lo, f_hi, u_lo, u_hi)


def _section_extent(e1, e3, a, b):
    """Half the extent along each world axis of the ellipse ``(a e1, b e3)``:
    ``sqrt((a e1_c)^2 + (b e3_c)^2)``, broadcasting ``a``, ``b`` (...) against the axes (..., 3)."""
    return jnp.sqrt((a[..., None] * e1) ** 2 + (b[..., None] * e3) ** 2)


def _chunk_boxes(yarn, offset, chunk: int = 8):
    """Boxes of ``chunk`` consecutive spine segments, each grown by the section's extent along
    each world axis at its knots (``sqrt((a e1_c)^2 + (b e3_c)^2)``) plus ``offset`` and a
    safety margin: (n_chunks, 2, 3)."""
    spine = yarn.spine
    pts = spine.points
    n_seg = pts.shape[0] - 1

    def extent(u):
        e1, _, e3 = spine.frame(u)
        return _section_extent(e1, e3, *yarn.section.radii(u))

    ext = jax.vmap(extent)(spine.knots)  # (K + 1, 3)
    n_chunks = -(-n_seg // chunk)
    idx = jnp.minimum(jnp.arange(n_chunks)[:, None] * chunk + jnp.arange(chunk + 1)[None, :], n_seg)
    p = pts[idx]  # (n_chunks, chunk + 1, 3)
    grow = jnp.max(ext[idx], axis=1) * 1.05 + offset
    return jnp.stack([p.min(axis=1) - grow, p.max(axis=1) + grow], axis=1)


def _box_images(dst):
    """``dst``'s grown spine-chunk boxes (:func:`_chunk_boxes`) and their images one period of
    its run either way: (3 n_boxes, 2, 3)."""
    n_seg = dst.spine.points.shape[0] - 1
    boxes = _chunk_boxes(dst, 0.0, chunk=max(1, min(8, n_seg // 16)))  # short spines: box per segment
    step = jnp.zeros(3).at[dst.spine.axis].set(dst.spine.period[dst.spine.axis])
    return jnp.concatenate([boxes, boxes - step, boxes + step])


def _box_shift(m, dst, ref, axis, period):
    """(N, 3): the shift that brings a query box around the spine point ``m`` (N, 3) to the
    images :func:`_box_images` covers: the nearest transverse image, and along ``dst``'s run the
    period that starts at its first spine point. One shift for every box around ``m`` (a
    station's and its rays')."""
    run = dst.spine.axis
    run_period = dst.spine.period[run]
    shift = jax.vmap(lambda q: _proj.wrap_transverse(q, ref, axis, period))(m) - m
    start = dst.spine.points[0, run]
    return shift.at[:, run].add(-run_period * jnp.floor((m[:, run] + shift[:, run] - start) / run_period))


def _meets(lo, hi, boxes):
    """(K,) bool: the box ``[lo, hi]`` (3,) meets each of ``boxes`` (K, 2, 3)."""
    return jnp.all((lo <= boxes[:, 1, :]) & (boxes[:, 0, :] <= hi), axis=-1)


def _box_counts(lo, hi, m, dst, ref, axis, period):
    """(N,) int: how many of ``dst``'s box images (:func:`_box_images`) the boxes ``[lo, hi]``
    (around the spine points ``m``) meet; 0: the box cannot reach ``dst``."""
    boxes = _box_images(dst)
    shift = _box_shift(m, dst, ref, axis, period)
    return _chunked(lambda lo_i, hi_i: jnp.sum(_meets(lo_i, hi_i, boxes)))(lo + shift, hi + shift)


def _near_rays(m, d, dst, ref, axis, period):
    """(N,) bool: the ray segment ``[M, M + d]`` may reach ``dst`` (its bounding box meets one
    of ``dst``'s grown spine-chunk boxes, in the nearest periodic images)."""
    return _box_counts(jnp.minimum(m, m + d), jnp.maximum(m, m + d), m, dst, ref, axis, period) > 0


def _station_boxes(yarn, frames):
    """The section boxes of the stations ``frames`` (:func:`_stations`): the section's extent
    along each world axis, ``sqrt((a e1_c)^2 + (b e3_c)^2)`` times the largest nominal scale,
    around the spine point; they hold every ray of their station. ``(lo, hi)``, (S, 3) each."""
    m, e1, e3, a, b = frames
    grow = jnp.max(yarn.section.scale) * _section_extent(e1, e3, a, b)
    return m - grow, m + grow


def _near_stations(yarn, frames, dst, ref, axis, period):
    """(S,) int: per spine station, how many of ``dst``'s box images its section box meets
    (:func:`_station_boxes`); a station with none has no ray that may reach ``dst``."""
    return _box_counts(*_station_boxes(yarn, frames), frames[0], dst, ref, axis, period)


def _near_candidates(src, u, frames, st, n_angles, dst, ref, axis, period, cap_st: int, cap_box: int):
    """The rays of the near stations ``st`` only (at most ``cap_st`` of them; ``u``, ``frames``
    from :func:`_stations`), so that the cost follows the contact, not the length of the source
    yarn. Returns ``(ist, m, d, nominal, near)``: the near stations' indices (padded with the
    station count), their rays (cap_st T, 3) each and nominal scales (cap_st T,), and per ray
    whether its box meets ``dst`` (the rays of padding stations never do).

    A ray's box lies in its station's box, so it is tested against the boxes that its station's
    box meets only (at most ``cap_box``; a station that meets more has all its rays near: more
    work, the same fields, see :func:`_pair_scales`)."""
    n_st = u.shape[0]
    ist = _compact(st, cap_st)
    valid = ist < n_st
    pick = jnp.minimum(ist, n_st - 1)
    fr = _take(frames, pick)
    m, d, nominal = _station_rays(src, u[pick], fr, n_angles)
    boxes = _box_images(dst)
    cap_box = min(cap_box, boxes.shape[0])
    shift = _box_shift(fr[0], dst, ref, axis, period)
    lo, hi = (x + shift for x in _station_boxes(src, fr))
    empty = jnp.stack([jnp.full(3, jnp.inf), jnp.full(3, -jnp.inf)])[None]  # the list's padding meets nothing
    listed = jnp.concatenate([boxes, empty])

    def station(m_s, d_s, shift_s, lo_s, hi_s):
        hit = _meets(lo_s, hi_s, boxes)
        own = listed[_compact(hit, cap_box)]
        ray_lo, ray_hi = jnp.minimum(m_s, m_s + d_s) + shift_s, jnp.maximum(m_s, m_s + d_s) + shift_s
        rays = jax.vmap(lambda lo_r, hi_r: jnp.any(_meets(lo_r, hi_r, own)))(ray_lo, ray_hi)
        return rays | (jnp.sum(hit) > cap_box)

    near = _chunked(station, count=jnp.sum(valid), chunk=max(1, _CHUNK // n_angles))(m, d, shift, lo, hi)
    near = near & valid[:, None]
    return ist, m.reshape(-1, 3), d.reshape(-1, 3), nominal.reshape(-1), near.reshape(-1)


def _node_stations(st, refine: int):
    """(n_u,) bool: the node stations that carry a near refined station ``st`` (n_u R,) in one
    of their two cells (the refined stations within ``refine - 1`` of them)."""
    near = st
    for k in range(1, refine):
        near = near | jnp.roll(st, k) | jnp.roll(st, -k)
    return near[::refine]


#: Rays per step of the evaluation loops: small enough that a step's intermediates stay in cache
#: (one vmap over a pair's thousands of rays is several times slower on a CPU: memory-bound).
_CHUNK = 256

#: Rays per step where a pair's buffer holds a few real rays only (the node rays that meet the
#: neighbour, the violations: a handful per pair on a 3D weave), so that a step is mostly real.
_SMALL_CHUNK = 32


def _chunked(fn, valid=None, count=None, chunk: int = _CHUNK):
    """``jax.vmap(fn)`` evaluated ``chunk`` rows at a time (a loop over the chunks).

    With ``valid`` (N,) bool, a chunk without a valid row is skipped and its rows hold zeros.
    With ``count`` (a traced int) instead, the valid rows are the first ``count`` (the buffers of
    :func:`_compact` keep their padding at the end): the loop stops after the chunk that holds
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


def _take_padded(x, idx, fill=0.0):
    """``x[idx]`` along the first axis, ``fill`` where an index is past the end (the padding
    of :func:`_compact`)."""
    return jnp.take(x, idx, axis=0, mode="fill", fill_value=fill)


def _compact(mask, cap: int):
    """Indices of the first ``cap`` true entries of ``mask``, padded with ``len(mask)``."""
    return jnp.nonzero(mask, size=cap, fill_value=mask.shape[0])[0]


def _ladder_limits(full, warm, m, d, valid, levels, gap, cap_hit: int):
    """The stop rule from scratch on the rays ``(m, d)`` (N, 3) where ``valid``: the meeting
    function at full size on each; on those that meet ``dst`` there (at most ``cap_hit``), at
    the lowest and the middle level too, and the root in the bracket of their first meeting
    probe. The meeting point is the first root of f along the ray; each increment level at or
    above it is a level at which the node meets (f decreases along a ray that approaches dst: a
    ray that would meet dst at a lower level and leave it again before full size, crossing a
    piece of dst thinner than its own overlap, goes unseen).

    Returns per ray the limit (1 where it never meets), the feet on dst's spine at the limit
    point and at full size, the first increment level at or above the limit (``len(levels)``
    where it never meets, 0 where it meets at the lowest level); the smallest ``f`` at the lowest
    level (for the too-dense error) and the count of rays that meet."""
    n = m.shape[0]
    n_lev = levels.shape[0]
    probes = levels[jnp.array(sorted({0, (n_lev - 1) // 2, n_lev - 1}))]
    # Invalid rays and the padding ray lie far above everything (the projection's far shortcut:
    # cheap and well posed).
    far = jnp.max(jnp.abs(m)) + 1e3 * (1.0 + jnp.max(jnp.abs(d)))
    m = jnp.where(valid[:, None], m, jnp.zeros(3).at[2].set(far))
    d = jnp.where(valid[:, None], d, 0.0)
    m_pad = jnp.concatenate([m, jnp.zeros((1, 3)).at[0, 2].set(far)])
    d_pad = jnp.concatenate([d, jnp.zeros((1, 3))])
    f_full, u_full = _chunked(lambda mi, di: full(mi, di, probes[-1]), valid)(m, d)
    hit = valid & (f_full <= 0)
    j = _compact(hit, cap_hit)
    n_hit = jnp.minimum(jnp.sum(hit), cap_hit)  # the first n_hit of j are real
    real = j < n
    small = dict(count=n_hit, chunk=_SMALL_CHUNK)
    f_below, u_below = _chunked(lambda mi, di: jax.vmap(lambda s: full(mi, di, s))(probes[:-1]), **small)(
        m_pad[j], d_pad[j]
    )
    fs = jnp.concatenate([f_below, _take_padded(f_full, j, 1.0)[:, None]], axis=1)
    us = jnp.concatenate([u_below, _take_padded(u_full, j)[:, None]], axis=1)
    k_p = jnp.argmax(fs <= 0, axis=1)  # padding rows never meet: k_p = 0, dropped below

    def resolve(mi, di, fi, ui, k):
        km = jnp.maximum(k - 1, 0)
        lo = jnp.where(k > 0, probes[km], 0.0)
        # k == 0 (meets even at the smallest level) is refused by the caller; any bracket will do.
        f_lo = jnp.where(k > 0, fi[km], 1.0)
        root, foot = _bracket_root(warm, mi, di, lo, probes[k], jnp.maximum(f_lo, 1e-300), fi[k], ui[km], ui[k], gap)
        return jnp.minimum(root, 1.0), foot

    limit, foot = _chunked(resolve, **small)(m_pad[j], d_pad[j], fs, us, k_p)
    # The first increment level at or above the meeting point (0 if it meets at the lowest).
    k = jnp.where(k_p == 0, 0, jnp.clip(jnp.searchsorted(levels, limit - 1e-12), 1, n_lev - 1))
    f_low = jnp.min(jnp.where(real, fs[:, 0], jnp.inf))
    limits = jnp.ones(n).at[j].set(limit, mode="drop")
    feet = u_full.at[j].set(foot, mode="drop")
    first = jnp.full(n, n_lev).at[j].set(k, mode="drop")
    return limits, feet, u_full, first, f_low, jnp.sum(hit)


def _pair_scales(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels, caps, cap_box: int):
    """Hard stop rule for one ordered pair (source nodes against ``dst``, already enlarged), on
    the node grid refined ``refine`` times, in two passes.

    1. **Nodes.** The rays of the node stations next to a near refined station get the stop rule
       from scratch (:func:`_ladder_limits`): their limits are the node limits.
    2. **Refined samples.** What the conforming step needs of a refined sample is whether the
       bilinear field of the node limits reaches past its own limit there, and only then that
       limit. So each near refined ray is evaluated once, at the bilinear value, on a projection
       warm-started from its cell's node feet (interpolated). Where it is past the meeting point
       and the ray meets ``dst`` at full size too (a *violation*; pass 1 does not look for a ray
       that meets ``dst`` below full size and leaves it again before), the root is solved in a
       bracket reaching below the cell's node limits by their spread and
       :data:`_BRACKET_MARGIN`; where the ray still meets ``dst`` at the bracket's lower end (a
       *fallback*, rare), the caller solves the pair again from scratch
       (:func:`_exact_limits`). Elsewhere the bilinear value is stored: it is not above the
       ray's limit, so the conforming step leaves it.

    The final node fields are those of the stop rule solved in full on every refined ray (the
    node limits, and every limit that is below the field between them, are the same roots).

    Returns ``(ist, scale)``: the near refined stations' indices (``cap_st``, padded with the
    station count) and per ray of theirs the stored value (1 if the ray never meets ``dst``),
    shape (cap_st, n_theta refine); over the rays, the first level index at which one meets
    (``len(levels)`` if none) and the smallest ``f`` at the lowest level (for the too-dense
    error); the counts (near node stations, node rays that meet, near refined stations, near
    refined rays, candidate violations: past the meeting point at the bilinear value) that
    overflowed the buffers ``caps`` if larger; and the count of fallbacks."""
    cap_nst, cap_hit_node, cap_st, cap_near, cap_viol = caps
    full, warm = _meet_terms(dst, ref, axis, period, mode == 1)
    n_angles = n_theta * refine
    n_lev = levels.shape[0]
    gap = jnp.min(jnp.diff(dst.spine.knots))
    u, frames = _stations(src, n_u, refine)
    st = (_near_stations(src, frames, dst, ref, axis, period) > 0) & (mode != 2)  # a master source never stops

    # Pass 1: the node rays, in full, and the pair's node fields (limits and feet).
    node_near = _node_stations(st, refine)
    ink = _compact(node_near, cap_nst)
    pick = jnp.minimum(ink, n_u - 1) * refine
    m_n, d_n, nom_n = _station_rays(src, u[pick], _take(frames, pick), n_theta)
    lim_n, foot_n, foot_full_n, k_n, f_low, n_hit_node = _ladder_limits(
        full, warm, m_n.reshape(-1, 3), d_n.reshape(-1, 3), jnp.repeat(ink < n_u, n_theta), levels, gap, cap_hit_node
    )
    lim_n = lim_n.reshape(cap_nst, n_theta)
    node_limit = jnp.ones((n_u, n_theta)).at[ink].set(lim_n, mode="drop")
    node_field = jnp.ones((n_u, n_theta)).at[ink].set(lim_n * nom_n, mode="drop")  # what the surface interpolates
    node_foot, node_foot_full = (
        jnp.zeros((n_u, n_theta)).at[ink].set(x.reshape(cap_nst, n_theta), mode="drop") for x in (foot_n, foot_full_n)
    )

    # Pass 2: the near refined rays, one warm evaluation each at the bilinear value.
    ist, m, d, nom, near = _near_candidates(src, u, frames, st, n_angles, dst, ref, axis, period, cap_st, cap_box)
    n = m.shape[0]
    i1 = _compact(near, cap_near)
    real = i1 < n
    row = _take_padded(jnp.repeat(ist, n_angles), i1)  # refined station (0: padding)
    col = i1 % n_angles
    cu, wu = row // refine, (row % refine) / refine
    ct, wt = col // refine, (col % refine) / refine
    cu1 = jnp.where(wu > 0, (cu + 1) % n_u, cu)  # (a sample on a node line needs one side only)
    ct1 = jnp.where(wt > 0, (ct + 1) % n_theta, ct)
    iu = jnp.stack([cu, cu1, cu, cu1], axis=1)
    it = jnp.stack([ct, ct, ct1, ct1], axis=1)
    w = jnp.stack([(1 - wu) * (1 - wt), wu * (1 - wt), (1 - wu) * wt, wu * wt], axis=1)
    nom1 = _take_padded(nom, i1, 1.0)
    corner = node_field[iu, it] / nom1[:, None]  # the corners' field as factors on this ray

    def interpolated(node_feet):
        """The guess for a sample's foot from its cell's corner feet, and the bounds that keep
        the warm iterates near them."""
        feet = node_feet[iu, it]
        feet = feet - jnp.round(feet - feet[:, :1])  # one period of dst's spine (src's wrap-around cell)
        lo, hi = feet.min(axis=1), feet.max(axis=1)
        return jnp.sum(w * feet, axis=1), 2 * lo - hi - gap, 2 * hi - lo + gap

    guess, lower, upper = interpolated(node_foot)
    s_b = jnp.minimum(jnp.sum(w * corner, axis=1), 1.0)
    m1, d1 = _take_padded(m, i1), _take_padded(d, i1)
    f_b, u_b = _chunked(warm, count=jnp.minimum(jnp.sum(near), cap_near))(m1, d1, s_b, guess, lower, upper)
    on_node = (wu == 0) & (wt == 0)
    value = jnp.where(on_node, node_limit[cu, ct], s_b)
    viol = real & ~on_node & (f_b < 0)

    # Violations: rays that meet dst at full size (else their limit is 1, as in pass 1: a ray
    # that meets dst below full size and leaves it again before is not looked for) get the
    # root in [s_lo, s_b].
    j2 = _compact(viol, cap_viol)
    pad = lambda x, fill=0.0: _take_padded(x, j2, fill)  # noqa: E731
    c2 = pad(corner, 1.0)
    s_lo = jnp.clip(2 * c2.min(axis=1) - c2.max(axis=1) - _BRACKET_MARGIN, levels[0], pad(s_b))

    def violation(m_i, d_i, guess_i, lower_i, upper_i, full_guess, s_lo_i, s_b_i, f_b_i, u_b_i):
        """Whether the ray meets dst at full size, f at ``s_lo`` and the root in ``[s_lo, s_b]``."""
        f_one, _ = warm(m_i, d_i, 1.0, *full_guess)
        f_lo, u_lo = warm(m_i, d_i, s_lo_i, guess_i, lower_i, upper_i)
        root, _ = _bracket_root(warm, m_i, d_i, s_lo_i, s_b_i, jnp.maximum(f_lo, 1e-300), f_b_i, u_lo, u_b_i, gap)
        return f_one <= 0, f_lo > 0, root

    n_viol = jnp.minimum(jnp.sum(viol), cap_viol)  # the first n_viol of j2 are real
    meets, bracketed, root = _chunked(violation, count=n_viol, chunk=_SMALL_CHUNK)(
        *(pad(x) for x in (m1, d1, guess, lower, upper)), tuple(pad(x) for x in interpolated(node_foot_full)),
        s_lo, *(pad(x) for x in (s_b, f_b, u_b))
    )
    sb2 = pad(s_b)
    real2 = (j2 < cap_near) & meets
    at_lowest = ~bracketed & (s_lo <= levels[0])  # meets at the lowest level: too dense
    k_v = jnp.where(at_lowest, 0, jnp.clip(jnp.searchsorted(levels, root - 1e-12), 1, n_lev - 1))
    first = jnp.minimum(jnp.min(k_n), jnp.min(jnp.where(real2 & (bracketed | at_lowest), k_v, n_lev)))
    value = value.at[j2].set(jnp.where(meets, jnp.minimum(root, 1.0), sb2), mode="drop")

    # A violation whose root was not bracketed: the caller solves the pair from scratch.
    fallbacks = jnp.sum(real2 & ~bracketed & ~at_lowest)

    scale = jnp.ones(n).at[i1].set(value, mode="drop")
    counts = (jnp.sum(node_near), n_hit_node, jnp.sum(st), jnp.sum(near), jnp.sum(viol))
    return (ist, scale.reshape(cap_st, n_angles)), first, f_low, counts, fallbacks


#: How far below the smallest of its cell's node limits (less their spread) the root of a
#: violation is looked for before the full solve takes over.
_BRACKET_MARGIN = 0.05


@dataclass
class InflateResult:
    """The contact-free RVE and how it was reached.

    Attributes:
        rve: the RVE with deformed sections (scale fields on the node grid), same yarn order.
        threshold: the largest common shrink factor (on the increment grid) with no intersection.
        grid: the node grid.
        pairs: the candidate yarn pairs (i, j), 0-based.
        contact_nodes: per yarn, the number of nodes stopped by a neighbour.
        min_scale: per yarn, the smallest scale value (1 = untouched).
        offset: the offset distance used for detection.
    """

    rve: RVE
    threshold: float
    grid: NodeGrid
    pairs: np.ndarray
    contact_nodes: np.ndarray
    min_scale: np.ndarray
    offset: float

    def to_dict(self) -> dict:
        return {
            "threshold": self.threshold,
            "offset": self.offset,
            "n_theta": self.grid.n_theta,
            "n_u": list(self.grid.n_u),
            "n_candidate_pairs": int(len(self.pairs)),
            "contact_nodes": [int(x) for x in self.contact_nodes],
            "min_scale": [float(x) for x in self.min_scale],
        }


def _pair_modes(rve: RVE, ordered, master):
    """0 balanced, 1 the target is the master (source yields), 2 the source is the master."""
    if master is None:
        return np.zeros(len(ordered), dtype=np.int64)
    code = FAMILIES[master]
    fam = {k: f for g in rve.groups for k, f in zip(g.index, g.family)}
    src_m = np.array([fam[int(i)] == code for i, _ in ordered])
    dst_m = np.array([fam[int(j)] == code for _, j in ordered])
    return np.where(src_m & ~dst_m, 2, np.where(dst_m & ~src_m, 1, 0)).astype(np.int64)


def _default_offset(rve: RVE) -> float:
    return 0.02 * rve.min_radius()


def _levels(increment: float, min_shrink: float):
    if not 0 < increment <= 0.5:
        raise ValueError(f"increment: must be in (0, 0.5], got {increment}")
    if not 0 < min_shrink < 1:
        raise ValueError(f"min_shrink: must be in (0, 1), got {min_shrink}")
    n = int(np.floor((1 - min_shrink) / increment + 1e-9))
    return jnp.asarray(1.0 - increment * np.arange(n, -1, -1))  # ascending, ends at 1


def _both_ways(pairs):
    """Unordered pairs (n, 2) -> ordered pairs (2n, 2): each (i, j) then each (j, i)."""
    pairs = np.asarray(pairs).reshape(-1, 2)
    return np.concatenate([pairs, pairs[:, ::-1]])


def _ordered_pairs(rve: RVE, offset: float, pairs=None):
    cand = candidate_pairs(rve, margin=2 * offset) if pairs is None else np.asarray(pairs).reshape(-1, 2)
    return cand, _both_ways(cand)


@jax.jit(static_argnums=3)
def _batch_scales(src, dst, sel, key, ref, period, modes, levels):
    """The stop rule for the pairs ``sel`` of a batch (selected inside the compiled call), one
    pair after the other (each pair's evaluations run in :data:`_CHUNK`-ray steps; a vmap over the
    pairs would make them one large step again)."""
    n_u, n_theta, axis, refine, caps, cap_box = key

    def one(args):
        s, d, r, m = args
        return _pair_scales(s, d, r, axis, period, m, n_u, n_theta, refine, levels, caps, cap_box)

    return jax.lax.map(one, (_take(src, sel), _take(dst, sel), ref[sel], modes[sel]))


@jax.jit(static_argnums=3)
def _batch_near_counts(src, dst, sel, key, ref, period):
    """Per pair of ``sel``: the near refined stations, the near node stations and the most box
    images a station's box meets (``key`` without buffer sizes), or the near rays (``key``
    ending with the station and the box buffer sizes)."""
    n_u, n_theta, axis, refine = key[:4]

    def one(s, d, r):
        u, frames = _stations(s, n_u, refine)
        boxes = _near_stations(s, frames, d, r, axis, period)
        st = boxes > 0
        if len(key) == 4:
            return jnp.stack([jnp.sum(st), jnp.sum(_node_stations(st, refine)), jnp.max(boxes)])
        return jnp.sum(_near_candidates(s, u, frames, st, n_theta * refine, d, r, axis, period, *key[4:])[4])

    # One pair at a time inside the call: the box test holds rays x boxes booleans.
    return jax.lax.map(lambda x: one(*x), (_take(src, sel), _take(dst, sel), ref[sel]))


def _bucket(n: int) -> int:
    """Buffer size for ``n`` entries: the next power of two or 1.5 times a power of two (few
    distinct compiled shapes; at most a third of the buffer is padding)."""
    p = 1 << max(3, int(np.ceil(np.log2(max(n, 1)))))
    return 3 * p // 4 if 3 * p // 4 >= n and p > 8 else p


@jax.jit(static_argnums=(1, 2, 3))
def _node_scales(fine_limit, n_u, n_theta, refine):
    """Node scales (n, n_u n_t) from the limits on the refined grid (n, n_u n_t R^2): the limits
    at the nodes, lowered so that the bilinear field stays within every refined limit."""
    n = fine_limit.shape[0]
    fine = fine_limit.reshape(n, n_u * refine, n_theta * refine)
    scale = fine[:, ::refine, ::refine]
    lam = jnp.minimum(1.0, fine / _upsample(scale, refine))
    return (scale * _corner_min(lam, refine)).reshape(n, -1)


@jax.jit
def _scatter_min(field, li, ist, vals):
    """``field`` (n, S, T) lowered to ``vals`` (B, S', T) at the yarns ``li`` (B,) and stations
    ``ist`` (B, S'): repeated yarns combine, stations past the end (padding) are dropped."""
    return field.at[li[:, None], ist].min(vals, mode="drop")


def _assemble(rve: RVE, grid: NodeGrid, ordered, per_pair_scale, refine: int):
    """Per group, the limits on the (refined) grid: the minimum over the pairs (1 where none).
    ``per_pair_scale`` yields ``(rows, (ist, vals))`` per batch: the pairs' station indices
    (B, S') (an index past the last station is padding) and their limits (B, S', T)."""
    locate = {k: (gi, li) for gi, g in enumerate(rve.groups) for li, k in enumerate(g.index)}
    scales = [jnp.ones((g.n, grid.n_u[gi] * refine, grid.n_theta * refine)) for gi, g in enumerate(rve.groups)]
    for rows, (ist, vals) in per_pair_scale:  # one batch: sources from a single group
        gi = locate[int(ordered[rows[0], 0])][0]
        li = np.array([locate[int(ordered[r, 0])][1] for r in rows])
        scales[gi] = _scatter_min(scales[gi], li, ist, vals)
    return [x.reshape(x.shape[0], -1) for x in scales]


def _evaluate_pairs(rve: RVE, ordered, modes, grid: NodeGrid, offset, levels, refine: int = 1):
    """Yields, per batch of ordered pairs, ``(rows, (near_stations, scale), first_level,
    f_at_lowest_level)`` (see :func:`_pair_scales`).

    The batches (one per pair of groups and direction) run in threads, one per CPU core: a
    compiled call's loop of cache-sized steps keeps one core busy, and the calls of two threads
    run side by side. Their results are yielded in the batches' order, so the fields do not
    depend on timing; a batch's results are held until then (all of them at most)."""
    gindex = {k: gi for gi, g in enumerate(rve.groups) for k in g.index}
    batches = list(pair_batches(rve, ordered))

    def one(batch):
        rows, src, dst, ref, axis, period = batch
        gi = gindex[int(ordered[rows[0], 0])]
        big = _enlarged(dst, offset)
        return list(_batch_results(rows, src, big, ref, axis, period, modes, grid, gi, levels, refine))

    workers = min(len(batches), _cpu_count())
    if workers <= 1:
        for batch in batches:
            yield from one(batch)
        return
    with ThreadPoolExecutor(workers) as pool:
        for results in pool.map(one, batches):
            yield from results


def _cpu_count() -> int:
    """Threads for the batches: ``JAXWEAVE_THREADS`` if set (e.g. 1 where other processes share
    the cores already), else the cores this process may use."""
    if os.environ.get("JAXWEAVE_THREADS"):
        return max(1, int(os.environ["JAXWEAVE_THREADS"]))
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def _batch_results(rows, src, big, ref, axis, period, modes, grid: NodeGrid, gi: int, levels, refine: int):
    """The stop rule on one batch of ordered pairs (sources of group ``gi``, targets ``big``
    already enlarged), in the form :func:`_evaluate_pairs` yields.

    The neighbour-list pattern: buffer sizes are allocated in Python from counts (near rays per
    pair, then a guess for the rays inside the neighbour), the jitted update reports its counts,
    and a chunk of pairs whose counts overflow its buffers is rerun with buffers that fit."""
    shape = (grid.n_u[gi], grid.n_theta, axis, refine)
    everything = np.arange(len(rows))
    n_u, n_t = grid.n_u[gi], grid.n_theta
    n_st, n_nst, n_box = (int(x) for x in jnp.max(_batch_near_counts(src, big, everything, shape, ref, period), axis=0))
    cap_st = min(n_u * refine, _bucket(n_st))
    cap_box = _bucket(n_box)
    n_near = int(jnp.max(_batch_near_counts(src, big, everything, shape + (cap_st, cap_box), ref, period)))
    guess = lambda x: _bucket(max(1, int(x)))  # noqa: E731
    caps = _fit_caps(
        (guess(n_nst), guess(n_near * _MEETING_GUESS / refine**2), cap_st, guess(n_near),
         guess(n_near * _VIOLATION_GUESS)), n_u, n_t, refine,
    )
    # Bounded memory: at most ``_RAYS_PER_CALL`` near rays per call, pairs in equal chunks
    # (the last one padded by repeating its last pair, so one compiled shape serves all).
    per_call = max(1, _RAYS_PER_CALL // max(caps[3], caps[2] * n_t * refine // 4))
    batch_modes = jnp.asarray(modes[rows])
    for sel, n_real in _pair_chunks(len(rows), per_call):
        start = int(sel[0])
        while True:
            out = _batch_scales(src, big, sel, shape + (caps, cap_box), ref, period, batch_modes, levels)
            need = tuple(int(jnp.max(c)) for c in out[3])
            if all(x <= c for x, c in zip(need, caps)):
                break
            # Rerun with buffers that fit, and keep them for the batch's other chunks (the
            # pairs of one batch are alike: a guess too small for one is for the rest). A
            # count past an overflowed buffer may itself be off: run until none overflows.
            caps = _fit_caps(tuple(max(c, _bucket(x)) for c, x in zip(caps, need)), n_u, n_t, refine)
        (ist, vals), k, f_low, _, fallbacks = out
        for i in np.flatnonzero(np.asarray(fallbacks)[:n_real] > 0):  # rare: such a pair from scratch
            one = np.array([sel[i]])
            (ist_i, vals_i), k_i, f_low_i = _batch_exact(src, big, one, shape, ref, period, batch_modes, levels)
            yield rows[start + i : start + i + 1], (ist_i, vals_i), k_i, f_low_i
        keep = np.flatnonzero(np.asarray(fallbacks)[:n_real] == 0)
        if len(keep):
            yield rows[start + keep], (ist[keep], vals[keep]), k[keep], f_low[keep]


@jax.jit(static_argnums=3)
def _batch_exact(src, dst, sel, key, ref, period, modes, levels):
    """The stop rule from scratch on every refined ray (:func:`_exact_limits`) for the pairs
    ``sel``, in the form of :func:`_batch_scales`'s results (every station near)."""
    n_u, n_theta, axis, refine = key

    def one(s, d, r, m):
        _, _, (limits, _, _, first, f_low, _) = _exact_limits(s, d, r, axis, period, m, n_u, n_theta, refine, levels)
        return (jnp.arange(n_u * refine), limits.reshape(n_u * refine, -1)), jnp.min(first), f_low

    return jax.vmap(one)(_take(src, sel), _take(dst, sel), ref[sel], modes[sel])


def _fit_caps(caps, n_u: int, n_theta: int, refine: int):
    """The buffer sizes of :func:`_pair_scales` capped by what each can hold at most: node
    stations, their meeting rays, refined stations, their near rays, violations."""
    nst = min(caps[0], n_u)
    st = min(caps[2], n_u * refine)
    near = min(caps[3], st * n_theta * refine)
    return (nst, min(caps[1], nst * n_theta), st, near, min(caps[4], near))


_RAYS_PER_CALL = 1 << 17

#: First guesses of buffer sizes as fractions of the near refined rays (a batch that overflows
#: one runs again with buffers that fit): the node rays that meet the neighbour (of the near
#: rays over ``refine**2``), and the violations.
_MEETING_GUESS = 0.75
_VIOLATION_GUESS = 0.4


def _pair_chunks(n_rows: int, per_call: int):
    """Row selections of one size covering ``range(n_rows)`` in as few chunks of at most
    ``per_call`` rows as that allows, the size as small as those chunks allow (so the last one,
    padded by repeating its last row, wastes little), and how many of each are real."""
    n_chunks = -(-n_rows // max(1, per_call))
    size = -(-n_rows // n_chunks)
    for start in range(0, n_rows, size):
        yield np.arange(start, start + size).clip(max=n_rows - 1), min(size, n_rows - start)


def _nominal_field(yarns, n_u: int, n_theta: int, refine: int = 1):
    """The nominal scale field (a section deformed already, e.g. TexGen's power ellipse) on the
    node grid refined ``refine`` times, shape (n, n_u R * n_t R) in the rays' order; ``None``
    for elliptic sections."""
    if not yarns.section.deformed:
        return None
    u = jnp.arange(n_u * refine) / (n_u * refine)
    th = 2 * jnp.pi * jnp.arange(n_theta * refine) / (n_theta * refine)
    field = jax.vmap(lambda y: jax.vmap(lambda ui: y.section.scale_at(ui, th))(u))(yarns)
    return field.reshape(field.shape[0], -1)


def _node_fields(rve: RVE, grid: NodeGrid, fine, refine: int):
    """Per group, the node fields of the deformed sections from the limits on the refined grid
    (factors on the nominal section): the limits times the nominal field, then the conforming
    step (:func:`_node_scales`) on that product, which is what the surface interpolates."""
    out = []
    for gi, (g, limit) in enumerate(zip(rve.groups, fine)):
        nominal = _nominal_field(g.yarns, grid.n_u[gi], grid.n_theta, refine)
        out.append(_node_scales(limit if nominal is None else limit * nominal, grid.n_u[gi], grid.n_theta, refine))
    return out


def _deformed_rve(rve: RVE, grid: NodeGrid, fields) -> RVE:
    """The RVE with every section's scale field replaced by ``fields`` on the node grid."""
    groups = []
    for gi, g in enumerate(rve.groups):
        n_u = grid.n_u[gi]
        sec = g.yarns.section
        stations = jnp.broadcast_to(jnp.arange(n_u) / n_u, (g.n, n_u))
        new = EllipseSection(sec.stations, sec.a, sec.b, stations, fields[gi].reshape(g.n, n_u, grid.n_theta))
        groups.append(eqx.tree_at(lambda gg: gg.yarns.section, g, new))
    return rve.with_groups(groups)


def _yarn_name(rve: RVE, k: int) -> str:
    fam = {i: f for g in rve.groups for i, f in zip(g.index, g.family)}
    return f"yarn {k + 1} ({_FAMILY_NAMES[fam[k]]})"


def inflate_until_contact(
    rve: RVE,
    *,
    offset: float | None = None,
    increment: float = 0.1,
    min_shrink: float = 0.1,
    n_theta: int = 24,
    cell: float | None = None,
    master: str | None = None,
    pairs=None,
    refine: int = 3,
) -> InflateResult:
    """Shrink, then inflate until contact (2.6): the contact-free RVE with its scale fields.

    Args:
        rve: the nominal RVE, e.g. from :func:`jaxweave.build_rve`; its sections may carry a
            scale field already (TexGen's power ellipses, :mod:`jaxweave.texgen`): the factors
            found multiply it, on a node grid with at least its number of angles.
        offset: detection offset (2.2): neighbours are enlarged by this distance, which leaves a
            resin gap of about that size at every contact. Default 2% of the smallest radius.
        increment: growth step of the common scale factor (the paper's 10%).
        min_shrink: smallest shrink factor tried; a weave still intersecting there is refused.
        n_theta, cell: the node grid (see :func:`node_grid`).
        master: a family name ("warp", "weft", "binder") kept at its nominal size while the others
            stop on it (Fig. 33 b); ``None`` balances every contact (Fig. 33 c).
        pairs: candidate pairs to use (default: :func:`jaxweave.contact.candidate_pairs`).
        refine: the conforming pass checks the bilinear field at ``refine x refine`` samples per
            grid cell against the stop rule (1 turns it off).
    """
    if master is not None and master not in FAMILIES:
        raise ValueError(f"master: expected one of {sorted(FAMILIES)} or None, got {master!r}")
    _jit_memory.release_if_crowded()  # its compiles add thousands of code mappings (see there)
    offset = _default_offset(rve) if offset is None else float(offset)
    if not offset >= 0:
        raise ValueError(f"offset: must be >= 0, got {offset}")
    levels = _levels(increment, min_shrink)
    # A nominal scale field keeps its angular resolution (TexGen's power ellipses: 72 angles).
    n_theta = max([n_theta] + [g.yarns.section.scale.shape[-1] for g in rve.groups if g.yarns.section.deformed])
    grid = node_grid(rve, n_theta, cell)
    cand, ordered = _ordered_pairs(rve, offset, pairs)
    n_yarns = rve.n_yarns
    if len(cand) == 0:
        ones = [jnp.ones((g.n, grid.n_u[gi] * grid.n_theta)) for gi, g in enumerate(rve.groups)]
        return InflateResult(
            _deformed_rve(rve, grid, _node_fields(rve, grid, ones, 1)), 1.0, grid, cand, np.zeros(n_yarns, int),
            np.ones(n_yarns), offset
        )
    modes = _pair_modes(rve, ordered, master)

    # One pass of the stop rule on the node grid refined ``refine`` times: its values at the
    # nodes are the node scales; the others drive the conforming step.
    # The per-pair limits are folded into the per-yarn fields batch by batch (bounded memory).
    first = np.full(len(ordered), len(levels), dtype=np.int64)
    worst = np.full(len(ordered), np.inf)

    def limits():
        for rows, s, k, f_low in _evaluate_pairs(rve, ordered, modes, grid, offset, levels, refine):
            first[rows] = np.asarray(k)
            worst[rows] = np.asarray(f_low)
            yield rows, s

    fine = _assemble(rve, grid, ordered, limits(), refine)
    if first.min() == 0:
        row = int(np.argmin(worst))
        i, j = (int(x) for x in ordered[row])
        raise ValueError(
            f"weave too dense: {_yarn_name(rve, i)} and {_yarn_name(rve, j)} still intersect with every "
            f"radius shrunk to {min_shrink:g} of its size; check their spacings, radii and coding"
        )
    threshold = float(levels[first.min() - 1])
    # Conforming step: wherever the bilinear field between nodes reaches past the limit of a
    # refined sample (at the edge of a contact, where the limit has a kink), the nodes that carry
    # that sample shrink by the factor that brings it back.
    fields = _node_fields(rve, grid, fine, refine)
    out = _deformed_rve(rve, grid, fields)
    contact_nodes = np.zeros(n_yarns, dtype=np.int64)
    min_scale = np.ones(n_yarns)
    for gi, g in enumerate(rve.groups):
        nominal = _nominal_field(g.yarns, grid.n_u[gi], grid.n_theta)
        s = np.asarray(fields[gi] if nominal is None else fields[gi] / nominal)  # the factors found
        s = np.where(s > 1.0 - 1e-12, 1.0, s)  # untouched (the division's rounding aside)
        contact_nodes[list(g.index)] = (s < 1.0).sum(axis=1)
        min_scale[list(g.index)] = s.min(axis=1)
    return InflateResult(out, threshold, grid, cand, contact_nodes, min_scale, offset)


def surface_penetration(rve: RVE, pairs, n_samples: int = 20000, seed: int = 0):
    """Deepest penetration of each pair's surfaces into each other, by dense random sampling.

    ``n_samples`` uniform random ``(u, v)`` per yarn (not the node grid, not the detection grid),
    each tested with the true signed distance to the other yarn of the pair (the polyline
    distance of the deformed contour). Returns ``(depth (n_pairs,), worst sample distance)``:
    ``depth = max(0, -min distance)`` over both directions of each pair."""
    from .contact import pair_distances

    pairs = np.asarray(pairs).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0), np.zeros(0)
    rng = np.random.default_rng(seed)
    samples = (rng.random(n_samples), rng.random(n_samples))
    d, _ = pair_distances(rve, _both_ways(pairs), samples=samples)
    d = np.asarray(d).min(axis=1)
    n = len(pairs)
    dmin = np.minimum(d[:n], d[n:])
    return np.maximum(0.0, -dmin), dmin


def _exact_limits(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels):
    """The stop rule solved from scratch (:func:`_ladder_limits`) on every ray of the refined
    grid of one ordered pair, without the two passes of :func:`_pair_scales` (the reference they
    reproduce, their fallback, and the start of the smooth variant). Returns the rays ``(m, d)``
    (N, 3) and :func:`_ladder_limits`'s results on them."""
    m, d, _ = _rays(src, n_u, n_theta, refine)
    m, d = m.reshape(-1, 3), d.reshape(-1, 3)
    full, warm = _meet_terms(dst, ref, axis, period, mode == 1)
    near = _near_rays(m, d, dst, ref, axis, period) & (mode != 2)
    gap = jnp.min(jnp.diff(dst.spine.knots))
    return m, d, _ladder_limits(full, warm, m, d, near, levels, gap, m.shape[0])


def _smooth_pair(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels, mu, width):
    """Smooth limits of one ordered pair's (refined) rays: per ray, the ``t`` minimising
    ``E(t) = (t - 1)^2 / 2 + mu (w softplus(-f(t) / w))^2 / 2`` (stay at nominal size, penalise
    meeting ``dst``), found as the root of ``E'(t)`` by optimistix Newton from the hard limit;
    differentiable through the solve (implicit adjoint)."""
    # The hard limits start the solve and carry no derivative: their loops run on inputs
    # without gradients (their chunk loops are forward-mode differentiable only).
    fixed = jax.lax.stop_gradient((src, dst, ref, period))
    hard = _exact_limits(fixed[0], fixed[1], fixed[2], axis, fixed[3], mode, n_u, n_theta, refine, levels)[2][0]
    m, d, _ = _rays(src, n_u, n_theta, refine)
    m, d = m.reshape(-1, 3), d.reshape(-1, 3)
    f = _meet_function(dst, ref, axis, period, mode == 1)
    weight = jnp.where(mode == 2, 0.0, mu)

    def stationarity(t, args):
        mi, di = args

        def energy(t):
            pen = width * jax.nn.softplus(-f(mi, di, t) / width)
            return 0.5 * (t - 1.0) ** 2 + 0.5 * weight * pen**2

        return jax.jvp(energy, (t,), (jnp.ones_like(t),))[1]

    solver = optx.Newton(rtol=1e-12, atol=1e-12)

    def one(mi, di, t0):
        sol = optx.root_find(stationarity, solver, t0, args=(mi, di), max_steps=32, throw=False)
        return jnp.clip(sol.value, 0.0, 1.0)

    return jax.vmap(one)(m, d, hard)


def smooth_contact_free(
    rve: RVE,
    pairs,
    grid: NodeGrid,
    offset: float,
    *,
    mu: float = 1e6,
    width: float = 1e-3,
    refine: int = 3,
    master: str | None = None,
    increment: float = 0.1,
    min_shrink: float = 0.1,
) -> RVE:
    """The smooth variant of :func:`inflate_until_contact`, for gradient-based studies.

    Each (refined) node's scale minimises ``(t - 1)^2 / 2 + mu (w softplus(-f(t) / w))^2 / 2``
    against each neighbour (the smallest over neighbours is kept), ``f`` being the stop rule's
    meeting function (``f < 0`` past the mid-surface of the enlarged neighbour): a smooth 1-D
    problem per node and neighbour, solved with optimistix Newton on its stationarity condition
    from the hard solution, so that the deformed RVE and everything computed
    from it (volume fractions, :func:`contact_area`, gaps) are differentiable functions of the
    nominal RVE's arrays, hence of the weave parameters, through the solve. ``pairs``, ``grid``
    and ``offset`` are static (take them from a concrete :class:`InflateResult`); the function
    is jit- and grad-able in ``rve``. The penalty leaves nodes within about ``1 / mu`` of the
    enlarged neighbour's mid-surface, i.e. still off the true surfaces by about the offset."""
    ordered = _both_ways(pairs)
    modes = _pair_modes(rve, ordered, master)
    levels = _levels(increment, min_shrink)
    gindex = {k: gi for gi, g in enumerate(rve.groups) for k in g.index}
    per_pair = []
    for rows, src, dst, ref, axis, period in pair_batches(rve, ordered):
        gi = gindex[int(ordered[rows[0], 0])]
        big = _enlarged(dst, offset)
        vals = jax.vmap(
            lambda s, d, r, m, gi=gi, axis=axis, period=period: _smooth_pair(
                s, d, r, axis, period, m, grid.n_u[gi], grid.n_theta, refine, levels, mu, width
            )
        )(src, big, ref, jnp.asarray(modes[rows]))
        n_st = grid.n_u[gi] * refine
        stations = jnp.broadcast_to(jnp.arange(n_st), (len(rows), n_st))
        per_pair.append((rows, (stations, vals.reshape(len(rows), n_st, -1))))
    fine = _assemble(rve, grid, ordered, per_pair, refine)
    return _deformed_rve(rve, grid, _node_fields(rve, grid, fine, refine))


def contact_area(rve: RVE, eps: float = 0.01):
    """Smooth estimate of the deformed (contact) surface area of every yarn of a deformed RVE:
    the integral over the surface of ``1 - exp(-((1 - r) / eps)^2)``, ``r`` the scale field, on
    the scale-field nodes (0 for an undeformed RVE). Differentiable; shape (n_yarns,). The
    nominal shape is the ellipse: a nominal scale field (an imported power ellipse) counts as
    deformation here."""

    def group(g):
        sec = g.yarns.section
        if not sec.deformed:
            return jnp.zeros(g.n)

        def one(yarn):
            n_u, n_t = yarn.section.scale.shape
            u = jnp.arange(n_u) / n_u
            v = jnp.arange(n_t) / n_t

            def node(ui, vi):
                su = jax.jvp(lambda x: yarn.surface(x, vi), (ui,), (jnp.ones_like(ui),))[1]
                sv = jax.jvp(lambda x: yarn.surface(ui, x), (vi,), (jnp.ones_like(vi),))[1]
                return jnp.linalg.norm(jnp.cross(su, sv)) / (n_u * n_t)

            da = jax.vmap(lambda ui: jax.vmap(lambda vi: node(ui, vi))(v))(u)
            w = 1.0 - jnp.exp(-(((1.0 - yarn.section.scale) / eps) ** 2))
            return jnp.sum(da * w)

        return jax.vmap(one)(g.yarns)

    return rve._reorder([group(g) for g in rve.groups])
