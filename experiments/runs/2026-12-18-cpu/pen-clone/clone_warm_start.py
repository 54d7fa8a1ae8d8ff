"""Scratch: save train's BC warm start (60 epochs, policy key 0, BC key 1 as noise_probe.py) of a demo file as a policy npz."""
import sys
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
avoid_cpu_cholesky_deadlock()
import jax
from mjx_irl import train
from mjx_irl.demos import load_demos
from mjx_irl.rl.bc import BCConfig
from mjx_irl.rl.policy import init_policy, save_policy_npz
flat = load_demos(sys.argv[1], task=sys.argv[3]).flat()
config = train.TrainConfig(task=sys.argv[3], method="dapg", bc=BCConfig(epochs=60))
initial = init_policy(config.policy, jax.random.PRNGKey(0), flat["observations"].shape[1], flat["actions"].shape[1])
policy, m = train.warm_start_stage(config, initial, flat, jax.random.PRNGKey(1))
save_policy_npz(policy, sys.argv[2]); print("BC loss", float(m["bc_loss_after"]))
