"""Batched geometry evaluation (issue 7, issue 32 item 2): samples per second of the property
table, the evaluator's pair gaps measured on the probed samples against the whole sample grid
(the dense reference, values compared column by column), and the vmapped chunks against a Python
loop over the same jitted single-sample function on the first chunk. All in this process, on the
same samples.

    .venv/bin/python benchmarks/bench_batch.py [PRESET] [N] [CHUNK] [N_DENSE]

The whole-grid reference runs on the first N_DENSE samples (default 200: it takes about 1 s a
sample on 2 cores).
"""

import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

import jaxweave as jw
from jaxweave import batch

name = sys.argv[1] if len(sys.argv) > 1 else "layer-to-layer"
n = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
chunk = int(sys.argv[3]) if len(sys.argv) > 3 else 100
n_dense = min(n, int(sys.argv[4]) if len(sys.argv) > 4 else 200)
weave = jw.preset(name)
ms = batch.latin_hypercube(n, seed=0)


def run(ev, chunk, n):
    """The first ``n`` samples through the vmapped chunks (compiled first); returns (values,
    seconds)."""
    ev.many(ms[:chunk])
    t = time.perf_counter()
    out = np.concatenate([ev.many(ms[i : min(n, i + chunk)]) for i in range(0, n, chunk)])
    return out, time.perf_counter() - t


t = time.perf_counter()
ev = batch.Evaluator(weave)
setup = time.perf_counter() - t
t = time.perf_counter()
ev.many(ms[:chunk])
compile_many = time.perf_counter() - t
out, t_many = run(ev, chunk, n)
t = time.perf_counter()
ev.one(ms[0])
compile_one = time.perf_counter() - t
t = time.perf_counter()
out_loop = np.stack([ev.one(m) for m in ms[:chunk]])
t_loop = time.perf_counter() - t

t = time.perf_counter()
dense = batch.Evaluator(weave, dense=True)
setup_dense = time.perf_counter() - t
# The whole grid holds about 10x the points per chunk: a tenth of the chunk (100 samples of
# layer-to-layer would need 41 GB).
out_dense, t_dense = run(dense, max(1, chunk // 10), n_dense)

kept = (ev.samples >= 0).sum(axis=1)
print(f"{name}: {weave.n_yarns} yarns, {n} samples, chunk {chunk}, {len(ev.pairs)} candidate pairs; "
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}")
print(f"gap samples per pair side: mean {kept.mean():.1f}, max {kept.max()} of {ev.n_u * ev.n_v} "
      f"({len(batch.probe_multipliers())} probe states)")
print(f"setup {setup:.1f} s (dense {setup_dense:.1f} s), compile vmapped {compile_many:.1f} s, "
      f"compile single {compile_one:.1f} s")
print(f"probed samples, vmapped chunks: {t_many:.2f} s ({1e3 * t_many / n:.2f} ms/sample, {n / t_many:.1f} samples/s)")
print(f"whole grid, first {n_dense} samples: {t_dense:.2f} s ({1e3 * t_dense / n_dense:.2f} ms/sample, "
      f"{n_dense / t_dense:.1f} samples/s)")
print(f"speed-up over the whole grid: {t_dense / n_dense / (t_many / n):.2f}x")
for i, col in enumerate(batch.COLUMNS):
    diff = np.abs(out[:n_dense, i] - out_dense[:, i]).max()
    print(f"  {col:22s} largest difference from the whole grid {diff:.2e}")
print(f"python loop over the first chunk: {1e3 * t_loop / chunk:.2f} ms/sample; ratio loop / vmapped "
      f"{t_loop / chunk / (t_many / n):.2f}x; largest difference {np.abs(out[:chunk] - out_loop).max():.2e}")
