"""What every benchmark here does with its result: name the commit, print the table, append it to --out."""

from __future__ import annotations

import concurrent.futures
import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

T = TypeVar("T")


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
    table of what ran so far, ``lines_so_far()`` and ``STOPPED_LINE``, then exit with status 130 (as
    ``python -m mjx_irl.run`` does on either signal).

    A benchmark cut short by its call's limit used to write nothing: on 2026-12-24 bench_env.py timed 7 of 8
    programs in a 390 s call and its table was lost (RESULTS.md). The exit is ``os._exit``, so programs still
    compiling in worker threads do not hold the process until they finish; further signals are ignored while the
    table is written. Python runs the handler only between bytecodes of the main thread: wrap long XLA calls of
    the main thread in ``in_worker``.
    """
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    except KeyboardInterrupt:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            finish_report(lines_so_far() + ["", STOPPED_LINE], out)
            sys.stdout.flush()
        finally:
            os._exit(130)
    finally:
        if previous is not None:  # None: a handler installed outside Python, which cannot be put back
            signal.signal(signal.SIGTERM, previous)


def in_worker(fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)`` in a worker thread, the main thread waiting on it where a signal can interrupt the wait.

    An XLA compilation or run on the main thread is one C call, during which Python defers its signal handlers
    (a SIGTERM during a 100 s compilation would take effect only after it, perhaps after the call's limit). The
    worker is not joined if ``report_even_if_stopped`` exits meanwhile.
    """
    pool = concurrent.futures.ThreadPoolExecutor(1)
    try:
        return pool.submit(fn, *args, **kwargs).result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def compile_all(compile_one: Callable[[T], T], jobs: list[T], workers: int) -> list[T]:
    """``[compile_one(job) for job in jobs]``, ``workers`` at a time in threads (XLA compiles outside the GIL), in
    order; prints how long they took.

    Inside ``report_even_if_stopped`` a signal ends the wait at once: the pool is not joined, so compilations in
    flight do not hold the table back (bench_env.py lost a whole table that way before 2026-12-24).
    """
    start = time.perf_counter()
    pool = concurrent.futures.ThreadPoolExecutor(workers)
    try:
        compiled = list(pool.map(compile_one, jobs))
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    print(f"compiled {len(compiled)} programs in {time.perf_counter() - start:.0f} s", flush=True)
    return compiled


@contextlib.contextmanager
def gpu_timing_lock():
    """Hold the file lock named by ``$BENCH_GPU_LOCK`` (if set) while timing.

    Benchmarks started side by side then compile together but time one at a time, so no two timings share the GPU.
    A timing can still overlap another process's compilation, whose autotuning runs kernels on the GPU (2026-12-25,
    RESULTS.md "The 200-iteration hammer IRL run whole"); a single process compiles all its programs before it times.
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
