"""Batched RVE generation for optimisation data (issue 7, study 3).

The work is in :mod:`jaxweave.batch` (so that ``jaxweave batch`` runs the same code); this
script is its command line: ``python studies/batch_dataset.py layer-to-layer --n 1000 --out
out/batch`` evaluates 1,000 Latin-hypercube samples with ``jax.vmap`` in chunks;
``--mesh 20`` also meshes the first 20 valid samples (local processes, or ``--scheduler
tcp://host:port`` for a Dask cluster). See docs/studies.md.
"""

from __future__ import annotations

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

from jaxweave.cli import add_batch_arguments, run_batch  # noqa: E402


def main(argv=None) -> int:
    from jaxweave._cache import enable_compilation_cache

    enable_compilation_cache()  # the persistent compilation cache (jaxweave._cache)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_batch_arguments(ap)
    args = ap.parse_args(argv)
    try:
        return run_batch(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
