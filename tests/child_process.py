"""Waiting on a child process that a test is about to interrupt (SIGKILL, SIGTERM, Ctrl-C)."""

import subprocess
import time
from collections.abc import Callable
from pathlib import Path


def wait_until(process: subprocess.Popen, condition: Callable[[], bool], timeout_s: float, waiting_for: str) -> None:
    """Return once ``condition()`` holds, polling every 50 ms while ``process`` runs.

    Fails with the tail of the process's stderr (it must be a pipe) if the process exits first, and with
    ``waiting_for`` if ``timeout_s`` seconds pass: a signal sent after either would test nothing.
    """
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert process.poll() is None, process.stderr.read().decode()[-2000:]
        assert time.monotonic() < deadline, f"no {waiting_for} within {timeout_s:g} s"
        time.sleep(0.05)


def metrics_rows(run_dir: Path) -> int:
    """Complete lines of ``run_dir/metrics.jsonl`` (0 before it exists): the iterations logged so far."""
    path = run_dir / "metrics.jsonl"
    return path.read_text().count("\n") if path.exists() else 0
