"""What an env step at a small batch is made of: a profiler trace of ``bench_env``'s program, summarised.

    python experiments/profile_env_step.py [--task hammer] [--batch 200] [--steps 20] [--repeats 3]
        [--variant NAME] [--trace-dir DIR] [--out results.md]

``bench_env.py`` found (RESULTS.md, "Small batches") that an env step costs about 10 ms plus 10 µs per env on an
H100, so at the IRL run's 200 envs the fixed part is 82 % of the step. This traces ``--repeats`` runs of the same
compiled scan of ``--steps`` env steps under ``jax.profiler`` and reads the trace back with
``jax.profiler.ProfileData``: per plane and line of the trace (a GPU stream, a host thread), the number of events
and their summed duration, and the event names that take the most time. Per env step, the GPU streams' summed
kernel time against the wall time says whether the fixed cost is kernels that run (too many, too small) or time
the GPU waits on the host (the solver loop's exit test, launches). XLA turns command buffers off while profiling
unless ``--xla_enable_command_buffers_during_profiling=true`` is in ``XLA_FLAGS``; the report names the flags.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import glob
import os
import tempfile
import time

import jax

from bench_env import VARIANTS, Job, compile_job, time_job  # experiments/bench_env.py
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.envs import SimConfig
from report import finish_report, git_commit  # experiments/report.py

# Host-thread lines of Python itself say nothing about the program.
SKIPPED_LINES = ("python",)


def summarise_trace(path: str, env_steps: int, top: int) -> list[str]:
    """Markdown lines: per plane and line, event count and time per env step, and the costliest event names.

    Args:
      path: an ``.xplane.pb`` file written by ``jax.profiler.trace``.
      env_steps: env steps the traced region ran (``steps * repeats``), the divisor of every figure.
      top: how many event names to list per line.
    """
    data = jax.profiler.ProfileData.from_file(path)
    lines = ["| plane | line | events per env step | summed µs per env step | busy µs per env step | "
             "costliest events (µs per env step, count per env step) |", "|---|---|---:|---:|---:|---|"]
    for plane in data.planes:
        for line in plane.lines:
            if line.name.startswith(SKIPPED_LINES):
                continue
            events = [(e.name, e.start_ns, e.duration_ns) for e in line.events]
            if not events:
                continue
            by_name = collections.defaultdict(lambda: [0.0, 0])
            for name, _, duration in events:
                by_name[name][0] += duration
                by_name[name][1] += 1
            costliest = sorted(by_name.items(), key=lambda item: -item[1][0])[:top]
            names = "; ".join(f"`{name[:60]}` {ns / 1e3 / env_steps:.1f}, {count / env_steps:.1f}"
                              for name, (ns, count) in costliest)
            lines.append(f"| {plane.name} | {line.name[:40]} | {len(events) / env_steps:.1f} | "
                         f"{sum(d for _, _, d in events) / 1e3 / env_steps:.1f} | "
                         f"{busy_ns(events) / 1e3 / env_steps:.1f} | {names} |")
    return lines


def busy_ns(events: list[tuple[str, float, float]]) -> float:
    """Length of the union of the events' intervals (nested or overlapping events counted once)."""
    total, end = 0.0, float("-inf")
    for _, start, duration in sorted(events, key=lambda e: e[1]):
        stop = start + duration
        if stop > end:
            total += stop - max(start, end)
            end = stop
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hammer")
    parser.add_argument("--batch", type=int, default=200, help="envs (default: 200, the IRL run's)")
    parser.add_argument("--steps", type=int, default=20, help="env steps per traced run (default: 20)")
    parser.add_argument("--repeats", type=int, default=3, help="traced runs (default: 3)")
    parser.add_argument("--variant", help=f"a setting of bench_env.VARIANTS: {', '.join(VARIANTS)}")
    parser.add_argument("--top", type=int, default=6, help="event names listed per trace line (default: 6)")
    parser.add_argument("--trace-dir", help="keep the trace here (default: a temporary directory)")
    parser.add_argument("--out", help="append the Markdown report to this file")
    args = parser.parse_args()
    if args.variant is not None and args.variant not in VARIANTS:
        parser.error(f"unknown --variant {args.variant!r}; known: {', '.join(VARIANTS)}")
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend

    sim = dataclasses.replace(SimConfig(), **VARIANTS[args.variant]) if args.variant else SimConfig()
    job = compile_job(Job(args.task, args.batch, args.variant or "default", sim), args.steps)
    untraced = time_job(job, args.steps, args.repeats)  # warms up, then bench_env's figure for this program
    trace_dir = args.trace_dir or tempfile.mkdtemp(prefix="profile_env_step_")
    start = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for r in range(args.repeats):
            jax.block_until_ready(job.compiled(jax.random.PRNGKey(r + 1)))
    traced = time.perf_counter() - start
    env_steps = args.steps * args.repeats
    path = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))[-1]

    flags = os.environ.get("XLA_FLAGS", "")
    lines = [f"### One env step traced — {args.task}, {args.batch} envs, setting {job.setting}, "
             f"{jax.devices()[0].device_kind}, {datetime.date.today()}, commit {git_commit()}"
             + (f", XLA_FLAGS={flags}" if flags else ""), "",
             f"Wall time per env step: {args.batch / untraced['steps_per_s'] * 1e3:.2f} ms untraced (median of "
             f"{args.repeats} runs of {args.steps} steps, as bench_env.py: {untraced['steps_per_s']:,.0f} env steps/s), "
             f"{traced / env_steps * 1e3:.2f} ms under the profiler. Compile {job.compile_s:.0f} s. Trace: {path}", ""]
    lines += summarise_trace(path, env_steps, args.top)
    finish_report(lines, args.out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
