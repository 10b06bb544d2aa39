"""Keep a long-lived process within Linux's limit on memory mappings.

XLA's CPU backend maps the machine code of every compiled kernel separately (three mappings per
kernel, about 8,000 for the compiled calls of one inflate-until-contact on a 3D weave), and Linux
caps a process at ``vm.max_map_count`` mappings (65,530 by default). A process that compiles many
shapes, a batch study or a test session, reaches the cap after a handful of RVEs and dies inside
XLA (``Cannot allocate memory`` or a segmentation fault). :func:`release_if_crowded` clears JAX's
compilation caches when more than :data:`SHARE` of the cap is in use: their code is unmapped, and
what is needed again compiles again. The share leaves room for two more such compiles (a lower
one cleared the caches of a benchmark process between its compile and its timed call).
"""

from __future__ import annotations

import gc

import jax

#: The share of ``vm.max_map_count`` in use at which the caches are cleared.
SHARE = 0.7


def map_counts() -> tuple[int, int] | None:
    """``(mappings in use, the cap)`` for this process, ``None`` where ``/proc`` does not say."""
    try:
        with open("/proc/self/maps", "rb") as fh:
            n = sum(1 for _ in fh)
        with open("/proc/sys/vm/max_map_count") as fh:
            cap = int(fh.read())
    except (OSError, ValueError):
        return None
    return n, cap


def release_if_crowded(share: float = SHARE) -> bool:
    """Clear JAX's compilation caches if more than ``share`` of the mapping cap is in use;
    returns whether it did."""
    counts = map_counts()
    if counts is None or counts[0] <= share * counts[1]:
        return False
    jax.clear_caches()
    gc.collect()
    return True
