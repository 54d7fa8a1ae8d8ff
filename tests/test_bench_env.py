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
    resets, and not one that feeds the bench's uniform random actions (the negative control: the comparison can
    tell the two apart)."""
    policy = load_policy_npz(HAMMER_EXPERT)
    batch, steps, key = 2, 3, jax.random.PRNGKey(0)
    job = bench_env.compile_job(bench_env.Job("hammer", batch, "default", default_sim("hammer"), policy), steps)
    rewards, finite = job.compiled(key)

    env = job.env
    step = jax.jit(jax.vmap(env.step))
    # The bench's own key use: resets from split(key, batch) of the key it is given.
    resets = jax.vmap(env.reset)(jax.random.split(key, batch))
    expected, random_actions = [], []
    states, random_states = resets, resets
    for k in jax.random.split(key, steps):
        states = step(states, mean_action(policy, states.obs))
        expected.append(float(states.reward.mean()))
        random_states = step(random_states, jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0))
        random_actions.append(float(random_states.reward.mean()))
    assert bool(finite)
    np.testing.assert_allclose(np.asarray(rewards), expected, rtol=1e-5, atol=1e-5)
    assert not np.allclose(np.asarray(rewards), random_actions, rtol=1e-5, atol=1e-5)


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


def test_main_gives_every_program_the_policy_and_refuses_programs_of_two_tasks(monkeypatch, capsys):
    """``main``'s wiring, without compiling: each program it would compile carries the policy and says so in its
    setting; programs of more than one task (the default ``--tasks``) are refused in one line."""
    compiled = []

    def fake_compile(job, steps):
        compiled.append(job)
        return job

    def fake_time(job, steps, repeats):
        return {"task": job.task, "setting": job.setting, "batch": job.batch, "steps_per_s": 1.0, "compile_s": 0.0,
                "contact_pairs": 0, "contact_slots": 0, "constraint_rows": 0, "finite": True}

    monkeypatch.setattr(bench_env, "compile_job", fake_compile)
    monkeypatch.setattr(bench_env, "time_job", fake_time)
    argv = ["bench_env.py", "--tasks", "door", "--batches", "", "--variants", "--variant-tasks", "hammer",
            "--variant-batches", "4", "--variant-names", "solver_iterations=4,contact cap 24", "--policy",
            str(HAMMER_EXPERT)]
    monkeypatch.setattr(sys, "argv", argv)
    bench_env.main()
    assert [job.setting for job in compiled] == [f"{name}, mean actions of {HAMMER_EXPERT}"
                                                 for name in ("solver_iterations=4", "contact cap 24")]
    expert = load_policy_npz(HAMMER_EXPERT)
    for job in compiled:
        assert job.task == "hammer"
        np.testing.assert_array_equal(job.policy.transform.in_shift, expert.transform.in_shift)
    capsys.readouterr()

    monkeypatch.setattr(sys, "argv", ["bench_env.py", "--batches", "4", "--policy", str(HAMMER_EXPERT)])
    with pytest.raises(SystemExit):
        bench_env.main()
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "bench_env.py: error: --policy acts in one task; the programs asked for are of door, hammer, pen, relocate")
