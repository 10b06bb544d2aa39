"""The tuning constants of the stop rule, as one hashable options object.

They change speed and memory, never the fields: a buffer guessed too small is grown and its batch
run again, a smaller chunk only means more loop steps. Being a frozen dataclass, an
:class:`InflateOptions` is a static argument of the compiled kernels, so a changed option keys a
new compile instead of being read from a module global at trace time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["InflateOptions", "DEFAULT_OPTIONS"]


@dataclass(frozen=True)
class InflateOptions:
    """Attributes:
    chunk: rays per step of the evaluation loops; small enough that a step's intermediates stay
        in cache (one vmap over a pair's thousands of rays is several times slower on a CPU).
    small_chunk: rays per step where a buffer holds a few real rays only (the node rays that meet
        the neighbour, the violations: a handful per pair on a 3D weave).
    rays_per_call: near rays per compiled call at most (pairs are chunked to stay below it).
    meeting_guess: first guess of the node rays that meet the neighbour, as a fraction of the
        near refined rays over ``refine**2``.
    violation_guess: first guess of the violations, as a fraction of the near refined rays.
    bracket_margin: how far below the smallest of its cell's node limits (less their spread) the
        root of a violation is looked for before the pair is solved again from scratch.
    """

    chunk: int = 256
    small_chunk: int = 32
    rays_per_call: int = 1 << 17
    meeting_guess: float = 0.75
    violation_guess: float = 0.4
    bracket_margin: float = 0.05

    def __post_init__(self):
        for name in ("chunk", "small_chunk", "rays_per_call"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
        for name in ("meeting_guess", "violation_guess"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name}: must be in (0, 1], got {getattr(self, name)!r}")
        if not math.isfinite(self.bracket_margin):
            raise ValueError(f"bracket_margin: must be finite, got {self.bracket_margin!r}")


DEFAULT_OPTIONS = InflateOptions()
