"""Does a member axis of size 1 cost time? collect_stage (hammer ours, 8 trajectories, CPU) compiled plain and
under jax.vmap over 1 member (as profile_stages.py and the run's stacked state do), timed alternately, 5 rounds;
the two trajectories compared element by element."""
import statistics
import time
from pathlib import Path

import jax
import numpy as np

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
key = train.step_keys(state.key).collect
collect = lambda p, k: train.collect_stage(config, env, p, k)
stacked = jax.tree.map(lambda x: x[None], (state.policy, key))
programs = {"plain": (jax.jit(collect), (state.policy, key)), "vmap over 1 member": (jax.jit(jax.vmap(collect)), stacked)}
outputs, times = {}, {name: [] for name in programs}
for name, (fn, args) in programs.items():
    start = time.perf_counter()
    outputs[name] = jax.block_until_ready(fn(*args))
    print(f"{name}: compile and first run {time.perf_counter() - start:.1f} s", flush=True)
for _ in range(5):
    for name, (fn, args) in programs.items():
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times[name].append(time.perf_counter() - start)
for name in programs:
    print(f"{name}: median {statistics.median(times[name]):.3f} s, runs {[round(t, 3) for t in times[name]]}")
plain, member = outputs["plain"], jax.tree.map(lambda x: x[0], outputs["vmap over 1 member"])
worst = max(float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))
            for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(member)))
print(f"largest element difference between the two trajectories: {worst:.3g}")
