"""The RVE: a periodic box and its yarns, grouped by shape for vectorised queries (paper 2.3).

Yarns of one family share array shapes (warp spines have one segment, weft spines
``n_columns * samples_per_transition``), so each family is one :class:`YarnGroup` whose arrays
carry a leading yarn axis; queries ``vmap`` over that axis and over points. The box is periodic in
x1 and x2; it spans the yarns in x3.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import projection as _proj
from ._numerics import require_x64
from ._programs import cached_jit
from ._query import run_query
from .buffers import in_blocks, in_passes
from .clearance import check_clearance
from .section import EllipseSection
from .spine import Spine, spline_spine, straight_spine, weft_spine
from .weave import FAMILIES, Weave, profile_factors, transition_kinds
from .yarn import Yarn

__all__ = ["WeaveParams", "YarnGroup", "RVE", "build_rve", "default_params", "default_path", "WIDTH_AXIS"]

#: The section's width-axis reference per running axis: yarns along x1 (warp) take -x2 and yarns
#: along x2 (weft, binder) take +x1, so that the height axis e3 = e1 x e2 is +x3 for both.
WIDTH_AXIS = {0: (0.0, -1.0, 0.0), 1: (1.0, 0.0, 0.0)}

#: The most points a query (:meth:`RVE.query`, :meth:`RVE.near_query` and the tests built on
#: them) takes in one step: a larger set runs in steps of this many
#: (:func:`jaxweave.buffers.in_blocks`), so that its memory stays that of one step (200,000
#: points against the orthogonal preset in one step asked XLA for 26 GB).
POINT_CHUNK = 1 << 14


class WeaveParams(eqx.Module):
    """The continuous, differentiable parameters of a weave (the coding stays fixed).

    Radii are half the widths/heights of :class:`jaxweave.weave.Weave`."""

    warp_spacing: Float[Array, ""]
    weft_spacing: Float[Array, ""]
    layer_spacing: Float[Array, ""]
    warp_a: Float[Array, ""]
    warp_b: Float[Array, ""]
    weft_a: Float[Array, " n_weft"]
    weft_b: Float[Array, " n_weft"]
    packing: Float[Array, " n_yarns"]
    modulus: Float[Array, ""]


def default_params(weave: Weave) -> WeaveParams:
    """The nominal parameters of ``weave`` as float64 JAX arrays."""
    require_x64("default_params")
    fam = ["warp"] * weave.n_warp + list(weave.weft_family)
    f = lambda x: jax.device_put(np.asarray(x, dtype=np.float64))  # noqa: E731  (no compiled conversion)
    return WeaveParams(
        warp_spacing=f(weave.warp_spacing),
        weft_spacing=f(weave.weft_spacing),
        layer_spacing=f(weave.layer_spacing),
        warp_a=f(weave.warp_width / 2),
        warp_b=f(weave.warp_height / 2),
        weft_a=f(weave.weft_width / 2),
        weft_b=f(weave.weft_height / 2),
        packing=f([weave.packing.get(x, 0.7) for x in fam]),
        modulus=f(weave.modulus),
    )


class YarnGroup(eqx.Module):
    """Yarns of one shape: ``yarns`` has a leading axis of length ``n``.

    Attributes:
        yarns: a batched :class:`Yarn`.
        packing: fibre packing fraction per yarn, shape (n,).
        index: global 0-based yarn indices, static.
        family: family codes (1 warp, 2 weft, 3 binder), static.
        transverse_axis: the box axis along which the yarns repeat (x2 for warp, x1 for weft).
    """

    yarns: Yarn
    packing: Float[Array, " n"]
    index: tuple = eqx.field(static=True)
    family: tuple = eqx.field(static=True)
    transverse_axis: int = eqx.field(static=True)

    @property
    def n(self) -> int:
        return len(self.index)

    def yarn(self, i: int) -> Yarn:
        return _yarn_row(self.yarns, np.int32(i))

    def transverse_reference(self):
        """Transverse coordinate of each yarn's spine (its position in the repeat), shape (n,):
        NumPy where the spine is concrete (no compiled indexing), else traced."""
        p = self.yarns.spine.points
        return (p if isinstance(p, jax.core.Tracer) else np.asarray(p))[:, 0, self.transverse_axis]


@eqx.filter_jit
def _yarn_row(yarns, i):
    """Row ``i`` of batched yarns: one compiled program per group shape, ``i`` traced (indexed op
    by op, every leaf compiled its own slice and squeeze; a static ``i``, one program per row)."""
    return jax.tree.map(lambda x: x[i], yarns)


class RVE(eqx.Module):
    """Periodic box ``[lo, hi]`` (periodic in x1 and x2) and its yarn groups.

    ``trimmed`` (static) says the x3 faces are trim planes that cut yarns (2.3, Fig. 23), so
    volumes count only the yarn parts between them; otherwise the box spans the yarns.
    ``periodic_x3`` (static, with ``trimmed``) says the box is also one period in x3 of a stack
    of copies of the fabric moved by ``hi[2] - lo[2]``: the yarn parts beyond a trim plane come
    back through the opposite one (Fig. 23b), so every yarn counts whole and the inside tests see
    the copies above and below."""

    lo: Float[Array, " 3"]
    hi: Float[Array, " 3"]
    groups: tuple
    trimmed: bool = eqx.field(static=True, default=False)
    periodic_x3: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.periodic_x3 and not self.trimmed:
            raise ValueError("periodic_x3: needs a box trimmed in x3 (trim_x3 sets the x3 period)")

    def with_groups(self, groups) -> RVE:
        """The same box (trim and periodicity included) around other yarn groups."""
        return RVE(self.lo, self.hi, tuple(groups), trimmed=self.trimmed, periodic_x3=self.periodic_x3)

    @property
    def lengths(self):
        return self.hi - self.lo

    def box_lengths(self) -> np.ndarray:
        """The box's edge lengths as NumPy (concrete RVEs): no compiled subtraction, no gradient."""
        return np.asarray(jax.lax.stop_gradient(self.hi)) - np.asarray(jax.lax.stop_gradient(self.lo))

    @property
    def n_yarns(self) -> int:
        return sum(g.n for g in self.groups)

    def families(self) -> dict[str, int]:
        names = {v: k for k, v in FAMILIES.items()}
        out = {"warp": 0, "weft": 0, "binder": 0}
        for g in self.groups:
            for f in g.family:
                out[names[f]] += 1
        return out

    def yarn(self, k: int) -> Yarn:
        """The yarn with global index ``k`` (for inspection; queries use the groups)."""
        if not 0 <= k < self.n_yarns:
            raise IndexError(f"yarn index {k} out of range for {self.n_yarns} yarns")
        group, local = self.yarn_slots()
        return self.groups[int(group[k])].yarn(int(local[k]))

    def yarn_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """Per global yarn index, its group's index in ``groups`` and its index inside that group
        (two (n_yarns,) int64 NumPy arrays)."""
        group = np.zeros(self.n_yarns, dtype=np.int64)
        local = np.zeros(self.n_yarns, dtype=np.int64)
        for gi, g in enumerate(self.groups):
            index = np.asarray(g.index, dtype=np.int64)
            group[index], local[index] = gi, np.arange(len(index))
        return group, local

    def min_radius(self) -> float:
        """The smallest section radius (a or b) of any yarn, as a Python float (concrete RVEs)."""
        return min(min(float(jnp.min(g.yarns.section.a)), float(jnp.min(g.yarns.section.b))) for g in self.groups)

    def box_volume(self):
        return jnp.prod(self.lengths)

    # -- queries over all yarns -------------------------------------------------------------
    def _group_query(self, g: YarnGroup, points, fn):
        period = self.lengths[g.transverse_axis]

        def one_yarn(yarn, ref):
            def one_point(p):
                q = _proj.wrap_transverse(p, ref, g.transverse_axis, period)
                return fn(yarn, q)

            return jax.vmap(one_point)(points)

        return jax.vmap(one_yarn)(g.yarns, g.transverse_reference())

    def query(self, points, fn):
        """``fn(yarn, point)`` for every yarn (nearest periodic image) and point.

        Returns an array of shape (n_yarns, n_points, ...) in global yarn order (more than
        :data:`POINT_CHUNK` points in steps of that many)."""
        def all_groups(q):
            return self._reorder([self._group_query(g, q, fn) for g in self.groups])

        return in_blocks(all_groups, points, POINT_CHUNK)

    def _reorder(self, outs):
        order = np.argsort(np.concatenate([np.asarray(g.index) for g in self.groups]))
        return jnp.concatenate(outs, axis=0)[order]

    def near_query(self, points, fn, fill, capacity: float = 0.25, margin=0.0):
        """Like :meth:`query`, but ``fn`` runs only on the points inside each yarn's bounding box
        grown by ``margin`` (in its periodic cell); the others get ``fill``. Exact for any ``fn``
        whose value outside a yarn is ``fill`` (the inside test, the radial measure clipped from
        below); a distance is exact where it is at most ``margin``.

        The near points of each yarn are taken ``capacity * n_points`` at a time (the
        allocate/update split of a neighbour list), in as many passes as the most crowded yarn
        needs (at most ``1 / capacity``; a pass that no yarn needs is skipped), so that the
        compiled query holds one copy of ``fn`` per yarn group. More than :data:`POINT_CHUNK`
        points go in steps of that many."""
        return in_blocks(lambda q: self._near_query(q, fn, fill, capacity, margin), points, POINT_CHUNK)

    def _near_query(self, points, fn, fill, capacity, margin):
        n = points.shape[0]
        cap = max(1, min(n, int(np.ceil(capacity * n))))
        n_pass = -(-n // cap)
        padded = jnp.concatenate([points, points[:1]], axis=0)  # index n: the padding's slot
        outs = []
        for g in self.groups:
            mask = self._near_mask(g, points, margin)
            order = jax.vmap(lambda mm: jnp.nonzero(mm, size=n_pass * cap, fill_value=n)[0])(mask)
            most = jnp.max(jnp.sum(mask, axis=1))
            period = self.lengths[g.transverse_axis]

            def one_yarn(yarn, ref, ii, g=g, period=period):
                wrap = lambda p: _proj.wrap_transverse(p, ref, g.transverse_axis, period)  # noqa: E731
                return jax.vmap(lambda p: fn(yarn, wrap(p)))(padded[ii])

            refs = g.transverse_reference()
            shape = jax.eval_shape(one_yarn, g.yarn(0), refs[0], order[0, :cap])
            base = jnp.full((g.n, n + 1) + shape.shape[1:], fill, dtype=shape.dtype)

            def one_pass(start, base, g=g, order=order, refs=refs, one_yarn=one_yarn):
                ii = jax.lax.dynamic_slice_in_dim(order, start, cap, axis=1)
                vals = jax.vmap(one_yarn)(g.yarns, refs, ii)
                return jax.vmap(lambda b, i, v: b.at[i].set(v))(base, ii, vals)

            outs.append(in_passes(one_pass, base, most, cap, n_pass)[:, :n])
        return self._reorder(outs)

    @staticmethod
    def yarn_boxes(g: YarnGroup):
        """Per yarn of group ``g``, the box of its spine's knots grown by its largest radius
        (times 1 + 1e-6): ``(lo, hi)``, each (n_g, 3). Along the running axis a yarn spans the
        whole period; there the box is its knots' only."""
        pts = g.yarns.spine.points  # (n_g, K+1, 3)
        sec = g.yarns.section
        r = jnp.maximum(jnp.max(sec.a, axis=1), jnp.max(sec.b, axis=1)) * jnp.max(sec.scale, axis=(1, 2)) * (1 + 1e-6)
        return jnp.min(pts, axis=1) - r[:, None], jnp.max(pts, axis=1) + r[:, None]

    def _near_mask(self, g: YarnGroup, points, margin=0.0):
        """(n_g, n_points) bool: the point lies in the yarn's bounding box (knots +- the largest
        radius, plus a small margin) grown by ``margin``, after the transverse minimum image."""
        ax = g.transverse_axis
        period = self.lengths[ax]
        lo, hi = self.yarn_boxes(g)
        lo, hi = lo - margin, hi + margin
        run = 1 - ax  # the running axis: unbounded (periodic spine)
        refs = g.transverse_reference()

        def one(lo_i, hi_i, ref):
            q = points.at[:, ax].add(-period * jnp.round((points[:, ax] - ref) / period))
            inside = (q >= lo_i) & (q <= hi_i)
            return jnp.all(inside.at[:, run].set(True), axis=1)

        return jax.vmap(one)(lo, hi, refs)

    def signed_distances(self, points, solver=_proj.DEFAULT_SOLVER):
        """Signed distance of every point to every yarn, shape (n_yarns, n_points)."""
        return run_query(self, points, "signed_distances", solver, POINT_CHUNK)

    def _signed_distances(self, points, solver):
        return self.query(points, lambda y, p: _proj.signed_distance(y, p, solver))

    def x3_moves(self, points, yarn) -> np.ndarray:
        """In a box periodic in x3, the whole periods by which to move each point (NumPy, (n, 3))
        so that it lies in the copy of its yarn (``yarn``: 0-based global index per point) whose
        middle height is nearest: since the period exceeds the fabric's thickness, a point in or
        on any copy of the yarn lands in that copy. Zeros otherwise."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.zeros_like(points)
        if not self.periodic_x3:
            return out
        mid = np.zeros(self.n_yarns)
        for g in self.groups:
            z = np.asarray(g.yarns.spine.points)[:, :, 2]
            mid[list(g.index)] = (z.min(axis=1) + z.max(axis=1)) / 2
        period = float(self.lengths[2])
        out[:, 2] = -period * np.round((points[:, 2] - mid[np.asarray(yarn, dtype=np.int64)]) / period)
        return out

    def _x3_images(self, points):
        """The points and, in a box periodic in x3, their copies one period above and below,
        shape (n_images, n, 3)."""
        if not self.periodic_x3:
            return points[None]
        step = jnp.zeros(3).at[2].set(self.lengths[2])
        return jnp.stack([points, points - step, points + step])

    def inside(self, points, solver=_proj.DEFAULT_SOLVER):
        """Eq. 5 for every yarn and point, shape (n_yarns, n_points) of bool."""
        return run_query(self, points, "inside", solver, POINT_CHUNK)

    def _inside(self, points, solver):
        fn = lambda y, p: _proj.inside(y, p, solver)[0]  # noqa: E731
        return jnp.any(jnp.stack([self.near_query(q, fn, False) for q in self._x3_images(points)]), axis=0)

    def radial_measures(self, points, solver=_proj.DEFAULT_SOLVER):
        """Eq. 5's radial measure (<= 1 inside) of every point against every yarn, shape
        (n_yarns, n_points), ``inf`` outside a yarn's bounding box; the nearest periodic image,
        and the least over the copies above and below in a box periodic in x3."""
        return run_query(self, points, "radial_measures", solver, POINT_CHUNK)

    def _radial_measures(self, points, solver):
        fn = lambda y, p: _proj.radial_measure(y, p, solver)  # noqa: E731
        return jnp.min(jnp.stack([self.near_query(q, fn, jnp.inf) for q in self._x3_images(points)]), axis=0)

    def region(self, points, solver=_proj.DEFAULT_SOLVER):
        """Region of each point: 0 resin, k for yarn k (1-based; the deepest if several)."""
        return run_query(self, points, "region", solver, POINT_CHUNK)

    def _region(self, points, solver):
        rho = self._radial_measures(points, solver)
        k = jnp.argmin(rho, axis=0)
        return jnp.where(jnp.min(rho, axis=0) <= 1.0, k + 1, 0)


def stack_group(yarns, packing, index, family, transverse_axis: int) -> YarnGroup:
    """A :class:`YarnGroup` of single yarns of one shape (``family`` as names), stacked on the host:
    building it compiles nothing."""
    # jax.device_put, not jnp.asarray: since jax 0.10 that compiles a copy for each new shape.
    batched = jax.tree.map(lambda *xs: jax.device_put(np.stack([np.asarray(x) for x in xs])), *yarns)
    return YarnGroup(batched, jax.device_put(np.asarray(packing, dtype=float)), index=tuple(int(k) for k in index),
                     family=tuple(FAMILIES[f] for f in family), transverse_axis=int(transverse_axis))


def take_rows(tree, idx):
    """The rows ``idx`` of every leaf of ``tree`` (a batch of yarns, or of anything)."""
    return jax.tree.map(lambda x: x[idx], tree)


#: :func:`take_rows` in one compiled gather for the whole tree (one dispatch per leaf costs
#: about a millisecond each, a tenth of a 100-yarn inflate).
_take_rows = jax.jit(take_rows)


class PairBatch(NamedTuple):
    """Ordered yarn pairs of one (source group, target group) combination, batched: the pair
    rows, the source and target yarns (batched pytrees), the targets' transverse references,
    their transverse periodic axis and its period."""

    rows: np.ndarray
    sources: object
    targets: object
    refs: object
    axis: int
    period: object


def pair_batches(rve: RVE, pairs):
    """Group ordered yarn pairs ``(source, target)`` (global indices, shape (n, 2)) by their
    (source group, target group) combination, for one vectorised evaluation per combination.

    Yields a :class:`PairBatch` per combination."""
    group, local = rve.yarn_slots()
    combos: dict = {}
    for row, (i, j) in enumerate(np.asarray(pairs)):
        combos.setdefault((int(group[i]), int(group[j])), []).append((row, int(local[i]), int(local[j])))
    for (gs, gd), items in combos.items():
        rows, si, di = (np.array(col) for col in zip(*items))
        g_dst = rve.groups[gd]
        sources = _take_rows(rve.groups[gs].yarns, si)
        targets, ref = _take_rows((g_dst.yarns, g_dst.transverse_reference()), di)
        axis = g_dst.transverse_axis
        yield PairBatch(rows, sources, targets, ref, axis, rve.lengths[axis])


#: Surface samples per compiled call of :func:`pair_chunks` (its default budget).
SAMPLES_PER_CALL = 1 << 17


def pair_chunks(rve: RVE, pairs, n_samples: int, samples_per_call: int | None = None):
    """:func:`pair_batches` in chunks of a fixed number of pairs: a power of two near
    ``samples_per_call / n_samples``, so that a call evaluating ``n_samples`` points per pair
    holds bounded memory whatever the number of pairs (one call over every pair of a 90-yarn
    RVE's contact check takes more than 23 GB). A combination with more pairs than a chunk has its last chunk
    padded with copies of its first pair (one compiled shape); yields :class:`PairBatch` es as
    :func:`pair_batches` does, the batched arrays possibly longer
    than ``rows`` (keep the first ``len(rows)`` results). ``samples_per_call`` defaults to
    :data:`SAMPLES_PER_CALL`."""
    budget = SAMPLES_PER_CALL if samples_per_call is None else int(samples_per_call)
    per = 1 << max(0, int(np.floor(np.log2(max(1, budget // max(1, n_samples))))))
    for batch in pair_batches(rve, pairs):
        rows, ys, yd, ref, axis, period = batch
        if len(rows) <= per:
            yield batch
            continue
        for start in range(0, len(rows), per):
            sel = np.arange(start, min(start + per, len(rows)))
            take = np.concatenate([sel, np.full(per - len(sel), sel[0])])
            ys_part, yd_part, ref_part = _take_rows((ys, yd, ref), take)
            yield PairBatch(rows[sel], ys_part, yd_part, ref_part, axis, period)


def _check_float(name, value):
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"params.{name}: must be finite and > 0, got {v.tolist()}")


def build_rve(
    weave: Weave,
    params: WeaveParams | None = None,
    n_arc: int = 48,
    n_line: int = 4,
    trim_x3=None,
    path: str | None = None,
    periodic_x3: bool = False,
) -> RVE:
    """The RVE of ``weave`` for the given (differentiable) parameters.

    ``trim_x3 = (z_lo, z_hi)`` trims the box by two planes normal to x3 (2.3); by default the
    box spans the yarns. With ``periodic_x3`` the trimmed box is one period of a stack of the
    fabric's copies moved by ``z_hi - z_lo`` in x3 (Fig. 23b: a yarn part cut off below ``z_lo``
    comes back below ``z_hi``); the period must exceed the fabric's thickness, the gap being a
    resin layer between the plies.

    ``path`` picks the weft construction: ``"offset"`` (default) is the paper's 2.1 path, offset
    curves of the warp sections joined by Hermite segments, which never enters a warp yarn;
    ``"spline"`` is the 2.6 input, a periodic C2 spline through the passage points above or below
    each warp section (the way TexGen places master nodes), which can interpenetrate and is meant
    to be made contact-free by :func:`jaxweave.inflate.inflate_until_contact`. A weave with
    ``crimp="both"`` has its warp yarns on such splines too (through their own passage points at
    the weft stacks) and takes ``"spline"`` only; ``None`` (default) picks ``"spline"`` for it
    and ``"offset"`` otherwise (:func:`default_path`).

    Warp yarn (layer l, column j) has global index ``l * n_columns + j``; weft yarns follow in
    coding order. With concrete parameters the weft paths are checked to clear every warp yarn
    (a ``ValueError`` names the offending yarns); under ``jax.grad``/``jit`` that check is skipped.
    The construction is jitted once per coding and sample counts.
    """
    require_x64("build_rve")
    path = default_path(weave) if path is None else path
    if path not in ("offset", "spline"):
        raise ValueError(f"path: expected 'offset' or 'spline', got {path!r}")
    if path == "offset" and weave.crimp == "both":
        raise ValueError(
            "path: 'offset' builds weft paths round straight warp yarns; a weave with crimp = 'both' has"
            " both families on splines through their crossings: use path = 'spline' (the default for it)"
        )
    p = default_params(weave) if params is None else params
    for name in ("warp_spacing", "weft_spacing", "layer_spacing", "warp_a", "warp_b", "weft_a", "weft_b"):
        _check_float(name, getattr(p, name))
    key = (
        tuple(map(tuple, weave.coding.tolist())),
        weave.n_layers,
        tuple(weave.weft_stack.tolist()),
        weave.n_stacks,
        tuple(FAMILIES[f] for f in weave.weft_family),
        weave.crimp,
    )
    # The section profiles as arrays (not in the static key: a new profile of the same number of
    # stations reuses the compiled construction).
    factors = (_section_factors(("warp",) * weave.n_warp, weave.profiles),
               _section_factors(weave.weft_family, weave.profiles))
    rve = _build(key, p, factors, n_arc, n_line, path)
    if path == "offset" and not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(p)):
        check_clearance(rve, weave)
    if periodic_x3 and trim_x3 is None:
        raise ValueError("periodic_x3: needs trim_x3 = (z_lo, z_hi), whose distance is the x3 period")
    if trim_x3 is not None:
        z_lo, z_hi = (jnp.asarray(z, dtype=float) for z in trim_x3)
        concrete = not any(isinstance(z, jax.core.Tracer) for z in (z_lo, z_hi))
        if concrete and not float(z_lo) < float(z_hi):
            raise ValueError(f"trim_x3: expected z_lo < z_hi, got {tuple(map(float, trim_x3))}")
        concrete &= not any(isinstance(z, jax.core.Tracer) for z in (rve.lo[2], rve.hi[2]))
        if periodic_x3 and concrete and not float(z_hi - z_lo) > float(rve.hi[2] - rve.lo[2]):
            raise ValueError(
                f"periodic_x3: the x3 period z_hi - z_lo = {float(z_hi - z_lo):g} must exceed the fabric's"
                f" thickness {float(rve.hi[2] - rve.lo[2]):g} (stacked copies would overlap; nesting is not"
                " modelled)"
            )
        rve = RVE(rve.lo.at[2].set(z_lo), rve.hi.at[2].set(z_hi), rve.groups, trimmed=True,
                  periodic_x3=bool(periodic_x3))
    return rve


@cached_jit(static_argnums=(0, 3, 4, 5))
def _build(key, p: WeaveParams, factors, n_arc: int, n_line: int, path: str = "offset") -> RVE:
    coding_t, nl, stack_t, n_stacks, fam_t, crimp = key
    coding = np.asarray(coding_t)
    nw, nc = coding.shape
    l1 = n_stacks * p.weft_spacing
    l2 = nc * p.warp_spacing
    col_x2 = jnp.arange(nc) * p.warp_spacing
    layer_z = jnp.arange(nl) * p.layer_spacing

    sides = np.where(coding % 2 == 1, 1.0, -1.0)
    period1 = jnp.stack([l1, 0.0, 0.0])
    if crimp == "both":
        # Crossings on the mid-plane x3 = 0: each yarn its own half-height off it, away from the
        # yarn it crosses (Weave.passage_heights, Weave.warp_passage_heights).
        centre_z = jnp.zeros(coding.shape)
        lift = p.weft_b[:, None]
        warp_z = -jnp.asarray(sides[np.argsort(stack_t)].T) * p.warp_b  # (nc, n_stacks)
        stations = jnp.arange(n_stacks) * p.weft_spacing
        warp_spines = jax.vmap(
            lambda x2, z: _spline_through(x2, stations, z, p.weft_spacing, period1, axis=0)
        )(col_x2, warp_z)
    else:
        centre_z = layer_z[coding // 2]  # (nw, nc)
        lift = p.warp_b + p.weft_b[:, None]
        # Warp: straight along x1, width axis -x2 so that e3 = e1 x e2 = +x3.
        jj, ll = np.meshgrid(np.arange(nc), np.arange(nl))
        starts = jnp.stack([jnp.zeros(nc * nl), col_x2[jj.ravel()], layer_z[ll.ravel()]], axis=-1)
        warp_spines = jax.vmap(lambda s: straight_spine(s, period1, jnp.array(WIDTH_AXIS[0]), axis=0))(starts)
    warp_sections = _profiled_sections(factors[0], jnp.full(nc * nl, p.warp_a), jnp.full(nc * nl, p.warp_b))
    warp = YarnGroup(
        Yarn(warp_spines, warp_sections),
        p.packing[: nc * nl],
        index=tuple(range(nc * nl)),
        family=(FAMILIES["warp"],) * (nc * nl),
        transverse_axis=1,
    )

    # Weft: planar paths of 2.1 in the planes x1 = stack * weft_spacing.
    kinds = transition_kinds(coding)
    x1 = jnp.asarray(stack_t, dtype=float) * p.weft_spacing
    period2 = jnp.stack([0.0, l2, 0.0])

    def one_weft(x1_i, cz, s, k, b_i, lift_i):
        if path == "spline":
            return _spline_through(x1_i, col_x2, cz + s * lift_i, p.warp_spacing, period2, axis=1)
        return weft_spine(x1_i, col_x2, cz, s, k, p.warp_a, p.warp_b, b_i, l2, n_arc, n_line, p.modulus)

    lift = jnp.broadcast_to(lift, coding.shape)
    weft_spines = jax.vmap(one_weft)(x1, centre_z, jnp.asarray(sides), jnp.asarray(kinds), p.weft_b, lift)
    weft_sections = _profiled_sections(factors[1], p.weft_a, p.weft_b)
    weft = YarnGroup(
        Yarn(weft_spines, weft_sections),
        p.packing[nc * nl :],
        index=tuple(range(nc * nl, nc * nl + nw)),
        family=fam_t,
        transverse_axis=0,
    )

    # Box height: the extreme passage points and warp layers.
    z_pass = centre_z + jnp.asarray(sides) * lift
    warp_lo, warp_hi = (-p.warp_b, layer_z[-1] + p.warp_b) if crimp != "both" else (
        jnp.min(warp_z) - p.warp_b, jnp.max(warp_z) + p.warp_b)
    z_lo = jnp.minimum(warp_lo, jnp.min(z_pass - p.weft_b[:, None]))
    z_hi = jnp.maximum(warp_hi, jnp.max(z_pass + p.weft_b[:, None]))
    return RVE(jnp.stack([0.0, 0.0, z_lo]), jnp.stack([l1, l2, z_hi]), (warp, weft))


def _spline_through(plane, stations, z, spacing, period, axis: int) -> Spine:
    """The periodic C2 spline of one yarn along box ``axis`` (0: warp, 1: weft) in the plane
    ``x[1 - axis] = plane``: through the passage points ``(stations, z)`` and the midpoints
    between consecutive ones (the way TexGen places master nodes), width axis per family."""
    zz = jnp.stack([z, (z + jnp.roll(z, -1)) / 2], axis=1).ravel()
    run = jnp.stack([stations, stations + spacing / 2], axis=1).ravel()
    ctrl = jnp.zeros((run.shape[0], 3)).at[:, axis].set(run).at[:, 1 - axis].set(plane).at[:, 2].set(zz)
    return spline_spine(ctrl, period, jnp.array(WIDTH_AXIS[axis]), axis=axis, monotone=True)


def default_path(weave) -> str:
    """The path construction :func:`build_rve` takes by default: ``"spline"`` for a weave with
    ``crimp="both"`` (its only one), else the paper's ``"offset"``."""
    return "spline" if getattr(weave, "crimp", "weft") == "both" else "offset"


def _section_factors(families, profiles: dict):
    """The section profiles of one group's yarns (their families, in order) as arrays
    ``(stations (n, m), width factors (n, m), height factors (n, m))``: every yarn on the union of
    the group's stations (a piecewise-linear law is exact on a finer set of breakpoints), a yarn
    without a profile constant there."""
    used = [profiles[f] for f in dict.fromkeys(families) if f in profiles]
    stations = np.unique(np.concatenate([np.asarray(pr["u"]) for pr in used])) if used else np.zeros(1)
    fw, fh = zip(*(profile_factors(profiles.get(f), stations) for f in families), strict=True)
    st = np.broadcast_to(stations, (len(families), len(stations)))
    return tuple(jnp.asarray(x, dtype=jnp.float64) for x in (st, np.stack(fw), np.stack(fh)))


def _profiled_sections(factors, a, b) -> EllipseSection:
    """Sections of one group from :func:`_section_factors` and the nominal radii per yarn."""
    stations, fw, fh = factors
    n = stations.shape[0]
    return EllipseSection(stations, a[:, None] * fw, b[:, None] * fh, jnp.zeros((n, 1)), jnp.ones((n, 1, 1)))
