"""jaxweave side by side with TexGen (issue 8): the same weaves, in one run.

    .venv/bin/python benchmarks/compare_texgen.py [--texgen-python PY] [--weaves A,B] [--out DIR]
        [--tetgen-timeout S] [--mesh-timeout S] [--no-mesh] [--no-inflate] [--export]

TexGen runs in child processes (``benchmarks/texgen_side.py``) under a Python that has the
``pytexgen`` wheel: ``--texgen-python``, else ``$JAXWEAVE_TEXGEN_PYTHON``, else this Python if it
imports ``pytexgen``. pytexgen is not a dependency of jaxweave (GPL, and it pins numpy below 2.1
on Python 3.11): a separate virtual environment is the usual way (``python -m venv /tmp/tgv &&
/tmp/tgv/bin/pip install pytexgen``). Without one the script says so and stops (exit 0).

Per weave (TexGen's own textile class, ``texgen_side.WEAVES``):
  TexGen: build (the textile and its yarn surface mesh), its interference check
  (``DetectInterference``: surface nodes inside another yarn, deepest), its domain volume
  fraction, and its TetGen route (``CTetgenMesh``, in its own child process with a timeout: it can
  crash or hang), the mesh read back and measured with jaxweave's Eq. 6 quality.
  jaxweave, on the .tg3 TexGen wrote (the same master nodes and sections): read, the
  interference check on the geometry as read (``jaxweave.contact.interference``: a 96 x 32
  surface grid per yarn, Eq. 5 distances to the neighbours whose boxes hold each sample, the
  deepest refined to the local minimum; checked against 304 x 104 samples per yarn), inflate until contact (2.6) and the check of its result by
  random sampling, and ``jaxweave import-texgen --mesh`` (fTetWild on one thread) in a child
  process with a timeout. With ``--export``: the contact-free result written back as a .tg3
  (``export-texgen``'s writer) and loaded by TexGen, its yarn count and its domain volume
  fraction beside jaxweave's.
Results: a table on stdout and ``DIR/compare_texgen.json`` (the 2026-12-14 run:
``benchmarks/results/compare_texgen_*.json``); ``docs/benchmarks.md`` quotes them.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SIDE = os.path.join(HERE, "texgen_side.py")
WEAVES = ("layer-to-layer-32", "orthogonal", "angle-interlock")
#: TexGen's 2D weaves and two section cases, chosen with --weaves (texgen_side.WEAVES).
MORE = ("plain", "plain-refine", "twill", "plain-lenticular", "plain-rotated", "plain-hybrid")


def texgen_python(given: str | None) -> str | None:
    """The first of ``given``, ``$JAXWEAVE_TEXGEN_PYTHON`` and this Python that imports pytexgen."""
    for py in (given, os.environ.get("JAXWEAVE_TEXGEN_PYTHON"), sys.executable):
        if py and subprocess.run([py, "-c", "import pytexgen"], capture_output=True).returncode == 0:
            return py
    return None


def child(cmd: list, timeout: float) -> tuple[dict | None, str, float]:
    """Run ``cmd``; ``(its JSON line or None, status, seconds)``: status is ``ok``, ``timed out
    after N s``, ``crashed (signal N)`` or ``failed (exit N)``."""
    t = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s", time.perf_counter() - t
    wall = time.perf_counter() - t
    if proc.returncode < 0:
        return None, f"crashed (signal {-proc.returncode})", wall
    if proc.returncode != 0:
        return None, f"failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}", wall
    start = proc.stdout.find("{")  # the JSON object (one line or indented), after any chatter
    return (json.JSONDecoder().raw_decode(proc.stdout[start:])[0] if start >= 0 else None), "ok", wall


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def export_side(py: str, rve, tg3: str, timeout: float) -> dict:
    """``export-texgen``'s writer on the contact-free RVE, then TexGen loading what it wrote: its
    yarn count and its own domain volume fraction (``texgen_side.py load``)."""
    from jaxweave.texgen_write import write_texgen

    info, write_s = timed(write_texgen, tg3, rve, name=os.path.splitext(os.path.basename(tg3))[0])
    loaded, status, wall = child([py, SIDE, "load", tg3], timeout)
    return {"write_s": write_s, "master_nodes": int(sum(info["master_nodes"])), "path_deviation": info["path_deviation"],
            "section_points": info["section_points"], "tg3": tg3, "texgen_status": status, "texgen_wall_s": wall,
            **({"texgen_" + k: v for k, v in loaded.items() if k in ("n_yarns", "yarn_volume_fraction", "load_s")}
               if loaded else {})}


def jaxweave_side(tg3: str, out_dir: str, mesh_timeout: float | None, inflate: bool = True,
                  export: tuple | None = None) -> dict:
    """jaxweave on TexGen's .tg3; ``export`` (TexGen's Python, timeout): the contact-free result
    written back as a .tg3 and loaded by TexGen (:func:`export_side`)."""
    from jaxweave.contact import interference
    from jaxweave.inflate import inflate_until_contact, surface_penetration
    from jaxweave.properties import yarn_volume_fraction
    from jaxweave.texgen import read_texgen

    model, read_s = timed(read_texgen, tg3)
    rve = model.rve
    vf, vf_first_s = timed(lambda: float(yarn_volume_fraction(rve)))
    _, vf_s = timed(lambda: float(yarn_volume_fraction(rve)))
    first, check_first_s = timed(interference, rve)
    again, check_s = timed(interference, rve)
    assert first == again
    # The independent check of the deepest figure: 10x the samples of the default 96 x 32 grid,
    # not refined (the refined depth must be at least as deep, and agree to 1e-4).
    dense, dense_s = timed(interference, rve, n_u=304, n_v=104, refine=False)
    out = {
        "n_yarns": rve.n_yarns, "read_s": read_s, "yarn_volume_fraction": vf, "volume_fraction_s": vf_s,
        "volume_fraction_first_s": vf_first_s, "interference": first, "interference_s": check_s,
        "interference_first_s": check_first_s, "interference_dense": dense, "interference_dense_s": dense_s,
        "min_radius": float(rve.min_radius()),
    }
    if inflate:
        res, out["inflate_s"] = timed(inflate_until_contact, rve)
        depth, _ = surface_penetration(res.rve, res.pairs, n_samples=20000)
        out["contact_free_max_penetration"] = float(depth.max()) if len(depth) else 0.0
        out["contact_free_yarn_volume_fraction"] = float(yarn_volume_fraction(res.rve))
        if export is not None:
            name = os.path.splitext(os.path.basename(tg3))[0] + "_contact_free.tg3"
            out["export"] = export_side(export[0], res.rve, os.path.join(out_dir, name), export[1])
    if mesh_timeout:
        exe = os.path.join(os.path.dirname(sys.executable), "jaxweave")
        folder = os.path.join(out_dir, os.path.splitext(os.path.basename(tg3))[0] + "_jaxweave")
        cmd = [exe, "import-texgen", tg3, "--out", folder, "--mesh", "--json", "--no-png", "--threads", "1",
               "--time-limit", str(mesh_timeout)]
        info, status, wall = child(cmd, mesh_timeout + 600)
        out["mesh"] = {"status": status, "wall_s": wall}
        if info and "mesh" in info:
            q = info["mesh"]["quality"]
            out["mesh"].update(n_tets=info["mesh"]["n_tets"], q_min=q["min"], q_p01=q["p01"],
                               below_02=q["below_0.2"], folder=folder)
    return out


def read_texgen_tets(path: str) -> dict:
    """TexGen's TetGen output (VTU) measured as jaxweave measures its own meshes."""
    import meshio

    from jaxweave.mesh.volume import tet_quality, tet_volumes

    m = meshio.read(path)
    tets = np.concatenate([c.data for c in m.cells if c.type == "tetra"])
    vol = tet_volumes(m.points, tets)
    q = tet_quality(m.points, tets)
    return {"n_tets": int(len(tets)), "q_min": float(q.min()), "q_p01": float(np.percentile(q, 1)),
            "below_02": int(np.sum(q < 0.2)), "flat": int(np.sum(np.abs(vol) < 1e-12 * np.abs(vol).max()))}


def texgen_side(py: str, weave: str, out_dir: str, tetgen_timeout: float | None, seed: float) -> dict:
    info, status, wall = child([py, SIDE, "build", weave, out_dir], 1800)
    if info is None:
        return {"status": status, "wall_s": wall}
    info["status"] = status
    if tetgen_timeout:
        tet, status, wall = child([py, SIDE, "tetgen", weave, out_dir, repr(seed)], tetgen_timeout)
        info["tetgen"] = {"status": status, "wall_s": wall}
        if tet is not None:
            info["tetgen"].update(tet)
            if tet.get("vtu"):
                info["tetgen"].update(read_texgen_tets(tet["vtu"]))
            else:
                info["tetgen"]["status"] = "no mesh written (TexGen: TetGen failed)"
    return info


def _fmt_mesh(m: dict | None) -> str:
    if not m:
        return "not run"
    if "n_tets" not in m:
        return f"{m['status']} ({m['wall_s']:.0f} s)"
    return f"{m['n_tets']:,} tets, q min {m['q_min']:.3f}, {m['below_02']} below 0.2 ({m['wall_s']:.0f} s)"


def table(results: dict) -> str:
    rows = ["| | " + " | ".join(results) + " |", "| --- |" + " --- |" * len(results)]

    def row(name, fn):
        cells = []
        for r in results.values():
            try:
                cells.append(fn(r["texgen"], r["jaxweave"]))
            except (KeyError, TypeError):
                cells.append("-")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")

    row("yarns", lambda t, j: f"{t['n_yarns']} / {j['n_yarns']}")
    row("TexGen build (textile + yarn surfaces)", lambda t, j: f"{t['build_s']:.2f} s")
    row("jaxweave read of TexGen's .tg3", lambda t, j: f"{j['read_s']:.2f} s")
    row("yarn volume fraction: TexGen / jaxweave as read", lambda t, j:
        f"{t['yarn_volume_fraction']:.4f} / {j['yarn_volume_fraction']:.4f}")
    row("volume fraction time: TexGen / jaxweave (warm)", lambda t, j:
        f"{t['volume_fraction_s']:.2f} s / {1e3 * j['volume_fraction_s']:.1f} ms")
    row("TexGen interference: points, deepest", lambda t, j:
        f"{t['interference_points']:,} of {t['surface_nodes']:,} nodes, {t['max_depth']:.4f}")
    row("jaxweave on the same geometry: points, deepest", lambda t, j:
        f"{j['interference']['points']:,} of {j['interference']['of']:,}, {j['interference']['max_depth']:.4f}")
    row("jaxweave deepest: refined / dense samples (304 x 104 per yarn, not refined)", lambda t, j:
        f"{j['interference']['max_depth']:.6f} / {j['interference_dense']['max_depth']:.6f}")
    row("interference check time: TexGen / jaxweave warm (first)", lambda t, j:
        f"{t['interference_s']:.2f} s / {j['interference_s']:.2f} s ({j['interference_first_s']:.1f} s)")
    row("jaxweave contact-free: inflate time, deepest left", lambda t, j:
        f"{j['inflate_s']:.1f} s, {j['contact_free_max_penetration']:.1e}")
    row("jaxweave contact-free yarn volume fraction", lambda t, j: f"{j['contact_free_yarn_volume_fraction']:.4f}")
    row("export-texgen of the contact-free result: master nodes, path deviation, write", lambda t, j:
        f"{j['export']['master_nodes']:,}, {j['export']['path_deviation']:.1e}, {j['export']['write_s']:.1f} s")
    row("TexGen loads it: yarns, its volume fraction / jaxweave's", lambda t, j:
        f"{j['export']['texgen_n_yarns']}, {j['export']['texgen_yarn_volume_fraction']:.4f} / "
        f"{j['contact_free_yarn_volume_fraction']:.4f} ({j['export']['texgen_wall_s']:.0f} s)")
    row("TexGen TetGen route", lambda t, j: _fmt_mesh(t.get("tetgen")))
    row("jaxweave import-texgen --mesh", lambda t, j: _fmt_mesh(j.get("mesh")))
    return "\n".join(rows)


def _save(args, argv, results) -> str:
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, jax {jax.__version__}"
    summary = {"machine": machine, "command": " ".join([os.path.relpath(__file__)] + (argv or sys.argv[1:])),
               "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "results": results}
    with open(os.path.join(args.out, "compare_texgen.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
    return machine


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--texgen-python", help="a Python with pytexgen installed")
    ap.add_argument("--weaves", default=",".join(WEAVES),
                    help=f"comma-separated, of {', '.join(WEAVES + MORE)} (default the first three)")
    ap.add_argument("--out", default="out/compare_texgen", help="working folder (default out/compare_texgen)")
    ap.add_argument("--tetgen-timeout", type=float, default=1800.0, help="seconds for TexGen's TetGen route")
    ap.add_argument("--mesh-timeout", type=float, default=1800.0, help="seconds for jaxweave's mesher")
    ap.add_argument("--seed", type=float, default=0.2, help="TexGen's mesh seed (default 0.2: jaxweave's size 4 r)")
    ap.add_argument("--no-mesh", action="store_true", help="skip both tetrahedral routes")
    ap.add_argument("--no-jaxweave-mesh", action="store_true", help="skip jaxweave's tetrahedral route only")
    ap.add_argument("--no-inflate", action="store_true", help="skip jaxweave's contact-free step (and its mesh)")
    ap.add_argument("--export", action="store_true",
                    help="write the contact-free result as a .tg3 (export-texgen) and load it in TexGen")
    ap.add_argument("--export-timeout", type=float, default=1800.0, help="seconds for TexGen to load it")
    args = ap.parse_args(argv)
    py = texgen_python(args.texgen_python)
    if py is None:
        print("compare_texgen: no Python with pytexgen found (--texgen-python, $JAXWEAVE_TEXGEN_PYTHON); skipped")
        return 0
    weaves = [w.strip() for w in args.weaves.split(",") if w.strip()]
    unknown = [w for w in weaves if w not in WEAVES + MORE]
    if unknown:
        raise SystemExit(f"--weaves: unknown {unknown}; choose from {', '.join(WEAVES + MORE)}")
    os.makedirs(args.out, exist_ok=True)
    results = {}
    for weave in weaves:
        print(f"{weave}: TexGen", file=sys.stderr, flush=True)
        tg = texgen_side(py, weave, args.out, None if args.no_mesh else args.tetgen_timeout, args.seed)
        print(f"{weave}: jaxweave", file=sys.stderr, flush=True)
        mesh_timeout = None if args.no_mesh or args.no_jaxweave_mesh or args.no_inflate else args.mesh_timeout
        export = (py, args.export_timeout) if args.export else None
        jw = jaxweave_side(tg["tg3"], args.out, mesh_timeout, not args.no_inflate, export) if "tg3" in tg else {}
        results[weave] = {"texgen": tg, "jaxweave": jw}
        _save(args, argv, results)  # after every weave: a later failure loses nothing
    machine = _save(args, argv, results)
    print(f"machine: {machine}; TexGen (pytexgen) {next(iter(results.values()))['texgen'].get('texgen', '?')}")
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
