"""What every benchmark here does with its result: name the commit, print the table, append it to --out."""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess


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
