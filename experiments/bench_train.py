"""Training throughput: env steps/s through the whole jitted iteration, and a vmapped sweep vs sequential runs.

    python experiments/bench_train.py [--task hammer] [--methods dapg,ours] [--trajectories 200,1024]
        [--iterations 3] [--sweep-members 8] [--out results.md]

For each method and trajectories-per-iteration it compiles ``make_train``'s ``train_step`` (rollout on MJX, GAE,
value fit, NPG step, and for IRL methods noise samples, discriminator fit and reward normalisation), runs one
iteration to warm up, times ``--iterations`` more and reports env steps/s = trajectories * horizon / s (issue
targets: >= 80K env steps/s for DAPG on one H100). ``--sweep-members M`` also times M (beta, omega) members of
``ours`` vmapped in one program against one member run M times one after another (issue target: M = 8 at >= 5x).
Needs the GPU for paper-sized batches; prints one Markdown table (appended to --out).
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from mjx_irl import train
from mjx_irl.demos import load_demos
from mjx_irl.envs import make
from mjx_irl.irl.config import IRLHyperparams
from report import finish_report, git_commit  # experiments/report.py

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "demos"


def _timed(step, state, iterations: int) -> tuple[float, float]:
    start = time.perf_counter()
    state, metrics = jax.block_until_ready(step(state))
    compile_and_first = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(iterations):
        state, metrics = step(state)
    jax.block_until_ready(metrics)
    return (time.perf_counter() - start) / iterations, compile_and_first


def bench(task: str, method: str, trajectories: int, iterations: int, members: int = 0) -> dict:
    env = make(task)
    demos = train.demos_for_training(load_demos(ASSETS / f"{task}.npz", task=task), env.episode_length)
    config = train.TrainConfig(task=task, method=method, num_trajectories=trajectories)
    init_fn, train_step = train.make_train(config, env, demos)
    key = jax.random.PRNGKey(0)
    if members:
        keys = jax.random.split(key, members)
        hparams = IRLHyperparams(
            reward_norm_step=jnp.linspace(0.0, 0.005, members, dtype=jnp.float32),
            noise_sample_ratio=jnp.full((members,), 0.2, jnp.float32),
        )
        state = jax.jit(jax.vmap(init_fn))(keys, hparams)
        seconds, first = _timed(jax.jit(jax.vmap(train_step)), state, iterations)
    else:
        state = jax.jit(init_fn)(key)
        seconds, first = _timed(jax.jit(train_step), state, iterations)
    steps = trajectories * env.episode_length * max(members, 1)
    return {"task": task, "method": method, "trajectories": trajectories, "members": max(members, 1),
            "seconds_per_iteration": seconds, "env_steps_per_s": steps / seconds, "first_call_s": first}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hammer")
    parser.add_argument("--methods", default="dapg,ours")
    parser.add_argument("--trajectories", default="200,1024")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--sweep-members", type=int, default=0)
    parser.add_argument("--out")
    args = parser.parse_args()
    lines = [f"### Training throughput — {jax.devices()[0].device_kind}, {datetime.date.today()}, commit {git_commit()}",
             "", "| task | method | trajectories/iter | members | s/iteration | env steps/s | first call s |",
             "|---|---|---|---|---|---|---|"]

    def emit(r):
        lines.append(f"| {r['task']} | {r['method']} | {r['trajectories']} | {r['members']} | "
                     f"{r['seconds_per_iteration']:.2f} | {r['env_steps_per_s']:,.0f} | {r['first_call_s']:.0f} |")
        print(lines[-1], flush=True)

    for method in args.methods.split(","):
        for n in (int(x) for x in args.trajectories.split(",")):
            emit(bench(args.task, method, n, args.iterations))
    if args.sweep_members:
        n = int(args.trajectories.split(",")[0])
        single = bench(args.task, "ours", n, args.iterations)
        swept = bench(args.task, "ours", n, args.iterations, members=args.sweep_members)
        emit(swept)
        speedup = args.sweep_members * single["seconds_per_iteration"] / swept["seconds_per_iteration"]
        lines.append(f"\n{args.sweep_members}-member sweep vs the same runs one after another: {speedup:.1f}x")
        print(lines[-1], flush=True)
    finish_report(lines, args.out)


if __name__ == "__main__":
    main()
