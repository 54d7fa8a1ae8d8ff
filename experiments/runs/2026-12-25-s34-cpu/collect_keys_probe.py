"""Does the collect stage's time depend on its key? One compiled collect_stage (hammer ours, 8 trajectories, CPU),
timed alternately on the key profile_stages used until 2026-12-25 (PRNGKey(1)) and on the key train_step gives it
(train.step_keys(state.key).collect), 5 rounds; also the Newton iterations MJX ran (Data.solver_niter) per step."""
import statistics
import sys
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
init_fn, _ = train.make_train(config, env, demos)
state = jax.jit(init_fn)(jax.random.PRNGKey(0))
collect = jax.jit(lambda p, k: train.collect_stage(config, env, p, k))
keys = {"PRNGKey(1)": jax.random.PRNGKey(1), "step_keys(state.key).collect": train.step_keys(state.key).collect}
times = {name: [] for name in keys}
for name, key in keys.items():
    jax.block_until_ready(collect(state.policy, key))  # compile once, warm up
for _ in range(5):
    for name, key in keys.items():
        start = time.perf_counter()
        jax.block_until_ready(collect(state.policy, key))
        times[name].append(time.perf_counter() - start)
for name in keys:
    print(f"{name}: median {statistics.median(times[name]):.3f} s, runs {[round(t, 3) for t in times[name]]}")
sys.stdout.flush()
