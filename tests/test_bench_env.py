"""``experiments/bench_env.py --policy``: its program steps the envs by the policy's mean actions, and a policy
that cannot act in the task is refused in one line."""

import argparse
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import bench_env  # noqa: E402

from mjx_irl.envs import default_sim, make  # noqa: E402
from mjx_irl.rl.policy import load_policy_npz, mean_action  # noqa: E402

HAMMER_EXPERT = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "dapg_policies" / "hammer.npz"


def test_a_policy_job_steps_each_env_by_the_policys_mean_action():
    """The compiled scan's per-step mean reward equals a step-by-step loop that feeds ``mean_action`` to the same
    resets (random actions would give other rewards from the first step)."""
    policy = load_policy_npz(HAMMER_EXPERT)
    batch, steps, key = 2, 3, jax.random.PRNGKey(0)
    job = bench_env.compile_job(bench_env.Job("hammer", batch, "default", default_sim("hammer"), policy), steps)
    rewards, finite = job.compiled(key)

    env = job.env
    step = jax.jit(jax.vmap(env.step))
    # The bench's own key use: resets from split(key, batch) of the key it is given.
    states = jax.vmap(env.reset)(jax.random.split(key, batch))
    expected = []
    for _ in range(steps):
        states = step(states, mean_action(policy, states.obs))
        expected.append(float(states.reward.mean()))
    assert bool(finite)
    np.testing.assert_allclose(np.asarray(rewards), expected, rtol=1e-5, atol=1e-5)


def _refusal(capsys, path, task) -> str:
    with pytest.raises(SystemExit):
        bench_env.load_policy(argparse.ArgumentParser(prog="bench_env.py"), str(path), task)
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_a_policy_of_another_task_or_no_file_is_refused_in_one_line(capsys, tmp_path):
    door = make("door")
    assert _refusal(capsys, HAMMER_EXPERT, "door") == (
        f"bench_env.py: error: --policy {HAMMER_EXPERT} maps 46 observations to 26 actions; door has "
        f"{door.observation_size} and {door.action_size}")
    missing = tmp_path / "none.npz"
    assert _refusal(capsys, missing, "hammer").startswith(f"bench_env.py: error: --policy {missing}: ")
