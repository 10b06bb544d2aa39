"""Whole commands as a user meets them: each in a fresh process, with an empty compilation cache
(cold) and with the cache those runs filled (warm), ``--repeat`` times each; prints the minimum and
the median wall-clock seconds, and from the command's own JSON the seconds of its stages split into
JAX tracing, lowering, XLA compilation and the rest (``stages_s``, :mod:`jaxweave._timing`).

    python benchmarks/bench_cold.py [--repeat 3] [--commands show-plain show-l2l32 geometry-l2l32]

Each cold run gets a new empty cache folder (``JAXWEAVE_CACHE_DIR``); the warm runs share the
folder of the first cold run. The same process also times ``python -c "import jaxweave"`` as the
floor that no command can go below.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
JAXWEAVE = os.path.join(os.path.dirname(sys.executable), "jaxweave")

#: The commands of issue 31 and its targets (seconds, cold / warm, 2 cores).
COMMANDS = {
    "import": ([sys.executable, "-c", "import jaxweave"], None),
    "show-plain": ([JAXWEAVE, "show", "plain", "--json"], (5, 2)),
    "show-l2l32": ([JAXWEAVE, "show", "layer-to-layer-32", "--json"], (10, 3)),
    # The command as a user types it: the 3D picture (yarns.png) included.
    "geometry-l2l32": ([JAXWEAVE, "geometry", "layer-to-layer-32", "--no-surfaces", "--json", "--out", "{out}"],
                       (45, 10)),
}


def run(cmd, cache: str, out: str) -> tuple[float, dict | None]:
    env = dict(os.environ, JAXWEAVE_CACHE_DIR=cache)
    argv = [a.format(out=out) for a in cmd]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    try:
        return wall, json.loads(proc.stdout)
    except json.JSONDecodeError:
        return wall, None


def split(info: dict | None) -> str:
    """The JAX share of the command's stages: trace / lower / compile / run seconds, summed."""
    if not info or "stages_s" not in info:
        return ""
    total = {k: sum(s[k] for s in info["stages_s"].values()) for k in ("trace", "lower", "compile", "run", "traces")}
    return (f"  stages: trace {total['trace']:.1f} s, lower {total['lower']:.1f} s, compile {total['compile']:.1f} s, "
            f"run {total['run']:.1f} s; {total['traces']:.0f} functions traced")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--commands", nargs="+", default=["import", "show-plain", "show-l2l32", "geometry-l2l32"],
                    choices=list(COMMANDS))
    args = ap.parse_args(argv)
    print(f"# jaxweave bench_cold: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, {args.repeat} runs each")
    work = tempfile.mkdtemp(prefix="jaxweave-bench-cold-")
    try:
        for name in args.commands:
            cmd, target = COMMANDS[name]
            out = os.path.join(work, name)
            rows = {}
            warm_cache = None
            for mode in ("cold", "warm"):
                walls, last = [], None
                for i in range(args.repeat):
                    if mode == "cold":
                        cache = os.path.join(work, f"cache-{name}-{i}")
                        warm_cache = warm_cache or cache
                    else:
                        cache = warm_cache
                    wall, last = run(cmd, cache, out)
                    walls.append(wall)
                rows[mode] = (min(walls), statistics.median(walls), last)
            goal = "" if target is None else f" (target <= {target[0]} s cold, <= {target[1]} s warm)"
            print(f"{name}: {' '.join(a.format(out='DIR') for a in cmd[1:] if a != '-c')}{goal}")
            for mode, (lo, med, info) in rows.items():
                print(f"  {mode:<4} min {lo:6.1f} s, median {med:6.1f} s" + split(info))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
