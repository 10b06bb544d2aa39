"""The stop rule of one ordered pair of yarns, and the compiled kernels over a batch of pairs.

A node of the source yarn stops where its ray meets the (enlarged) neighbour: the first root of
the meeting function ``f(s) = rho_dst(P(s)) - s`` (Eq. 5 along the ray; ``- 1`` where the
neighbour is the master). :func:`pair_scales` solves it in two passes (node rays in full, refined
rays from the interpolated node fields), with fixed-size buffers (:class:`Buffers`) whose true
counts it reports so that the driver can rerun a batch that overflowed.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import projection as _proj
from .._programs import cached_jit
from ..buffers import bucket, chunked, compact_indices, take_padded
from ..rve import take_rows as _take
from .broadphase import near_candidates, near_rays, near_stations, node_stations
from .grid import grid_rays, station_frames, station_rays
from .options import DEFAULT_OPTIONS, InflateOptions

__all__ = [
    "PairKey",
    "Buffers",
    "meet_terms",
    "meet_function",
    "root_in_bracket",
    "bracket_root",
    "ladder_limits",
    "pair_scales",
    "exact_limits",
    "batch_scales",
    "batch_near_stations",
    "batch_near_rays",
    "batch_exact",
]


class PairKey(NamedTuple):
    """The static shape of one batch's stop rule: the source group's node stations ``n_u`` and
    angles ``n_theta``, the targets' transverse periodic axis, and the refinement."""

    n_u: int
    n_theta: int
    axis: int
    refine: int


class Buffers(NamedTuple):
    """Buffer sizes of :func:`pair_scales`, or (as its output) the counts that would fill them:
    near node stations, node rays that meet the neighbour, near refined stations, their near
    rays, and violations (refined rays past the meeting point at the bilinear value)."""

    node_stations: int
    node_hits: int
    stations: int
    near_rays: int
    violations: int

    def fit(self, n_u: int, n_theta: int, refine: int) -> Buffers:
        """These sizes capped by what each buffer can hold at most."""
        nst = min(self.node_stations, n_u)
        st = min(self.stations, n_u * refine)
        near = min(self.near_rays, st * n_theta * refine)
        return Buffers(nst, min(self.node_hits, nst * n_theta), st, near, min(self.violations, near))

    def holds(self, counts: Buffers) -> bool:
        """Whether no count overflows its buffer."""
        return all(n <= c for n, c in zip(counts, self))

    def grown(self, counts: Buffers) -> Buffers:
        """Sizes that hold ``counts`` (bucketed), never smaller than these."""
        return Buffers(*(max(c, bucket(n)) for c, n in zip(self, counts)))


def meet_terms(dst, ref, axis, period, master_dst):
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


def meet_function(dst, ref, axis, period, master_dst):
    """``f(M, d, s)``: the value of :func:`meet_terms`'s full form."""
    full, _ = meet_terms(dst, ref, axis, period, master_dst)
    return lambda m, d, s: full(m, d, s)[0]


def root_in_bracket(f, lo, hi, f_lo, f_hi, u_lo, u_hi, max_iter: int = 16, tol: float = 1e-13):
    """Root of ``f`` in ``[lo, hi]`` with ``f(lo) > 0 >= f(hi)``, where ``f(s, u)`` returns the
    value at ``s`` and the foot parameter found from the guess ``u`` (the warm form of
    :func:`meet_terms`; ``u_lo``, ``u_hi`` are the feet at the bracket's ends, solved in full).

    Illinois iterations without gradients, each guess interpolated between the feet at the
    current ends, until the smallest ``|f|`` found or the bracket's width is below ``tol`` (at most
    ``max_iter``; under ``vmap`` the loop runs until the slowest lane is done, but an iteration
    costs about a quarter of a full evaluation); then one differentiable Newton step from the
    root's converged foot (the implicit-function derivative). From a bracket whose ends differ
    by orders of magnitude Illinois needs about sixteen iterations (binder rays of the
    layer-to-layer weave with spline paths), hence the loop to convergence."""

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


def bracket_root(warm, m, d, lo, hi, f_lo, f_hi, u_lo, u_hi, gap):
    """The meeting point of the ray ``(m, d)`` in ``[lo, hi]`` (``f(lo) > 0 >= f(hi)``, feet
    ``u_lo``, ``u_hi`` there) on warm-started projections, their feet kept within the ends'
    feet widened by their spread and a knot gap ``gap`` (a guard only). Returns the root and
    its foot."""
    spread = jnp.abs(u_hi - u_lo) + gap
    lower, upper = jnp.minimum(u_lo, u_hi) - spread, jnp.maximum(u_lo, u_hi) + spread
    return root_in_bracket(lambda s, u: warm(m, d, s, u, lower, upper), lo, hi, f_lo, f_hi, u_lo, u_hi)


def ladder_limits(full, warm, m, d, valid, levels, gap, cap_hit: int, options: InflateOptions = DEFAULT_OPTIONS):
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
    f_full, u_full = chunked(lambda mi, di: full(mi, di, probes[-1]), valid, chunk=options.chunk)(m, d)
    hit = valid & (f_full <= 0)
    j = compact_indices(hit, cap_hit)
    n_hit = jnp.minimum(jnp.sum(hit), cap_hit)  # the first n_hit of j are real
    real = j < n
    small = dict(count=n_hit, chunk=options.small_chunk)
    f_below, u_below = chunked(lambda mi, di: jax.vmap(lambda s: full(mi, di, s))(probes[:-1]), **small)(
        m_pad[j], d_pad[j]
    )
    fs = jnp.concatenate([f_below, take_padded(f_full, j, 1.0)[:, None]], axis=1)
    us = jnp.concatenate([u_below, take_padded(u_full, j)[:, None]], axis=1)
    k_p = jnp.argmax(fs <= 0, axis=1)  # padding rows never meet: k_p = 0, dropped below

    def resolve(mi, di, fi, ui, k):
        km = jnp.maximum(k - 1, 0)
        lo = jnp.where(k > 0, probes[km], 0.0)
        # k == 0 (meets even at the smallest level) is refused by the caller; any bracket will do.
        f_lo = jnp.where(k > 0, fi[km], 1.0)
        root, foot = bracket_root(warm, mi, di, lo, probes[k], jnp.maximum(f_lo, 1e-300), fi[k], ui[km], ui[k], gap)
        return jnp.minimum(root, 1.0), foot

    limit, foot = chunked(resolve, **small)(m_pad[j], d_pad[j], fs, us, k_p)
    # The first increment level at or above the meeting point (0 if it meets at the lowest).
    k = jnp.where(k_p == 0, 0, jnp.clip(jnp.searchsorted(levels, limit - 1e-12), 1, n_lev - 1))
    f_low = jnp.min(jnp.where(real, fs[:, 0], jnp.inf))
    limits = jnp.ones(n).at[j].set(limit, mode="drop")
    feet = u_full.at[j].set(foot, mode="drop")
    first = jnp.full(n, n_lev).at[j].set(k, mode="drop")
    return limits, feet, u_full, first, f_low, jnp.sum(hit)


def pair_scales(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels, caps, cap_box: int,
                options: InflateOptions = DEFAULT_OPTIONS):
    """Hard stop rule for one ordered pair (source nodes against ``dst``, already enlarged), on
    the node grid refined ``refine`` times, in two passes.

    1. **Nodes.** The rays of the node stations next to a near refined station get the stop rule
       from scratch (:func:`ladder_limits`): their limits are the node limits.
    2. **Refined samples.** What the conforming step needs of a refined sample is whether the
       bilinear field of the node limits reaches past its own limit there, and only then that
       limit. So each near refined ray is evaluated once, at the bilinear value, on a projection
       warm-started from its cell's node feet (interpolated). Where it is past the meeting point
       and the ray meets ``dst`` at full size too (a *violation*; pass 1 does not look for a ray
       that meets ``dst`` below full size and leaves it again before), the root is solved in a
       bracket reaching below the cell's node limits by their spread and
       ``options.bracket_margin``; where the ray still meets ``dst`` at the bracket's lower end (a
       *fallback*, rare), the caller solves the pair again from scratch
       (:func:`exact_limits`). Elsewhere the bilinear value is stored: it is not above the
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
    chunk = options.chunk
    full, warm = meet_terms(dst, ref, axis, period, mode == 1)
    n_angles = n_theta * refine
    n_lev = levels.shape[0]
    gap = jnp.min(jnp.diff(dst.spine.knots))
    u, frames = station_frames(src, n_u, refine)
    st = (near_stations(src, frames, dst, ref, axis, period, chunk) > 0) & (mode != 2)  # a master source never stops

    # Pass 1: the node rays, in full, and the pair's node fields (limits and feet).
    node_near = node_stations(st, refine)
    ink = compact_indices(node_near, cap_nst)
    pick = jnp.minimum(ink, n_u - 1) * refine
    m_n, d_n, nom_n = station_rays(src, u[pick], _take(frames, pick), n_theta)
    lim_n, foot_n, foot_full_n, k_n, f_low, n_hit_node = ladder_limits(
        full, warm, m_n.reshape(-1, 3), d_n.reshape(-1, 3), jnp.repeat(ink < n_u, n_theta), levels, gap,
        cap_hit_node, options,
    )
    lim_n = lim_n.reshape(cap_nst, n_theta)
    node_limit = jnp.ones((n_u, n_theta)).at[ink].set(lim_n, mode="drop")
    node_field = jnp.ones((n_u, n_theta)).at[ink].set(lim_n * nom_n, mode="drop")  # what the surface interpolates
    node_foot, node_foot_full = (
        jnp.zeros((n_u, n_theta)).at[ink].set(x.reshape(cap_nst, n_theta), mode="drop") for x in (foot_n, foot_full_n)
    )

    # Pass 2: the near refined rays, one warm evaluation each at the bilinear value.
    ist, m, d, nom, near = near_candidates(src, u, frames, st, n_angles, dst, ref, axis, period, cap_st, cap_box, chunk)
    n = m.shape[0]
    i1 = compact_indices(near, cap_near)
    real = i1 < n
    row = take_padded(jnp.repeat(ist, n_angles), i1)  # refined station (0: padding)
    col = i1 % n_angles
    cu, wu = row // refine, (row % refine) / refine
    ct, wt = col // refine, (col % refine) / refine
    cu1 = jnp.where(wu > 0, (cu + 1) % n_u, cu)  # (a sample on a node line needs one side only)
    ct1 = jnp.where(wt > 0, (ct + 1) % n_theta, ct)
    iu = jnp.stack([cu, cu1, cu, cu1], axis=1)
    it = jnp.stack([ct, ct, ct1, ct1], axis=1)
    w = jnp.stack([(1 - wu) * (1 - wt), wu * (1 - wt), (1 - wu) * wt, wu * wt], axis=1)
    nom1 = take_padded(nom, i1, 1.0)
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
    m1, d1 = take_padded(m, i1), take_padded(d, i1)
    f_b, u_b = chunked(warm, count=jnp.minimum(jnp.sum(near), cap_near), chunk=chunk)(m1, d1, s_b, guess, lower, upper)
    on_node = (wu == 0) & (wt == 0)
    value = jnp.where(on_node, node_limit[cu, ct], s_b)
    viol = real & ~on_node & (f_b < 0)

    # Violations: rays that meet dst at full size (else their limit is 1, as in pass 1: a ray
    # that meets dst below full size and leaves it again before is not looked for) get the
    # root in [s_lo, s_b].
    j2 = compact_indices(viol, cap_viol)
    pad = lambda x, fill=0.0: take_padded(x, j2, fill)  # noqa: E731
    c2 = pad(corner, 1.0)
    s_lo = jnp.clip(2 * c2.min(axis=1) - c2.max(axis=1) - options.bracket_margin, levels[0], pad(s_b))

    def violation(m_i, d_i, guess_i, lower_i, upper_i, full_guess, s_lo_i, s_b_i, f_b_i, u_b_i):
        """Whether the ray meets dst at full size, f at ``s_lo`` and the root in ``[s_lo, s_b]``."""
        f_one, _ = warm(m_i, d_i, 1.0, *full_guess)
        f_lo, u_lo = warm(m_i, d_i, s_lo_i, guess_i, lower_i, upper_i)
        root, _ = bracket_root(warm, m_i, d_i, s_lo_i, s_b_i, jnp.maximum(f_lo, 1e-300), f_b_i, u_lo, u_b_i, gap)
        return f_one <= 0, f_lo > 0, root

    n_viol = jnp.minimum(jnp.sum(viol), cap_viol)  # the first n_viol of j2 are real
    meets, bracketed, root = chunked(violation, count=n_viol, chunk=options.small_chunk)(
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
    counts = Buffers(jnp.sum(node_near), n_hit_node, jnp.sum(st), jnp.sum(near), jnp.sum(viol))
    return (ist, scale.reshape(cap_st, n_angles)), first, f_low, counts, fallbacks



def exact_limits(src, dst, ref, axis, period, mode, n_u, n_theta, refine, levels,
                 options: InflateOptions = DEFAULT_OPTIONS):
    """The stop rule solved from scratch (:func:`ladder_limits`) on every ray of the refined
    grid of one ordered pair, without the two passes of :func:`pair_scales` (the reference they
    reproduce, their fallback, and the start of the smooth variant). Returns the rays ``(m, d)``
    (N, 3) and :func:`ladder_limits`'s results on them."""
    m, d, _ = grid_rays(src, n_u, n_theta, refine)
    m, d = m.reshape(-1, 3), d.reshape(-1, 3)
    full, warm = meet_terms(dst, ref, axis, period, mode == 1)
    near = near_rays(m, d, dst, ref, axis, period, options.chunk) & (mode != 2)
    gap = jnp.min(jnp.diff(dst.spine.knots))
    return m, d, ladder_limits(full, warm, m, d, near, levels, gap, m.shape[0], options)


# The compiled kernels: one call per chunk of a batch's pairs, the pairs selected inside the call.


@cached_jit(static_argnames=("key", "caps", "cap_box", "options"))
def batch_scales(src, dst, sel, ref, period, modes, levels, *, key: PairKey, caps: Buffers, cap_box: int,
                 options: InflateOptions):
    """:func:`pair_scales` for the pairs ``sel`` of a batch, one pair after the other (each
    pair's evaluations run in ``options.chunk``-ray steps; a vmap over the pairs would make them
    one large step again)."""

    def one(args):
        s, d, r, m = args
        return pair_scales(s, d, r, key.axis, period, m, key.n_u, key.n_theta, key.refine, levels, caps, cap_box,
                           options)

    return jax.lax.map(one, (_take(src, sel), _take(dst, sel), ref[sel], modes[sel]))


@cached_jit(static_argnames=("key", "options"))
def batch_near_stations(src, dst, sel, ref, period, *, key: PairKey, options: InflateOptions):
    """Per pair of ``sel`` (n, 3): the near refined stations, the near node stations and the most
    box images a station's box meets (the sizes of :func:`batch_near_rays`'s buffers)."""

    def one(s, d, r):
        _, frames = station_frames(s, key.n_u, key.refine)
        boxes = near_stations(s, frames, d, r, key.axis, period, options.chunk)
        st = boxes > 0
        return jnp.stack([jnp.sum(st), jnp.sum(node_stations(st, key.refine)), jnp.max(boxes)])

    # One pair at a time inside the call: the box test holds rays x boxes booleans.
    return jax.lax.map(lambda x: one(*x), (_take(src, sel), _take(dst, sel), ref[sel]))


@cached_jit(static_argnames=("key", "cap_st", "cap_box", "options"))
def batch_near_rays(src, dst, sel, ref, period, *, key: PairKey, cap_st: int, cap_box: int, options: InflateOptions):
    """Per pair of ``sel``: the near refined rays (the size of :func:`pair_scales`'s
    ``near_rays`` buffer), with ``cap_st`` near stations and ``cap_box`` boxes per station."""

    def one(s, d, r):
        u, frames = station_frames(s, key.n_u, key.refine)
        st = near_stations(s, frames, d, r, key.axis, period, options.chunk) > 0
        n_angles = key.n_theta * key.refine
        near = near_candidates(s, u, frames, st, n_angles, d, r, key.axis, period, cap_st, cap_box, options.chunk)
        return jnp.sum(near[4])

    return jax.lax.map(lambda x: one(*x), (_take(src, sel), _take(dst, sel), ref[sel]))


@cached_jit(static_argnames=("key", "options"))
def batch_exact(src, dst, sel, ref, period, modes, levels, *, key: PairKey, options: InflateOptions):
    """The stop rule from scratch on every refined ray (:func:`exact_limits`) for the pairs
    ``sel``, in the form of :func:`batch_scales`'s results (every station near)."""
    n_st = key.n_u * key.refine

    def one(s, d, r, m):
        _, _, (limits, _, _, first, f_low, _) = exact_limits(s, d, r, key.axis, period, m, key.n_u, key.n_theta,
                                                             key.refine, levels, options)
        return (jnp.arange(n_st), limits.reshape(n_st, -1)), jnp.min(first), f_low

    return jax.vmap(one)(_take(src, sel), _take(dst, sel), ref[sel], modes[sel])
