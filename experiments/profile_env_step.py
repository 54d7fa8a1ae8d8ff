"""What an env step at a small batch is made of: a profiler trace of ``bench_env``'s program, summarised.

    python experiments/profile_env_step.py [--task hammer] [--batch 200] [--steps 20] [--repeats 3]
        [--variant NAME] [--policy NPZ] [--trace-dir DIR] [--out results.md]

``bench_env.py`` found (RESULTS.md, "Small batches") that an env step costs about 10 ms plus 10 µs per env on an
H100, so at the IRL run's 200 envs the fixed part is 82 % of the step. This traces ``--repeats`` runs of the same
compiled scan of ``--steps`` env steps under ``jax.profiler`` and reads the trace back with
``jax.profiler.ProfileData``: per plane and line of the trace (a GPU stream, a host thread), the number of events
and their summed duration, and the event names that take the most time. Per env step, the GPU streams' summed
kernel time against the wall time says whether the fixed cost is kernels that run (too many, too small) or time
the GPU waits on the host (the solver loop's exit test, launches). XLA turns command buffers off while profiling
unless ``--xla_enable_command_buffers_during_profiling=true`` is in ``XLA_FLAGS``; the report names the flags.

A second table gives each MJX stage's share of the kernels: the program is compiled with named scopes around the
stage functions of ``mujoco.mjx._src`` that ``mjx.step`` calls (``MJX_STAGES``, added for this program only), so
each optimised HLO instruction's ``op_name`` names its stage, and each traced kernel is mapped to its instruction
through its own name (XLA names a fusion's kernel after the fusion) or its ``hlo_op`` stat or, failing both, its
``tf_op`` stat (``event_op_name``). A third table lists the costliest kernels with those stats, to check the
mapping. Which stages grow with the batch is what a sweep (1600 envs) and a large batch (8192) pay for beyond the
fixed cost.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import datetime
import glob
import importlib
import os
import re
import tempfile
import time

import jax

from bench_env import VARIANTS, Job, compile_job, load_policy, policy_setting, time_job  # experiments/bench_env.py
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.envs import default_sim
from report import finish_report, git_commit, gpu_timing_lock  # experiments/report.py

# Host-thread lines of Python itself say nothing about the program.
SKIPPED_LINES = ("python",)

# The functions of mujoco.mjx._src (3.17.0) that mjx.step calls, module by module, that MJX itself does not scope.
# MJX scopes step, forward, fwd_position, fwd_velocity, fwd_actuation, fwd_acceleration, solve, euler and _advance;
# each of these is looked up on its module when called, so wrapping the module attribute scopes every call.
MJX_STAGES = {
    "smooth": ("kinematics", "com_pos", "tendon", "crb", "tendon_armature", "factor_m", "solve_m", "transmission",
               "com_vel", "rne", "tendon_bias"),
    "collision_driver": ("collision",),
    "constraint": ("make_constraint",),
    "passive": ("passive",),
    "sensor": ("sensor_pos", "sensor_vel", "sensor_acc"),
    "solver": ("_linesearch", "_update_constraint", "_update_gradient"),
}
MJX_OWN_SCOPES = ("step", "forward", "fwd_position", "fwd_velocity", "fwd_actuation", "fwd_acceleration", "solve",
                  "euler", "_advance")
STAGE_SCOPES = frozenset(MJX_OWN_SCOPES) | {name for names in MJX_STAGES.values() for name in names}
# Control-flow instructions: on the CPU their events enclose the events of the instructions they run.
ENCLOSING_OPS = ("while", "conditional", "call")


@contextlib.contextmanager
def mjx_stage_scopes():
    """Within the block, each ``MJX_STAGES`` function runs inside ``jax.named_scope`` of its own name, so a program
    traced here carries the stage in its ``op_name`` metadata. The module attributes are restored on exit."""
    saved = []
    try:
        for module_name, names in MJX_STAGES.items():
            module = importlib.import_module(f"mujoco.mjx._src.{module_name}")
            for name in names:
                fn = getattr(module, name)
                saved.append((module, name, fn))
                setattr(module, name, _scoped(fn, name))
        yield
    finally:
        for module, name, fn in reversed(saved):
            setattr(module, name, fn)


def _scoped(fn, name: str):
    def scoped(*args, **kwargs):
        with jax.named_scope(name):
            return fn(*args, **kwargs)
    return scoped


def stage_of(op_name: str) -> str:
    """The two innermost stage scopes of an ``op_name`` path ("fwd_position/collision", "solve/_linesearch"), one
    if only one is there, and "outside mjx.step" for an instruction of none (the env's own observation, reward,
    reset and the benchmark's loop)."""
    scopes = [part for part in op_name.split("/") if part in STAGE_SCOPES and part not in ("step", "forward")]
    return "/".join(scopes[-2:]) if scopes else "outside mjx.step"


_INSTRUCTION = re.compile(r'^\s*(?:ROOT\s+)?%?([^\s=]+)\s*=.*?\bmetadata=\{[^}]*?op_name="([^"]*)"')


def hlo_op_names(hlo_text: str) -> dict[str, str]:
    """Instruction name -> ``op_name`` of every instruction of an optimised HLO module's text, also under the name
    with every character other than a letter, a digit or "_" replaced by "_" (how XLA's GPU backend names the kernel
    of a fusion: ``input_reduce_fusion.15`` runs as ``input_reduce_fusion_15``)."""
    names = {}
    for line in hlo_text.splitlines():
        match = _INSTRUCTION.match(line)
        if match:
            name, op_name = match.groups()
            names[name] = op_name
            names.setdefault(re.sub(r"\W", "_", name), op_name)
    return names


def event_op_name(name: str, stats: dict[str, str], op_names: dict[str, str]) -> str | None:
    """A traced event's ``op_name``: its own name's instruction (XLA names a fusion's kernel after it), else its
    ``hlo_op`` stat's instruction, else its ``tf_op`` stat (JAX's op name); None for an event of no instruction (a
    library's kernel). The kernel's own name comes first: read by ``tf_op`` first, the 2026-12-24 H200 trace put
    every kernel "outside mjx.step", and what its stats held was not kept (``summarise_kernel_attribution`` now
    reports it). A likely cause: xprof issues 2544 and 3070 report that a kernel run from an XLA command buffer
    carries the command buffer's name, not its instruction's; so a ``tf_op`` that names one is no instruction."""
    for key in (name, stats.get("hlo_op")):
        if key and key in op_names:
            return op_names[key]
    tf_op = stats.get("tf_op", "")
    return tf_op if tf_op and not tf_op.startswith("command_buffer") else None


def event_stage(name: str, stats: dict[str, str], op_names: dict[str, str]) -> str:
    """The MJX stage (``stage_of``) of a traced event's instruction (``event_op_name``), or "no instruction found"."""
    op_name = event_op_name(name, stats, op_names)
    return stage_of(op_name) if op_name is not None else "no instruction found"


def kernel_events(data: jax.profiler.ProfileData):
    """(name, stats, duration in ns) of each kernel of the trace: the events of its ``/device:`` planes, or, for a
    trace without any (a CPU run), the events that name an HLO instruction, less control flow (``ENCLOSING_OPS``),
    whose events enclose their body's."""
    planes = [plane for plane in data.planes if plane.name.startswith("/device:")]
    on_device = bool(planes)
    if not on_device:
        planes = [plane for plane in data.planes if plane.name.startswith("/host:")]
    for plane in planes:
        for line in plane.lines:
            if line.name.startswith(SKIPPED_LINES):
                continue
            for event in line.events:
                stats = {key: str(value) for key, value in event.stats}
                if not on_device and ("hlo_op" not in stats or stats["hlo_op"].startswith(ENCLOSING_OPS)):
                    continue
                yield event.name, stats, event.duration_ns


def summarise_stages(data: jax.profiler.ProfileData, op_names: dict[str, str], env_steps: int) -> list[str]:
    """Markdown lines: per MJX stage (``stage_of``) of ``kernel_events``, kernels and µs per env step and share of
    the kernel time."""
    totals = collections.defaultdict(lambda: [0.0, 0])
    for name, stats, duration in kernel_events(data):
        stage = event_stage(name, stats, op_names)
        totals[stage][0] += duration
        totals[stage][1] += 1
    whole = sum(ns for ns, _ in totals.values()) or 1.0
    lines = ["| MJX stage | kernels per env step | µs per env step | share |", "|---|---:|---:|---:|"]
    for stage, (ns, count) in sorted(totals.items(), key=lambda item: -item[1][0]):
        lines.append(f"| {stage} | {count / env_steps:.1f} | {ns / 1e3 / env_steps:.1f} | {ns / whole:.1%} |")
    return lines


def summarise_kernel_attribution(data: jax.profiler.ProfileData, op_names: dict[str, str], env_steps: int,
                                 top: int) -> list[str]:
    """Markdown lines: the ``top`` costliest kernel names of ``kernel_events`` with the ``hlo_op`` and ``tf_op``
    stats of their first event and the stage they were given, so a report shows what the trace's stats held (the
    2026-12-24 H200 trace gave every kernel "outside mjx.step", and what its stats held was not kept)."""
    totals = collections.defaultdict(lambda: [0.0, 0, None])
    for name, stats, duration in kernel_events(data):
        entry = totals[name]
        entry[0] += duration
        entry[1] += 1
        if entry[2] is None:
            entry[2] = stats
    lines = ["| kernel | µs per env step | count per env step | hlo_op | tf_op | stage |",
             "|---|---:|---:|---|---|---|"]
    for name, (ns, count, stats) in sorted(totals.items(), key=lambda item: -item[1][0])[:top]:
        stage = event_stage(name, stats, op_names)
        lines.append(f"| `{name[:60]}` | {ns / 1e3 / env_steps:.1f} | {count / env_steps:.1f} | "
                     f"`{stats.get('hlo_op', '')[:60]}` | `{stats.get('tf_op', '')[-80:]}` | {stage} |")
    return lines


def summarise_trace(data: jax.profiler.ProfileData, env_steps: int, top: int) -> list[str]:
    """Markdown lines: per plane and line, event count and time per env step, and the costliest event names.

    Args:
      data: the trace, read from the ``.xplane.pb`` file ``jax.profiler.trace`` wrote.
      env_steps: env steps the traced region ran (``steps * repeats``), the divisor of every figure.
      top: how many event names to list per line.
    """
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
    parser.add_argument("--policy", help="act with this policy's mean actions (npz, DAPG layout), as bench_env.py's "
                                         "--policy, instead of uniform random ones")
    parser.add_argument("--top", type=int, default=6, help="event names listed per trace line (default: 6)")
    parser.add_argument("--trace-dir", help="keep the trace here (default: a temporary directory)")
    parser.add_argument("--out", help="append the Markdown report to this file")
    args = parser.parse_args()
    if args.variant is not None and args.variant not in VARIANTS:
        parser.error(f"unknown --variant {args.variant!r}; known: {', '.join(VARIANTS)}")
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    # The persistent cache's key leaves out op_name metadata: a program cached without the stage scopes would come
    # back without them. JAX fixes the cache's on/off at a process's first compilation, so this comes before any.
    jax.config.update("jax_enable_compilation_cache", False)

    sim = dataclasses.replace(default_sim(args.task), **VARIANTS[args.variant] if args.variant else {})
    policy = load_policy(parser, args.policy, args.task) if args.policy else None
    setting = args.variant or "default"
    setting = policy_setting(setting, args.policy) if policy is not None else setting
    with mjx_stage_scopes():  # named scopes only: the same operations as bench_env.py's program
        job = compile_job(Job(args.task, args.batch, setting, sim, policy), args.steps)
    trace_dir = args.trace_dir or tempfile.mkdtemp(prefix="profile_env_step_")
    # Under $BENCH_GPU_LOCK, as bench_env's timings: a profile started beside benchmarks once timed (and slowed)
    # theirs (2026-12-25, RESULTS.md "The 200-iteration hammer IRL run whole").
    with gpu_timing_lock():
        untraced = time_job(job, args.steps, args.repeats)  # warms up, then bench_env's figure for this program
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
             f"{args.repeats} runs of {args.steps} steps, as bench_env.py: {untraced['steps_per_s']:,.0f} env "
             f"steps/s), {traced / env_steps * 1e3:.2f} ms under the profiler. Compile {job.compile_s:.0f} s. "
             f"Trace: {path}", ""]
    data = jax.profiler.ProfileData.from_file(path)  # read once for both tables
    lines += summarise_trace(data, env_steps, args.top)
    lines += ["", "Kernel time per MJX stage (the two innermost stage scopes of each kernel's instruction):", ""]
    op_names = hlo_op_names(job.compiled.as_text())
    lines += summarise_stages(data, op_names, env_steps)
    lines += ["", "The costliest kernels, the stats of their first event and the stage given them:", ""]
    lines += summarise_kernel_attribution(data, op_names, env_steps, top=3 * args.top)
    finish_report(lines, args.out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
