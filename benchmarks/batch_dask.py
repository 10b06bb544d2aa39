"""A meshing batch on a Dask LocalCluster with one injected failure, then a rerun (issue 7).

    .venv/bin/python benchmarks/batch_dask.py [PRESET] [N] [OUT]

Every meshed sample went through jaxweave's mesh checks (no inverted tet, faces shared by at most
two tets, boundary faces on the box planes, volumes summing to the box); the failure is recorded
in OUT/meshes/NNNNN.error.json and the rerun skips what is done."""

import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
from dask.distributed import Client, LocalCluster

import jaxweave as jw
from jaxweave import batch


def main():
    name = sys.argv[1] if len(sys.argv) > 1 else "plain"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    out = sys.argv[3] if len(sys.argv) > 3 else "out/batch-dask"
    weave = jw.preset(name)
    ms = batch.latin_hypercube(n, seed=0)
    res = batch.evaluate_batch(weave, ms, out, chunk=n, progress=lambda s: None)
    valid = np.flatnonzero(res["table"]["ok"])
    options = batch.weave_mesh_options(weave, 4.0, 0.1)
    fail = int(valid[len(valid) // 3])
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True) as cluster, Client(cluster) as client:
        t = time.perf_counter()
        first = batch.mesh_batch(name, ms, valid, out, options, scheduler=client, fail_sample=fail,
                                 progress=lambda s: print(s, flush=True))
        t_first = time.perf_counter() - t
        t = time.perf_counter()
        again = batch.mesh_batch(name, ms, [i for i in valid if i != fail], out, options, scheduler=client,
                                 progress=lambda s: None)
        t_again = time.perf_counter() - t
    reports = []
    for i in valid:
        path = os.path.join(out, "meshes", f"{i:05d}", "report.json")
        if os.path.exists(path):
            with open(path) as fh:
                r = json.load(fh)
            reports.append((i, r["n_tets"], r["quality"]["min"]))
    print(f"{name}: {n} samples, {len(valid)} valid; injected failure at sample {fail}")
    print(f"first run: {first['meshed']} meshed, failed {first['failed']}, {t_first:.0f} s on 2 workers")
    print(f"rerun: {again['skipped']} skipped, {again['meshed']} meshed, {t_again:.1f} s")
    tets = [r[1] for r in reports]
    q = [r[2] for r in reports]
    print(f"meshes: {len(reports)}, tets {min(tets)}-{max(tets)}, min q over all {min(q):.3f}")
    err = os.path.join(out, "meshes", f"{fail:05d}.error.json")
    print(f"recorded failure: {json.load(open(err))['error']}")


if __name__ == "__main__":
    main()
