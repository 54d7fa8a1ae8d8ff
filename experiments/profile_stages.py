"""Where a training iteration's time goes: each stage of ``train_step`` compiled and timed on its own.

    python experiments/profile_stages.py [--task hammer] [--method ours] [--trajectories 200] [--members 1]
        [--eval-episodes 0] [--repeats 3] [--value-batch-size 64] [--out results.md]

The stages are the top-level functions ``train_step`` composes (``mjx_irl/train.py``): ``collect_stage``
(MJX rollout), the reward stage (``irl_reward_stage``: learned reward and discriminator fit, for the IRL
methods), ``advantage_stage`` (value predictions and GAE), ``value_stage`` (value fit) and ``policy_stage`` (NPG
or DAPG step). Each is jitted alone on the inputs the previous stages produced, over ``--members`` (seeds) as the
run's chunks are (``train.over_members``: ``vmap``-ed like a sweep, one member unbatched like a plain run), with
the keys the whole step splits from the same states (``train.step_keys``); the whole ``train_step`` is timed
too, so the sum of the stages can be compared with it (XLA may overlap or fuse across stages in the whole step).
Times are medians of ``--repeats`` runs after a warm-up. The stages compile one after another, so the GPU never
compiles two programs at once.
Prints one Markdown table (appended to ``--out``).
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from mjx_irl import train
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.demos import load_demos
from mjx_irl.envs import make
from mjx_irl.rl.value import ValueConfig
from report import (finish_report, git_commit, gpu_timing_lock, in_worker,  # experiments/report.py
                    report_even_if_stopped)

ASSETS = Path(__file__).resolve().parents[1] / "assets" / "demos"


def timed(fn, *args, repeats: int) -> tuple[float, float, object]:
    """(compile s, median run s, output) of ``jax.jit(fn)(*args)``."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    with gpu_timing_lock():  # $BENCH_GPU_LOCK: benchmarks started beside this one time one at a time
        out = jax.block_until_ready(compiled(*args))  # warm-up
        runs = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            runs.append(time.perf_counter() - start)
    return compile_s, statistics.median(runs), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hammer")
    parser.add_argument("--method", default="ours")
    parser.add_argument("--trajectories", type=int, default=200, help="per member (default: 200, the paper's)")
    parser.add_argument("--members", type=int, default=1, help="seeds vmapped together, as a sweep (default 1)")
    parser.add_argument("--eval-episodes", type=int, default=0,
                        help="mean-action episodes in the same rollout, as the run's --eval-episodes (the paper "
                             "preset's 32); the stages after the rollout see the sampled episodes only (default 0)")
    parser.add_argument("--demos", type=Path, help="default assets/demos/<task>.npz")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--value-batch-size", type=int, default=ValueConfig.batch_size,
                        help="the value fit's minibatch (default: the DAPG paper's 64). The fit runs "
                             "2 x floor(samples / this) Adam steps one after another (25,600 at 4096 trajectories "
                             "of 200 steps and 64); a larger one times what fewer, larger steps would cost")
    parser.add_argument("--out")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend

    env = make(args.task)
    demo_set = load_demos(args.demos or ASSETS / f"{args.task}.npz", task=args.task)
    demos = train.demos_for_training(demo_set, env.episode_length)
    config = train.TrainConfig(task=args.task, method=args.method, num_trajectories=args.trajectories,
                               evaluation_episodes=args.eval_episodes,
                               value=ValueConfig(batch_size=args.value_batch_size))
    init_fn, train_step = train.make_train(config, env, demos)
    jdemos = jax.tree.map(jnp.asarray, demos)
    expert = train.expert_transitions(jdemos) if config.is_irl else None
    members = args.members
    states = jax.jit(train.over_members(init_fn, members))(jax.random.split(jax.random.PRNGKey(0), members))
    # The keys the whole train_step splits from the same states: each stage sees the episodes and draws that the
    # whole step does, so the sum of the stages and the whole step time the same work.
    keys = jax.vmap(lambda state: train.step_keys(state.key))(states)

    def reward_stage(state, trajectory, key):
        if config.is_irl:
            return train.irl_reward_stage(config, expert, state, trajectory, key)
        return train.engineered_reward_stage(state, trajectory, key)

    stages = [
        ("collect_stage (MJX rollout)", lambda s, k: train.collect_stage(config, env, s.policy, k),
         ("state", "collect_key")),
        ("reward stage (learned reward, discriminator fit)" if config.is_irl else "reward stage (engineered)",
         reward_stage, ("state", "trajectory", "reward_key")),
        ("advantage_stage (values, GAE)", lambda s, t, r: train.advantage_stage(config, s.value, t, r),
         ("state", "trajectory", "rewards")),
        ("value_stage (value fit)", lambda s, t, targets, k: train.value_stage(config, s.value, t, targets, k),
         ("state", "trajectory", "targets", "value_key")),
        ("policy_stage (NPG/DAPG step)",
         lambda s, t, a: train.policy_stage(config, s.policy, t, a, jdemos, s.iteration),
         ("state", "trajectory", "advantages")),
    ]
    values = {"state": states, "collect_key": keys.collect, "reward_key": keys.reward, "value_key": keys.value}
    rows, whole = [], []
    env_steps = members * args.trajectories * env.episode_length

    def table() -> list[str]:
        lines = [f"### Stage times of one iteration — {jax.devices()[0].device_kind}, {datetime.date.today()}, "
                 f"commit {git_commit()}",
                 "", f"{args.task} / {args.method}, {args.trajectories} trajectories x {members} member(s), "
                 f"{env_steps:,} env steps per iteration (and {args.eval_episodes} mean-action episode(s) per member "
                 f"in the rollout), value minibatch {args.value_batch_size}; medians of {args.repeats} runs", "",
                 "| stage | s | share of the stage sum | compile s |", "|---|---|---|---|"]
        total = sum(run_s for _, run_s, _ in rows)
        lines += [f"| {name} | {run_s:.3f} | {run_s / total:.0%} | {c:.0f} |" for name, run_s, c in rows]
        lines.append(f"| sum of the stages | {total:.3f} | | |")
        lines += [f"| whole train_step | {whole_s:.3f} | {env_steps / whole_s:,.0f} env steps/s | {c:.0f} |"
                  for c, whole_s in whole]
        return lines

    # A signal (the call's time limit) still writes the stages timed so far.
    with report_even_if_stopped(table, args.out):
        for name, fn, inputs in stages:
            compile_s, run_s, out = in_worker(timed, train.over_members(fn, members), *(values[i] for i in inputs),
                                              repeats=args.repeats)
            rows.append((name, run_s, compile_s))
            print(f"{name}: {run_s:.3f} s (compile {compile_s:.0f} s)", flush=True)
            if name.startswith("collect"):
                values["trajectory"] = train.over_members(lambda batch: train.split_evaluation(config, batch)[0],
                                                          members)(out)
            elif name.startswith("reward"):
                values["rewards"] = out[1]
            elif name.startswith("advantage"):
                values["advantages"], values["targets"] = out
        compile_s, whole_s, _ = in_worker(timed, train.over_members(train_step, members, train.vmap_members), states,
                                          repeats=args.repeats)
        whole.append((compile_s, whole_s))
    finish_report(table(), args.out)


if __name__ == "__main__":
    main()
