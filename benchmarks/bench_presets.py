"""Every preset meshed at the defaults (the robust route), one row each: the figures that issue 5
asks of every preset (a valid mesh, meshed yarn volume fraction within 1% of the geometric one,
minimum Eq. 6 quality >= 0.2) and the time they took.

Each preset runs in its own process (``jaxweave mesh PRESET --json``), as a user would run it,
so one run's memory or compile caches do not carry over to the next. A run that exits 0 passed
``check_mesh`` (positive volumes, interior faces in two tets, boundary faces on the box planes,
region volumes summing to the box: its relative error is the last column).
Run: ``python benchmarks/bench_presets.py [PRESET ...] [--threads N]`` (default: every preset,
2 mesher threads)."""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("presets", nargs="*")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    if not args.presets:
        out = subprocess.run([sys.executable, "-m", "jaxweave.cli", "presets"], capture_output=True, text=True,
                             check=True)
        args.presets = [line.split()[0] for line in out.stdout.splitlines() if line.strip()]
    print(f"{'preset':<18} {'yarns':>5} {'tets':>9} {'wall s':>7} {'mesher s':>8} {'q min':>6} {'q p01':>6} "
          f"{'VF geo':>7} {'VF mesh':>7} {'VF err':>8} {'box vol err':>11}")
    for name in args.presets:
        with tempfile.TemporaryDirectory() as tmp:
            out_dir = os.path.join(tmp, "mesh")
            cmd = [sys.executable, "-m", "jaxweave.cli", "mesh", name, "--out", out_dir, "--json", "--no-png",
                   "--threads", str(args.threads)]
            t0 = time.perf_counter()
            run = subprocess.run(cmd, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if run.returncode != 0:
                tail = (run.stderr or run.stdout).strip().splitlines()[-1:]
                print(f"{name:<18} failed (exit {run.returncode}) after {wall:.0f} s: {' '.join(tail)}")
                continue
            r = json.loads(run.stdout)
        vf = r["volume_fraction"]
        err = (vf["yarn_meshed"] - vf["yarn"]) / vf["yarn"]
        q = r["quality"]
        print(f"{name:<18} {r['n_yarns']:>5} {r['n_tets']:>9,} {wall:>7.0f} {r['timings_s'].get('tetwild', 0):>8.0f} "
              f"{q['min']:>6.3f} {q['p01']:>6.3f} {vf['yarn']:>7.4f} {vf['yarn_meshed']:>7.4f} {err:>8.1e} {r['checks']['volume_error']:>11.1e}",
              flush=True)


if __name__ == "__main__":
    main()
