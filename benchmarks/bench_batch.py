"""Batched geometry evaluation: one vmapped call per chunk against a Python loop over the same
jitted single-sample function (issue 7). Both run in this process on the same samples.

    .venv/bin/python benchmarks/bench_batch.py [PRESET] [N] [CHUNK]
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
weave = jw.preset(name)
ms = batch.latin_hypercube(n, seed=0)
t = time.perf_counter()
ev = batch.Evaluator(weave)
setup = time.perf_counter() - t

t = time.perf_counter()
ev.many(ms[:chunk])
compile_many = time.perf_counter() - t
t = time.perf_counter()
ev.one(ms[0])
compile_one = time.perf_counter() - t

t = time.perf_counter()
out_many = np.concatenate([ev.many(ms[i : i + chunk]) for i in range(0, n, chunk)])
t_many = time.perf_counter() - t
t = time.perf_counter()
out_loop = np.stack([ev.one(m) for m in ms])
t_loop = time.perf_counter() - t

print(f"{name}: {weave.n_yarns} yarns, {n} samples, chunk {chunk}, {len(ev.pairs)} candidate pairs; "
      f"jax {jax.__version__} on {jax.devices()[0].device_kind}")
print(f"setup {setup:.1f} s, compile vmapped {compile_many:.1f} s, compile single {compile_one:.1f} s")
print(f"vmapped chunks: {t_many:.2f} s ({1e3 * t_many / n:.2f} ms/sample)")
print(f"python loop:    {t_loop:.2f} s ({1e3 * t_loop / n:.2f} ms/sample)")
print(f"ratio loop / vmapped: {t_loop / t_many:.2f}x; largest difference {np.abs(out_many - out_loop).max():.2e}")
