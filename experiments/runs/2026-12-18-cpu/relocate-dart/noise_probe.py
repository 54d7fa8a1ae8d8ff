"""Scratch: MJX relocate success of a policy npz (or of the BC clone of a demo file) under per-step action noise."""
import math, sys, time
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
avoid_cpu_cholesky_deadlock()
import jax, jax.numpy as jnp, numpy as np
from mjx_irl import train, envs
from mjx_irl.demos import load_demos
from mjx_irl.rl.bc import BCConfig
from mjx_irl.rl.policy import init_policy, load_policy_npz
from mjx_irl.rl.rollout import rollout, success_rate, success_min_steps

kind, path = sys.argv[1], sys.argv[2]
stds = [float(x) for x in sys.argv[3].split(",")]
if kind == "policy":
    policy = load_policy_npz(path)
else:  # the DAPG warm start: BC of the demos, 60 epochs
    flat = load_demos(path, task="relocate").flat()
    config = train.TrainConfig(task="relocate", method="dapg", bc=BCConfig(epochs=60))
    initial = init_policy(config.policy, jax.random.PRNGKey(0), flat["observations"].shape[1], flat["actions"].shape[1])
    policy, m = train.warm_start_stage(config, initial, flat, jax.random.PRNGKey(1))
    print("BC loss", float(m["bc_loss_after"]), "BC std mean", float(jnp.exp(policy.trainable["log_std"]).mean()), flush=True)
env = envs.make("relocate")
k = success_min_steps("relocate")
N = 32
reset_keys = jax.random.split(jax.random.PRNGKey(7), N)

@jax.jit
def run(policy, key):
    traj = rollout(env, policy, reset_keys, key)
    return success_rate(traj.goal_achieved, k), traj.rewards.sum(0).mean()

@jax.jit
def run_mean(policy, key):
    traj = rollout(env, policy, reset_keys, key, deterministic=True)
    return success_rate(traj.goal_achieved, k), traj.rewards.sum(0).mean()

t = time.time(); s, r = run_mean(policy, jax.random.PRNGKey(8))
print(f"{path} mean action: success {float(s):.3f} return {float(r):.1f} ({time.time()-t:.0f} s)", flush=True)
for std in stds:
    p = policy.replace(trainable={**policy.trainable, "log_std": jnp.full_like(policy.trainable["log_std"], math.log(std))})
    t = time.time(); s, r = run(p, jax.random.PRNGKey(8))
    print(f"{path} std {std}: success {float(s):.3f} return {float(r):.1f} ({time.time()-t:.0f} s)", flush=True)
