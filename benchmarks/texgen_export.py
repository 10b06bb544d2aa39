"""export-texgen's writer on TexGen's own 3D models as read (no inflate), loaded back by TexGen:
the yarn count and TexGen's domain volume fraction beside jaxweave's (issue 35 item 3).

    .venv/bin/python benchmarks/texgen_export.py [--texgen-python PY] [--out DIR] [--contact-free]
        [--models orthogonal,layer_to_layer] [--timeout S]

``--contact-free``: made contact-free first (inflate until contact), as ``export-texgen`` gets it
from ``jaxweave geometry``.

TexGen (pytexgen, GPL) runs in a child process under its own Python (``texgen_side.py load``);
one JSON line per model on stdout, all of them in ``DIR/texgen_export.json``.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "tests", "data", "texgen")
MODELS = ("orthogonal", "layer_to_layer")


def main(argv=None) -> int:
    from jaxweave.properties import yarn_volume_fraction
    from jaxweave.texgen import read_texgen
    from jaxweave.texgen_write import write_texgen

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--texgen-python", default=os.environ.get("JAXWEAVE_TEXGEN_PYTHON", "/tmp/tgv/bin/python"))
    ap.add_argument("--out", default="out/texgen_export")
    ap.add_argument("--contact-free", action="store_true", help="inflate until contact before exporting")
    ap.add_argument("--models", default=",".join(MODELS), help=f"comma-separated, of {', '.join(MODELS)}")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds for TexGen to load a model")
    args = ap.parse_args(argv)
    if subprocess.run([args.texgen_python, "-c", "import pytexgen"], capture_output=True).returncode != 0:
        print(f"texgen_export: {args.texgen_python} has no pytexgen; skipped")
        return 0
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for name in args.models.split(","):
        rve = read_texgen(os.path.join(DATA, f"{name}.tg3")).rve
        if args.contact_free:
            from jaxweave.inflate import inflate_until_contact

            rve = inflate_until_contact(rve).rve
        vf = float(yarn_volume_fraction(rve))
        path = os.path.join(args.out, f"{name}_export.tg3")
        t = time.perf_counter()
        info = write_texgen(path, rve, name=name)
        write_s = time.perf_counter() - t
        try:
            done = subprocess.run([args.texgen_python, os.path.join(HERE, "texgen_side.py"), "load", path],
                                  capture_output=True, text=True, timeout=args.timeout)
            texgen = json.loads(done.stdout.strip().splitlines()[0])
        except subprocess.TimeoutExpired:
            texgen = {"status": f"timed out after {args.timeout:g} s"}
        row = {"model": name, "contact_free": args.contact_free, "n_yarns": rve.n_yarns, "jaxweave_yarn_volume_fraction": vf, "write_s": write_s,
               "master_nodes": sum(info["master_nodes"]), "path_deviation": info["path_deviation"],
               "file_mb": os.path.getsize(path) / 1e6, "texgen": texgen}
        print(json.dumps(row), flush=True)
        rows.append(row)
    with open(os.path.join(args.out, "texgen_export.json"), "w") as fh:
        json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
