"""Gradient-based stiffness targeting at a fixed fibre volume fraction (issue 36, item 3).

Question: how should the fibre of a fabric be split between its warp and its weft yarns (their
widths) for the composite to reach a target in-plane anisotropy ``E1 / E2`` while its fibre
volume fraction stays what it is?

Model. The knobs are ``x = (m_warp, m_weft)``, multipliers of the warp and weft yarn widths
(the semi-axes ``warp_a`` and ``weft_a``; heights, spacings and packing kept). The stiffness is
the FFT homogenisation of the RVE (:func:`jaxweave.homogenise_fft`: voxels from the Eq. 5 inside
test, each with its yarn's stiffness turned onto the local fibre direction, the six load cases
solved by conjugate gradients), differentiable with respect to ``x`` through the projections, the
voxel fractions and the solve (implicit differentiation). Two equations in two unknowns:

    E1(x) / E2(x) = R*,    VF(x) = VF(1, 1)   (the nominal fibre volume fraction),

with the target ``R*`` given as a multiple of the nominal ``E1 / E2`` (the nominal ratio depends
on the voxel grid; at a fixed fibre volume fraction the cross-ply reaches about 0.8 to 1.15 of it),

each as a relative residual ``r = value / target - 1``; ``x`` stays in ``[x_min, x_max]`` (default
0.6 to 1.1: widths below their spacing, which the cross-ply's nominal 0.9 of 1.0 allows up to 1.11).
The geometry is the RVE as built: the default cross-ply stack has no contacts at these widths.

Solvers, on the same residuals:

* **gradient-based**: Newton with the exact Jacobian (``jax.jacfwd`` through the FFT solve, one
  evaluation giving the residuals and their Jacobian), the step cut to stay in the box and halved
  while the residual norm grows;
* **baseline**: Nelder-Mead (scipy, derivative-free) on the sum of squared residuals, from the same
  start.

Both stop when every residual is within ``tol`` (default 1e-4). Each reports evaluations and wall
time; the Jacobian at the start is checked against central finite differences.

Run ``python studies/target_stiffness.py`` (the cross-ply stack on 16 x 16 x 16 voxels, a few
minutes) or with ``--shape`` and ``--targets`` of your own. See docs/studies.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.materials import read_materials  # noqa: E402
from jaxweave.properties import fibre_volume_fraction  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from studies.target_volume_fraction import cross_ply  # noqa: E402

MATERIALS = os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "carbon-epoxy.toml")


@dataclass
class Problem:
    """The weave, its nominal parameters, the materials, the voxel grid and the box of ``x``."""

    weave: jw.Weave
    params: jw.WeaveParams
    materials: object
    shape: tuple
    x_min: float = 0.6
    x_max: float = 1.1


def widths(params: jw.WeaveParams, x) -> jw.WeaveParams:
    """The parameters with the warp and weft widths scaled by ``x[0]`` and ``x[1]``."""
    return eqx.tree_at(lambda q: (q.warp_a, q.weft_a), params, (params.warp_a * x[0], params.weft_a * x[1]))


def make_problem(weave: jw.Weave, materials, shape=(16, 16, 16), x_min: float = 0.6, x_max: float = 1.1) -> Problem:
    if not 0 < x_min < 1 < x_max:
        raise ValueError(f"x_min, x_max: need 0 < x_min < 1 < x_max, got {x_min}, {x_max}")
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 2:
        raise ValueError(f"shape: expected three voxel counts >= 2, got {shape}")
    return Problem(weave, jw.default_params(weave), materials, shape, x_min, x_max)


def objective(problem: Problem):
    """``(quantities(x), quantities_and_jacobian(x))``, both jitted: ``(E1, E2, E3, VF)`` of the
    RVE with widths ``x``, and with them their Jacobian (4, 2)."""

    def quantities(x):
        rve = jw.build_rve(problem.weave, widths(problem.params, x))
        s = jnp.linalg.inv(jw.homogenise_fft(rve, problem.materials, problem.shape))
        return jnp.stack([1 / s[0, 0], 1 / s[1, 1], 1 / s[2, 2], fibre_volume_fraction(rve)])

    with_jacobian = jax.jacfwd(lambda x: (quantities(x), quantities(x)), has_aux=True)
    return jax.jit(quantities), jax.jit(lambda x: with_jacobian(x)[::-1])


def residuals(q, ratio: float, vf: float) -> np.ndarray:
    """The relative residuals ``(E1/E2 / ratio - 1, VF / vf - 1)`` of the quantities ``q``."""
    return np.array([q[0] / q[1] / ratio - 1.0, q[3] / vf - 1.0])


def residual_jacobian(q, dq, ratio: float, vf: float) -> np.ndarray:
    """The Jacobian (2, 2) of :func:`residuals` from that of the quantities ``dq`` (4, 2)."""
    return np.stack([(dq[0] / q[1] - q[0] * dq[1] / q[1] ** 2) / ratio, dq[3] / vf])


class Counted:
    """Wraps a function of ``x``, counting its calls (outputs as NumPy)."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, x):
        self.calls += 1
        return jax.tree.map(np.asarray, self.fn(jnp.asarray(x, dtype=float)))


def newton(fun, x0, lo: float, hi: float, tol: float, max_evals: int = 30):
    """Newton on ``fun(x) -> (r, J)`` (residuals, Jacobian) in the box ``[lo, hi]``: a step that
    leaves the box is cut at its wall, and halved while the residual norm grows. Returns
    ``(x, r, evals)``."""
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    r, jac = fun(x)
    evals = 1
    while evals < max_evals:
        if np.max(np.abs(r)) <= tol:
            return x, r, evals
        step = -np.linalg.solve(jac, r)
        inside = np.where(step > 0, (hi - x) / np.where(step > 0, step, 1), (lo - x) / np.where(step < 0, step, 1))
        t = min(1.0, float(np.min(inside)))
        while True:
            trial = np.clip(x + t * step, lo, hi)
            r_new, jac_new = fun(trial)
            evals += 1
            if np.linalg.norm(r_new) < np.linalg.norm(r) or t < 1e-3 or evals >= max_evals:
                break
            t /= 2
        x, r, jac = trial, r_new, jac_new
    if np.max(np.abs(r)) <= tol:
        return x, r, evals
    raise RuntimeError(f"newton: no convergence in {max_evals} evaluations (residuals {r})")


class _Reached(Exception):
    def __init__(self, x, r):
        self.x, self.r = x, r


def nelder_mead(fun, x0, lo: float, hi: float, tol: float, max_evals: int = 400):
    """Nelder-Mead (scipy) on ``sum(fun(x) ** 2)`` in the box, stopped as soon as every residual
    is within ``tol``. Returns ``(x, r, evals)``."""
    from scipy.optimize import minimize

    calls = []

    def f(x):
        r = fun(x)
        calls.append(1)
        if np.max(np.abs(r)) <= tol:
            raise _Reached(np.array(x), r)
        return float(np.sum(r**2))

    try:
        res = minimize(f, np.asarray(x0, dtype=float), method="Nelder-Mead", bounds=[(lo, hi)] * len(x0),
                       options={"maxfev": max_evals, "xatol": 1e-12, "fatol": 0.0})
    except _Reached as done:
        return done.x, done.r, len(calls)
    raise RuntimeError(f"nelder-mead: no convergence in {len(calls)} evaluations (x {res.x}, f {res.fun:.3e})")


def fixed_fraction_ends(grad_vf, lo: float, hi: float) -> list:
    """The two ends, in the box ``[lo, hi]^2``, of the line through ``(1, 1)`` along which the
    fibre volume fraction (gradient ``grad_vf`` there) stays fixed to first order (exactly for
    straight yarns, whose volume is linear in their widths)."""
    d = np.array([grad_vf[1], -grad_vf[0]]) / np.linalg.norm(grad_vf)
    ends = []
    for sign in (1.0, -1.0):
        with np.errstate(divide="ignore"):
            reach = np.where(sign * d > 0, (hi - 1) / (sign * d), np.where(sign * d < 0, (lo - 1) / (sign * d), np.inf))
        ends.append(1.0 + sign * float(np.min(reach)) * d)
    return ends


def jacobian_check(value, value_and_jacobian, x0, h: float = 1e-5) -> float:
    """The largest relative difference between the Jacobian of the quantities at ``x0`` and its
    central finite difference with step ``h``."""
    x0 = np.asarray(x0, dtype=float)
    _, jac = jax.tree.map(np.asarray, value_and_jacobian(jnp.asarray(x0)))
    fd = np.stack([(np.asarray(value(jnp.asarray(x0 + h * e))) - np.asarray(value(jnp.asarray(x0 - h * e)))) / (2 * h)
                   for e in np.eye(len(x0))], axis=1)
    return float(np.max(np.abs(jac - fd) / np.maximum(np.abs(fd), 1e-12 * np.abs(fd).max())))


def solve_targets(problem: Problem, targets, tol: float = 1e-4, baseline: bool = True, check: bool = True) -> dict:
    value, value_and_jacobian = objective(problem)
    x0 = np.ones(2)
    t0 = time.perf_counter()
    q0 = np.asarray(value(jnp.asarray(x0)))  # compiles both before any timing
    _, dq0 = jax.tree.map(np.asarray, value_and_jacobian(jnp.asarray(x0)))
    compile_s = time.perf_counter() - t0
    vf, nominal = float(q0[3]), float(q0[0] / q0[1])
    ends = fixed_fraction_ends(dq0[3], problem.x_min, problem.x_max)
    reach = sorted(float(q[0] / q[1]) / nominal for q in (np.asarray(value(jnp.asarray(e))) for e in ends))
    out = {"nominal": dict(zip(("E1", "E2", "E3", "VF"), q0.tolist())), "compile_s": compile_s,
           "reachable_relative": reach, "targets": []}
    for relative in targets:
        if not reach[0] < relative < reach[1]:
            raise ValueError(f"target {relative}: not reachable at a fixed fibre volume fraction with widths in "
                             f"[{problem.x_min}, {problem.x_max}] (E1/E2 spans {reach[0]:.3f} to {reach[1]:.3f} "
                             "of the nominal one)")
    if check:
        t = time.perf_counter()
        out["jacobian_check"] = {"max_relative_difference": jacobian_check(value, value_and_jacobian, x0),
                                 "wall_s": time.perf_counter() - t}
    for relative in targets:
        ratio = relative * float(q0[0] / q0[1])
        row = {"target_relative": relative, "target_E1_over_E2": ratio, "fixed_VF": vf}

        def with_jacobian(x, ratio=ratio):
            q, dq = jax.tree.map(np.asarray, value_and_jacobian(jnp.asarray(x)))
            return residuals(q, ratio, vf), residual_jacobian(q, dq, ratio, vf)

        fg = Counted(with_jacobian)
        t = time.perf_counter()
        x, r, n = newton(fg, x0, problem.x_min, problem.x_max, tol)
        row["newton"] = {"x": x.tolist(), "residuals": r.tolist(), "evals": n, "wall_s": time.perf_counter() - t}
        if baseline:
            f = Counted(lambda x, ratio=ratio: residuals(np.asarray(value(x)), ratio, vf))
            t = time.perf_counter()
            xb, rb, nb = nelder_mead(f, x0, problem.x_min, problem.x_max, tol)
            row["nelder_mead"] = {"x": xb.tolist(), "residuals": rb.tolist(), "evals": nb,
                                  "wall_s": time.perf_counter() - t}
            row["evals_ratio"] = nb / n
            row["wall_ratio"] = row["nelder_mead"]["wall_s"] / row["newton"]["wall_s"]
        out["targets"].append(row)
    return out


def main(argv=None) -> int:
    from jaxweave._cache import enable_compilation_cache

    enable_compilation_cache()  # the persistent compilation cache (jaxweave._cache)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", type=float, nargs="+", default=[0.9, 1.05],
                    help="E1/E2 targets as multiples of the nominal E1/E2 (default 0.9 1.05)")
    ap.add_argument("--materials", default=MATERIALS, help="materials (TOML, docs/homogenise.md)")
    ap.add_argument("--packing", type=float, default=0.8, help="fibre packing fraction of every tow (default 0.8)")
    ap.add_argument("--shape", default="16,16,16", help="voxel grid N1,N2,N3 (default 16,16,16)")
    ap.add_argument("--tol", type=float, default=1e-4, help="stop when every relative residual is within tol")
    ap.add_argument("--x-min", type=float, default=0.6, help="smallest width multiplier tried")
    ap.add_argument("--x-max", type=float, default=1.1, help="largest width multiplier tried")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-check", action="store_true", help="skip the finite-difference check of the Jacobian")
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args(argv)
    try:
        shape = tuple(int(n) for n in args.shape.split(","))
        problem = make_problem(cross_ply(args.packing), read_materials(args.materials), shape, args.x_min, args.x_max)
        out = solve_targets(problem, args.targets, args.tol, not args.no_baseline, not args.no_check)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out.update(weave="cross-ply", packing=args.packing, shape=list(problem.shape), tol=args.tol)
    nom = out["nominal"]
    print(f"cross-ply on {args.shape} voxels: nominal E1 {nom['E1']:.0f}, E2 {nom['E2']:.0f}, "
          f"E1/E2 {nom['E1'] / nom['E2']:.4f}, fibre VF {nom['VF']:.4f} (kept); compile {out['compile_s']:.1f} s")
    if "jacobian_check" in out:
        print(f"Jacobian against central differences: max relative difference "
              f"{out['jacobian_check']['max_relative_difference']:.1e}")
    for row in out["targets"]:
        nw = row["newton"]
        line = (f"E1/E2 = {row['target_E1_over_E2']:.4f} ({row['target_relative']:g} x nominal): "
                f"widths x {nw['x'][0]:.5f}, {nw['x'][1]:.5f}; residuals {max(abs(v) for v in nw['residuals']):.1e}; "
                f"Newton {nw['evals']} evals {nw['wall_s']:.1f} s")
        if "nelder_mead" in row:
            nm = row["nelder_mead"]
            line += (f" | Nelder-Mead {nm['evals']} evals {nm['wall_s']:.1f} s"
                     f" | ratio evals {row['evals_ratio']:.1f}x, wall {row['wall_ratio']:.1f}x")
        print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
