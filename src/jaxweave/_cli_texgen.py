"""The TexGen commands of the command line: ``import-texgen`` (a ``.tg3`` made contact-free,
optionally meshed) and ``export-texgen`` (jaxweave's geometry written back as a ``.tg3``)."""

from __future__ import annotations

import os

from ._cli_base import _finish, check_out
from ._cli_base import enable_x64 as _enable_x64
from ._progress import progress_reporter


def cmd_import_texgen(args) -> int:
    _enable_x64()
    from .export import write_yarns_vtu
    from .pipeline import import_texgen, mesh_imported
    from .rve_file import write_rve_json

    check_out(args.out)
    progress = progress_reporter(args.quiet or args.json)
    imp = import_texgen(args.model, args.packing, args.samples, args.envelope if args.mesh else None, progress)
    info, res, model = imp.info, imp.contact_free.result, imp.model
    os.makedirs(args.out, exist_ok=True)
    files = {"yarn_tubes": write_yarns_vtu(os.path.join(args.out, "yarns.vtu"), res.rve),
             "rve": write_rve_json(os.path.join(args.out, "rve.json"), res.rve)}
    if not args.no_png:
        from .plot import render_contact_free

        files["yarns_3d"] = render_contact_free(res, args.out, model.name or "TexGen model")
    if args.mesh:
        from .io import write_mesh_dir

        out = mesh_imported(imp, args.size, args.envelope, progress, threads=args.threads, time_limit=args.time_limit)
        progress("writing files")
        files.update(write_mesh_dir(os.path.join(args.out, "mesh"), out.mesh, out.quality, out.report,
                                    model.rve.n_yarns, out.periodic))
    if _finish(info, files, os.path.join(args.out, "geometry.json"), args.json):
        return 0
    tg, cf = info["texgen"], info["contact_free"]
    print(f"{model.name}: {model.rve.n_yarns} yarns from {args.model}")
    for note in model.notes:
        print(f"  note         {note}")
    print(f"  as read      yarn VF {tg['yarn_volume_fraction']:.4f}, max penetration {tg['max_penetration']:.3e}")
    print(f"  contact-free yarn VF {cf['yarn_volume_fraction']:.4f}, max penetration {cf['max_penetration']:.3e}")
    for what, path in files.items():
        print(f"  {what:<12} {os.path.abspath(path)}")
    return 0


def rve_json_of(source: str) -> str:
    """The ``rve.json`` that ``source`` names: the file itself, the folder holding it, or the
    ``geometry.json`` beside it (what ``jaxweave geometry`` and ``import-texgen`` write)."""
    path = os.path.join(source, "rve.json") if os.path.isdir(source) else source
    if os.path.basename(path) == "geometry.json":
        path = os.path.join(os.path.dirname(path), "rve.json")
    if not os.path.isfile(path):
        raise ValueError(f"source: no rve.json at {path!r} (give DIR/geometry.json of `jaxweave geometry` or "
                         "`jaxweave import-texgen`, its folder, or the rve.json)")
    return path


def cmd_export_texgen(args) -> int:
    _enable_x64()
    import json

    from .rve_file import read_rve_json
    from .texgen_write import write_texgen

    if not args.output.lower().endswith(".tg3"):
        raise ValueError(f"OUT: expected a .tg3 file name, got {args.output!r}")
    check_out(args.output)
    path = rve_json_of(args.source)
    rve = read_rve_json(path)
    name = args.name or os.path.basename(os.path.dirname(os.path.abspath(path))) or "jaxweave"
    if args.section_points < 8:
        raise ValueError(f"--section-points: at least 8, got {args.section_points}")
    if args.min_nodes < 2:
        raise ValueError(f"--min-nodes: at least 2 master nodes per period, got {args.min_nodes}")
    if not args.tolerance >= 0:
        raise ValueError(f"--tolerance: must be >= 0 (smallest radii), got {args.tolerance}")
    info = write_texgen(args.output, rve, name=name, n_theta=args.section_points, min_nodes=args.min_nodes,
                        tolerance=args.tolerance)
    info = {"source": os.path.abspath(path), "tg3": os.path.abspath(args.output), "textile": name,
            **{k: v for k, v in info.items() if k != "path_deviation_per_yarn"}}
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['textile']}: {info['n_yarns']} yarns, {sum(info['master_nodes'])} master nodes, "
          f"{info['section_points']} polygon points per section")
    print(f"  path deviation (TexGen's Bezier against jaxweave's spine) {info['path_deviation']:.3g}")
    print(f"  tg3    {info['tg3']}")
    return 0
