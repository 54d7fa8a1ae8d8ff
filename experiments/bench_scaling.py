"""Scaling over devices: env steps/s of the training step and of a sweep on 1, 2, 4, 8 devices.

    python experiments/bench_scaling.py [--task door] [--method ours] [--num-envs 200]
        [--members-per-device 4] [--iterations 3] [--devices 1,2,4,8] [--out results.md]

NOT RUN in this repository's history: it needs a machine with several GPUs, which the project did not have
when it was written; it was only smoke-tested on CPU with simulated devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4 python experiments/bench_scaling.py --task point_mass
--num-envs 4 --members-per-device 2``), which says nothing about GPU speed.

Rows, for every device count D in ``--devices`` that ``jax.local_devices()`` offers:
  * ``single run``: one member (the training step of a plain run), its env batch split over D devices
    (``parallel.env_mesh``, as ``--devices D`` does for a one-member run); fixed work, split finer.
  * ``sweep, weak``: ``members-per-device x D`` members sharded over D devices (``parallel.jit_member_step``);
    ideal scaling keeps the time per iteration constant and multiplies env steps/s by D.
  * ``sweep, strong``: ``members-per-device x max(D)`` members over D devices (fixed work, split finer).
Each is compiled as ``mjx_irl.run`` compiles it (``run.compile_step``), stepped once to warm up, then timed
over ``--iterations`` steps (median). env steps/s = members x num_envs x episode_length / seconds per step.
Efficiency = (env steps/s) / (D x env steps/s per device at the smallest D of the same rows).
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import time

import jax

from mjx_irl import parallel, run
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from report import finish_report  # experiments/report.py


def build(task: str, method: str, num_envs: int, members: int, env_mesh=None) -> run.Trainer:
    demos = None if method == "npg" else str(run.SHIPPED_DEMOS_DIR / f"{task}.npz")
    if task in run.TEST_TASKS and demos is not None:
        raise SystemExit(f"no shipped demonstrations for {task}; use --method npg")
    options = run.RunOptions(task=task, method=method, preset="gpu", iterations=1, num_envs=num_envs,
                             checkpoint_every=1, seeds=tuple(range(members)), demos=demos)
    sharding = None if env_mesh is None else parallel.env_batch_sharding(env_mesh)
    return run.build_trainer(options, run.load_demo_set(options), None, None, env_sharding=sharding)


def time_step(trainer: run.Trainer, num_devices: int, iterations: int, env_mesh=None) -> dict:
    """Median seconds of one compiled chunk step of all the trainer's members, split over ``num_devices``
    (by member; or, with ``env_mesh``, the one member's env batch over that mesh)."""
    mesh = env_mesh or (parallel.member_mesh(num_devices) if num_devices > 1 else None)
    if mesh is not None and env_mesh is None:
        trainer = trainer.with_chunk_size(parallel.chunk_size_for_devices(trainer.num_members, num_devices))
    start = time.perf_counter()
    trainer, step = run.compile_step(trainer, estimate_chunk=False, mesh=mesh)
    compile_s = time.perf_counter() - start
    (state,) = trainer.initial_state()
    if env_mesh is not None:
        state = jax.device_put(state, parallel.replicated_sharding(env_mesh))
    elif mesh is not None:
        state = parallel.shard_members(state, mesh)
    state, _ = jax.block_until_ready(step(state))  # warm-up
    times = []
    for _ in range(iterations):
        start = time.perf_counter()
        state, _ = jax.block_until_ready(step(state))
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    env_steps = trainer.num_members * trainer.config.options.num_envs * trainer.env.episode_length
    return {"members": trainer.num_members, "seconds": seconds, "steps_per_s": env_steps / seconds,
            "compile_s": compile_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="door")
    parser.add_argument("--method", default="ours", choices=run.METHODS)
    parser.add_argument("--num-envs", type=int, default=200, help="trajectories per member (default: the paper's)")
    parser.add_argument("--members-per-device", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=3, help="timed steps per row (median)")
    parser.add_argument("--devices", default="1,2,4,8", help="device counts to try (those available are used)")
    parser.add_argument("--out", help="append the Markdown table to this file")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend

    available = jax.local_device_count()
    counts = [d for d in (int(text) for text in args.devices.split(",")) if d <= available]
    per_device, largest = args.members_per_device, max(counts)
    lines = [f"### Device scaling — {available} x {jax.local_devices()[0].device_kind}, {args.task} / "
             f"{args.method}, {args.num_envs} envs per member, {datetime.date.today()}", "",
             "| rows | devices | members | s / iteration | env steps/s | efficiency | compile s |",
             "|---|---|---|---|---|---|---|"]

    def emit(label: str, devices: int, row: dict, baseline: float | None) -> None:
        efficiency = "" if baseline is None else f"{row['steps_per_s'] / (devices * baseline):.2f}"
        lines.append(f"| {label} | {devices} | {row['members']} | {row['seconds']:.3f} | {row['steps_per_s']:,.0f} | "
                     f"{efficiency} | {row['compile_s']:.0f} |")
        print(lines[-1], flush=True)

    single_baseline = None
    for devices in counts:
        mesh = parallel.env_mesh(devices) if devices > 1 else None
        row = time_step(build(args.task, args.method, args.num_envs, 1, mesh), devices, args.iterations, mesh)
        single_baseline = single_baseline or row["steps_per_s"] / devices
        emit("single run", devices, row, single_baseline)
    sweeps = (("sweep, weak", lambda d: per_device * d), ("sweep, strong", lambda d: per_device * largest))
    for label, members_of in sweeps:
        per_device_baseline = None  # env steps/s per device at the smallest device count
        for devices in counts:
            row = time_step(build(args.task, args.method, args.num_envs, members_of(devices)), devices,
                            args.iterations)
            per_device_baseline = per_device_baseline or row["steps_per_s"] / devices
            emit(label, devices, row, per_device_baseline)
    finish_report(lines, args.out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
