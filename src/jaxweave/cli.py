"""The ``jaxweave`` command line: ``presets``, ``show``, ``render``, ``geometry``, ``mesh``,
``homogenise``, ``import-texgen``, ``export-texgen`` and ``batch``.

Exit codes: 0 success, 1 failure, 2 bad input (a one-line message naming the field)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from ._cli_base import _finish, _write_atomic, check_out
from ._cli_base import enable_x64 as _enable_x64
from ._cli_texgen import cmd_export_texgen, cmd_import_texgen
from ._progress import progress_reporter, stop_progress


def cmd_presets(args) -> int:
    from .weave import PRESETS

    items = []
    for name, make in PRESETS.items():
        w = make()
        items.append({"name": name, "description": w.description, "n_yarns": w.n_yarns, "families": w.families()})
    if args.json:
        print(json.dumps(items, indent=2))
    else:
        width = max(len(i["name"]) for i in items)
        for i in items:
            print(f"{i['name']:<{width}}  {i['n_yarns']:>3} yarns  {i['description']}")
    return 0


def cmd_show(args) -> int:
    _enable_x64()
    from ._timing import StageTimes
    from .config import dump_config, resolve
    from .pipeline import nominal_rve
    from .properties import summary
    from .weave import Weave

    spec = args.config if args.config is not None else args.preset
    if spec is None:
        raise ValueError("show: give a preset name, a config file, or --config FILE")
    config = resolve(spec)
    if args.dump:
        print(dump_config(config), end="")
        return 0
    if args.out is not None:
        check_out(args.out)
    progress = progress_reporter(args.quiet or args.json, lines=False)
    progress("geometry")
    times = StageTimes()
    weave = config.weave
    with times.stage("build"):
        rve = nominal_rve(weave, path=config.path, trim_x3=config.trim_x3, periodic_x3=config.periodic_x3)
    is_weave = isinstance(weave, Weave)
    with times.stage("summary"):
        info = summary(rve, weave if is_weave else None)
    info["name"] = weave.name
    info["path"] = config.path if is_weave else "texgen"
    if is_weave:
        info["crimp"] = weave.crimp
        info["coding"] = weave.coding_strings()
    else:
        info["notes"] = weave.notes
    stages = times.to_dict()
    info["timings_s"] = {"geometry": round(stages["build"]["wall"] + stages["summary"]["wall"], 3)}
    info["stages_s"] = stages
    files = {}
    summary_path = None
    if args.out is not None:
        os.makedirs(args.out, exist_ok=True)
        summary_path = os.path.join(args.out, "geometry.json")
        if not args.no_png:
            from .plot import render_rve_pictures

            progress("pictures")
            files.update(render_rve_pictures(rve, weave, args.out))
    stop_progress()
    if _finish(info, files, summary_path, args.json):
        return 0
    box = info["box"]
    fam = info["families"]
    print(f"{weave.name}: {weave.description}")
    print(f"  yarns            {info['n_yarns']} (warp {fam['warp']}, weft {fam['weft']}, binder {fam['binder']})")
    print("  box              " + " x ".join(f"[{a:.4g}, {b:.4g}]" for a, b in box))
    print(f"  yarn vol. frac.  {info['yarn_volume_fraction']:.4f}")
    print(f"  fibre vol. frac. {info['fibre_volume_fraction']:.4f}")
    print(f"  min gap          {info['min_gap']:.3e}  (max penetration {info['max_penetration']:.3e})")
    print(f"  crimp            max {info['crimp_max']:.4f}, mean {info['crimp_mean']:.4f}")
    if is_weave:
        who = "warp and weft" if weave.crimp == "both" else "weft and binders"
        meet = "; they meet until made contact-free (jaxweave geometry)" if config.path == "spline" else ""
        print(f"  paths            {config.path}, crimp {weave.crimp} ({who} crimp){meet}")
    print("  contacts         " + ", ".join(f"{k} {v}" for k, v in info["contacts"].items()))
    if is_weave:
        print("  coding           " + "\n                   ".join(" ".join(row) for row in info["coding"]))
    for note in info.get("notes", []):
        print(f"  note             {note}")
    for what, path in files.items():
        print(f"  {what:<16} {os.path.abspath(path)}")
    return 0


def cmd_render(args) -> int:
    """Pictures of a preset or config (the RVE, its weave diagram) or of a mesh folder (two
    sections through the labelled mesh and its quality histogram)."""
    _enable_x64()
    check_out(args.out)
    files = {}
    progress = progress_reporter(args.quiet or args.json, lines=False)
    progress("pictures")
    if os.path.isdir(args.source):
        from .io import read_mesh_vtu
        from .plot import render_mesh

        vtu = os.path.join(args.source, "rve.vtu")
        if not os.path.isfile(vtu):
            raise ValueError(f"source: folder {args.source!r} has no rve.vtu (give a preset, a config file, "
                             "or a folder written by jaxweave mesh)")
        mesh, quality = read_mesh_vtu(vtu)
        os.makedirs(args.out, exist_ok=True)
        title = os.path.basename(os.path.abspath(args.source))
        files["mesh_picture"] = render_mesh(mesh, quality, os.path.join(args.out, "mesh.png"), title=title)
    else:
        from .config import resolve
        from .pipeline import nominal_rve
        from .plot import render_rve_pictures

        config = resolve(args.source)
        weave = config.weave
        rve = nominal_rve(weave, path=config.path, trim_x3=config.trim_x3, periodic_x3=config.periodic_x3)
        os.makedirs(args.out, exist_ok=True)
        files.update(render_rve_pictures(rve, weave, args.out))
    stop_progress()
    if args.json:
        print(json.dumps({"files": files}, indent=2))
        return 0
    for what, path in files.items():
        print(f"{what:<14} {os.path.abspath(path)}")
    return 0


def cmd_geometry(args) -> int:
    _enable_x64()

    from .config import resolve
    from .export import write_yarns_vtu
    from .pipeline import geometry
    from .rve_file import write_rve_json

    check_out(args.out)
    config = resolve(args.preset)
    _cli_overrides(args, config)
    progress = progress_reporter(args.quiet or args.json, lines=False)
    weave = config.weave
    surfaces = None if args.no_surfaces else {"ns": args.surface_ns, "levels": args.surface_levels}
    geo = geometry(weave, path=args.path, offset=args.offset, master=args.master, samples=args.samples,
                   trim_x3=config.trim_x3, periodic_x3=config.periodic_x3, surfaces=surfaces, progress=progress)
    rve, res, info, surf = geo.rve, geo.contact_free.result, geo.info, geo.surface
    os.makedirs(args.out, exist_ok=True)
    files = {"yarn_tubes": write_yarns_vtu(os.path.join(args.out, "yarns.vtu"), res.rve),
             "rve": write_rve_json(os.path.join(args.out, "rve.json"), res.rve)}
    if not args.no_png:
        from .plot import render_contact_free

        progress("picture of the contact-free yarns")
        files["yarns_3d"] = render_contact_free(res, args.out, weave.name)
    if surf is not None:
        from .io import write_surface_vtu

        files["surfaces"] = write_surface_vtu(os.path.join(args.out, "surfaces.vtu"), surf)
        if not args.no_png:
            from .plot import render_surfaces

            busiest = max(surf.forests, key=lambda f: f.n_contact_leaves)
            files["surface_picture"] = render_surfaces(
                surf, busiest, os.path.join(args.out, "surfaces.png"), title=f"{weave.name}: surface stage"
            )
    stop_progress()
    if _finish(info, files, os.path.join(args.out, "geometry.json"), args.json):
        return 0
    cf = info["contact_free"]
    print(f"{weave.name} ({info['path']} paths): {rve.n_yarns} yarns, shrink threshold {res.threshold:.2f}")
    print(f"  nominal      yarn VF {info['nominal']['yarn_volume_fraction']:.4f}, "
          f"max penetration {info['nominal']['max_penetration']:.3e}")
    print(f"  contact-free yarn VF {cf['yarn_volume_fraction']:.4f}, max penetration {cf['max_penetration']:.3e}, "
          f"min distance {cf['min_distance']:.3e}")
    print(f"  deformed nodes {int(res.contact_nodes.sum())}, offset {res.offset:.3g}")
    if "skipped" in info.get("surfaces", {}):
        print(f"  surfaces     skipped: {info['surfaces']['skipped']}")
    for what, path in files.items():
        print(f"  {what:<12} {os.path.abspath(path)}")
    return 0


def _cli_overrides(args, config) -> None:
    """Fill the options left unset on the command line from the config (or its defaults)."""
    if getattr(args, "path", None) is None:
        args.path = config.path
    if getattr(args, "offset", None) is None:
        args.offset = config.offset
    if getattr(args, "master", None) is None:
        args.master = config.master
    if hasattr(args, "size"):
        for key in ("size", "envelope", "bins", "threads", "time_limit", "opt_iter", "memory_limit",
                    "from_surfaces", "surface_ns", "surface_levels", "fit", "mesher"):
            if getattr(args, key) is None:
                setattr(args, key, config.mesh[key])
        args.periodic = config.mesh["periodic"] and not args.no_periodic


def cmd_mesh(args) -> int:
    _enable_x64()
    from .config import check_formats, resolve
    from .io import write_mesh_dir
    from .mesh.volume import Auto, Gmsh, TetWild
    from .pipeline import mesh_weave, nominal_rve

    check_out(args.out)
    for name in ("size", "envelope", "time_limit", "memory_limit"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name.replace('_', '-')}: must be > 0, got {value}")
    config = resolve(args.preset)
    _cli_overrides(args, config)
    if args.mesher != "tetwild" and args.fit == "surface":
        raise ValueError("--fit (mesh.fit): 'surface' is the fTetWild route's (the gmsh route's surface nodes lie on "
                         "the exact yarn surfaces already); give volume or none, or add --mesher tetwild")
    if args.formats is None:
        formats = config.output["formats"]
    else:
        formats = check_formats([f.strip() for f in args.formats.split(",") if f.strip()], "--formats")
    weave = config.weave
    materials = _materials(args.materials)
    progress = progress_reporter(args.quiet or args.json)
    r_min = nominal_rve(weave, path=args.path).min_radius()  # profiles included
    tetwild = TetWild(envelope=args.envelope * r_min, opt_iter=args.opt_iter, fit=args.fit)
    if args.mesher == "tetwild":
        mesher = tetwild
    else:  # --fit surface was refused above
        mesher = Gmsh(fit=args.fit) if args.mesher == "gmsh" else Auto(gmsh=Gmsh(fit=args.fit), tetwild=tetwild)
    options = {
        "size": args.size * r_min,
        "time_limit": args.time_limit,
        "threads": args.threads,
        "memory_limit": args.memory_limit,
        "mesher": mesher,
    }
    use_surfaces = args.from_surfaces or args.mesher != "tetwild"
    surfaces = {"ns": args.surface_ns, "levels": args.surface_levels} if use_surfaces else None
    out = mesh_weave(weave, path=args.path, offset=args.offset, master=args.master, trim_x3=config.trim_x3,
                     periodic_x3=config.periodic_x3,
                     n_bins=args.bins, periodic=args.periodic, progress=progress, surfaces=surfaces, **options)
    progress("writing files")
    files = write_mesh_dir(args.out, out.mesh, out.quality, out.report, out.rve.n_yarns, out.periodic, formats,
                           materials)
    if not args.no_png:
        from .plot import render_mesh

        files["png"] = render_mesh(out.mesh, out.quality, os.path.join(args.out, "mesh.png"), title=weave.name)
    info = dict(out.report, files=files)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    r, q, vf = out.report, out.report["quality"], out.report["volume_fraction"]
    print(f"{weave.name}: {r['n_yarns']} yarns, {r['n_points']} nodes, {r['n_tets']} tetrahedra "
          f"({r['mesher'].get('mesher', 'tetwild')})")
    if r["route"]["fallback"]:
        print(f"  route     fTetWild, as the periodic route refused: {r['route']['fallback']}")
    print(f"  yarn VF   geometric {vf['yarn']:.4f}, meshed {vf['yarn_meshed']:.4f}")
    mesher = r["mesher"]
    if mesher.get("fit", "none") != "none":
        print(f"  fit       {mesher['fit']}: {mesher['fitted_vertices']} of {mesher['interface_vertices']} interface "
              f"vertices moved; yarn volume {mesher['yarn_volume_error_unfitted']:+.2%} as "
              f"{'gmsh' if mesher.get('mesher') == 'gmsh' else 'fTetWild'} left it")
    print(f"  quality   min {q['min']:.3f}, 1st percentile {q['p01']:.3f}, median {q['median']:.3f} (Eq. 6); "
          f"{q['below_0.2']} tets below 0.2")
    if q.get("worst"):
        where = []
        for w in q["worst"][:3]:
            region = f"yarn {w['region']}" if w["region"] else "resin"
            where.append(f"q {w['q']:.3f} in {region} at ({', '.join(f'{x:.4g}' for x in w['centre'])})")
        print("  poorest   " + "; ".join(where))
    partners = r["periodic_node_partners"]
    matched = ", ".join(f"{ax} {m} of {n}" for ax, (m, n) in partners.items())
    print(f"  periodic  {r['periodic_equations']} node equations; face nodes with their partner: {matched}")
    for what, path in files.items():
        print(f"  {what:<9} {os.path.abspath(path)}")
    return 0


def _materials(path):
    from .materials import read_materials

    return None if path is None else read_materials(path)


def _shape(text):
    """``--shape N1,N2,N3`` -> a tuple of three voxel counts (None stays None)."""
    if text is None:
        return None
    try:
        shape = tuple(int(n) for n in text.split(","))
    except ValueError:
        shape = ()
    if len(shape) != 3 or min(shape) < 2:
        raise ValueError(f"--shape: expected three voxel counts >= 2 as N1,N2,N3, got {text!r}")
    return shape


def _homogenise_fft(args, progress) -> dict:
    """``jaxweave homogenise SOURCE --fft``: the FFT route on the geometry ``jaxweave mesh`` meshes."""
    _enable_x64()
    from .config import resolve
    from .pipeline import homogenise_weave_fft

    if args.materials is None:
        raise ValueError("--materials: the FFT route needs a materials file (TOML, docs/homogenise.md)")
    shape = _shape(args.shape)
    if args.voxel is not None and not args.voxel > 0:
        raise ValueError(f"--voxel: must be > 0 (smallest section radii), got {args.voxel}")
    if args.out is not None:
        check_out(args.out)
    config = resolve(args.source)
    res = homogenise_weave_fft(config.weave, _materials(args.materials), shape, args.voxel, path=config.path,
                               offset=config.offset, master=config.master, trim_x3=config.trim_x3,
                               periodic_x3=config.periodic_x3, envelope=config.mesh["envelope"],
                               size=config.mesh["size"], progress=progress)
    res["files"] = {}
    if args.out is not None:
        os.makedirs(args.out, exist_ok=True)
        res["files"]["json"] = os.path.join(args.out, "homogenised_fft.json")
        _write_atomic(res["files"]["json"], json.dumps(res, indent=2) + "\n")
    return res


def cmd_homogenise(args) -> int:
    progress = progress_reporter(args.quiet or args.json)
    if args.fft:
        res = _homogenise_fft(args, progress)
    else:
        from .homogenise import homogenise

        if not os.path.isdir(args.source):
            raise ValueError(f"MESHDIR: no such folder {args.source!r} (give --fft for a preset or config)")
        if args.shape is not None or args.voxel is not None or args.out is not None:
            raise ValueError("--shape, --voxel, --out: options of the FFT route (--fft)")
        res = homogenise(args.source, _materials(args.materials), time_limit=args.time_limit, threads=args.threads,
                         picture=not args.no_png, linear_solver=args.linear_solver, progress=progress)
    stop_progress()
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    e, vf = res["engineering_constants"], res["volume_fraction"]
    if args.fft:
        t = res["timings_s"]
        print(f"{res['preset']}: {'x'.join(map(str, res['shape']))} voxels, FFT in {t['solve']:.1f} s "
              f"(voxels {t['voxelise']:.1f} s); yarn volume fraction {vf['yarn_voxels']:.4f} "
              f"(geometry {vf['yarn_exact']:.4f})")
    else:
        print(f"{res['n_elements']} elements, {res['boundary']}; CalculiX {res['solver']['version']} "
              f"in {res['solver']['wall_s']:.1f} s; yarn volume fraction {1 - vf['resin']:.4f}")
    print("  " + ", ".join(f"{k} {e[k]:.5g}" for k in ("E1", "E2", "E3", "G23", "G13", "G12")))
    print("  " + ", ".join(f"{k} {e[k]:.4f}" for k in ("nu12", "nu13", "nu23")))
    for what, path in res["files"].items():
        print(f"  {what:<5} {os.path.abspath(path)}")
    return 0


def add_batch_arguments(ap: argparse.ArgumentParser) -> None:
    """The batch options (shared by ``jaxweave batch`` and ``studies/batch_dataset.py``)."""
    from .mesh.volume import DEFAULT_ENVELOPE, DEFAULT_SIZE

    ap.add_argument("preset", nargs="?", default="layer-to-layer", help="preset name (default layer-to-layer)")
    ap.add_argument("--n", type=int, default=200, help="number of samples (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="Latin hypercube seed")
    ap.add_argument("--chunk", type=int, default=100, help="samples per vmapped call")
    ap.add_argument("--out", default="out/batch", help="output folder (default out/batch)")
    ap.add_argument("--mesh", type=int, default=0, help="also mesh the first MESH valid samples")
    ap.add_argument("--workers", type=int, default=2, help="local meshing processes")
    ap.add_argument("--scheduler", help="mesh on this dask.distributed scheduler (tcp://host:port)")
    ap.add_argument("--size", type=float, default=DEFAULT_SIZE,
                    help=f"mesh size in smallest radii (default {DEFAULT_SIZE:g})")
    ap.add_argument("--envelope", type=float, default=DEFAULT_ENVELOPE,
                    help=f"fTetWild envelope in smallest radii (default {DEFAULT_ENVELOPE:g})")
    ap.add_argument("--homogenise", nargs="?", const="calculix", choices=("calculix", "fft"),
                    help="calculix (the default): homogenise each meshed sample and add E1 ... nu23 to its row; "
                         "fft: every valid sample, unmeshed, by the FFT scheme (columns fft_E1 ... fft_nu23)")
    ap.add_argument("--shape", metavar="N1,N2,N3", help="the voxel grid of --homogenise fft (default 32,32,16)")
    ap.add_argument("--materials", metavar="FILE", help="the materials for --homogenise (TOML, docs/homogenise.md)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")


def run_batch(args) -> int:
    """Run a parsed batch command line (:func:`jaxweave.batch.run_batch`); raises ``ValueError`` on bad input."""
    from .batch import run_batch as run

    _enable_x64()
    check_out(args.out)
    progress = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
    return run(args.preset, args.n, args.seed, args.chunk, args.out, mesh=args.mesh, workers=args.workers,
               scheduler=args.scheduler, size=args.size, envelope=args.envelope, homogenise=args.homogenise,
               materials=_materials(args.materials), shape=_shape(args.shape), progress=progress)


def build_parser() -> argparse.ArgumentParser:
    from .mesh.volume import DEFAULT_ENVELOPE, DEFAULT_OPT_ITER, DEFAULT_SIZE, MESH_OFFSET

    parser = argparse.ArgumentParser(prog="jaxweave", description="Differentiable geometry of 3D woven composites.")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not read or write the persistent compilation cache (JAXWEAVE_CACHE_DIR=off)")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("presets", help="list the preset weaves")
    p.add_argument("--json", action="store_true", help="machine-readable list")
    p.set_defaults(func=cmd_presets)
    spec_help = ("preset name (see `jaxweave presets`), a TOML config file (docs/config.md) or a TexGen .tg3 model "
                 "(docs/texgen.md)")
    p = sub.add_parser("show", help="build a preset's RVE and print its summary")
    p.add_argument("preset", nargs="?", help=spec_help)
    p.add_argument("--config", metavar="FILE", help="a TOML config file (instead of PRESET)")
    p.add_argument("--dump", action="store_true", help="print the fully resolved config as TOML and stop")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--out", metavar="DIR", help="write DIR/geometry.json, DIR/rve.png and DIR/coding.png")
    p.add_argument("--no-png", action="store_true", help="with --out, skip the pictures")
    p.set_defaults(func=cmd_show)
    p = sub.add_parser("render", help="pictures of a preset or config (RVE, 3D, sections, weave diagram) or a mesh")
    p.add_argument("source", help=spec_help + ", or a folder written by `jaxweave mesh` (its rve.vtu)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="write DIR/rve.png, yarns.png, sections.png, coding.png, or DIR/mesh.png for a mesh folder")
    p.add_argument("--json", action="store_true", help="print the files written as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.set_defaults(func=cmd_render)
    p = sub.add_parser("geometry", help="make a preset's yarns contact-free (2.6) and write their surfaces")
    p.add_argument("preset", help=spec_help)
    p.add_argument("--out", metavar="DIR", required=True,
                   help="write DIR/yarns.vtu, DIR/surfaces.vtu, DIR/rve.json and DIR/geometry.json")
    p.add_argument("--path", choices=("offset", "spline"), default=None,
                   help="weft paths: the 2.1 offset construction (default) or splines through the crossings")
    p.add_argument("--offset", type=float, default=None,
                   help="detection offset, a length in the weave's units (default 2%% of the smallest radius)")
    p.add_argument("--master", choices=("warp", "weft", "binder"), default=None,
                   help="family kept at nominal size (default: balanced contacts)")
    p.add_argument("--samples", type=int, default=4000, help="random surface samples per yarn for the check")
    p.add_argument("--surface-ns", type=int, default=4,
                   help="surface mesh: a quarter section in 2^NS segments (coarse size; default 4)")
    p.add_argument("--surface-levels", type=int, default=2,
                   help="surface mesh: quadtree splits at contacts and box planes (default 2)")
    p.add_argument("--no-surfaces", action="store_true", help="skip DIR/surfaces.vtu (the trimmed surface mesh)")
    p.add_argument("--no-png", action="store_true", help="skip DIR/yarns.png (3D) and DIR/surfaces.png (quadtree)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.set_defaults(func=cmd_geometry)
    p = sub.add_parser("mesh", help="mesh a preset's contact-free RVE: yarns and resin in one tetrahedral mesh")
    p.add_argument("preset", help=spec_help)
    p.add_argument("--out", metavar="DIR", required=True, help="write DIR/rve.vtu, rve.msh, rve.inp, report.json")
    p.add_argument("--path", choices=("offset", "spline"), default=None, help="weft paths (as for geometry)")
    p.add_argument("--offset", type=float, default=None,
                   help=f"detection offset, the resin gap at contacts: a length in the weave's units, not in radii "
                        f"(default {MESH_OFFSET:g} x the envelope's length; with --mesher gmsh 2%% of the "
                        "smallest radius)")
    p.add_argument("--master", choices=("warp", "weft", "binder"), default=None, help="family kept at nominal size")
    p.add_argument("--size", type=float, default=None,
                   help="target tet edge length away from the surfaces, in smallest section radii "
                        f"(default {DEFAULT_SIZE:g})")
    p.add_argument("--envelope", type=float, default=None,
                   help="how far interfaces may stray from the surfaces, in smallest section radii "
                        f"(default {DEFAULT_ENVELOPE:g})")
    p.add_argument("--bins", type=int, default=None, help="material bins by fibre angle (2.5; default 8)")
    p.add_argument("--threads", type=int, default=None, help="mesher threads (default 1; 0 all cores)")
    p.add_argument("--time-limit", type=float, default=None,
                   help="seconds before the mesher is stopped (default 1800)")
    p.add_argument("--memory-limit", type=float, default=None,
                   help="GiB the mesher may take before it is stopped (default 80%% of the physical memory)")
    p.add_argument("--opt-iter", type=int, default=None,
                   help=f"fTetWild optimisation passes at most (default {DEFAULT_OPT_ITER}; fewer bound the run time)")
    p.add_argument("--fit", choices=("volume", "surface", "none"), default=None,
                   help="interface vertices: onto the yarn surfaces with each yarn's volume kept (volume, the "
                   "default), onto the surfaces only (surface, fTetWild only), or as the mesher left them (none); "
                   "with gmsh, volume offsets the yarn/resin nodes off the box faces to keep each yarn's volume")
    p.add_argument("--mesher", choices=("auto", "gmsh", "tetwild"), default=None,
                   help="gmsh on the surface stage's conforming surface kept node for node: periodic, deterministic "
                   "(gmsh); fTetWild on the yarn tubes (tetwild: robust, contact gaps of 0.3 r); auto (the default): "
                   "gmsh, and fTetWild where gmsh is missing or refuses (report.json: route)")
    p.add_argument("--from-surfaces", action="store_true", default=None,
                   help="fTetWild: mesh the surface stage's conforming surface (shared contact interfaces) instead "
                   "of tubes")
    p.add_argument("--surface-ns", type=int, default=None,
                   help="the gmsh route's (or --from-surfaces') surface stage: ns, a quarter section in 2^NS "
                   "segments (3)")
    p.add_argument("--surface-levels", type=int, default=None,
                   help="the gmsh route's (or --from-surfaces') surface stage: quadtree levels (1)")
    p.add_argument("--no-periodic", action="store_true", help="skip the periodic *EQUATION constraints")
    p.add_argument("--materials", metavar="FILE", help="write these materials (TOML, docs/homogenise.md) into rve.inp")
    p.add_argument("--formats", default=None, metavar="LIST",
                   help="mesh files to write, comma-separated, of vtu, msh, inp (default all; report.json always)")
    p.add_argument("--no-png", action="store_true", help="skip DIR/mesh.png (sections and quality histogram)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=cmd_mesh)
    p = sub.add_parser("homogenise", help="effective stiffness: a meshed RVE by CalculiX, or a preset by FFT (--fft)")
    p.add_argument("source", metavar="MESHDIR|PRESET",
                   help="a folder written by `jaxweave mesh` (its rve.inp); with --fft a preset or config file")
    p.add_argument("--materials", metavar="FILE", help="materials (TOML, docs/homogenise.md) when rve.inp has none")
    p.add_argument("--solver", choices=("calculix",), default="calculix", help="the solver (CalculiX's ccx)")
    p.add_argument("--linear-solver", choices=("direct", "iterative"), default="direct",
                   help="CalculiX's SPOOLES (default) or its conjugate gradient (faster on large meshes)")
    p.add_argument("--time-limit", type=float, default=3600.0, help="seconds before the solver is stopped")
    p.add_argument("--threads", type=int, default=None, help="solver threads (default all cores)")
    p.add_argument("--no-png", action="store_true", help="skip MESHDIR/homogenised.png (the strain of case 11)")
    p.add_argument("--fft", action="store_true",
                   help="no mesh: the FFT scheme on voxels of the geometry `jaxweave mesh` would mesh")
    p.add_argument("--shape", metavar="N1,N2,N3", help="--fft: the voxel grid (default from --voxel)")
    p.add_argument("--voxel", type=float, help="--fft: voxel side in smallest radii (default 1.25)")
    p.add_argument("--out", metavar="DIR", help="--fft: also write DIR/homogenised_fft.json")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_homogenise)

    p = sub.add_parser("import-texgen", help="read a TexGen .tg3 model, make it contact-free, optionally mesh it")
    p.add_argument("model", help="the .tg3 file")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="write DIR/yarns.vtu, DIR/rve.json, DIR/geometry.json [, DIR/mesh/]")
    p.add_argument("--packing", type=float, default=0.7, help="fibre packing of every yarn (not in a .tg3)")
    p.add_argument("--no-png", action="store_true", help="skip DIR/yarns.png (3D, contacts highlighted)")
    p.add_argument("--samples", type=int, default=4000, help="random surface samples per yarn for the check")
    p.add_argument("--mesh", action="store_true", help="also mesh it into DIR/mesh/ (the output contract)")
    p.add_argument("--size", type=float, default=DEFAULT_SIZE, help="mesh size in smallest section radii")
    p.add_argument("--envelope", type=float, default=DEFAULT_ENVELOPE,
                   help="fTetWild envelope in smallest section radii")
    p.add_argument("--threads", type=int, default=1, help="mesher threads (0 all cores)")
    p.add_argument("--time-limit", type=float, default=1800.0, help="seconds before the mesher is stopped")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=cmd_import_texgen)
    p = sub.add_parser("export-texgen", help="write a contact-free geometry back as a TexGen .tg3 model")
    p.add_argument("source", metavar="DIR/geometry.json",
                   help="geometry.json of `jaxweave geometry` or `import-texgen`, its folder, or the rve.json in it")
    p.add_argument("output", metavar="OUT.tg3", help="the TexGen model to write")
    p.add_argument("--name", help="the textile's name in TexGen (default: the source folder's name)")
    p.add_argument("--section-points", type=int, default=288,
                   help="points of each polygon section (default 288)")
    p.add_argument("--min-nodes", type=int, default=32,
                   help="master nodes per period at least, beside the spine's knots and section stations (default 32)")
    p.add_argument("--tolerance", type=float, default=1e-4,
                   help="keep a section station as a node where TexGen's interpolation would miss its contour by "
                        "more than this, in smallest radii (default 1e-4)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=cmd_export_texgen)
    p = sub.add_parser("batch", help="sample a preset's parameters (Latin hypercube), evaluate, optionally mesh")
    add_batch_arguments(p)
    p.set_defaults(func=run_batch)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    if args.no_cache:
        os.environ["JAXWEAVE_CACHE_DIR"] = "off"  # this process and the mesher's children
    try:
        return args.func(args)
    except ValueError as exc:
        stop_progress()
        print(f"jaxweave: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - the CLI reports, never shows a traceback
        stop_progress()
        print(f"jaxweave: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        stop_progress()


if __name__ == "__main__":
    sys.exit(main())
