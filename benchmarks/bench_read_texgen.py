"""``read_texgen`` of a TexGen model (issue 32 item 4), each run in a fresh process: with an
empty compilation cache, with the cache the previous run left, and a second call in the same
process (warm). Three runs of each; minimum and median printed.

    .venv/bin/python benchmarks/bench_read_texgen.py [MODEL.tg3 ...]

Default: TexGen's layer-to-layer-32 and orthogonal models in ``tests/data/texgen``
(``layer_to_layer.tg3``, ``orthogonal.tg3``).
"""

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, sys, time
t0 = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
from jaxweave._cache import enable_compilation_cache
enable_compilation_cache(sys.argv[2])
from jaxweave.texgen import read_texgen
times = []
for _ in range(2):
    t = time.perf_counter()
    model = read_texgen(sys.argv[1])
    jax.block_until_ready(model.rve)
    times.append(time.perf_counter() - t)
print(json.dumps({"first": times[0], "warm": times[1], "process": time.perf_counter() - t0,
                  "yarns": model.rve.n_yarns}))
"""


def child(model: str, cache: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, model, cache], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(models):
    for model in models:
        empty, cached, warm = [], [], []
        for _ in range(3):
            with tempfile.TemporaryDirectory() as cache:
                first = child(model, cache)
                again = child(model, cache)
            empty.append(first["first"])
            cached.append(again["first"])
            warm += [first["warm"], again["warm"]]
        print(f"{Path(model).name} ({first['yarns']} yarns):")
        for name, xs in (("fresh process, empty cache", empty), ("fresh process, warm cache", cached),
                         ("second call in the process", warm)):
            print(f"  {name:28s} min {min(xs):.2f} s, median {statistics.median(xs):.2f} s")


if __name__ == "__main__":
    data = Path(__file__).parent.parent / "tests/data/texgen"
    main(sys.argv[1:] or [str(data / "layer_to_layer.tg3"), str(data / "orthogonal.tg3")])
