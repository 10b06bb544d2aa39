"""Inflate until contact (2.6): the candidate pairs, their batches, and the contact-free RVE.

:func:`inflate_until_contact` orders the candidate pairs both ways, groups them into batches of
one (source group, target group) combination, runs the stop rule's kernels on each batch in
threads with buffers sized from counts, folds the limits into per-yarn fields, and applies the
conforming step. :func:`surface_penetration` is the independent check: dense random sampling of
the resulting surfaces against each other.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import _jit_memory
from ..buffers import bucket, even_chunks
from ..contact import candidate_pairs, sampled_pair_minima
from ..rve import RVE, pair_batches
from ..weave import FAMILIES
from .grid import (
    NodeGrid,
    assemble_limits,
    deformed_rve,
    enlarged,
    node_fields,
    node_grid,
    nominal_field,
)
from .options import DEFAULT_OPTIONS, InflateOptions
from .stop_rule import Buffers, PairKey, batch_exact, batch_near_rays, batch_near_stations, batch_scales

__all__ = [
    "InflateResult",
    "pair_modes",
    "default_offset",
    "shrink_levels",
    "both_ways",
    "ordered_pairs",
    "evaluate_pairs",
    "cpu_count",
    "batch_results",
    "inflate_until_contact",
    "surface_penetration",
]

_FAMILY_NAMES = {v: k for k, v in FAMILIES.items()}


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


def pair_modes(rve: RVE, ordered, master):
    """0 balanced, 1 the target is the master (source yields), 2 the source is the master."""
    if master is None:
        return np.zeros(len(ordered), dtype=np.int64)
    code = FAMILIES[master]
    fam = {k: f for g in rve.groups for k, f in zip(g.index, g.family)}
    src_m = np.array([fam[int(i)] == code for i, _ in ordered])
    dst_m = np.array([fam[int(j)] == code for _, j in ordered])
    return np.where(src_m & ~dst_m, 2, np.where(dst_m & ~src_m, 1, 0)).astype(np.int64)


def default_offset(rve: RVE) -> float:
    """The default detection offset (2.2): 2% of the smallest section radius."""
    return 0.02 * rve.min_radius()


def shrink_levels(increment: float, min_shrink: float):
    """The common scale factors of the stop rule, ascending from about ``min_shrink`` to 1 in
    steps of ``increment``."""
    if not 0 < increment <= 0.5:
        raise ValueError(f"increment: must be in (0, 0.5], got {increment}")
    if not 0 < min_shrink < 1:
        raise ValueError(f"min_shrink: must be in (0, 1), got {min_shrink}")
    n = int(np.floor((1 - min_shrink) / increment + 1e-9))
    return jax.device_put(1.0 - increment * np.arange(n, -1, -1))  # ascending, ends at 1


def both_ways(pairs):
    """Unordered pairs (n, 2) -> ordered pairs (2n, 2): each (i, j) then each (j, i)."""
    pairs = np.asarray(pairs).reshape(-1, 2)
    return np.concatenate([pairs, pairs[:, ::-1]])


def ordered_pairs(rve: RVE, offset: float, pairs=None):
    """The candidate pairs (given, or those whose boxes meet within twice ``offset``) and the same
    pairs both ways."""
    cand = candidate_pairs(rve, margin=2 * offset) if pairs is None else np.asarray(pairs).reshape(-1, 2)
    return cand, both_ways(cand)


def evaluate_pairs(rve: RVE, ordered, modes, grid: NodeGrid, offset, levels, refine: int = 1,
                   options: InflateOptions = DEFAULT_OPTIONS):
    """Yields, per batch of ordered pairs, ``(rows, (near_stations, scale), first_level,
    f_at_lowest_level)`` (see :func:`pair_scales`).

    The batches (one per pair of groups and direction) run in threads, one per CPU core: a
    compiled call's loop of cache-sized steps keeps one core busy, and the calls of two threads
    run side by side. Their results are yielded in the batches' order, so the fields do not
    depend on timing; a batch's results are held until then (all of them at most)."""
    gindex = {k: gi for gi, g in enumerate(rve.groups) for k in g.index}
    batches = list(pair_batches(rve, ordered))

    def one(batch):
        rows, src, dst, ref, axis, period = batch
        gi = gindex[int(ordered[rows[0], 0])]
        big = enlarged(dst, offset)
        return list(batch_results(rows, src, big, ref, axis, period, modes, grid, gi, levels, refine, options))

    workers = min(len(batches), cpu_count())
    if workers <= 1:
        for batch in batches:
            yield from one(batch)
        return
    with ThreadPoolExecutor(workers) as pool:
        for results in pool.map(one, batches):
            yield from results


def cpu_count() -> int:
    """Threads for the batches: ``JAXWEAVE_THREADS`` if set (e.g. 1 where other processes share
    the cores already), else the cores this process may use."""
    if os.environ.get("JAXWEAVE_THREADS"):
        return max(1, int(os.environ["JAXWEAVE_THREADS"]))
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def batch_results(rows, src, big, ref, axis, period, modes, grid: NodeGrid, gi: int, levels, refine: int,
                  options: InflateOptions = DEFAULT_OPTIONS):
    """The stop rule on one batch of ordered pairs (sources of group ``gi``, targets ``big``
    already enlarged), in the form :func:`evaluate_pairs` yields.

    The neighbour-list pattern: buffer sizes are allocated in Python from counts (near rays per
    pair, then a guess for the rays inside the neighbour), the jitted update reports its counts,
    and a chunk of pairs whose counts overflow its buffers is rerun with buffers that fit."""
    key = PairKey(grid.n_u[gi], grid.n_theta, axis, refine)
    everything = np.arange(len(rows))
    n_u, n_t = key.n_u, key.n_theta
    counts = batch_near_stations(src, big, everything, ref, period, key=key, options=options)
    # The counts and buffers are read on the host: NumPy, not eager jnp (a program each per process).
    n_st, n_nst, n_box = (int(x) for x in np.max(np.asarray(counts), axis=0))
    cap_st = min(n_u * refine, bucket(n_st))
    cap_box = bucket(n_box)
    n_near = int(np.max(np.asarray(batch_near_rays(src, big, everything, ref, period, key=key, cap_st=cap_st,
                                                   cap_box=cap_box, options=options))))
    guess = lambda x: bucket(max(1, int(x)))  # noqa: E731
    caps = Buffers(guess(n_nst), guess(n_near * options.meeting_guess / refine**2), cap_st, guess(n_near),
                   guess(n_near * options.violation_guess)).fit(n_u, n_t, refine)
    # Bounded memory: at most ``options.rays_per_call`` near rays per call, pairs in equal chunks
    # (the last one padded by repeating its last pair, so one compiled shape serves all).
    per_call = max(1, options.rays_per_call // max(caps.near_rays, caps.stations * n_t * refine // 4))
    batch_modes = jax.device_put(np.asarray(modes[rows]))
    for sel, n_real in even_chunks(len(rows), per_call):
        start = int(sel[0])
        while True:
            out = batch_scales(src, big, sel, ref, period, batch_modes, levels, key=key, caps=caps,
                               cap_box=cap_box, options=options)
            need = Buffers(*(int(np.max(np.asarray(c))) for c in out[3]))
            if caps.holds(need):
                break
            # Rerun with buffers that fit, and keep them for the batch's other chunks (the
            # pairs of one batch are alike: a guess too small for one is for the rest). A
            # count past an overflowed buffer may itself be off: run until none overflows.
            caps = caps.grown(need).fit(n_u, n_t, refine)
        (ist, vals), k, f_low, _, fallbacks = out
        ist, vals, k, f_low = (np.asarray(x) for x in (ist, vals, k, f_low))
        for i in np.flatnonzero(np.asarray(fallbacks)[:n_real] > 0):  # rare: such a pair from scratch
            one = np.array([sel[i]])
            (ist_i, vals_i), k_i, f_low_i = batch_exact(src, big, one, ref, period, batch_modes, levels, key=key,
                                                        options=options)
            yield rows[start + i : start + i + 1], (ist_i, vals_i), k_i, f_low_i
        keep = np.flatnonzero(np.asarray(fallbacks)[:n_real] == 0)
        if len(keep):
            yield rows[start + keep], (ist[keep], vals[keep]), k[keep], f_low[keep]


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
    options: InflateOptions | None = None,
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
        options: the tuning constants (:class:`InflateOptions`; speed and memory only).
    """
    if master is not None and master not in FAMILIES:
        raise ValueError(f"master: expected one of {sorted(FAMILIES)} or None, got {master!r}")
    _jit_memory.release_if_crowded()  # its compiles add thousands of code mappings (see there)
    offset = default_offset(rve) if offset is None else float(offset)
    if not offset >= 0:
        raise ValueError(f"offset: must be >= 0, got {offset}")
    options = DEFAULT_OPTIONS if options is None else options
    levels = shrink_levels(increment, min_shrink)
    # A nominal scale field keeps its angular resolution (TexGen's power ellipses: 72 angles).
    n_theta = max([n_theta] + [g.yarns.section.scale.shape[-1] for g in rve.groups if g.yarns.section.deformed])
    grid = node_grid(rve, n_theta, cell)
    cand, ordered = ordered_pairs(rve, offset, pairs)
    n_yarns = rve.n_yarns
    if len(cand) == 0:
        ones = [jnp.ones((g.n, grid.n_u[gi] * grid.n_theta)) for gi, g in enumerate(rve.groups)]
        return InflateResult(
            deformed_rve(rve, grid, node_fields(rve, grid, ones, 1)), 1.0, grid, cand, np.zeros(n_yarns, int),
            np.ones(n_yarns), offset
        )
    modes = pair_modes(rve, ordered, master)

    # One pass of the stop rule on the node grid refined ``refine`` times: its values at the
    # nodes are the node scales; the others drive the conforming step.
    # The per-pair limits are folded into the per-yarn fields batch by batch (bounded memory).
    first = np.full(len(ordered), len(levels), dtype=np.int64)
    worst = np.full(len(ordered), np.inf)

    def limits():
        for rows, s, k, f_low in evaluate_pairs(rve, ordered, modes, grid, offset, levels, refine, options):
            first[rows] = np.asarray(k)
            worst[rows] = np.asarray(f_low)
            yield rows, s

    fine = assemble_limits(rve, grid, ordered, limits(), refine)
    if first.min() == 0:
        row = int(np.argmin(worst))
        i, j = (int(x) for x in ordered[row])
        raise ValueError(
            f"weave too dense: {_yarn_name(rve, i)} and {_yarn_name(rve, j)} still intersect with every "
            f"radius shrunk to {min_shrink:g} of its size; check their spacings, radii and coding"
        )
    threshold = float(np.asarray(levels)[first.min() - 1])
    # Conforming step: wherever the bilinear field between nodes reaches past the limit of a
    # refined sample (at the edge of a contact, where the limit has a kink), the nodes that carry
    # that sample shrink by the factor that brings it back.
    fields = node_fields(rve, grid, fine, refine)
    out = deformed_rve(rve, grid, fields)
    contact_nodes = np.zeros(n_yarns, dtype=np.int64)
    min_scale = np.ones(n_yarns)
    for gi, g in enumerate(rve.groups):
        nominal = nominal_field(g.yarns, grid.n_u[gi], grid.n_theta)
        s = np.asarray(fields[gi] if nominal is None else fields[gi] / nominal)  # the factors found
        s = np.where(s > 1.0 - 1e-12, 1.0, s)  # untouched (the division's rounding aside)
        contact_nodes[list(g.index)] = (s < 1.0).sum(axis=1)
        min_scale[list(g.index)] = s.min(axis=1)
    return InflateResult(out, threshold, grid, cand, contact_nodes, min_scale, offset)


def surface_penetration(rve: RVE, pairs, n_samples: int = 20000, seed: int = 0, reach: float | None = None):
    """Deepest penetration of each pair's surfaces into each other, by dense random sampling.

    ``n_samples`` uniform random ``(u, v)`` per yarn (not the node grid, not the detection grid),
    each tested with the true signed distance to the other yarn of the pair (the polyline
    distance of the deformed contour) wherever it lies within ``reach`` of that yarn's boxes
    (default the smallest radius; :func:`jaxweave.contact.sampled_pair_minima`): every sample
    that penetrates, or comes within ``reach``, is measured exactly. Returns ``(depth (n_pairs,),
    least sample distance (n_pairs,))``: ``depth = max(0, -least distance)`` over both directions
    of each pair; the least distance is ``inf`` for a pair whose samples all stay beyond reach."""
    pairs = np.asarray(pairs).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0), np.zeros(0)
    if reach is None:
        reach = rve.min_radius()
    rng = np.random.default_rng(seed)
    samples = (rng.random(n_samples), rng.random(n_samples))
    dmin = sampled_pair_minima(rve, pairs, samples, reach)
    return np.maximum(0.0, -dmin), dmin
