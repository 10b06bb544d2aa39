"""Effective stiffness of a periodic voxel field of stiffnesses by an FFT-based scheme, in JAX.

The voxel grid is periodic with ``shape`` voxels over a box of side ``lengths``. The displacement
fluctuation ``u`` lives on the voxel corners and its gradient in a voxel is the *rotated* finite
difference: along each axis, the mean of the voxel's four edge differences (Willot 2015; the
scheme of trilinear hexahedra with one integration point). In Fourier space that gradient ``D u``
is ``u_hat (x) d`` with the symbol

    d_j(theta) = (exp(i theta_j) - 1) / h_j * prod_{l != j} (1 + exp(i theta_l)) / 2,

``theta_j = 2 pi m_j / n_j`` (Hermitian, so a real ``u`` gives a real gradient, Nyquist modes
included). For a macroscopic strain ``E`` the fluctuation solves the discrete equilibrium

    D^T C (E + D u) = 0,   i.e.   (D^T C D) u = -D^T C E,

with ``D^T`` the divergence (symbol ``conj(d)``): a symmetric positive semi-definite system (its
null space, the rigid translations and the modes where ``d = 0``, is never reached from ``u = 0``),
solved by conjugate gradients (lineax ``CG``) preconditioned by ``(D^T D)^-1`` (the iteration count
then follows the stiffness contrast, not the grid), each product two FFTs of the displacement and
two of the strain and stress. This is the displacement form of the Galerkin scheme of Zeman et al.
(2017) and de Geus et al. (2017). The effective stiffness's column k is the mean stress for the
unit strain k. ``lineax.linear_solve`` differentiates by implicit differentiation (one more solve
with the same operator), not through the iterations, so :func:`effective_stiffness` has the exact
gradient of the discrete problem with respect to the stiffness field and the box sides, up to the
solver tolerance. (In the strain form, which projects onto compatible strains, the space the
solution lies in moves with the box sides, and the implicit derivative with respect to them is
wrong; the displacement form has no such constraint.)

Voigt notation as in :mod:`jaxweave.materials`: order (11, 22, 33, 23, 13, 12), engineering shear
strains.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from ._numerics import require_x64
from .buffers import in_passes

__all__ = [
    "DEFAULT_RTOL",
    "effective_stiffness",
    "gradient_symbol",
    "bond_matrix",
    "fibre_stiffness",
    "voxel_centres",
    "DEFAULT_VOXEL_SIDE",
    "grid_shape",
    "VoxelField",
    "voxelise",
    "homogenise_fft",
]

#: The conjugate-gradient tolerance on each entry of the residual, in units of the field's mean
#: stiffness (and on each entry of its step, a displacement in mean voxel sides): tight enough that
#: a central finite difference of the effective stiffness agrees with its gradient.
DEFAULT_RTOL = 1e-10

_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def _concrete(x) -> bool:
    """No leaf of ``x`` is a tracer (so its values can be checked here)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def gradient_symbol(shape, lengths):
    """The Fourier symbol ``d`` (3, n1, n2, n3 // 2 + 1; complex) of the rotated finite-difference
    gradient on the periodic grid of ``shape`` voxels over the box of side ``lengths`` (which may
    be traced), on the half spectrum of a real field (``rfftn``'s layout)."""
    h = jnp.asarray(lengths, dtype=jnp.float64) / jnp.asarray(shape)
    freqs = [np.fft.fftfreq(shape[0]), np.fft.fftfreq(shape[1]), np.fft.rfftfreq(shape[2])]
    e = np.meshgrid(*[np.exp(2j * np.pi * f) for f in freqs], indexing="ij")
    mean = [(1 + ej) / 2 for ej in e]
    d = [jnp.asarray((e[j] - 1) * np.prod([mean[k] for k in range(3) if k != j], axis=0)) / h[j] for j in range(3)]
    return jnp.stack(d)


# Inside the solver the fields hold their component axes first: displacements (3, n1, n2, n3),
# strains and stresses in Voigt form (6, n1, n2, n3), stiffnesses (6, 6, n1, n2, n3), so that the
# FFTs run over the trailing, contiguous axes. Voigt strains and stresses (6 components, not 9)
# keep each operator product at 3 + 6 + 6 + 3 FFTs.
_VOIGT = np.array([[0, 5, 4], [5, 1, 3], [4, 3, 2]])  # tensor (i, j) -> Voigt index
_SHEAR = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])  # engineering shears


def _strain(u, d):
    """The Voigt strain (6, ...) of the rotated gradient ``D u`` of a (3, ...) displacement."""
    uh = jnp.fft.rfftn(u, axes=(1, 2, 3))
    i, j = np.array(_PAIRS).T
    eh = 0.5 * (uh[i] * d[j] + uh[j] * d[i]) * _SHEAR.reshape((6,) + (1,) * (u.ndim - 1))
    return jnp.fft.irfftn(eh, s=u.shape[1:], axes=(1, 2, 3))


def _divergence(sigma, d):
    """``D^T sigma``, the adjoint of the gradient: ``sum_j D_j^T sigma_ij`` of a Voigt stress (6, ...)."""
    sh = jnp.fft.rfftn(sigma, axes=(1, 2, 3))
    div = [sum(sh[_VOIGT[i, j]] * jnp.conj(d[j]) for j in range(3)) for i in range(3)]
    return jnp.fft.irfftn(jnp.stack(div), s=sigma.shape[1:], axes=(1, 2, 3))


def _stress(stiffness, strain):
    """``C strain`` of a Voigt stiffness (6, 6, ...) and a Voigt strain (6, ...) or (6,)."""
    if strain.ndim == 1:
        return jnp.einsum("ab...,b->a...", stiffness, strain)
    return jnp.einsum("ab...,b...->a...", stiffness, strain)


@partial(jax.jit, static_argnames=("rtol", "max_steps"))
def _effective(stiffness, lengths, rtol, max_steps):
    stiffness = jnp.moveaxis(stiffness, (3, 4), (0, 1))
    grid = stiffness.shape[2:]
    # Solved in units of the mean stiffness and the mean voxel side, so that the residual and the
    # displacement are of order one: lineax's CG compares each entry of the residual with
    # atol + rtol * |that entry of the right-hand side| (and each entry of its step with the
    # same of the solution), which needs an atol in those units (entries of the right-hand side
    # are zero wherever the field is uniform). The result does not depend on either scale, so
    # they carry no gradient.
    scale = jax.lax.stop_gradient(jnp.mean(jnp.trace(stiffness)) / 6.0)
    h = jax.lax.stop_gradient(jnp.mean(lengths / jnp.asarray(grid)))
    unit = stiffness / scale
    d = gradient_symbol(grid, lengths / h)
    structure = jax.ShapeDtypeStruct((3,) + grid, stiffness.dtype)
    operator = lx.FunctionLinearOperator(lambda u: _divergence(_stress(unit, _strain(u, d)), d), structure,
                                         tags=(lx.symmetric_tag, lx.positive_semidefinite_tag))
    # Preconditioned by the inverse of D^T D (a Laplacian per component: 1 / |d|^2 per
    # frequency), which makes the iteration count depend on the stiffness contrast, not on the
    # grid: the displacement form of the Galerkin projection scheme.
    # It does not change the solution, so it carries no gradient (lineax takes none through it).
    d2 = jax.lax.stop_gradient(jnp.sum(jnp.abs(d) ** 2, axis=0))
    d2_inv = jnp.where(d2 > 1e-12, 1.0 / jnp.where(d2 > 1e-12, d2, 1.0), 0.0)
    laplacian_inv = lx.FunctionLinearOperator(
        lambda r: jnp.fft.irfftn(jnp.fft.rfftn(r, axes=(1, 2, 3)) * d2_inv, s=grid, axes=(1, 2, 3)), structure,
        tags=(lx.symmetric_tag, lx.positive_semidefinite_tag))
    solver = lx.CG(rtol=rtol, atol=rtol, max_steps=max_steps)

    def one(macro):  # a Voigt macroscopic strain (6,)
        rhs = -_divergence(_stress(unit, macro), d)
        sol = lx.linear_solve(operator, rhs, solver, options={"preconditioner": laplacian_inv}, throw=False)
        strain = macro.reshape((6,) + (1,) * len(grid)) + _strain(sol.value, d)
        mean = jnp.mean(_stress(stiffness, strain), axis=(1, 2, 3))
        return mean, sol.result == lx.RESULTS.successful, sol.stats["num_steps"]

    columns, ok, steps = jax.vmap(one)(jnp.eye(6))
    return columns.T, jnp.all(ok), jnp.max(steps)


def effective_stiffness(stiffness, lengths=(1.0, 1.0, 1.0), rtol: float = DEFAULT_RTOL, max_steps: int = 2000,
                        info: bool = False):
    """The effective 6x6 (Voigt) stiffness of the periodic voxel field ``stiffness``
    ((n1, n2, n3, 6, 6), each voxel's stiffness in the world frame) over a box of side
    ``lengths``. Differentiable with respect to ``stiffness`` (``jax.grad``, ``jax.jvp``) and
    jittable; under ``vmap`` it solves a batch of fields.

    Raises ``ValueError`` for a field of the wrong shape, non-finite entries or non-positive
    lengths (where the field is concrete), and ``RuntimeError`` when conjugate gradients do not
    reach ``rtol`` in ``max_steps`` iterations (where the result is concrete: not under ``jit`` or
    ``vmap``). With ``info``, returns ``(C, iterations)``: the most conjugate-gradient iterations
    of the six load cases.
    """
    require_x64("effective_stiffness")
    shape = tuple(np.shape(stiffness))
    if len(shape) != 5 or shape[3:] != (6, 6) or min(shape[:3]) < 1:
        raise ValueError(f"stiffness: expected a (n1, n2, n3, 6, 6) voxel field of Voigt stiffnesses, "
                         f"got shape {shape}")
    lengths = jnp.asarray(lengths, dtype=jnp.float64)
    bad = _concrete(lengths) and not bool(jnp.all(jnp.isfinite(lengths) & (lengths > 0)))
    if lengths.shape != (3,) or bad:
        raise ValueError(f"lengths: expected three positive box sides, got {np.asarray(lengths).tolist()}")
    if _concrete(stiffness) and not np.all(np.isfinite(np.asarray(stiffness))):
        raise ValueError("stiffness: the field holds NaN or infinite entries")
    c, ok, steps = _effective(jnp.asarray(stiffness, dtype=jnp.float64), lengths, float(rtol), int(max_steps))
    if _concrete(ok) and not bool(ok):
        raise RuntimeError(f"effective_stiffness: conjugate gradients did not reach rtol {rtol:g} in {max_steps} "
                           "iterations (a very high stiffness contrast, or a voxel stiffness that is not "
                           "positive definite); raise max_steps or rtol")
    return (c, steps) if info else c


# -- the RVE on a voxel grid ---------------------------------------------------------------------

#: The voxel block (about 1,024 voxels) that the voxelisation handles at a time: each block meets
#: only the yarns whose box it reaches (:data:`NEAR_CAPACITY`).
VOXEL_BLOCK = (8, 8, 16)

#: The share of a group's yarns that one voxel block takes in one pass of the broad phase (its
#: buffer: a block that meets more takes more passes; ``None`` in :func:`voxelise` does every
#: block against every yarn).
NEAR_CAPACITY = 0.5


def bond_matrix(rotation):
    """The 6x6 (Voigt) stress transformation of ``rotation`` (columns: the local axes in the world
    frame): ``sigma_world = M @ sigma_local``, so a local stiffness ``c`` is ``M @ c @ M.T`` in the
    world frame (engineering shear strains transform by ``M^-T``)."""
    i, j = np.array(_PAIRS).T
    shear = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    r = rotation
    return r[i][:, i] * r[j][:, j] + shear * (r[i][:, j] * r[j][:, i])


def fibre_stiffness(local, axis):
    """The stiffness ``local`` (6x6, transversely isotropic about its axis 1) with its axis 1 turned
    onto the unit vector ``axis``. The other two local axes follow from the world axis least
    aligned with ``axis``; a transversely isotropic stiffness does not depend on that choice."""
    helper = jnp.eye(3)[jnp.argmin(jnp.abs(jax.lax.stop_gradient(axis)))]
    b = helper - jnp.dot(helper, axis) * axis
    b = b / jnp.linalg.norm(b)
    m = bond_matrix(jnp.stack([axis, b, jnp.cross(axis, b)], axis=1))
    return m @ local @ m.T


#: The voxel side of the default grid (:func:`grid_shape`), in smallest section radii: the grid
#: that the issue's cost figure names for layer-to-layer-32 (128 x 64 x 28 voxels), within about
#: 3% of CalculiX on the orthogonal preset (docs/homogenise.md).
DEFAULT_VOXEL_SIDE = 1.25


def grid_shape(lo, hi, side: float) -> tuple:
    """The voxel counts of a grid over the box ``[lo, hi]`` with voxels of about ``side`` (no
    larger), each count even and at least 2 (the rotated scheme's checkerboard modes are then
    the Nyquist modes, which it handles)."""
    if not np.isfinite(side) or side <= 0:
        raise ValueError(f"side: the voxel side must be > 0, got {side}")
    lengths = np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)
    return tuple(int(max(2, 2 * np.ceil(length / side / 2 - 1e-9))) for length in lengths)


def voxel_centres(lo, hi, shape, counts=None):
    """The centres of the ``shape`` voxels of the box ``[lo, hi]``, shape + (3,); with ``counts``
    (at least ``shape``), that many per axis at the same spacing, running on past ``hi``."""
    lo, hi = jnp.asarray(lo, dtype=jnp.float64), jnp.asarray(hi, dtype=jnp.float64)
    counts = shape if counts is None else counts
    axes = [lo[a] + (jnp.arange(m) + 0.5) * (hi[a] - lo[a]) / n for a, (n, m) in enumerate(zip(shape, counts))]
    return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)


class VoxelField(NamedTuple):
    """The RVE on a voxel grid: ``stiffness`` (shape + (6, 6), world frame) and ``fraction``
    (shape), the yarn fraction of each voxel."""

    stiffness: jax.Array
    fraction: jax.Array


def _yarn_fields(yarns, refs, axis, period, points, width, images):
    """For each of ``yarns`` (batched, transverse ``axis`` of ``period``; ``refs`` their transverse
    positions) and each point: the yarn fraction (a linear ramp of the signed distance over
    ``width``, 1/2 on the surface) and the fibre direction at the foot of the point, from the
    nearest periodic image (transversely, and over the x3 ``images``)."""
    from . import projection as proj

    def one_yarn(yarn, ref):
        def one_point(p):
            def one_image(shift):
                q = proj.wrap_transverse(p + shift, ref, axis, period)
                u, _ = proj.project(yarn, q)
                return proj.signed_distance_at(yarn, q, u), yarn.spine.tangent(u)

            sd, t = jax.vmap(one_image)(images)
            k = jnp.argmin(sd)
            return jnp.clip(0.5 - sd[k] / width, 0.0, 1.0), t[k]

        return jax.vmap(one_point)(points)

    return jax.vmap(one_yarn)(yarns, refs)


def _sums(g, yarns, refs, valid, stiffness, lengths, points, width, images):
    """Over ``yarns`` of group ``g`` (those with ``valid`` 1): at each point the sum of their yarn
    fractions (n,) and of their stiffnesses turned onto their fibre directions and weighted by
    those fractions (n, 6, 6)."""
    f, t = _yarn_fields(yarns, refs, g.transverse_axis, lengths[g.transverse_axis], points, width, images)
    f = f * valid[:, None]
    turned = jax.vmap(lambda ck, tk: jax.vmap(lambda tp: fibre_stiffness(ck, tp))(tk))(stiffness, t)
    return jnp.sum(f, axis=0), jnp.einsum("kn,knab->nab", f, turned)


def _mix(total, weighted, resin):
    """The stiffness (n, 6, 6) of points where yarns of total fraction ``total`` (n,) give the
    fraction-weighted stiffness ``weighted`` (n, 6, 6): the resin where no yarn is, the yarns
    mixed by their fractions (scaled down to a total of one where the ramps of two yarns
    overlap). Returns it and the yarn fraction."""
    scale = jnp.where(total > 1.0, 1.0 / jnp.where(total > 1.0, total, 1.0), 1.0)
    return (1.0 - total * scale)[:, None, None] * resin + scale[:, None, None] * weighted, total * scale


def _near_block(rve, g, points, reach, images):
    """(n_g,) bool: yarn k of group ``g`` may come within ``reach`` of a point of the block
    ``points`` (its box grown by ``reach`` meets the block's box, for any transverse or x3
    image); a superset of the yarns that matter there."""
    ax = g.transverse_axis
    lo, hi = rve.yarn_boxes(g)
    lo, hi = lo - reach, hi + reach
    shifts = jnp.asarray([[s * rve.lengths[ax] if a == ax else 0.0 for a in range(3)] for s in (-1.0, 0.0, 1.0)])
    shifts = (shifts[:, None, :] + images[None, :, :]).reshape(-1, 3)
    p_lo, p_hi = jnp.min(points, axis=0) + shifts, jnp.max(points, axis=0) + shifts  # (n_shifts, 3)
    meets = (p_hi[None] >= lo[:, None]) & (p_lo[None] <= hi[:, None])  # (n_g, n_shifts, 3)
    meets = meets.at[:, :, 1 - ax].set(True)  # along its running axis a yarn spans the period
    return jnp.any(jnp.all(meets, axis=2), axis=1)


def _block_stiffness(rve, points, width, images, resin, yarn_stiffness, capacity):
    """:func:`_mix` at the block ``points``, against the yarns whose box the block reaches, or
    against every yarn where ``capacity`` is None. The near yarns of each group are gathered
    ``capacity`` times its size at a time, in as many passes as the block needs (a pass it does
    not need is skipped), so that the compiled block holds one copy of the projections per
    group. The same values either way: a yarn left out has fraction 0 there."""
    n = points.shape[0]
    sums = (jnp.zeros(n, points.dtype), jnp.zeros((n, 6, 6), points.dtype))
    reach = None
    if capacity is not None:
        reach = width + jnp.max(jnp.stack([jnp.max(jnp.abs(g.yarns.section.a)) + jnp.max(jnp.abs(g.yarns.section.b))
                                           for g in rve.groups])) * 0.25
    for g, c in zip(rve.groups, yarn_stiffness):
        refs = g.transverse_reference()
        if capacity is None:  # one pass over every yarn
            k, order, count = g.n, jnp.arange(g.n), g.n
        else:
            k = max(1, min(g.n, int(np.ceil(capacity * g.n))))
            mask = jax.lax.stop_gradient(_near_block(rve, g, points, reach, images))
            order, count = jnp.nonzero(mask, size=-(-g.n // k) * k, fill_value=0)[0], jnp.sum(mask)

        def one_pass(start, sums, g=g, c=c, refs=refs, order=order, count=count, k=k):
            idx = jax.lax.dynamic_slice_in_dim(order, start, k)
            valid = (start + jnp.arange(k) < count).astype(points.dtype)
            yarns = jax.tree.map(lambda a: a[idx], g.yarns)
            part = _sums(g, yarns, refs[idx], valid, c[idx], rve.lengths, points, width, images)
            return sums[0] + part[0], sums[1] + part[1]

        sums = in_passes(one_pass, sums, count, k, -(-g.n // k))
    return _mix(*sums, resin)


def _blocks(shape):
    """The block sides (each at most :data:`VOXEL_BLOCK`'s, dividing the padded grid evenly) and
    the padded grid."""
    block = tuple(int(np.ceil(n / np.ceil(n / t))) for n, t in zip(shape, VOXEL_BLOCK))
    return block, tuple(int(np.ceil(n / b)) * b for n, b in zip(shape, block))


@partial(jax.jit, static_argnames=("shape", "capacity"))
def _field(rve, lo, hi, shape, resin, yarn_stiffness, capacity):
    """:func:`voxelise`'s work in one compiled function: the voxel centres in blocks of about
    :data:`VOXEL_BLOCK` through ``lax.map`` (one block's program, whatever the grid)."""
    width = jnp.prod((hi - lo) / jnp.asarray(shape)) ** (1.0 / 3.0)
    shifts = (0.0, 1.0, -1.0) if rve.periodic_x3 else (0.0,)
    images = jnp.stack([jnp.zeros(3).at[2].set(s * (hi[2] - lo[2])) for s in shifts])
    block, padded = _blocks(shape)
    centres = voxel_centres(lo, hi, shape, padded)
    split = (padded[0] // block[0], block[0], padded[1] // block[1], block[1], padded[2] // block[2], block[2])
    points = centres.reshape(split + (3,)).transpose(0, 2, 4, 1, 3, 5, 6).reshape(-1, int(np.prod(block)), 3)
    stiffness, fraction = jax.lax.map(
        lambda p: _block_stiffness(rve, p, width, images, resin, yarn_stiffness, capacity), points)

    def grid(x):  # blocks back to the grid, padding cut off
        full = x.reshape(split[::2] + block + x.shape[2:])
        full = full.transpose((0, 3, 1, 4, 2, 5) + tuple(range(6, full.ndim))).reshape(padded + x.shape[2:])
        return full[: shape[0], : shape[1], : shape[2]]

    return grid(stiffness), grid(fraction)


def voxelise(rve, materials, shape, lo=None, hi=None, capacity: float | None = NEAR_CAPACITY) -> VoxelField:
    """The RVE's stiffness on the periodic grid of ``shape`` voxels over the box ``[lo, hi]``
    (default the RVE's box). Per voxel centre, each yarn's fraction is ``clip(1/2 - d / w, 0, 1)``
    of its signed distance ``d`` (to Eq. 5's section contour, negative inside) over ``w``, the
    geometric mean of the voxel sides (the share of a voxel that a plane interface along the
    grid cuts off); the yarn stiffness of its family (``materials``,
    :class:`jaxweave.materials.Materials`) is turned onto the spine tangent at the point's foot
    and mixed with the resin by those fractions. Differentiable with respect to the RVE's
    geometry (and its box). Returns a :class:`VoxelField`.

    The grid is done in blocks of about :data:`VOXEL_BLOCK` voxels, each against the yarns whose
    box it reaches (a broad phase: ``capacity`` of each group's yarns at a time, in as many
    passes as the block needs; ``None``: every block against all). The values do not depend on
    it; under ``vmap`` over RVEs pass ``None``, since there every pass runs in every RVE."""
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"shape: expected three positive voxel counts, got {shape}")
    lo = jnp.asarray(rve.lo if lo is None else lo, dtype=jnp.float64)
    hi = jnp.asarray(rve.hi if hi is None else hi, dtype=jnp.float64)
    if _concrete((lo, hi)) and not bool(jnp.all(hi > lo)):
        raise ValueError(f"lo, hi: the box must have positive sides, got {lo.tolist()} .. {hi.tolist()}")
    yarn_stiffness = [jnp.asarray(np.stack([materials.of_family(int(f)).stiffness() for f in g.family]))
                      for g in rve.groups]
    resin = jnp.asarray(materials.resin.stiffness())
    if capacity is not None and not 0 < capacity <= 1:
        raise ValueError(f"capacity: the share of yarns a voxel block may meet must be in (0, 1], got {capacity}")
    stiffness, fraction = _field(rve, lo, hi, shape, resin, yarn_stiffness, capacity)
    return VoxelField(stiffness, fraction)


def homogenise_fft(rve, materials, shape=(32, 32, 16), lo=None, hi=None, rtol: float = DEFAULT_RTOL,
                   max_steps: int = 2000, capacity: float | None = NEAR_CAPACITY):
    """The effective 6x6 (Voigt) stiffness of the RVE by :func:`effective_stiffness` on its
    :func:`voxelise` field: periodic in all three directions over the box ``[lo, hi]`` (default
    the RVE's box; pass the mesh's box, which has a resin layer above and below an untrimmed RVE,
    to compare with the CalculiX route). Differentiable with respect to the RVE's geometry, so
    with respect to the weave parameters it is built from. ``capacity``: :func:`voxelise`'s."""
    lo = jnp.asarray(rve.lo if lo is None else lo, dtype=jnp.float64)
    hi = jnp.asarray(rve.hi if hi is None else hi, dtype=jnp.float64)
    field = voxelise(rve, materials, shape, lo, hi, capacity)
    return effective_stiffness(field.stiffness, lengths=hi - lo, rtol=rtol, max_steps=max_steps)
