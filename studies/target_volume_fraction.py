"""Gradient-based fibre volume fraction targeting (issue 7, study 2).

Question: how tightly must a fabric be woven (yarn pitch) for the composite to reach a target
fibre volume fraction (0.50, 0.55, 0.60), given tows of known section and packing fraction?

Model. The knob is the in-plane density ratio ``s``: the warp and weft spacings become ``s``
times their nominal values while the yarns keep their nominal sections. Once the spacing is
below a yarn's width, neighbours overlap laterally; the **smooth contact-free variant**
(:func:`jaxweave.smooth_contact_free`, paper 2.6) flattens them against each other, so that the
yarn volume, and with it the fibre volume fraction ``sum(packing * yarn volume) / box volume``,
is a differentiable function of ``s`` through the contact solve. The input paths are TexGen-style
splines through the crossings (``path="spline"``), which interpenetrate; the contact solve is what
makes them contact-free.

Constraints that keep the sections physical: ``s`` stays in ``[s_min, s_max]`` (default 0.8 to
1.5), and a solution is refused if any section is flattened below ``min_scale`` (default 0.5) of
its nominal radius anywhere.

Solvers, on the same function ``VF(s) - target``:

* **gradient-based**: safeguarded Newton, ``s <- s - f / f'`` with ``f'`` from
  ``jax.value_and_grad`` through the contact solve, kept inside the bracket where ``f`` changes
  sign (a step that leaves it is replaced by bisection);
* **baseline**: plain bisection on the value alone (derivative-free).

Both stop when ``|VF - target| <= tol`` (default 1e-5). Each reports evaluations and wall time.

Run ``python studies/target_volume_fraction.py`` (a small cross-ply stack, a few minutes) or
``python studies/target_volume_fraction.py --preset orthogonal`` (the documented full-size run).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxweave as jw  # noqa: E402
from jaxweave.properties import fibre_volume_fraction  # noqa: E402


def cross_ply(packing: float = 0.8) -> jw.Weave:
    """A small 3D stack for tests and the quick run: 2 warp layers of 2 yarns, and 2 stacks of
    straight wefts below, between and above them (10 yarns). Two of everything per period, so
    that no yarn can touch its own periodic image (contacts are found between distinct yarns)."""
    return jw.Weave(
        coding=[["0-", "0-"], ["0+", "0+"], ["1+", "1+"]] * 2,
        n_layers=2,
        weft_stack=[0, 0, 0, 1, 1, 1],
        warp_width=0.9,
        warp_height=0.2,
        weft_width=0.9,
        weft_height=0.2,
        layer_spacing=0.4,
        packing={"warp": packing, "weft": packing, "binder": packing},
        name="cross-ply",
        description="2 warp layers, straight wefts below, between and above them.",
    )


def weave_for(name: str, packing: float) -> jw.Weave:
    if name == "cross-ply":
        return cross_ply(packing)
    return replace(jw.preset(name), packing={"warp": packing, "weft": packing, "binder": packing})


@dataclass
class Problem:
    """What the objective needs: the weave, its nominal parameters, the static contact data
    (candidate pairs, node grid, offset) and the bracket of compaction ratios."""

    weave: jw.Weave
    params: jw.WeaveParams
    contact: jw.InflateResult
    s_min: float
    s_max: float


def spaced(params: jw.WeaveParams, s) -> jw.WeaveParams:
    """The parameters with the warp and weft spacings scaled by ``s`` (sections unchanged)."""
    return eqx.tree_at(
        lambda q: (q.warp_spacing, q.weft_spacing), params, (params.warp_spacing * s, params.weft_spacing * s)
    )


def make_problem(weave: jw.Weave, s_min: float = 0.8, s_max: float = 1.5) -> Problem:
    """The contact data (candidate pairs, node grid, offset) is taken at the densest state, where
    the most pairs touch, and kept for every ``s``."""
    if not 0 < s_min < 1 <= s_max:
        raise ValueError(f"s_min, s_max: need 0 < s_min < 1 <= s_max, got {s_min}, {s_max}")
    p0 = jw.default_params(weave)
    dense = jw.build_rve(weave, spaced(p0, s_min), path="spline")
    contact = jw.inflate_until_contact(dense)
    return Problem(weave, p0, contact, s_min, s_max)


def contact_free_rve(problem: Problem, s):
    rve = jw.build_rve(problem.weave, spaced(problem.params, s), path="spline")
    ct = problem.contact
    return jw.smooth_contact_free(rve, ct.pairs, ct.grid, ct.offset)


def objective(problem: Problem):
    """``(value(s), value_and_grad(s))``, both jitted: ``VF(s)`` of the smooth contact-free RVE."""

    def vf(s):
        return fibre_volume_fraction(contact_free_rve(problem, s))

    return jax.jit(vf), jax.jit(jax.value_and_grad(vf))


class Counted:
    """Wraps a function of a float, counting calls and recording ``(s, output)``."""

    def __init__(self, fn):
        self.fn, self.calls = fn, []

    def __call__(self, s: float):
        out = self.fn(jnp.asarray(s, dtype=float))
        out = jax.tree.map(float, out)
        self.calls.append((float(s), out))
        return out


def newton(value_and_grad, target: float, lo: float, hi: float, tol: float, x0: float = 1.0, max_evals: int = 50):
    """Safeguarded Newton on ``VF(s) - target`` (VF decreasing in ``s``). Returns ``(s, vf, evals)``."""
    x = float(np.clip(x0, lo, hi))
    for n in range(1, max_evals + 1):
        v, g = value_and_grad(x)
        r = v - target
        if abs(r) <= tol:
            return x, v, n
        # Keep the bracket [lo, hi] with r(lo) > 0 > r(hi); a step leaving it is a bisection.
        lo, hi = (x, hi) if r > 0 else (lo, x)
        step = x - r / g if g != 0 else np.nan
        x = step if lo < step < hi else 0.5 * (lo + hi)
    raise RuntimeError(f"newton: no convergence in {max_evals} evaluations (last VF {v:.6f})")


def bisection(value, target: float, lo: float, hi: float, tol: float, max_evals: int = 100):
    """Bisection on ``VF(s) - target`` (VF decreasing in ``s``). Returns ``(s, vf, evals)``."""
    for n in range(1, max_evals + 1):
        x = 0.5 * (lo + hi)
        v = value(x)
        if abs(v - target) <= tol:
            return x, v, n
        lo, hi = (x, hi) if v > target else (lo, x)
    raise RuntimeError(f"bisection: no convergence in {max_evals} evaluations (last VF {v:.6f})")


def check_solution(problem: Problem, s: float, min_scale: float) -> dict:
    """Contact-freeness and section flattening of the solution: the largest penetration between
    candidate pairs (dense random surface samples, :func:`jaxweave.surface_penetration`) and the
    smallest radial scale of any section."""
    rve = contact_free_rve(problem, jnp.asarray(s))
    depth, dmin = jw.surface_penetration(rve, problem.contact.pairs, n_samples=4000, seed=0)
    scale = min(float(jnp.min(g.yarns.section.scale)) for g in rve.groups)
    r_min = jw.build_rve(problem.weave, spaced(problem.params, s), path="spline").min_radius()
    out = {
        "max_penetration": float(np.max(depth, initial=0.0)),
        "max_penetration_over_min_radius": float(np.max(depth, initial=0.0)) / r_min,
        "min_gap": float(np.min(dmin, initial=np.inf)),
        "min_section_scale": scale,
    }
    if scale < min_scale:
        raise ValueError(
            f"target needs sections flattened to {scale:.3f} of their radius (< min_scale {min_scale}); "
            "lower the target or raise the packing"
        )
    return out


def solve_targets(problem: Problem, targets, tol: float = 1e-5, min_scale: float = 0.5, baseline: bool = True):
    value, value_and_grad = objective(problem)
    t0 = time.perf_counter()
    # Compile both before any timing, with the argument type the solvers pass (Counted).
    vf_bounds = (Counted(value)(problem.s_max), Counted(value)(problem.s_min))
    Counted(value_and_grad)(1.0)
    compile_s = time.perf_counter() - t0
    rows = []
    for target in targets:
        if not vf_bounds[0] + tol < target < vf_bounds[1] - tol:
            raise ValueError(
                f"target {target}: not reachable with s in [{problem.s_min}, {problem.s_max}] "
                f"(VF spans {vf_bounds[0]:.4f} to {vf_bounds[1]:.4f})"
            )
        row = {"target": target}
        fg = Counted(value_and_grad)
        t = time.perf_counter()
        s, v, n = newton(fg, target, problem.s_min, problem.s_max, tol)
        row["newton"] = {"s": s, "vf": v, "error": v - target, "evals": n, "wall_s": time.perf_counter() - t}
        if baseline:
            f = Counted(value)
            t = time.perf_counter()
            sb, vb, nb = bisection(f, target, problem.s_min, problem.s_max, tol)
            row["bisection"] = {"s": sb, "vf": vb, "error": vb - target, "evals": nb, "wall_s": time.perf_counter() - t}
            row["evals_ratio"] = nb / n
            row["wall_ratio"] = row["bisection"]["wall_s"] / row["newton"]["wall_s"]
        row["solution"] = check_solution(problem, s, min_scale)
        rows.append(row)
    return {"vf_range": vf_bounds, "compile_s": compile_s, "targets": rows}


def main(argv=None) -> int:
    from jaxweave._cache import enable_compilation_cache

    enable_compilation_cache()  # the persistent compilation cache (jaxweave._cache)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="cross-ply", help="a jaxweave preset, or cross-ply (default, small)")
    ap.add_argument("--packing", type=float, default=0.8, help="fibre packing fraction of every tow (default 0.8)")
    ap.add_argument("--targets", type=float, nargs="+", default=[0.50, 0.55, 0.60])
    ap.add_argument("--tol", type=float, default=1e-5, help="stop when |VF - target| <= tol")
    ap.add_argument("--s-min", type=float, default=0.8, help="densest spacing ratio tried")
    ap.add_argument("--s-max", type=float, default=1.5, help="loosest spacing ratio tried")
    ap.add_argument("--min-scale", type=float, default=0.5)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--json", help="write the results to this file")
    args = ap.parse_args(argv)
    try:
        weave = weave_for(args.preset, args.packing)
        t = time.perf_counter()
        problem = make_problem(weave, args.s_min, args.s_max)
        setup_s = time.perf_counter() - t
        out = solve_targets(problem, args.targets, args.tol, args.min_scale, not args.no_baseline)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out.update(preset=args.preset, packing=args.packing, tol=args.tol, n_yarns=weave.n_yarns, setup_s=setup_s)
    print(f"{args.preset}: {weave.n_yarns} yarns, packing {args.packing}, VF over s in "
          f"[{args.s_min}, {args.s_max}]: {out['vf_range'][1]:.4f} to {out['vf_range'][0]:.4f}; "
          f"setup {setup_s:.1f} s, compile {out['compile_s']:.1f} s")
    for row in out["targets"]:
        nw, sol = row["newton"], row["solution"]
        line = (f"target {row['target']:.2f}: s = {nw['s']:.5f}, VF error {nw['error']:+.1e}, "
                f"Newton {nw['evals']} evals {nw['wall_s']:.1f} s")
        if "bisection" in row:
            bs = row["bisection"]
            line += (f" | bisection {bs['evals']} evals {bs['wall_s']:.1f} s"
                     f" | ratio evals {row['evals_ratio']:.1f}x, wall {row['wall_ratio']:.1f}x")
        line += (f" | max penetration {sol['max_penetration_over_min_radius']:.1e} r_min, "
                 f"min section scale {sol['min_section_scale']:.3f}")
        print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
