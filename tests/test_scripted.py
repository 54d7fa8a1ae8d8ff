"""The scripted relocate controller (``mjx_irl/scripted.py``) and its DAgger distillation (``mjx_irl/rl/dagger.py``),
checked in the Gymnasium-Robotics reference env they run in."""

from __future__ import annotations

import dataclasses
import json

import jax
import mujoco
import numpy as np
import pytest

from mjx_irl import demos, mppi
from mjx_irl.envs.reference import make_reference
from mjx_irl.rl.dagger import DAggerConfig, dagger, labelled_episode
from mjx_irl.rl.rollout import success_min_steps
from mjx_irl.scripted import NUM_ARM_JOINTS, RelocateController, RelocateScriptConfig


@pytest.mark.parametrize("seed", [0, 8, 12])
def test_the_controller_relocates_the_ball_in_the_reference_env(seed):
    """Seeds 8 and 12 put the ball at the far edge of its range (y 0.28-0.29), where the arm's forward slide is
    near its limit; they failed before joints at a limit dropped out of the least-squares step."""
    episode = mppi.plan_episode("relocate", seed, 200, controller=RelocateController)
    assert episode["goal_achieved"].sum() > success_min_steps("relocate"), episode["goal_achieved"].sum()
    assert np.all(np.abs(episode["actions"]) <= 1.0)


def test_with_no_gain_the_arm_controls_cancel_gravity_exactly():
    """position, posture and damping gains 0 leave q* = q, so the arm's actuator force must be the bias force
    alone (gravity): the servo model force = gain * ctrl + bias * q is read from the model, not assumed."""
    env = make_reference("relocate")
    env.reset(seed=3)
    env.data.qpos[:NUM_ARM_JOINTS] = [0.05, 0.1, 0.2, 0.2, -0.1, 0.1, -0.2, 0.3]  # the hand off its limits
    mujoco.mj_forward(env.model, env.data)
    still = RelocateScriptConfig(position_gain=0.0, posture_gain=0.0, slide_damping=0.0)
    action = RelocateController(env, still).act()
    env.data.ctrl[:] = env.act_mean + action * env.act_rng
    mujoco.mj_forward(env.model, env.data)
    np.testing.assert_allclose(env.data.actuator_force[:NUM_ARM_JOINTS], env.data.qfrc_bias[:NUM_ARM_JOINTS],
                               rtol=1e-9, atol=1e-9)
    palm = env.data.site("S_grasp").xpos.copy()
    for _ in range(20):
        env.step(RelocateController(env, still).act())
    assert np.linalg.norm(env.data.site("S_grasp").xpos - palm) < 0.01  # held, not sagging under its 48 N


def test_the_arm_step_moves_the_palm_by_the_error_and_leaves_a_joint_at_its_limit_alone():
    env = make_reference("relocate")
    env.reset(seed=0)  # the hand rests on the vertical slide's (ARTy) lower limit, q = 0
    controller = RelocateController(env)
    jacobian = np.zeros((3, env.model.nv))
    mujoco.mj_jacSite(env.model, env.data, jacobian, None, env.model.site("S_grasp").id)
    for error in ([0.01, -0.005, 0.0], [0.0, 0.0, -0.01]):  # sideways; down, which ARTy cannot do
        step = controller._arm_step(np.array(error))
        np.testing.assert_allclose(jacobian[:, :NUM_ARM_JOINTS] @ step, error, atol=2e-4)
    assert step[1] == 0.0 and abs(step[3]) > 0.01  # the down move is the arm's pitch (ARRx), not ARTy
    up = controller._arm_step(np.array([0.0, 0.0, 0.01]))
    assert up[1] > 0.005  # up, ARTy is free


def test_labelled_episodes_execute_the_learner_and_label_with_the_controller():
    """With the expert's share 0 the executed actions are the learner's (here zero), so the observations are a
    zero-action rollout's, and each label is what a fresh controller returns at that state (it keeps no state
    between steps); no random number is drawn."""
    env = make_reference("relocate")
    zero = np.zeros(30, np.float32)
    rng = np.random.default_rng(0)
    episode = labelled_episode(env, RelocateController, lambda obs: zero, 0.0, 7, 15, rng)
    assert rng.random() == np.random.default_rng(0).random()
    replay = make_reference("relocate")
    obs, _ = replay.reset(seed=7)
    for t in range(15):
        np.testing.assert_array_equal(episode.observations[t], obs.astype(np.float32))
        np.testing.assert_allclose(episode.expert_actions[t], RelocateController(replay).act(), atol=1e-6)
        obs, *_ = replay.step(zero)


def test_labelled_episodes_with_action_noise_execute_the_noisy_action_and_label_noise_free():
    """DART: the executed action is the learner's plus N(0, std^2) per dim from rng, clipped; a replay that
    executes the same draws reaches the same states, and each label is the controller's action there."""
    env = make_reference("relocate")
    zero = np.zeros(30, np.float32)
    episode = labelled_episode(env, RelocateController, lambda obs: zero, 0.0, 7, 10, np.random.default_rng(0), 0.3)
    draws = np.random.default_rng(0)
    replay = make_reference("relocate")
    obs, _ = replay.reset(seed=7)
    quiet = make_reference("relocate")
    quiet_obs, _ = quiet.reset(seed=7)
    for t in range(10):
        np.testing.assert_array_equal(episode.observations[t], obs.astype(np.float32))
        np.testing.assert_allclose(episode.expert_actions[t], RelocateController(replay).act(), atol=1e-6)
        obs, *_ = replay.step(np.clip(np.asarray(zero + draws.normal(0.0, 0.3, 30), np.float32), -1.0, 1.0))
        quiet_obs, *_ = quiet.step(zero)
    assert np.abs(obs - quiet_obs).max() > 1e-3  # the noise moved the hand: the check above is not vacuous
    with pytest.raises(ValueError, match="action_noise_std"):
        DAggerConfig(action_noise_std=-0.1)


def test_dagger_aggregates_one_round_and_its_evaluations_leave_the_training_alone():
    config = DAggerConfig(initial_episodes=2, rounds=1, episodes_per_round=1, bc_epochs=2, evaluation_episodes=1)
    params, history = dagger("relocate", RelocateController, config=config)
    assert [h["round"] for h in history] == [0, 1]
    assert [h["pairs"] for h in history] == [400, 600]  # 2 expert episodes, then 1 learner episode, of 200 steps
    assert params.transform.in_shift.shape == (39,) and params.transform.out_shift.shape == (30,)
    unevaluated, history = dagger("relocate", RelocateController,
                                  config=dataclasses.replace(config, evaluation_episodes=0))
    assert all(np.isnan(h["success_rate"]) for h in history)
    for ours, theirs in zip(jax.tree.leaves(params), jax.tree.leaves(unevaluated)):
        np.testing.assert_array_equal(ours, theirs)


def test_plan_cli_refuses_a_scripted_task_without_a_controller(tmp_path, capsys):
    assert demos.main(["plan", "--task", "pen", "--planner", "scripted", "--num", "1",
                       "--out", str(tmp_path / "pen.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no scripted controller for task 'pen'" in err
    assert not (tmp_path / "pen.npz").exists()


def test_plan_cli_scripted_writes_replayable_demos(tmp_path, capsys):
    out = tmp_path / "relocate.npz"
    assert demos.main(["plan", "--task", "relocate", "--planner", "scripted", "--num", "2", "--seed", "8",
                       "--out", str(out)]) == 0
    saved = demos.load_demos(out, task="relocate")
    assert saved.num_trajectories == 2 and saved.metadata["planner"]["name"] == "scripted"
    assert saved.metadata["planner"]["config"] == json.loads(json.dumps(dataclasses.asdict(RelocateScriptConfig())))
    env = make_reference("relocate")
    for seed, observations, actions in zip(saved.metadata["episode_reset_seeds"], saved.observations,
                                           saved.actions):
        obs, _ = env.reset(seed=seed)
        for t in range(len(actions)):
            np.testing.assert_allclose(observations[t], obs, atol=1e-6)
            obs, *_ = env.step(actions[t])
    # nothing overwritten
    assert demos.main(["plan", "--task", "relocate", "--planner", "scripted", "--num", "1",
                       "--out", str(out)]) == 2
    assert "file exists" in capsys.readouterr().err


def test_distill_cli_refuses_to_overwrite_and_names_the_npz(tmp_path, capsys):
    quick = ["--rounds", "0", "--episodes-per-round", "0", "--epochs", "1"]  # if a refusal broke: seconds, not minutes
    (tmp_path / "policy.json").write_text("{}")
    assert demos.main(["distill", "--task", "relocate", "--out", str(tmp_path / "policy.npz"), *quick]) == 2
    assert "policy.json: file exists" in capsys.readouterr().err
    assert (tmp_path / "policy.json").read_text() == "{}"
    assert demos.main(["distill", "--task", "relocate", "--out", str(tmp_path / "policy"), *quick]) == 2
    assert "must end in .npz" in capsys.readouterr().err
    assert demos.main(["distill", "--task", "relocate", "--out", str(tmp_path / "p.npz"), *quick,
                       "--action-noise-std", "-0.1"]) == 2
    assert "--action-noise-std must be a finite number >= 0" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.json"]
