"""``experiments/reference_dapg.py``: NPG/DAPG's update (``train.learn_stage``) on episodes of the CPU reference env.

The rollout is checked against ``evaluate.evaluate_reference`` (the same reference episodes, one env at a time)
and against ``policy.sample_action`` / ``log_prob``; the script end to end for what it writes and refuses.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.evaluate import evaluate_reference
from mjx_irl.export import load_export
from mjx_irl.irl.discriminator import unnormalized_reward
from mjx_irl.rl.policy import load_policy_npz, log_prob, mean_action
from mjx_irl.rl.rollout import success_min_steps
from child_process import metrics_rows, wait_until

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
DOOR_EXPERT = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dapg_policies" / "door.npz"
DOOR_DEMOS = DOOR_EXPERT.parents[2] / "demos" / "dapg_human" / "door.npz"
sys.path.insert(0, str(EXPERIMENTS))
from planner_fidelity import model_factory  # noqa: E402
from reference_dapg import ReferencePool, iteration_draws, reference_rollout  # noqa: E402


@pytest.fixture(scope="module")
def door_pool():
    pool = ReferencePool("door", "reference", 3, workers=2)
    yield pool
    pool.close()


def test_mean_action_episodes_equal_the_reference_evaluation(door_pool):
    expert = load_policy_npz(DOOR_EXPERT)
    trajectory = reference_rollout(door_pool, expert, np.arange(3), np.zeros((200, 0, 28), np.float32), 200)
    expected = evaluate_reference("door", DOOR_EXPERT, episodes=3, seed=0)  # env.reset(seed=i), one at a time
    success = np.asarray(trajectory.goal_achieved).sum(axis=0) > success_min_steps("door")
    returns = np.asarray(trajectory.rewards, np.float64).sum(axis=0)
    assert success.mean() == expected["success_rate"]
    np.testing.assert_allclose(returns.mean(), expected["return_mean"], rtol=1e-5)  # float32 rewards summed
    np.testing.assert_allclose(returns.std(), expected["return_std"], rtol=1e-4)
    # the time-major layout rl.rollout.rollout records
    assert trajectory.obs.shape == (200, 3, 39) and trajectory.actions.shape == (200, 3, 28)
    np.testing.assert_array_equal(trajectory.obs[1:], trajectory.next_obs[:-1])
    np.testing.assert_array_equal(trajectory.step[:, 0], np.arange(200))
    assert np.asarray(trajectory.done).sum() == 3 and bool(trajectory.done[-1].all())
    np.testing.assert_array_equal(trajectory.done, trajectory.truncation)


def test_sampled_actions_are_the_mean_plus_std_times_the_noise_given(door_pool):
    expert = load_policy_npz(DOOR_EXPERT)
    seeds, noise = iteration_draws(seed=4, iteration=2, batch=3, horizon=5, sampled=2, action_size=28)
    again = iteration_draws(seed=4, iteration=2, batch=3, horizon=5, sampled=2, action_size=28)
    np.testing.assert_array_equal(seeds, again[0])
    np.testing.assert_array_equal(noise, again[1])
    assert len(set(seeds.tolist())) == 3
    trajectory = reference_rollout(door_pool, expert, seeds, noise, 5)
    mean = np.asarray(mean_action(expert, trajectory.obs))
    std = np.exp(np.asarray(expert.trainable["log_std"]))
    np.testing.assert_allclose(trajectory.actions[:, :2], mean[:, :2] + std * noise, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(trajectory.actions[:, 2], mean[:, 2], rtol=1e-6, atol=1e-6)  # the evaluation env
    np.testing.assert_allclose(trajectory.log_probs, log_prob(expert, trajectory.obs, trajectory.actions),
                               rtol=1e-5, atol=1e-4)


def test_envs_of_our_model_alive_at_once_keep_their_own_reset_parameters():
    # The reference's resets write pen's target into the model: envs sharing one model would all end up with the
    # target of the last reset (they did until 2026-12-18, when reference_dapg first ran 232 envs at once).
    make_env = model_factory("ours", "pen")
    first, second = make_env("pen"), make_env("pen")
    obs_first, _ = first.reset(seed=0)
    second.reset(seed=1)
    np.testing.assert_array_equal(first._get_obs(), obs_first)  # 36-38: the target's orientation
    assert not np.allclose(obs_first[36:39], second._get_obs()[36:39])


def test_the_script_trains_and_writes_what_run_py_writes(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, str(EXPERIMENTS / "reference_dapg.py"), "--task", "door", "--method", "dapg",
               "--demos", str(DOOR_DEMOS), "--bc-epochs", "1",
               "--num-envs", "3", "--eval-episodes", "1", "--iterations", "2", "--checkpoint-every", "1",
               "--workers", "1", "--model", "reference", "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, cwd=EXPERIMENTS, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [0, 1]
    for row in rows:
        assert row["policy_kl"] > 0 and row["demo_weight"] > 0 and row["nonfinite"] == 0  # KL ~ delta: test_rl_npg
        assert {"success_rate", "eval_success_rate", "return_original", "value_loss"} <= row.keys()
    config = json.loads((out / "config.json").read_text())
    assert config["options"]["num_envs"] == 3 and config["reference"]["model"] == "reference"
    assert sorted(p.name for p in (out / "policies").iterdir()) == ["policy_0001.npz", "policy_0002.npz"]
    first, last = (load_policy_npz(out / "policies" / f"policy_000{i}.npz") for i in (1, 2))
    assert not np.array_equal(first.trainable["log_std"], last.trainable["log_std"])  # a step was taken
    assert (out / "plots" / "curves.png").stat().st_size > 0
    # a second run into the same directory is refused, and so is a flag of run.py this script does not take
    again = subprocess.run(command, capture_output=True, text=True, cwd=EXPERIMENTS, timeout=300)
    assert again.returncode == 2 and "not empty" in again.stderr and "Traceback" not in again.stderr
    assert "--resume" not in again.stderr  # this script has none
    refused = subprocess.run(command[:-2] + ["--out", str(tmp_path / "other"), "--cone", "elliptic"],
                             capture_output=True, text=True, cwd=EXPERIMENTS, timeout=300)
    assert refused.returncode == 2 and "--cone" in refused.stderr and not (tmp_path / "other").exists()
    # run.py's own checks of the flags apply: noise samples belong to method ours
    not_ours = subprocess.run(command[:-2] + ["--out", str(tmp_path / "other"), "--omega", "0.1"],
                              capture_output=True, text=True, cwd=EXPERIMENTS, timeout=300)
    assert not_ours.returncode == 2 and "omega" in not_ours.stderr and "Traceback" not in not_ours.stderr
    assert not (tmp_path / "other").exists()
    pen_policy = EXPERIMENTS.parent / "assets" / "policies" / "pen_reference_dapg.npz"
    wrong_task = subprocess.run(command[:-2] + ["--out", str(tmp_path / "other"), "--init-policy", str(pen_policy)],
                                capture_output=True, text=True, cwd=EXPERIMENTS, timeout=300)
    assert wrong_task.returncode == 2 and "door has 39 and 28" in wrong_task.stderr
    assert "Traceback" not in wrong_task.stderr and not (tmp_path / "other").exists()


def test_an_irl_method_fits_its_discriminator_on_the_reference_episodes(tmp_path):
    """``--method ours``: the policy's reward is the learned one (its return differs from the engineered one),
    a discriminator fit runs on every early iteration (the ramp starts at one policy update per fit) against
    expert, policy and noise samples, and the normaliser's statistics are logged."""
    out = tmp_path / "run"
    command = [sys.executable, str(EXPERIMENTS / "reference_dapg.py"), "--task", "door", "--method", "ours",
               "--beta", "0.1", "--demos", str(DOOR_DEMOS),
               "--bc-epochs", "1", "--num-envs", "3", "--eval-episodes", "0", "--iterations", "2",
               "--checkpoint-every", "1", "--workers", "1", "--model", "reference", "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, cwd=EXPERIMENTS, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "disc loss" in done.stdout
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [0, 1]
    for row in rows:
        assert row["discriminator_fitted"] == 1 and row["nonfinite"] == 0
        assert np.isfinite(row["discriminator_loss"]) and row["discriminator_loss"] > 0
        for kind in ("expert", "policy", "noise"):
            assert 0 <= row[f"discriminator_accuracy_{kind}"] <= 1
        assert row["return_learned"] != row["return_original"]
        assert -1 <= row["return_learned_original_correlation"] <= 1
    assert rows[1]["discriminator_fits"] == 2
    # beta 0.1 moved the normaliser off its start (mean 0, std 1) after the first fit
    assert rows[1]["reward_norm_mean"] != 0 and rows[1]["reward_norm_std"] != 1
    config = json.loads((out / "config.json").read_text())
    assert config["options"]["method"] == "ours" and config["train"]["irl"]["reward_norm_step"] == 0.1
    # the learned reward as exported after the last iteration: what --fixed-reward trains on (npg by default)
    _, fixed_reward, spec = load_export(out / "export")
    assert spec["method"] == "ours" and spec["source"]["iteration"] == 2
    np.testing.assert_allclose(float(fixed_reward.reward_normalizer.mean), rows[1]["reward_norm_mean"], rtol=1e-6)
    # and with each saved policy (--checkpoint-every 1): that iteration's reward; the last one is the final export's
    exports = [load_export(out / "exports" / f"export_000{i}") for i in (1, 2)]
    for row, (_, reward, saved) in zip(rows, exports):
        assert saved["source"]["iteration"] == row["iteration"] + 1
        np.testing.assert_allclose(float(reward.reward_normalizer.mean), row["reward_norm_mean"], rtol=1e-6)
    jax.tree.map(np.testing.assert_array_equal, exports[1][1].discriminator_params, fixed_reward.discriminator_params)
    first_fit, last_fit = (jax.tree.leaves(reward.discriminator_params) for reward in (exports[0][1], fixed_reward))
    assert any(not np.array_equal(a, b) for a, b in zip(first_fit, last_fit))  # the second fit moved the weights
    frozen = tmp_path / "frozen"
    command = [sys.executable, str(EXPERIMENTS / "reference_dapg.py"), "--task", "door", "--fixed-reward",
               str(out / "export"), "--num-envs", "2", "--eval-episodes", "0", "--iterations", "1",
               "--workers", "1", "--model", "reference", "--out", str(frozen)]
    done = subprocess.run(command, capture_output=True, text=True, cwd=EXPERIMENTS, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((frozen / "config.json").read_text())["options"]["method"] == "npg"
    row = json.loads((frozen / "metrics.jsonl").read_text())
    assert row["reward_norm_mean"] == pytest.approx(rows[1]["reward_norm_mean"], rel=1e-6)  # the frozen normaliser
    assert row["discriminator_fitted"] == 0 and not (frozen / "export").exists()

    # experiments/reward_drift.py on this run: k = 2 only (policy 0, the BC start, is not saved)
    drift = [sys.executable, str(EXPERIMENTS / "reward_drift.py"), "--sampled-episodes", "2", "--mean-episodes", "1"]
    done = subprocess.run(drift + [str(out)], capture_output=True, text=True, cwd=EXPERIMENTS, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    (table,) = json.loads((out / "plots" / "reward_drift.json").read_text())
    assert table["iteration"] == 2 and (out / "plots" / "reward_drift.png").stat().st_size > 0
    assert "| 2 |" in (out / "plots" / "reward_drift.md").read_text()
    # g_2 of the demonstrations: every step of the demo file, read here straight from the npz
    with np.load(DOOR_DEMOS, allow_pickle=False) as demo_file:
        steps = [demo_file[f"traj{i}/observations"] for i in range(int(demo_file["num_trajectories"]))]
    _, reward_2, _ = exports[1]
    g = unnormalized_reward(reward_2.spec, reward_2.discriminator_params, jnp.asarray(np.concatenate(steps)),
                            jnp.zeros((sum(map(len, steps)), 28)))
    assert table["g_demos"] == pytest.approx(float(jnp.mean(g)), rel=1e-5)
    assert table["g_sampled_before"] != table["g_sampled_after"]  # two different policies...
    # the dims: one effect per reward-input dim, and all of them swapped at once give the step's whole change
    # (the state-only reward of ours sees states only)
    assert sorted(int(d) for d in table["dims_sampled"]) == [-1, *reward_2.spec.reward_feature_indices]
    assert table["dims_sampled"]["-1"] == pytest.approx(table["g_sampled_after"] - table["g_sampled_before"],
                                                        rel=1e-5, abs=1e-5)
    assert "| 2 |" in (out / "plots" / "reward_drift_dims.md").read_text()
    # ...from the same resets and noise: with policy 1 replaced by policy 2, "before" and "after" are the same
    (out / "policies" / "policy_0001.npz").write_bytes((out / "policies" / "policy_0002.npz").read_bytes())
    again = subprocess.run(drift + [str(out)], capture_output=True, text=True, cwd=EXPERIMENTS, timeout=600)
    assert again.returncode == 2 and "--overwrite" in again.stderr and "Traceback" not in again.stderr
    done = subprocess.run(drift + [str(out), "--overwrite"], capture_output=True, text=True, cwd=EXPERIMENTS,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    (same,) = json.loads((out / "plots" / "reward_drift.json").read_text())
    for kind in ("sampled", "mean"):
        assert same[f"g_{kind}_before"] == same[f"g_{kind}_after"]
        assert same[f"success_{kind}_before"] == same[f"success_{kind}_after"]
    not_irl = subprocess.run(drift + [str(frozen)], capture_output=True, text=True, cwd=EXPERIMENTS, timeout=600)
    assert not_irl.returncode == 2 and "no exports/export_k" in not_irl.stderr and "Traceback" not in not_irl.stderr


def test_ctrl_c_stops_after_the_iteration_in_progress_and_saves_its_policy(tmp_path):
    """Ctrl-C reaches the whole process group (the workers too): the run stops after the iteration in progress
    with its policy and curves saved, exit 130, and no worker traceback."""
    out = tmp_path / "run"
    command = [sys.executable, str(EXPERIMENTS / "reference_dapg.py"), "--task", "door", "--method", "npg",
               "--num-envs", "2", "--eval-episodes", "0", "--iterations", "200", "--checkpoint-every", "100",
               "--workers", "2", "--model", "reference", "--out", str(out)]
    process = subprocess.Popen(command, cwd=EXPERIMENTS, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True)  # its own process group, as a terminal's job
    try:
        wait_until(process, lambda: metrics_rows(out) >= 1, 600, "iteration")
        os.killpg(process.pid, signal.SIGINT)
        stderr = process.communicate(timeout=300)[1].decode()
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    done = len((out / "metrics.jsonl").read_text().splitlines())
    assert 1 <= done < 200
    policy = out / "policies" / f"policy_{done:04d}.npz"
    assert sorted(p.name for p in (out / "policies").iterdir()) == [policy.name]  # not a multiple of 100
    load_policy_npz(policy)
    assert (out / "plots" / "curves.png").stat().st_size > 0
    last_line = stderr.strip().splitlines()[-1]
    assert last_line.startswith(f"reference_dapg: interrupted after {done} of 200 iterations")
    assert f"--init-policy {policy}" in last_line
    assert live_members(process.pid) == []  # the workers are gone with it


def live_members(group: int) -> list[int]:
    """Processes of a process group that have not exited (zombies excluded: a container's PID 1 may not reap the
    orphans it inherits)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp, ...
        except OSError:  # exited meanwhile
            continue
        if int(fields[2]) == group and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


@pytest.mark.parametrize("name", ["pen_reference_dapg", "pen_reference_dapg_bc"])
def test_shipped_pen_policies_are_what_their_provenance_says(name):
    """The file is the one its .json hashed, and the reference env reproduces the evaluation recorded there."""
    import hashlib

    npz = EXPERIMENTS.parent / "assets" / "policies" / f"{name}.npz"
    provenance = json.loads(npz.with_suffix(".json").read_text())
    assert hashlib.sha256(npz.read_bytes()).hexdigest() == provenance["sha256"]
    recorded = provenance["reference_evaluation"]
    measured = evaluate_reference("pen", npz, episodes=recorded["episodes"], seed=0)
    assert measured["success_rate"] == recorded["success_rate"]
    np.testing.assert_allclose(measured["return_mean"], recorded["return_mean"], rtol=1e-6)
