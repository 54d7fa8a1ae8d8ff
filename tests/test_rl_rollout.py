import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.envs.point_mass import PointMass
from mjx_irl.rl.policy import PolicyConfig, init_policy, log_prob, mean_action
from mjx_irl.rl.rollout import episode_success, rollout, success_min_steps, success_rate

ENV = PointMass(episode_length=12)


def test_point_mass_step_matches_hand_computation():
    state = ENV.reset(jax.random.PRNGKey(0))
    position, target = np.asarray(state.obs[:2]), np.asarray(state.obs[4:])
    np.testing.assert_array_equal(np.asarray(state.obs[2:4]), [0.0, 0.0])
    action = np.array([0.5, 3.0])  # the second entry is clipped to 1
    nxt = ENV.step(state, jnp.asarray(action))
    velocity = 0.1 * 2.0 * np.array([0.5, 1.0])  # dt * force_scale * clipped action (zero initial velocity)
    np.testing.assert_allclose(np.asarray(nxt.obs), np.concatenate([position + 0.1 * velocity, velocity, target]),
                               rtol=1e-6)
    np.testing.assert_allclose(float(nxt.reward), -np.linalg.norm(position + 0.1 * velocity - target), rtol=1e-6)
    assert int(nxt.metrics["step"]) == 1 and not bool(nxt.done)
    bad = ENV.step(state, jnp.array([jnp.nan, 1.0]))
    assert bool(bad.info["nan_action"])
    np.testing.assert_array_equal(np.asarray(bad.obs[2:4]), [0.0, 0.0])


def test_deterministic_rollout_matches_python_loop():
    params = init_policy(PolicyConfig(last_layer_scale=1.0), jax.random.PRNGKey(0), ENV.observation_size,
                         ENV.action_size)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    traj = jax.jit(lambda p, k: rollout(ENV, p, k, jax.random.PRNGKey(2), deterministic=True))(params, keys)
    T, N = ENV.episode_length, 3
    assert traj.obs.shape == (T, N, 6) and traj.actions.shape == (T, N, 2) and traj.rewards.shape == (T, N)
    step = jax.jit(ENV.step)
    for n in range(N):
        state = ENV.reset(keys[n])
        for t in range(T):
            action = mean_action(params, state.obs)
            np.testing.assert_allclose(np.asarray(traj.obs[t, n]), np.asarray(state.obs), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(np.asarray(traj.actions[t, n]), np.asarray(action), rtol=1e-5, atol=1e-6)
            assert int(traj.step[t, n]) == t
            state = step(state, action)
            np.testing.assert_allclose(np.asarray(traj.next_obs[t, n]), np.asarray(state.obs), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(float(traj.rewards[t, n]), float(state.reward), rtol=1e-5, atol=1e-6)
            assert bool(traj.goal_achieved[t, n]) == bool(state.metrics["goal_achieved"])
    expected_end = np.zeros((T, N), bool)
    expected_end[-1] = True
    np.testing.assert_array_equal(np.asarray(traj.done), expected_end)
    np.testing.assert_array_equal(np.asarray(traj.truncation), expected_end)


def test_stochastic_rollout_records_sampled_actions_and_their_log_probs():
    params = init_policy(PolicyConfig(init_log_std=-1.0), jax.random.PRNGKey(0), 6, 2)
    keys = jax.random.split(jax.random.PRNGKey(4), 64)
    traj = jax.jit(lambda p, k: rollout(ENV, p, k, jax.random.PRNGKey(3)))(params, keys)
    noise = np.asarray(traj.actions - mean_action(params, traj.obs))
    # exp(-1) action noise: the sample std over 12 * 64 * 2 draws is within 10% of it.
    assert abs(noise.std() - np.exp(-1.0)) < 0.1 * np.exp(-1.0)
    np.testing.assert_allclose(np.asarray(traj.log_probs), np.asarray(log_prob(params, traj.obs, traj.actions)),
                               rtol=1e-5, atol=1e-5)
    # Starting from given states instead of keys continues those states.
    states = jax.vmap(ENV.reset)(jax.random.split(jax.random.PRNGKey(5), 2))
    from_states = rollout(ENV, params, states, jax.random.PRNGKey(6), deterministic=True)
    np.testing.assert_array_equal(np.asarray(from_states.obs[0]), np.asarray(states.obs))


def test_mean_action_envs_act_as_a_deterministic_rollout_and_leave_the_sampled_ones_unchanged():
    params = init_policy(PolicyConfig(init_log_std=-0.5, last_layer_scale=1.0), jax.random.PRNGKey(0), 6, 2)
    keys = jax.random.split(jax.random.PRNGKey(8), 5)
    action_key = jax.random.PRNGKey(9)
    mixed = jax.jit(lambda p, k: rollout(ENV, p, k, action_key, mean_action_envs=2))(params, keys)
    sampled = jax.jit(lambda p, k: rollout(ENV, p, k, action_key))(params, keys[:3])
    evaluated = jax.jit(lambda p, k: rollout(ENV, p, k, action_key, deterministic=True))(params, keys[3:])
    for name in ("obs", "actions", "rewards", "log_probs", "goal_achieved"):
        np.testing.assert_allclose(np.asarray(getattr(mixed, name)[:, :3]), np.asarray(getattr(sampled, name)),
                                   rtol=1e-6, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(np.asarray(getattr(mixed, name)[:, 3:]), np.asarray(getattr(evaluated, name)),
                                   rtol=1e-6, atol=1e-6, err_msg=name)
    # The sampled envs did explore (the comparison above is not between two mean-action rollouts).
    assert float(np.abs(np.asarray(sampled.actions - mean_action(params, sampled.obs))).mean()) > 0.1


def test_success_rate_uses_more_than_threshold_steps():
    rng = np.random.default_rng(0)
    goal = rng.random((60, 40)) < 0.45
    counts = goal.sum(0)
    for threshold in (20, 25):
        np.testing.assert_array_equal(np.asarray(episode_success(goal, threshold)), counts > threshold)
        np.testing.assert_allclose(float(success_rate(goal, threshold)), np.mean(counts > threshold))
    exactly = np.zeros((30, 2), bool)
    exactly[:25, 0] = True  # 25 goal steps: not a success
    exactly[:26, 1] = True  # 26 goal steps: a success
    np.testing.assert_array_equal(np.asarray(episode_success(exactly, 25)), [False, True])
    assert success_min_steps("pen") == 20
    assert success_min_steps("hammer") == success_min_steps("door") == success_min_steps("relocate") == 25
