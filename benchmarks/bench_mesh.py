"""Wall time per stage and peak memory of the volume mesh (robust route, pytetwild).

    .venv/bin/python benchmarks/bench_mesh.py [PRESET | CONFIG.toml ...] [--envelope E ...] [--threads N]
        [--size H] [--offset D] [--opt-iter K] [--time-limit S] [--fit volume|surface|none]
        [--mesher tetwild|gmsh|both] [--surface-ns NS] [--surface-levels L] [--wedge-angle DEG]

For each envelope (as a fraction of the smallest section radius; it sets the tet count) the
whole `mesh_weave` pipeline runs once: geometry, contact-free inflate, contacts, tetrahedra
(fTetWild in a child process), fibre frames, checks and periodic equations. Peak memory is the
largest resident set of this process and of the mesher child (getrusage). The geometry stages
are compiled on the first pass; their times on later passes are the post-compile ones.
With ``--mesher gmsh`` (the periodic route) the envelope is unused: one pass, the surface stage
at ``--surface-ns`` / ``--surface-levels`` filled by gmsh. ``--mesher both`` runs each preset by
both routes (fTetWild at the first envelope), one after the other in this process, and ends with
a table of the two side by side: tets, q min, tets below 0.2, x1 / x2 face nodes with their
periodic partner, and the seconds of each stage.
"""

from __future__ import annotations

import argparse
import resource
import time

import jax

jax.config.update("jax_enable_x64", True)

import jaxweave as jw
from jaxweave.config import resolve
from jaxweave.mesh.volume import DEFAULT_ENVELOPE, DEFAULT_OPT_ITER, Gmsh, TetWild
from jaxweave.pipeline import mesh_weave


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("presets", nargs="*", default=["layer-to-layer-32"], metavar="preset")
    ap.add_argument("--envelope", type=float, nargs="+", default=[DEFAULT_ENVELOPE],
                    help="fractions of the smallest radius (default: the mesher's)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=float, default=None, help="mesh size in smallest radii (default: the mesher's)")
    ap.add_argument("--offset", type=float, default=None,
                    help="inflate offset in smallest radii (default: mesh_weave's, tied to the envelope)")
    ap.add_argument("--opt-iter", type=int, default=DEFAULT_OPT_ITER, help="fTetWild optimisation passes at most")
    ap.add_argument("--time-limit", type=float, default=1800.0)
    ap.add_argument("--fit", default="volume", choices=("volume", "surface", "none"))
    ap.add_argument("--mesher", default="tetwild", choices=("tetwild", "gmsh", "both"))
    ap.add_argument("--surface-ns", type=int, default=3)
    ap.add_argument("--surface-levels", type=int, default=1)
    ap.add_argument("--gmsh-thresholds", type=float, nargs="+", default=None,
                    help="with --mesher gmsh: gmsh's optimiser threshold of each pass (default: Gmsh's)")
    ap.add_argument("--wedge-angle", type=float, default=None,
                    help="with --mesher gmsh: the surface stage's smallest resin wedge in degrees (0: the strips "
                         "as zipped; default: build_surfaces')")
    args = ap.parse_args(argv)
    routes = ("tetwild", "gmsh") if args.mesher == "both" else (args.mesher,)
    rows = []
    for preset in args.presets:
        for route in routes:
            rows += run(preset, route, args)
    if args.mesher == "both":
        print("\npreset             route     tets        q min  below 0.2  partners x1 / x2        seconds per stage")
        for preset, route, r in rows:
            partners = " / ".join(f"{a}/{b}" for a, b in r["periodic_node_partners"].values()) or "-"
            stages = ", ".join(f"{k} {v:.1f}" for k, v in r["timings_s"].items() if v >= 0.05)
            print(f"{preset:<18} {route:<8} {r['n_tets']:>9,} {r['quality']['min']:>8.3f} "
                  f"{r['quality']['below_0.2']:>10} {partners:>22}  {stages}")


def run(preset, route, args):
    """One preset by one route, at every envelope (the periodic route: once); prints each pass and
    returns ``(preset, route, report)`` per pass."""
    envelopes, fit = (args.envelope[:1], "none") if route == "gmsh" else (args.envelope, args.fit)
    if args.mesher == "both":
        envelopes = args.envelope[:1]
    weave = resolve(preset).weave
    rve = jw.build_rve(weave)
    r_min = min(min(float(g.yarns.section.a.min()), float(g.yarns.section.b.min())) for g in rve.groups)
    print(f"{preset}: {rve.n_yarns} yarns, smallest radius {r_min:.4g}, mesher threads {args.threads}")
    rows = []
    for frac in envelopes:
        t0 = time.perf_counter()
        extra = {} if args.size is None else {"size": args.size * r_min}
        if args.offset is not None:
            extra["offset"] = args.offset * r_min
        if route == "gmsh":
            surfaces = {"ns": args.surface_ns, "levels": args.surface_levels}
            if args.wedge_angle is not None:
                surfaces["wedge_angle"] = args.wedge_angle or None
            options = {"fit": "none" if args.fit == "none" else "volume"}
            if args.gmsh_thresholds:
                options["optimize_thresholds"] = tuple(args.gmsh_thresholds)
            extra.update(mesher=Gmsh(**options), surfaces=surfaces)
        extra.setdefault("mesher", TetWild(envelope=frac * r_min, opt_iter=args.opt_iter, fit=fit))
        out = mesh_weave(weave, threads=args.threads, time_limit=args.time_limit, **extra)
        wall = time.perf_counter() - t0
        r = out.report
        rows.append((preset, route, r))
        own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        stages = ", ".join(f"{k} {v:.1f}" for k, v in r["timings_s"].items())
        setting = "gmsh" if route == "gmsh" else f"envelope {frac:.3f} r"
        print(f"{setting}: {r['n_tets']} tets, {r['n_points']} nodes, total {wall:.1f} s")
        print(f"  stages (s): {stages}")
        print(f"  peak RSS: this process {own:.0f} MiB, mesher child {child:.0f} MiB (largest so far)")
        q, vf = r["quality"], r["volume_fraction"]
        print(
            f"  quality min {q['min']:.3f} p01 {q['p01']:.3f} median {q['median']:.3f}; "
            f"yarn VF geometric {vf['yarn']:.4f} meshed {vf['yarn_meshed']:.4f} "
            f"({vf['yarn_meshed'] / vf['yarn'] - 1:+.2%})",
            flush=True,
        )
        m = r["mesher"]
        if route == "gmsh":
            print(f"  gmsh: {m['surface_nodes']} surface nodes, {m['interior_nodes']} interior; yarns meshed again "
                  f"{m['yarns_meshed_again']}; filled by Delaunay (HXT refused) {m.get('delaunay_regions', [])}; points inserted (region: count) {m.get('points_inserted', {})}; "
                  f"face nodes with their partner {r['periodic_node_partners']}; "
                  f"tets below q 0.2: {r['quality']['below_0.2']}", flush=True)
            for w in r["quality"].get("worst", []):
                print(f"    q {w['q']:.3f} region {w['region']} at {[round(x, 4) for x in w['centre']]}", flush=True)
            if m["fit"] == "volume":
                print(f"  fit volume: yarn volume error as gmsh left it {m['yarn_volume_error_unfitted']:+.2%}, final "
                      f"{m['yarn_volume_error']:+.2e}; {m['fitted_vertices']} of {m['interface_vertices']} yarn/resin "
                      f"nodes moved, volume offset {m['volume_offset_max'] / r_min:.3f} r; gmsh thresholds "
                      f"{m['optimize_thresholds']}, Netgen {m.get('netgen', {})}", flush=True)
        if fit != "none":
            print(f"  fit {fit}: yarn volume error as fTetWild left it {m['yarn_volume_error_unfitted']:+.2%}, "
                  f"on the surfaces {m['yarn_volume_error_fitted']:+.2%}, final {m.get('yarn_volume_error', 0.0):+.2e}; "
                  f"{m['fitted_vertices']} of {m['interface_vertices']} interface vertices moved, "
                  f"largest move {m['max_fit_move'] / r_min:.3f} r, volume offset {m.get('volume_offset_max', 0.0) / r_min:.3f} r",
                  flush=True)
    return rows


if __name__ == "__main__":
    main()
