"""Env throughput: env steps/s of ``jit(vmap(step))`` per task and batch size, next to the reference CPU env.

    python experiments/bench_env.py [--tasks hammer,door,pen,relocate] [--batches 1024,4096,16384]
        [--steps 50] [--variants] [--reference] [--out results.md]

Each measurement jit-compiles a ``lax.scan`` of ``--steps`` env steps of ``vmap(step)`` under uniform random actions
in [-1, 1] (drawn inside the compiled function), runs it once to warm up, then times ``--repeats`` runs and reports
the median (env steps/s = batch * steps / seconds; one env step = 5 physics substeps). ``--variants`` also times
hammer at one batch size under alternative solver settings (each setting's gain goes into RESULTS.md).
``--reference`` times the Gymnasium-Robotics env on one CPU core.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.envs import SimConfig, make
from report import finish_report, git_commit  # experiments/report.py

VARIANTS = {
    "default": {},
    "ls_iterations=8": {"ls_iterations": 8},
    "ls_iterations=16": {"ls_iterations": 16},
    "no hand self-collisions": {"hand_self_collisions": False},
    "solver_iterations=2": {"solver_iterations": 2},
}


def time_env(task: str, batch: int, steps: int, repeats: int, sim: SimConfig = SimConfig()) -> dict:
    env = make(task, sim)

    @jax.jit
    def run(key):
        states = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(states, k):
            actions = jax.random.uniform(k, (batch, env.action_size), jnp.float32, -1.0, 1.0)
            states = jax.vmap(env.step)(states, actions)
            return states, states.reward.mean()

        states, rewards = jax.lax.scan(body, states, jax.random.split(key, steps))
        return rewards, jnp.all(jnp.isfinite(states.data.qpos))

    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.PRNGKey(0)))
    compile_s = time.perf_counter() - start
    times = []
    finite = True
    for r in range(repeats):
        start = time.perf_counter()
        _, ok = jax.block_until_ready(run(jax.random.PRNGKey(r + 1)))
        times.append(time.perf_counter() - start)
        finite &= bool(ok)
    # The timed region includes the batched reset (one mjx.forward per env), < 1/steps of the work.
    seconds = statistics.median(times)
    return {
        "task": task,
        "batch": batch,
        "steps_per_s": batch * steps / seconds,
        "compile_s": compile_s,
        "finite": finite,
        "contact_slots": int(env.mjx_model.npair),
    }


def time_reference(task: str, steps: int = 2000) -> float:
    from mjx_irl.envs.reference import make_reference

    ref = make_reference(task)
    ref.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, ref.action_space.shape[0]))
    start = time.perf_counter()
    for a in actions:
        ref.step(a)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default="hammer,door,pen,relocate")
    parser.add_argument("--batches", default="1024,4096,16384")
    parser.add_argument("--steps", type=int, default=50, help="env steps per timed run (default: 50)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--variants", action="store_true", help="time hammer under alternative solver settings")
    parser.add_argument("--variant-batch", type=int, default=8192)
    parser.add_argument("--reference", action="store_true", help="time the reference CPU env on one core")
    parser.add_argument("--out", help="append the Markdown table to this file")
    args = parser.parse_args()

    device = jax.devices()[0].device_kind
    lines = [f"### Env throughput — {device}, {datetime.date.today()}, commit {git_commit()}", "",
             "| task | setting | batch | env steps/s | compile s | contact pairs | finite |",
             "|---|---|---|---|---|---|---|"]

    def emit(row, setting):
        lines.append(f"| {row['task']} | {setting} | {row['batch']} | {row['steps_per_s']:,.0f} | "
                     f"{row['compile_s']:.0f} | {row['contact_slots']} | {row['finite']} |")
        print(lines[-1], flush=True)

    for task in args.tasks.split(","):
        for batch in (int(b) for b in args.batches.split(",")):
            emit(time_env(task, batch, args.steps, args.repeats), "default")
    if args.variants:
        for name, overrides in VARIANTS.items():
            if name == "default":
                continue
            sim = dataclasses.replace(SimConfig(), **overrides)
            emit(time_env("hammer", args.variant_batch, args.steps, args.repeats, sim), name)
    if args.reference:
        lines += ["", "| task | reference CPU env steps/s (1 core) |", "|---|---|"]
        for task in args.tasks.split(","):
            lines.append(f"| {task} | {time_reference(task):,.0f} |")
            print(lines[-1], flush=True)
    finish_report(lines, args.out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
