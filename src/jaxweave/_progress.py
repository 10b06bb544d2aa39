"""Progress of a command on stderr: a line per stage, and on a terminal a live line (rich)."""

from __future__ import annotations

import sys
import time

__all__ = ["progress_reporter", "stop_progress"]

LIVE = []  # live progress displays of the running command, stopped by the CLI's main()


def progress_reporter(quiet: bool, lines: bool = True):
    """Progress on stderr: a line per stage with the seconds since the start, and on a terminal
    also a live line (spinner, the stage running, its elapsed time: rich) that keeps moving
    while a long stage, such as fTetWild in its child process, runs.

    ``lines=False`` (the shorter commands: show, geometry, render) keeps only the live line, which
    vanishes when the command ends, so that their stderr holds nothing but an error line."""
    start = time.perf_counter()
    line = lambda stage: f"[{time.perf_counter() - start:7.1f} s] {stage} ..."  # noqa: E731
    if quiet:
        return lambda stage: None
    if not sys.stderr.isatty():  # a log or a pipe: plain lines only
        if not lines:
            return lambda stage: None
        return lambda stage: print(line(stage), file=sys.stderr, flush=True)
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    live = Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                    console=Console(stderr=True), transient=True)
    task = live.add_task("starting", total=None)
    live.start()
    LIVE.append(live)

    def report(stage: str) -> None:
        if lines:
            live.console.print(line(stage), markup=False, highlight=False)
        live.reset(task, description=stage)

    return report


def stop_progress() -> None:
    """Stop every live display (the command ended, or failed)."""
    while LIVE:
        LIVE.pop().stop()
