"""Why does the whole train_step take longer than its stages? Hammer ours, 8 trajectories, one member unbatched
(as a plain run), CPU. Compiled and timed alternately, 5 rounds, the same state and keys:
  collect: collect_stage alone, returning the trajectory;
  collect+sum: collect_stage, then the sum of every leaf of the trajectory (every output consumed in-program);
  whole: train_step."""
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from mjx_irl import train
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.demos import load_demos
from mjx_irl.envs import make

avoid_cpu_cholesky_deadlock()
root = Path(__file__).resolve().parents[3]
env = make("hammer")
demos = train.demos_for_training(load_demos(root / "assets/demos/hammer.npz", task="hammer"), env.episode_length)
config = train.TrainConfig(task="hammer", method="ours", num_trajectories=8)
init_fn, train_step = train.make_train(config, env, demos)
state = jax.jit(init_fn)(jax.random.PRNGKey(0))


def collect(s):
    return train.collect_stage(config, env, s.policy, train.step_keys(s.key).collect)


def collect_sum(s):
    return [jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(collect(s))]


jax.jit(collect)(state)  # (as run: collect's "compile" below found this compilation)
programs = {"collect": (collect, state), "collect+sum": (collect_sum, state), "whole": (train_step, state)}
compiled = {}
for name, (fn, arg) in programs.items():
    start = time.perf_counter()
    compiled[name] = jax.jit(fn).lower(arg).compile()
    jax.block_until_ready(compiled[name](arg))
    print(f"{name}: compile and first run {time.perf_counter() - start:.1f} s", flush=True)
times = {name: [] for name in programs}
for _ in range(5):
    for name, (fn, arg) in programs.items():
        start = time.perf_counter()
        jax.block_until_ready(compiled[name](arg))
        times[name].append(time.perf_counter() - start)
for name in programs:
    print(f"{name}: median {statistics.median(times[name]):.3f} s, runs {[round(t, 3) for t in times[name]]}")
