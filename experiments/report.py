"""What every benchmark here does with its result: name the commit, print the table, append it to --out."""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        out = ""
    return out or "unknown"


def finish_report(lines: list[str], out: str | None) -> None:
    """Print the Markdown table and, with ``out``, append it to that file (e.g. experiments/RESULTS.md)."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        with open(out, "a") as f:
            f.write(text + "\n")


STOPPED_LINE = "(stopped by a signal before the end: only the rows above ran)"


def _interrupt(signum, frame):
    raise KeyboardInterrupt


@contextlib.contextmanager
def report_even_if_stopped(lines_so_far: Callable[[], list[str]], out: str | None) -> Iterator[None]:
    """Inside, SIGTERM (``timeout``, a device call's limit) and Ctrl-C print and append (``finish_report``) the
    table of what ran so far, ``lines_so_far()`` and ``STOPPED_LINE``, then exit with status 130.

    A benchmark cut short by its call's limit used to write nothing: on 2026-12-24 bench_env.py timed 7 of 8
    programs in a 390 s call and its table was lost (RESULTS.md). The exit is ``os._exit``, so programs still
    compiling in worker threads do not hold the process until they finish.
    """
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    except KeyboardInterrupt:
        finish_report(lines_so_far() + ["", STOPPED_LINE], out)
        sys.stdout.flush()
        os._exit(130)
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def gpu_timing_lock():
    """Hold the file lock named by ``$BENCH_GPU_LOCK`` (if set) while timing.

    Benchmarks started side by side then compile together but time one at a time, so no timing shares the GPU.
    """
    path = os.environ.get("BENCH_GPU_LOCK")
    if not path:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
