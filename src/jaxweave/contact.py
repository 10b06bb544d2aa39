"""Contact detection between yarns (paper 2.2, the four contact types of the introduction).

:func:`detect_contacts` samples every yarn's surface on a (u, v) grid; the broad phase it
shares with the surface stage (:mod:`jaxweave.neighbours`: spine-chunk bounding boxes grown by
the radii and a margin, in the periodic cell) lets through only the (sample, yarn) pairs where the
sample lies in one of the yarn's boxes, and only those are measured (Eq. 4-5 signed distance), so
the cost follows the contact regions, not the yarns' whole surfaces. Each pair's least distance
is then refined to the local minimum over the surface. :func:`candidate_pairs` gives the yarn
pairs whose boxes overlap; :func:`pair_distances` measures every sample of one yarn of a pair
against the other (the dense reference); :func:`sampled_pair_minima` measures random samples
through the same broad phase (inflate's independent check, :func:`jaxweave.surface_penetration`);
:func:`interference` is TexGen's check on the same samples.

Contact types (Wendling et al., as in the paper's introduction):

* ``weaving``: a weft or binder against a warp section its coding names at that column;
* ``intermediate``: a weft or binder against a warp it is not coded against (e.g. a stuffer
  resting on layer l that also touches layer l + 1, or a binder brushing a neighbour column);
* ``lateral``: two yarns of one network side by side;
* ``longitudinal``: two yarns of one network on top of each other.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from . import projection as _proj
from ._programs import cached_jit
from .buffers import padded_size
from .neighbours import candidate_pairs, measure_candidates, point_candidates
from .rve import RVE, pair_chunks

__all__ = ["ContactReport", "candidate_pairs", "pair_distances", "sampled_pair_minima", "sample_gaps",
           "detect_contacts", "interference", "classify", "classify_pairs", "CONTACT_TYPES"]

CONTACT_TYPES = ("weaving", "intermediate", "lateral", "longitudinal")


def _surface_grid(n_u: int, n_v: int):
    """The (u, v) of the regular ``n_u x n_v`` grid, NumPy (built eagerly in JAX, its five
    small operations were five compiled programs of every process)."""
    uu, vv = np.meshgrid((np.arange(n_u) + 0.5) / n_u, np.arange(n_v) / n_v, indexing="ij")
    return uu.ravel(), vv.ravel()


def _point_and_area(yarn, u, v, n_s):
    """The surface point ``S(u, v)`` and the area it stands for among ``n_s`` samples spread
    uniformly over (u, v): ``|S_u x S_v| / n_s``."""
    su = jax.jvp(lambda x: yarn.surface(x, v), (u,), (jnp.ones_like(u),))[1]
    sv = jax.jvp(lambda x: yarn.surface(u, x), (v,), (jnp.ones_like(v),))[1]
    return yarn.surface(u, v), jnp.linalg.norm(jnp.cross(su, sv)) / n_s


@cached_jit(static_argnums=4)
def _batched_pair_distances(ys, yd, ref, period, axis: int, uu, vv):
    n_s = uu.shape[0]

    def one_pair(y_src, y_dst, r):
        def sample(u, v):
            p, area = _point_and_area(y_src, u, v, n_s)
            return _proj.signed_distance(y_dst, _proj.wrap_transverse(p, r, axis, period)), area

        return jax.vmap(sample)(uu, vv)

    return jax.vmap(one_pair)(ys, yd, ref)


def pair_distances(rve: RVE, pairs: np.ndarray, n_u: int = 96, n_v: int = 32, samples=None):
    """Signed distance of the surface samples of the first yarn of each (ordered) pair to the
    second, and the surface area each sample stands for.

    The samples are a regular ``n_u x n_v`` grid in (u, v), or ``samples = (u, v)``, two arrays of
    parameters in [0, 1) (the area weights then assume they are uniformly spread).

    Returns NumPy arrays ``(distance (n_pairs, n_samples), area (n_pairs, n_samples))``,
    vectorised per combination of yarn groups (no loop over points); the pairs of a combination
    go through in chunks (:func:`jaxweave.rve.pair_chunks`), so that the memory of one call is
    bounded whatever the number of pairs."""
    uv = _surface_grid(n_u, n_v) if samples is None else samples
    uu, vv = (jax.device_put(np.asarray(x, dtype=float)) for x in uv)
    n_s = uu.shape[0]
    dist = np.zeros((len(pairs), n_s))
    area = np.zeros((len(pairs), n_s))
    for rows, ys, yd, ref, axis, period in pair_chunks(rve, pairs, n_s):
        d, a = _batched_pair_distances(ys, yd, ref, period, axis, uu, vv)
        dist[rows] = np.asarray(d)[: len(rows)]
        area[rows] = np.asarray(a)[: len(rows)]
    return dist, area


def sampled_pair_minima(rve: RVE, pairs: np.ndarray, samples, reach: float) -> np.ndarray:
    """Per pair ``(i, j)``, the least signed distance (Eq. 5, section plane) of either yarn's
    surface samples to the other: ``samples = (u, v)``, the same parameters in [0, 1) on every
    yarn.

    Only the samples that lie in the other yarn's spine-chunk boxes grown by ``reach`` are
    measured (:func:`jaxweave.neighbours.point_candidates`): a sample outside them is farther than
    ``reach`` from that yarn, so every distance up to ``reach`` (every penetration above all) is
    the exact one of that sample; a pair with no sample within reach gets ``inf``. The same
    result as :func:`pair_distances` on every sample where it is at most ``reach``
    (``tests/test_contact.py``), at a fraction of its cost. NumPy (n_pairs,)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0)
    key = np.minimum(pairs[:, 0], pairs[:, 1]) * rve.n_yarns + np.maximum(pairs[:, 0], pairs[:, 1])
    unique, slot = np.unique(key, return_inverse=True)  # row-major, as pair_minima wants them
    measured = _SurfaceSamples(rve, _uv(samples)).measure(float(reach))
    low, _ = measured.pair_minima(np.stack([unique // rve.n_yarns, unique % rve.n_yarns], axis=1), 0.0)
    return low[slot.ravel()]


def _uv(samples) -> np.ndarray:
    """``samples = (u, v)``, two arrays of parameters, as one (n_s, 2) array."""
    return np.stack([np.asarray(x, dtype=float).ravel() for x in samples], axis=1)


def sample_gaps(rve: RVE, samples, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """The surface points of every yarn at ``samples = (u, v)`` (the same parameters on each yarn)
    and each point's least signed distance (Eq. 5) to any other yarn, exact where it is at most
    ``reach`` and ``inf`` where no other yarn's spine-chunk boxes grown by ``reach`` hold it
    (the broad phase of :func:`sampled_pair_minima`). NumPy ``(points (n_yarns, n_s, 3),
    gaps (n_yarns, n_s))``, by global yarn index."""
    surface = _SurfaceSamples(rve, _uv(samples))
    measured = surface.measure(float(reach))
    gaps = np.full(len(surface.points), np.inf)
    np.minimum.at(gaps, measured.sample, measured.distance)
    gaps[gaps > reach] = np.inf  # measured against one yarn, while a farther one may be nearer
    return surface.points.reshape(rve.n_yarns, -1, 3), gaps.reshape(rve.n_yarns, -1)


def interference(rve: RVE, n_u: int = 96, n_v: int = 32, refine: bool = True) -> dict:
    """TexGen's interference check, on jaxweave's geometry: the surface points of each yarn (an
    ``n_u x n_v`` grid in (u, v) over its period) that lie inside another yarn (Eq. 5 signed
    distance < 0 to a neighbour whose boxes hold the point, periodic images included), and the
    deepest penetration: with ``refine`` (the default) the local minimum of the signed distance
    over the surface from the deepest sample of each overlapping pair (as in
    :func:`detect_contacts`), else the deepest sample.
    Returns ``{"points": count, "of": points tested, "max_depth": depth}``."""
    samples = _SurfaceSamples.grid(rve, n_u, n_v)
    measured = samples.measure(0.0)
    inside = measured.sample[measured.distance < 0]
    if refine:
        measured = samples.refine(measured, 0.0)
    return {"points": int(len(np.unique(inside))), "of": rve.n_yarns * n_u * n_v,
            "max_depth": float(max(0.0, -measured.gap()))}


@dataclass
class ContactReport:
    """Contacts between yarn pairs (0-based global yarn indices).

    Attributes:
        pairs: (n, 2) yarn pairs in contact (some sample within ``tolerance``).
        types: contact type of each pair (one of :data:`CONTACT_TYPES`).
        area: estimated contact area per pair (mean of the two sides' sampled areas).
        max_penetration: deepest sampled penetration per pair (0 when only touching).
        min_distance: smallest sampled signed distance per pair.
        tolerance: the distance below which a sample counts as in contact.
        n_candidates: the candidate pairs measured for contact.
        counts: the number of pairs of each contact type.
        min_gap: the least sampled signed distance between any two yarns of the cell (negative:
            the deepest penetration).
    """

    pairs: np.ndarray
    types: list
    area: np.ndarray
    max_penetration: np.ndarray
    min_distance: np.ndarray
    tolerance: float
    n_candidates: int = 0
    counts: dict = field(default_factory=dict)
    min_gap: float = np.inf

    def to_dict(self) -> dict:
        return {
            "counts": dict(self.counts),
            "n_candidate_pairs": int(self.n_candidates),
            "tolerance": self.tolerance,
            "min_gap": float(self.min_gap),
            "max_penetration": float(self.max_penetration.max()) if len(self.pairs) else 0.0,
            "pairs": [
                {
                    "yarns": [int(i) + 1, int(j) + 1],
                    "type": t,
                    "area": float(a),
                    "max_penetration": float(p),
                    "min_distance": float(d),
                }
                for (i, j), t, a, p, d in zip(
                    self.pairs, self.types, self.area, self.max_penetration, self.min_distance
                )
            ],
        }


def classify(rve: RVE, i: int, j: int, weave=None) -> str:
    """Contact type of yarns ``i`` and ``j`` (0-based) from their families, positions and coding."""
    return classify_pairs(rve, np.array([[i, j]]), weave)[0]


def classify_pairs(rve: RVE, pairs: np.ndarray, weave=None) -> list:
    """:func:`classify` of each row of ``pairs`` (n, 2), the yarns' families and centres read once."""
    n = rve.n_yarns
    fam = np.zeros(n, dtype=np.int64)
    centre = np.zeros((n, 3))  # the mean of each spine's knots over one period
    for g in rve.groups:
        index = list(g.index)
        fam[index] = np.asarray(g.family)
        centre[index] = np.asarray(g.yarns.spine.points)[:, :-1].mean(axis=1)
    lengths = rve.box_lengths()
    out = []
    for i, j in np.asarray(pairs, dtype=np.int64).reshape(-1, 2):
        if (fam[i] == 1) != (fam[j] == 1):  # warp against weft/binder
            if weave is None:
                out.append("weaving")
                continue
            w_idx, f_idx = (i, j) if fam[i] == 1 else (j, i)
            layer, col = divmod(int(w_idx), weave.n_columns)
            row = f_idx - weave.n_warp
            out.append("weaving" if int(weave.coding[row, col]) // 2 == layer else "intermediate")
            continue
        # Same network: side by side or stacked, by the offset of the two centre lines.
        ax = 1 if fam[i] == 1 else 0  # the transverse horizontal axis of the network
        d_h = abs((centre[j, ax] - centre[i, ax] + lengths[ax] / 2) % lengths[ax] - lengths[ax] / 2)
        d_v = abs(centre[j, 2] - centre[i, 2])
        out.append("lateral" if d_h >= d_v else "longitudinal")
    return out


def detect_contacts(rve: RVE, weave=None, tolerance: float | None = None, n_u: int = 96, n_v: int = 32,
                    refine: bool = True):
    """Find the yarn pairs in contact or overlapping and classify them, and the smallest gap.

    ``tolerance`` is the signed distance below which a surface sample counts as touching (the
    offset of 2.2, "tied to the smallest mesh size"); samples below zero penetrate. The default,
    5% of the smallest section radius, lets the sampling grid catch point contacts between
    crossing yarns, whose gap grows only quadratically away from the contact point.

    Each yarn's surface is sampled on an ``n_u x n_v`` grid in (u, v); only the samples that lie
    in another yarn's spine-chunk boxes grown by a margin ``2 m``
    (:func:`jaxweave.neighbours.point_candidates`, ``m`` first ``2 * tolerance``) are measured
    (Eq. 4-5 signed distance, :func:`jaxweave.neighbours.measure_candidates`): a sample left out
    is more than ``2 m`` from every other yarn. The report's ``min_gap`` is the least sampled
    signed distance over every pair of the cell: where the least distance found is at most
    ``2 m`` it is the cell's; otherwise the margin grows fourfold and the samples are measured
    again.

    With ``refine`` (the default), the least distance of each yarn pair within ``tolerance``, and
    of the pair holding the cell's least distance, is then minimised over the surface of the yarn
    whose sample was lowest, from that sample (Newton steps on a sampled quadratic model,
    :meth:`_SurfaceSamples.refine`): the pairs' ``min_distance``, ``max_penetration`` and the
    report's ``min_gap`` are true local extrema (to about 1e-11), not grid samples; the areas
    stay sampled."""
    radii = np.concatenate(
        [np.minimum(np.asarray(g.yarns.section.a).min(1), np.asarray(g.yarns.section.b).min(1)) for g in rve.groups]
    )
    tol = 0.05 * float(radii.min()) if tolerance is None else float(tolerance)
    margin = 2 * tol
    cand = candidate_pairs(rve, margin=margin)
    samples = _SurfaceSamples.grid(rve, n_u, n_v)
    measured = samples.measure(2 * margin)
    gap = measured.gap()
    reach = float(np.max(rve.box_lengths()))  # a margin past it holds every sample
    while not gap <= 2 * margin and 2 * margin < reach:
        margin *= 4
        measured = samples.measure(2 * margin)
        gap = measured.gap()
    if refine:
        measured = samples.refine(measured, tol)
        gap = measured.gap()
    n = len(cand)
    if n == 0:
        return ContactReport(np.zeros((0, 2), int), [], np.zeros(0), np.zeros(0), np.zeros(0), tol, 0, {}, gap)
    min_d, area = measured.pair_minima(cand, tol)
    keep = np.flatnonzero(min_d <= tol)
    pairs = cand[keep]
    types = classify_pairs(rve, pairs, weave)
    counts = {t: types.count(t) for t in CONTACT_TYPES}
    return ContactReport(
        pairs, types, area[keep], np.maximum(0.0, -min_d[keep]), min_d[keep], tol, n, counts, gap
    )


@cached_jit
def _group_samples(yarns, uu, vv):
    """Surface points (n_yarns, n_s, 3) of a group's yarns at the parameters (uu, vv) and the
    surface area each stands for (n_yarns, n_s), for samples spread uniformly over (u, v)."""
    n_s = uu.shape[0]
    return jax.vmap(lambda y: jax.vmap(lambda u, v: _point_and_area(y, u, v, n_s))(uu, vv))(yarns)


class _SurfaceSamples:
    """Every yarn's surface samples, at the same (u, v) on each yarn (``uv`` (n_s, 2)), measured
    against the yarns whose boxes hold them. ``spacing`` (du, dv): that of the grid the samples
    are (:meth:`grid`), where the refinement starts its stencil; ``None`` for samples off a grid,
    which are not refined."""

    def __init__(self, rve: RVE, uv: np.ndarray, spacing: tuple[float, float] | None = None):
        self.rve, self.uv, self.spacing = rve, np.asarray(uv, dtype=float), spacing
        uu, vv = jax.device_put(self.uv[:, 0]), jax.device_put(self.uv[:, 1])
        n_s = len(self.uv)
        pts, area = np.empty((rve.n_yarns, n_s, 3)), np.empty((rve.n_yarns, n_s))
        for g in rve.groups:
            p, a = _group_samples(jax.lax.stop_gradient(g.yarns), uu, vv)
            pts[list(g.index)], area[list(g.index)] = np.asarray(p), np.asarray(a)
        self.points, self.area = pts.reshape(-1, 3), area.ravel()
        self.own = np.repeat(np.arange(rve.n_yarns), n_s)

    @classmethod
    def grid(cls, rve: RVE, n_u: int, n_v: int) -> _SurfaceSamples:
        """The samples of the regular ``n_u x n_v`` grid in (u, v) (:func:`_surface_grid`)."""
        return cls(rve, _uv(_surface_grid(n_u, n_v)), (1.0 / n_u, 1.0 / n_v))

    def measure(self, margin: float) -> _Measured:
        """The signed distance of every (sample, other yarn) pair of the broad phase at ``margin``:
        every sample within ``margin`` of another yarn is measured against it."""
        rve = self.rve
        pi, yi, shift = point_candidates(rve, self.points, exclude=self.own, margin=margin)
        lift = np.array([0.0, 0.0, rve.box_lengths()[2]])
        d = measure_candidates(rve, self.points[pi] + shift[:, None] * lift, yi, "signed")
        # One value per (sample, yarn): the nearest of the yarn's x3 copies.
        key = pi * rve.n_yarns + yi
        order = np.lexsort((d, key))
        first = order[np.r_[True, key[order][1:] != key[order][:-1]]] if len(order) else order
        p = pi[first]
        return _Measured(rve.n_yarns, p, self.own[p], yi[first], d[first], self.area[p], shift[first])

    def refine(self, measured: _Measured, tol: float) -> _Measured:
        """``measured`` with the least distance of each yarn pair whose samples come within
        ``tol`` (and of the pair that holds the cell's least distance) replaced by the local
        minimum of the signed distance over the surface of the pair's yarn whose sample was
        lowest, from that sample.

        Newton steps on a quadratic model in (u, v), with the same signed distance as the
        samples (nearest transverse image, the same x3 copy), every step of every pair of one
        (source group, target group) in one compiled loop (:func:`_refine_pairs`; step by step
        from Python, the calls' fixed cost had been most of a warm check): each step measures a
        3 x 3 stencil at the current step sizes; the central differences give the gradient and
        Hessian; where the Hessian is positive definite the next centre is the model's minimum
        (at most one step away), else the stencil's best point. The step then shrinks to about twice the
        Newton step (at least fourfold, at most sixteenfold), or after a move to the stencil's
        best point halves (the best was the centre) or stays. A pair stops when its stencil lies
        within :data:`REFINE_TOLERANCE` of its least value (on a smooth surface the minimum
        inside the stencil is then that close too), or after :data:`REFINE_STEPS` steps. The
        least value measured is kept, so a refined distance is never above the sampled one.
        (An optimistix BFGS through the projection's implicit derivative gave the same minima,
        but traced for seconds per pair of yarn groups in every process.)"""
        rve, n = self.rve, self.rve.n_yarns
        lo, hi = np.minimum(measured.src, measured.dst), np.maximum(measured.src, measured.dst)
        key = lo * n + hi
        order = np.lexsort((measured.distance, key))
        best = order[np.r_[True, key[order][1:] != key[order][:-1]]] if len(order) else order
        rows = best[measured.distance[best] <= max(tol, measured.gap())]
        if not len(rows):
            return measured
        if self.spacing is None:
            raise ValueError("refine: the samples are not on a grid (no stencil spacing to start from)")
        centre = self.uv[measured.sample[rows] % len(self.uv)]
        step = np.tile(self.spacing, (len(rows), 1))
        lift = measured.shift[rows, None] * np.array([0.0, 0.0, rve.box_lengths()[2]])
        src, dst = measured.src[rows], measured.dst[rows]
        f = measured.distance[rows].copy()
        group_of, local = rve.yarn_slots()
        for gs, gd in sorted(set(zip(group_of[src].tolist(), group_of[dst].tolist()))):
            sel = np.flatnonzero((group_of[src] == gs) & (group_of[dst] == gd))
            g_src, g_dst = rve.groups[gs], rve.groups[gd]
            refs = np.asarray(g_dst.transverse_reference())
            for start in range(0, len(sel), _PAIR_SIZES[-1]):
                part = sel[start : start + _PAIR_SIZES[-1]]
                pad = np.r_[part, np.full(padded_size(len(part), _PAIR_SIZES) - len(part), part[0])]
                args = (local[src[pad]], local[dst[pad]], refs[local[dst[pad]]], lift[pad], centre[pad], step[pad],
                        f[pad])
                low = _refine_pairs(jax.lax.stop_gradient(g_src.yarns), jax.lax.stop_gradient(g_dst.yarns),
                                    g_dst.transverse_axis, jax.device_put(rve.box_lengths()[g_dst.transverse_axis]),
                                    *(jax.device_put(np.asarray(a)) for a in args))
                f[part] = np.asarray(low)[: len(part)]
        distance = measured.distance.copy()
        distance[rows] = np.minimum(distance[rows], f)
        return dataclasses.replace(measured, distance=distance)


#: The refinement's stop: a pair's stencil within this of its least value (a length).
REFINE_TOLERANCE = 1e-11
REFINE_STEPS = 48  # at most (a Newton step shrinks the stencil fourfold or more)
_STENCIL = np.array([[i, j] for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=float)
_PAIR_SIZES = (8, 64)  # pairs per refinement call, padded: few compiled shapes


@cached_jit(static_argnums=2)
def _refine_pairs(src_yarns, dst_yarns, axis: int, period, src, dst, refs, lift, centre, step, f):
    """The steps of :meth:`_SurfaceSamples.refine` for pairs of one (source group, target group),
    all in one compiled loop: per pair, the source yarn ``src`` and target yarn ``dst`` (local
    indices), the target's transverse reference, the x3 lift of the target copy, the stencil's
    centre and step sizes in (u, v), and the least distance so far. Returns the least distance
    measured (n_pairs,)."""
    stencil = jnp.asarray(_STENCIL)

    def one(i_src, i_dst, ref, up, c, h, low):
        ys = jax.tree.map(lambda x: x[i_src], src_yarns)
        yd = jax.tree.map(lambda x: x[i_dst], dst_yarns)

        def step_once(carry):
            n, c, h, low, _ = carry
            trial = c[None, :] + stencil * h[None, :]  # (9, 2)
            pts = jax.vmap(ys.surface)(trial[:, 0], trial[:, 1]) + up
            d = jax.vmap(lambda p: _proj.signed_distance(yd, _proj.wrap_transverse(p, ref, axis, period)))(pts)
            # Central differences in stencil units (_STENCIL row (i + 1) * 3 + (j + 1) is (i, j)).
            g_u, g_v = (d[7] - d[1]) / 2, (d[5] - d[3]) / 2
            h_uu, h_vv = d[7] - 2 * d[4] + d[1], d[5] - 2 * d[4] + d[3]
            h_uv = (d[8] - d[6] - d[2] + d[0]) / 4
            det = h_uu * h_vv - h_uv**2
            convex = (h_uu > 0) & (det > 1e-12 * (h_uu**2 + h_vv**2))
            det = jnp.where(convex, det, 1.0)
            delta = -jnp.stack([h_vv * g_u - h_uv * g_v, h_uu * g_v - h_uv * g_u]) / det
            reach = jnp.max(jnp.abs(delta))
            newton = convex & (reach <= 1)
            j = jnp.argmin(d)
            c_new = jnp.where(newton, trial[4] + delta * h, trial[j])
            shrink = jnp.where(newton, jnp.clip(1 / jnp.maximum(2 * reach, 1e-300), 4, 16), jnp.where(j == 4, 2.0, 1.0))
            return n + 1, c_new, h / shrink, jnp.minimum(low, jnp.min(d)), jnp.max(d) - jnp.min(d) > REFINE_TOLERANCE

        carry = (0, c, h, low, jnp.asarray(True))
        return jax.lax.while_loop(lambda k: (k[0] < REFINE_STEPS) & k[4], step_once, carry)[3]

    return jax.vmap(one)(src, dst, refs, lift, centre, step, f)


@dataclass
class _Measured:
    """Measured (sample, yarn) pairs: the sample (its index among all yarns' samples), its own
    yarn, the other yarn, the signed distance, the area the sample stands for and the x3 copy of
    the other yarn measured (:func:`jaxweave.neighbours.point_candidates`' ``x3_shift``)."""

    n_yarns: int
    sample: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    distance: np.ndarray
    area: np.ndarray
    shift: np.ndarray

    def gap(self) -> float:
        return float(self.distance.min(initial=np.inf))

    def pair_minima(self, pairs: np.ndarray, tol: float):
        """Per unordered pair ``(i, j)`` of ``pairs``, the least signed distance of either yarn's
        samples to the other (inf where none was measured), and the contact area (the mean of the
        two sides' sampled areas within ``tol``)."""
        n = self.n_yarns
        lo, hi = np.minimum(self.src, self.dst), np.maximum(self.src, self.dst)
        key = lo * n + hi
        want = pairs[:, 0] * n + pairs[:, 1]
        slot = np.searchsorted(want, key)  # candidate pairs come in row-major order
        slot = np.minimum(slot, len(want) - 1)
        hit = want[slot] == key
        min_d = np.full(len(pairs), np.inf)
        np.minimum.at(min_d, slot[hit], self.distance[hit])
        side = np.zeros((len(pairs), 2))  # the area of i's samples touching j, of j's touching i
        touch = hit & (self.distance <= tol)
        np.add.at(side, (slot[touch], (self.src[touch] > self.dst[touch]).astype(int)), self.area[touch])
        return min_d, side.mean(axis=1)
