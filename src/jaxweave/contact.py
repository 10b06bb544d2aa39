"""Contact detection between yarns (paper 2.2, the four contact types of the introduction).

Two steps, as a neighbour list: :func:`candidate_pairs` (from :mod:`jaxweave.neighbours`, the
broad phase it shares with the surface stage) finds the yarn pairs whose spine-chunk bounding
boxes (grown by the radii and a margin) overlap in the periodic cell; :func:`pair_distances`
then evaluates, jitted and vectorised, the signed distance (Eq. 4-5 queries) of every sampled
surface point of one yarn of a pair to the other. :func:`detect_contacts` combines them into a
:class:`ContactReport`.

Contact types (Wendling et al., as in the paper's introduction):

* ``weaving``: a weft or binder against a warp section its coding names at that column;
* ``intermediate``: a weft or binder against a warp it is not coded against (e.g. a stuffer
  resting on layer l that also touches layer l + 1, or a binder brushing a neighbour column);
* ``lateral``: two yarns of one network side by side;
* ``longitudinal``: two yarns of one network on top of each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from . import projection as _proj
from ._programs import cached_jit
from .neighbours import candidate_pairs
from .rve import RVE, pair_chunks

__all__ = ["ContactReport", "candidate_pairs", "pair_distances", "detect_contacts", "interference", "CONTACT_TYPES"]

CONTACT_TYPES = ("weaving", "intermediate", "lateral", "longitudinal")


def _surface_grid(n_u: int, n_v: int):
    u = (jnp.arange(n_u) + 0.5) / n_u
    v = jnp.arange(n_v) / n_v
    uu, vv = jnp.meshgrid(u, v, indexing="ij")
    return uu.ravel(), vv.ravel()


@cached_jit(static_argnums=4)
def _batched_pair_distances(ys, yd, ref, period, axis: int, uu, vv):
    n_s = uu.shape[0]

    def one_pair(y_src, y_dst, r):
        def sample(u, v):
            p = y_src.surface(u, v)
            su = jax.jvp(lambda x: y_src.surface(x, v), (u,), (jnp.ones_like(u),))[1]
            sv = jax.jvp(lambda x: y_src.surface(u, x), (v,), (jnp.ones_like(v),))[1]
            area = jnp.linalg.norm(jnp.cross(su, sv)) / n_s
            q = _proj.wrap_transverse(p, r, axis, period)
            return _proj.signed_distance(y_dst, q), area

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
    uu, vv = _surface_grid(n_u, n_v) if samples is None else (jnp.asarray(x, dtype=float) for x in samples)
    n_s = uu.shape[0]
    dist = np.zeros((len(pairs), n_s))
    area = np.zeros((len(pairs), n_s))
    for rows, ys, yd, ref, axis, period in pair_chunks(rve, pairs, n_s):
        d, a = _batched_pair_distances(ys, yd, ref, period, axis, uu, vv)
        dist[rows] = np.asarray(d)[: len(rows)]
        area[rows] = np.asarray(a)[: len(rows)]
    return dist, area


def interference(rve: RVE, n_u: int = 96, n_v: int = 32) -> dict:
    """TexGen's interference check, on jaxweave's geometry: the surface points of each yarn (an
    ``n_u x n_v`` grid in (u, v) over its period) that lie inside another yarn (Eq. 5 signed
    distance < 0 to a candidate neighbour, periodic images included), and the deepest of them.
    Returns ``{"points": count, "of": points tested, "max_depth": depth}``."""
    pairs = candidate_pairs(rve)
    if len(pairs) == 0:
        return {"points": 0, "of": rve.n_yarns * n_u * n_v, "max_depth": 0.0}
    both = np.concatenate([pairs, pairs[:, ::-1]])
    d, _ = pair_distances(rve, both, n_u, n_v)  # row i: yarn both[i, 0]'s samples against yarn both[i, 1]
    inside = np.zeros((rve.n_yarns, n_u * n_v), dtype=bool)
    np.logical_or.at(inside, both[:, 0], d < 0)
    return {"points": int(inside.sum()), "of": int(inside.size), "max_depth": float(max(0.0, -d.min()))}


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
    fam = {k: f for g in rve.groups for k, f in zip(g.index, g.family)}
    yi, yj = rve.yarn(i), rve.yarn(j)
    if (fam[i] == 1) != (fam[j] == 1):  # warp against weft/binder
        if weave is None:
            return "weaving"
        w_idx, f_idx = (i, j) if fam[i] == 1 else (j, i)
        layer, col = divmod(w_idx, weave.n_columns)
        row = f_idx - weave.n_warp
        return "weaving" if int(weave.coding[row, col]) // 2 == layer else "intermediate"
    # Same network: side by side or stacked, by the offset of the two centre lines.
    pi = np.asarray(yi.spine.points[:-1]).mean(axis=0)
    pj = np.asarray(yj.spine.points[:-1]).mean(axis=0)
    lengths = np.asarray(rve.lengths)
    ax = 1 if fam[i] == 1 else 0  # the transverse horizontal axis of the network
    d_h = abs((pj[ax] - pi[ax] + lengths[ax] / 2) % lengths[ax] - lengths[ax] / 2)
    d_v = abs(pj[2] - pi[2])
    return "lateral" if d_h >= d_v else "longitudinal"


def detect_contacts(rve: RVE, weave=None, tolerance: float | None = None, n_u: int = 96, n_v: int = 32):
    """Find the yarn pairs in contact or overlapping and classify them, and the smallest gap.

    ``tolerance`` is the signed distance below which a surface sample counts as touching (the
    offset of 2.2, "tied to the smallest mesh size"); samples below zero penetrate. The default,
    5% of the smallest section radius, lets the sampling grid catch point contacts between
    crossing yarns, whose gap grows only quadratically away from the contact point.

    The report's ``min_gap`` is the least sampled signed distance over every pair of the cell:
    the candidates' boxes are grown by a margin ``m`` (first ``2 * tolerance``), and a pair left
    out is more than ``2 m`` apart, so where the least distance found is at most ``2 m`` it is the
    cell's; otherwise the margin grows fourfold and the new candidates are measured too."""
    radii = np.concatenate(
        [np.minimum(np.asarray(g.yarns.section.a).min(1), np.asarray(g.yarns.section.b).min(1)) for g in rve.groups]
    )
    tol = 0.05 * float(radii.min()) if tolerance is None else float(tolerance)
    margin = 2 * tol
    cand = candidate_pairs(rve, margin=margin)
    n = len(cand)
    min_d, area = _pair_minima(rve, cand, tol, n_u, n_v)
    gap = float(min_d.min(initial=np.inf))
    all_pairs = rve.n_yarns * (rve.n_yarns - 1) // 2
    seen = set(map(tuple, cand.tolist()))
    while not gap <= 2 * margin and len(seen) < all_pairs:
        margin *= 4
        wider = [p for p in candidate_pairs(rve, margin=margin).tolist() if tuple(p) not in seen]
        seen.update(map(tuple, wider))
        if wider:
            gap = min(gap, float(_pair_minima(rve, np.array(wider), tol, n_u, n_v)[0].min()))
    if n == 0:
        return ContactReport(np.zeros((0, 2), int), [], np.zeros(0), np.zeros(0), np.zeros(0), tol, 0, {}, gap)
    keep = np.flatnonzero(min_d <= tol)
    pairs = cand[keep]
    types = [classify(rve, int(i), int(j), weave) for i, j in pairs]
    counts = {t: types.count(t) for t in CONTACT_TYPES}
    return ContactReport(
        pairs, types, area[keep], np.maximum(0.0, -min_d[keep]), min_d[keep], tol, n, counts, gap
    )


def _pair_minima(rve, pairs, tol, n_u, n_v):
    """Per pair, the least signed distance of either yarn's surface samples to the other, and the
    contact area (the mean of the two sides' sampled areas within ``tol``)."""
    n = len(pairs)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    d, a = pair_distances(rve, both, n_u, n_v)
    touch = d <= tol
    side_area = np.where(touch, a, 0.0).sum(axis=1)
    return np.minimum(d.min(axis=1)[:n], d.min(axis=1)[n:]), (side_area[:n] + side_area[n:]) / 2
