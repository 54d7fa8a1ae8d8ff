"""Training throughput: env steps/s through the whole jitted iteration, and a vmapped sweep vs sequential runs.

    python experiments/bench_train.py [--task hammer] [--methods dapg,ours] [--trajectories 200,1024]
        [--iterations 3] [--sweep-members 8] [--eval-episodes 0,32] [--out results.md]

For each method and trajectories-per-iteration it compiles ``make_train``'s ``train_step`` (rollout on MJX, GAE,
value fit, NPG step, and for IRL methods noise samples, discriminator fit and reward normalisation); all programs
are compiled first, a few at a time (``--compile-workers``). Each then runs one iteration to warm up and times
``--iterations`` more, alone, and reports env steps/s = trajectories * horizon / s (issue targets: >= 80K env
steps/s for DAPG on one H100). ``--sweep-members M`` also times M (beta, omega) members of ``ours`` vmapped in
one program against one member run M times one after another (issue target: M = 8 at >= 5x).
``--eval-episodes 0,32`` times each job without and with that many mean-action evaluation episodes in the batch
(``TrainConfig.evaluation_episodes``; env steps/s count the sampled trajectories only, as the runs do).
Needs the GPU for paper-sized batches; prints one Markdown table (appended to --out).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from mjx_irl import train
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.demos import load_demos
from mjx_irl.envs import make
from mjx_irl.irl.config import IRLHyperparams
from report import (compile_all, finish_report, git_commit, gpu_timing_lock, in_worker,  # experiments/report.py
                    report_even_if_stopped)

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "demos"


@dataclasses.dataclass
class Job:
    task: str
    method: str
    trajectories: int
    members: int = 0  # 0: one run; M: M (beta, omega) members vmapped in one program
    evaluation_episodes: int = 0  # mean-action episodes rolled beside the trajectories (TrainConfig)
    compiled: object = None
    state: object = None
    compile_s: float = 0.0


def compile_job(job: Job) -> Job:
    """Build the run's initial state and compile (ahead of time) its ``train_step``."""
    env = make(job.task)
    demos = train.demos_for_training(load_demos(ASSETS / f"{job.task}.npz", task=job.task), env.episode_length)
    config = train.TrainConfig(task=job.task, method=job.method, num_trajectories=job.trajectories,
                               evaluation_episodes=job.evaluation_episodes)
    init_fn, train_step = train.make_train(config, env, demos)
    key = jax.random.PRNGKey(0)
    start = time.perf_counter()
    if job.members:
        hparams = IRLHyperparams(
            reward_norm_step=jnp.linspace(0.0, 0.005, job.members, dtype=jnp.float32),
            noise_sample_ratio=jnp.full((job.members,), 0.2, jnp.float32),
        )
        job.state = jax.jit(jax.vmap(init_fn))(jax.random.split(key, job.members), hparams)
        step = train.vmap_members(train_step)
    else:
        job.state = jax.jit(init_fn)(key)
        step = train_step
    job.compiled = jax.jit(step).lower(job.state).compile()
    job.compile_s = time.perf_counter() - start
    return job


def time_job(job: Job, iterations: int, horizon: int) -> dict:
    state, metrics = jax.block_until_ready(job.compiled(job.state))  # warm-up iteration
    start = time.perf_counter()
    for _ in range(iterations):
        state, metrics = job.compiled(state)
    jax.block_until_ready(metrics)
    seconds = (time.perf_counter() - start) / iterations
    members = max(job.members, 1)
    job.compiled = job.state = None  # free the program and its buffers before the next job
    return {"task": job.task, "method": job.method, "trajectories": job.trajectories, "members": members,
            "evaluation_episodes": job.evaluation_episodes,
            "seconds_per_iteration": seconds, "env_steps_per_s": job.trajectories * horizon * members / seconds,
            "compile_s": job.compile_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hammer")
    parser.add_argument("--methods", default="dapg,ours")
    parser.add_argument("--trajectories", default="200,1024")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--sweep-members", type=int, default=0)
    parser.add_argument("--eval-episodes", default="0",
                        help="comma list of mean-action episodes per iteration (default: 0)")
    # H100, 2026-12-14 (RESULTS.md): 2 env programs compiled together in 69 s, but 22 on 16 threads did not finish
    # in 430 s, nor 5 training steps on 8 threads in 510 s (XLA autotunes on the one GPU). Keep this small.
    parser.add_argument("--compile-workers", type=int, default=2, help="programs compiled at once (default: 2)")
    parser.add_argument("--out")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    lines = [f"### Training throughput — {jax.devices()[0].device_kind}, {datetime.date.today()}, commit {git_commit()}",
             "", "| task | method | trajectories/iter | eval episodes | members | s/iteration | env steps/s "
             "| compile s |",
             "|---|---|---|---|---|---|---|---|"]

    def emit(r):
        lines.append(f"| {r['task']} | {r['method']} | {r['trajectories']} | {r['evaluation_episodes']} | "
                     f"{r['members']} | "
                     f"{r['seconds_per_iteration']:.2f} | {r['env_steps_per_s']:,.0f} | {r['compile_s']:.0f} |")
        print(lines[-1], flush=True)

    jobs = [Job(args.task, method, int(n), evaluation_episodes=int(e)) for method in args.methods.split(",")
            for n in args.trajectories.split(",") for e in args.eval_episodes.split(",")]
    sweep_n = int(args.trajectories.split(",")[0])
    if args.sweep_members:
        if not any(j.method == "ours" and j.trajectories == sweep_n and not j.evaluation_episodes for j in jobs):
            jobs.append(Job(args.task, "ours", sweep_n))
        jobs.append(Job(args.task, "ours", sweep_n, members=args.sweep_members))
    # XLA compiles outside the GIL, so a few programs compile at once (see --compile-workers); each is timed alone.
    # A signal (the call's time limit) still writes the rows timed so far, as bench_env.py does.
    with report_even_if_stopped(lambda: lines, args.out):
        jobs = compile_all(compile_job, jobs, args.compile_workers)
        horizon = make(args.task).episode_length
        results = []
        with gpu_timing_lock():
            for job in jobs:
                results.append(in_worker(time_job, job, args.iterations, horizon))  # a signal need not wait for it
                emit(results[-1])
    if args.sweep_members:
        single = next(r for r in results if r["method"] == "ours" and r["members"] == 1 and r["trajectories"] == sweep_n
                      and not r["evaluation_episodes"])
        swept = results[-1]
        speedup = args.sweep_members * single["seconds_per_iteration"] / swept["seconds_per_iteration"]
        lines.append(f"\n{args.sweep_members}-member sweep vs the same runs one after another (per iteration, "
                     f"compilation excluded): {speedup:.1f}x")
        print(lines[-1], flush=True)
    finish_report(lines, args.out)


if __name__ == "__main__":
    main()
