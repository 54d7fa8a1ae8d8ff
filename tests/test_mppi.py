"""The MPPI demonstrator (``mjx_irl/mppi.py``) and the demonstrations it made (``assets/demos/{relocate,pen}_mppi.npz``).

The shipped demonstrations are checked against the reference env they were planned in: replaying their actions
from ``reset(seed)`` must reproduce their observations, v0 rewards and goal flags, and our MJX env, reset to their
reset parameters, must see the same first observation.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl import mppi
from mjx_irl.demos import load_demos
from mjx_irl.envs import make
from mjx_irl.envs.reference import make_reference, v0_reward

DEMOS = Path(__file__).resolve().parents[1] / "assets" / "demos"


def test_mppi_weights_are_the_normalised_exponential():
    costs = np.array([3.0, 1.0, 2.0, 5.0])
    weights = mppi.mppi_weights(costs, temperature=4.0)
    expected = np.exp(-4.0 * (costs - 1.0) / 4.0)
    np.testing.assert_allclose(weights, expected / expected.sum(), rtol=1e-12)
    np.testing.assert_allclose(mppi.mppi_weights(np.full(3, 7.0), 10.0), np.full(3, 1 / 3))


def test_knot_noise_is_piecewise_linear_between_knots_and_keeps_the_plan_as_sample_zero():
    std = np.array([0.5, 2.0])
    noise = mppi.knot_noise(np.random.default_rng(0), num_samples=4000, horizon=12, knot_spacing=4, std=std)
    assert noise.shape == (4000, 12, 2)
    assert not noise[0].any()
    # within each segment (steps 0-4, 4-8, 8-12) the second differences vanish
    second = np.diff(noise[1:], n=2, axis=1)
    segment_inner = [0, 1, 2, 4, 5, 6, 8, 9]  # second difference k spans steps k..k+2
    np.testing.assert_allclose(second[:, segment_inner], 0.0, atol=1e-12)
    # at the knots the noise has the configured standard deviation
    np.testing.assert_allclose(noise[1:, 4].std(axis=0), std, rtol=0.05)


def test_a_few_planning_steps_bring_the_palm_to_the_ball():
    """10 env steps of MPPI (small settings) against 10 steps of the middle action, from the same reset."""
    config = mppi.MPPIConfig(num_samples=16, horizon=6, knot_spacing=3)

    def palm_ball_distance(planned: bool) -> float:
        env = make_reference("relocate")
        env.reset(seed=3)
        planner = mppi.RelocatePlanner(env, config, rng=np.random.default_rng(0))
        for _ in range(10):
            action = planner.act() if planned else np.zeros(env.action_space.shape, np.float32)
            env.step(np.clip(action, -1, 1).astype(np.float32))
        return float(np.linalg.norm(env.data.site("S_grasp").xpos - env.data.body("Object").xpos))

    idle, planned = palm_ball_distance(False), palm_ball_distance(True)
    assert planned < 0.6 * idle, (planned, idle)


PLANNED = [("relocate", 200, [0, 12, 24]), ("pen", 100, [0, 12, 24])]
# relocate's MPPI plans were its shipped demonstrations until 2026-12-17 (now: the distilled scripted controller's)
PLANNED_FILES = {"relocate": "relocate_mppi.npz", "pen": "pen_mppi.npz"}


@pytest.fixture(scope="module", params=[task for task, *_ in PLANNED])
def planned(request):
    """(task, its shipped planner demonstrations)."""
    return request.param, load_demos(DEMOS / PLANNED_FILES[request.param], task=request.param)


def test_shipped_planner_demos_are_25_successful_full_length_episodes(planned):
    task, demos = planned
    horizon = dict((t, h) for t, h, _ in PLANNED)[task]
    assert demos.metadata["source"] == "mppi_planner_reference_env" and demos.num_trajectories == 25
    assert len(set(demos.metadata["episode_reset_seeds"])) == 25
    assert demos.success(task).all()
    assert set(demos.lengths) == {horizon}


def test_shipped_planner_demos_replay_in_the_reference_env(planned):
    """Replaying the recorded actions from reset(seed) reproduces every observation, v0 reward and goal flag."""
    task, demos = planned
    ours = make(task)
    for index in dict((t, i) for t, _, i in PLANNED)[task]:
        seed = demos.metadata["episode_reset_seeds"][index]
        env = make_reference(task)
        obs, _ = env.reset(seed=seed)
        _, _, params = ours.from_reference_state(env.get_env_state())
        for name, value in params.items():
            np.testing.assert_allclose(value, demos.reset_params[index][name], atol=1e-7, err_msg=name)
        for t, action in enumerate(demos.actions[index]):
            np.testing.assert_allclose(obs, demos.observations[index][t], atol=1e-6, err_msg=f"{index}: step {t}")
            obs, reward, _, _, info = env.step(action)
            assert v0_reward(task, env, reward) == pytest.approx(float(demos.rewards[index][t]), abs=1e-4)
            assert bool(info["success"]) == bool(demos.goal_achieved[index][t])


def test_our_env_reset_to_the_demo_parameters_sees_the_demos_first_observation(planned):
    task, demos = planned
    env = make(task)
    for index in (0, 24):
        params = {k: jnp.asarray(v) for k, v in demos.reset_params[index].items()}
        qpos, qvel = env.initial_qpos_qvel(params)
        state = env.init_state(qpos, qvel, params)
        np.testing.assert_allclose(state.obs, demos.observations[index][0], atol=2e-5)
