"""Noise samples: the ring buffer keeps exactly the last 10 fits, the fitted Gaussian matches numpy's mean and
std over the raw trajectories, drawn samples match the fit statistically, and the count follows omega."""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.noise import (
    copy_policy_path_actions,
    fit_noise_gaussian,
    init_noise_buffer,
    max_noise_samples,
    num_noise_samples,
    sample_noise_transitions,
    update_noise_buffer,
)

T, OBS_SIZE, ACTION_SIZE, NUM_TRAJ = 4, 3, 2, 5


def iteration_data(iteration):
    """Trajectories of fit ``iteration``, batch-major (NUM_TRAJ, steps, dim): a mean and spread that
    differ per fit and per time step."""
    rng = np.random.default_rng(iteration)
    steps = np.arange(T + 1, dtype=np.float32)[None, :, None]
    states = iteration + 0.5 * steps + (1.0 + 0.2 * iteration) * rng.standard_normal((NUM_TRAJ, T + 1, OBS_SIZE))
    actions = -iteration + steps[:, :T] + rng.standard_normal((NUM_TRAJ, T, ACTION_SIZE))
    return states.astype(np.float32), actions.astype(np.float32)


_update_noise_buffer = jax.jit(update_noise_buffer)


def time_major(x):
    return jnp.asarray(np.swapaxes(x, 0, 1))


def record(buffer, iteration):
    states, actions = iteration_data(iteration)
    return _update_noise_buffer(buffer, time_major(states[:, :T]), time_major(actions), time_major(states[:, 1:]))


def numpy_fit(iterations):
    """Reference: mean and population std per (time slot, dim) over all trajectories of ``iterations``."""
    states = np.concatenate([iteration_data(i)[0] for i in iterations]).astype(np.float64)
    actions = np.concatenate([iteration_data(i)[1] for i in iterations]).astype(np.float64)
    return states.mean(0), states.std(0), actions.mean(0), actions.std(0)


def assert_fit_matches(gaussian, reference):
    for got, want in zip((gaussian.obs_mean, gaussian.obs_std, gaussian.action_mean, gaussian.action_std), reference):
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)


def test_ring_buffer_keeps_exactly_the_last_ten_fits():
    config = IRLConfig()
    assert config.noise_history_iterations == 10
    buffer = init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE)
    for iteration in range(4):
        buffer = record(buffer, iteration)
    # Partly filled: the empty slots add nothing.
    assert_fit_matches(fit_noise_gaussian(buffer), numpy_fit(range(4)))
    for iteration in range(4, 13):
        buffer = record(buffer, iteration)
    assert int(buffer.iterations_recorded) == 13 and int(buffer.next_index) == 3
    np.testing.assert_array_equal(buffer.obs_stats.count, NUM_TRAJ)  # every slot full, NUM_TRAJ each
    assert_fit_matches(fit_noise_gaussian(buffer), numpy_fit(range(3, 13)))
    # The std coefficient scales the std only.
    scaled = fit_noise_gaussian(buffer, 2.0)
    np.testing.assert_allclose(scaled.obs_std, 2.0 * fit_noise_gaussian(buffer).obs_std, rtol=1e-6)
    np.testing.assert_allclose(scaled.obs_mean, fit_noise_gaussian(buffer).obs_mean, rtol=1e-6)


def test_drawn_noise_matches_the_fit_within_five_standard_errors():
    config = IRLConfig()
    buffer = init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE)
    for iteration in range(3):
        buffer = record(buffer, iteration)
    gaussian = fit_noise_gaussian(buffer)
    num_policy = 8000  # omega = 0.2: 2000 valid noise samples; all 8000 slots are drawn, 2000 per time step
    max_samples = max_noise_samples(config, num_policy)
    assert max_samples == num_policy  # omega_max / (1 - omega_max) = 1
    log_prob_fn = lambda obs, action: jnp.sum(obs, -1) - jnp.sum(action**2, -1)
    noise = jax.jit(sample_noise_transitions, static_argnums=(3, 4, 6))(
        jax.random.PRNGKey(0), buffer, 0.2, num_policy, max_samples, 1.0, log_prob_fn
    )
    weight = np.asarray(noise.weight)
    assert weight.sum() == 2000 and np.all(weight[:2000] == 1) and np.all(weight[2000:] == 0)
    np.testing.assert_allclose(noise.log_prob, log_prob_fn(noise.obs, noise.action), rtol=1e-6)

    step = np.arange(max_samples) % T
    for samples, slot_offset, mean, std in (
        (noise.obs, 0, gaussian.obs_mean, gaussian.obs_std),
        (noise.next_obs, 1, gaussian.obs_mean, gaussian.obs_std),
        (noise.action, 0, gaussian.action_mean, gaussian.action_std),
    ):
        samples, mean, std = np.asarray(samples, np.float64), np.asarray(mean), np.asarray(std)
        for t in range(T):
            drawn = samples[step == t]
            assert drawn.shape[0] == max_samples // T
            n = drawn.shape[0]
            target_mean, target_std = mean[t + slot_offset], std[t + slot_offset]
            assert np.all(np.abs(drawn.mean(0) - target_mean) < 5 * target_std / np.sqrt(n))
            # Std of the sample std of a Gaussian: sigma / sqrt(2 n).
            assert np.all(np.abs(drawn.std(0) - target_std) < 5 * target_std / np.sqrt(2 * n))
    # s and s' are independent draws: their sample correlation is near 0 (5 standard errors of 1/sqrt(n)).
    obs, next_obs = np.asarray(noise.obs[:, 0]), np.asarray(noise.next_obs[:, 0])
    for t in range(T):
        corr = np.corrcoef(obs[step == t], next_obs[step == t])[0, 1]
        assert abs(corr) < 5 / np.sqrt(max_samples // T)


def test_policy_path_actions_copy_one_path_per_noise_trajectory():
    """The authors' noise actions: noise sample i (time step i mod T of noise trajectory i // T) carries the
    action and log pi of one policy path at that step, the same path for a whole noise trajectory, the paths
    drawn uniformly; the states drawn from the Gaussian are left as they were."""
    config = IRLConfig()
    buffer = record(init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE), 0)
    num_policy = 8000
    noise = sample_noise_transitions(jax.random.PRNGKey(0), buffer, 0.2, num_policy, num_policy)
    _, actions = iteration_data(0)
    policy_action = time_major(actions)  # (T, NUM_TRAJ, act)
    policy_log_prob = jnp.asarray(np.random.default_rng(7).standard_normal((T, NUM_TRAJ)), jnp.float32)
    copied = jax.jit(copy_policy_path_actions)(jax.random.PRNGKey(1), noise, policy_action, policy_log_prob)
    np.testing.assert_array_equal(copied.obs, noise.obs)
    np.testing.assert_array_equal(copied.next_obs, noise.next_obs)
    np.testing.assert_array_equal(copied.weight, noise.weight)
    action, log_prob = np.asarray(copied.action), np.asarray(copied.log_prob)
    paths = []
    for k in range(num_policy // T):  # a plain loop over the noise trajectories
        rows = slice(k * T, (k + 1) * T)
        matches = [j for j in range(NUM_TRAJ) if np.array_equal(action[rows], actions[j])]
        assert len(matches) == 1, f"noise trajectory {k} is not one policy path's actions"
        np.testing.assert_array_equal(log_prob[rows], np.asarray(policy_log_prob)[:, matches[0]])
        paths.append(matches[0])
    counts = np.bincount(paths, minlength=NUM_TRAJ)  # 2000 draws of U{0..4}: 400 each, sd 17.9
    assert np.all(np.abs(counts - 400) < 5 * np.sqrt(2000 * 0.2 * 0.8))


def test_noise_count_follows_traced_omega_and_needs_data():
    config = IRLConfig()
    num_policy = 40
    max_samples = max_noise_samples(config, num_policy)
    buffer = init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE)
    omegas = jnp.array([0.0, 0.2, 1.0 / 3.0, 0.5])
    draw = jax.jit(jax.vmap(
        lambda b, omega: sample_noise_transitions(jax.random.PRNGKey(0), b, omega, num_policy, max_samples),
        in_axes=(None, 0),
    ))
    # Before any fit is recorded the buffer has no data: every noise sample is invalid.
    assert float(jnp.sum(draw(buffer, omegas).weight)) == 0.0
    buffer = record(buffer, 0)
    # n_noise = round(omega / (1 - omega) * 40): 0, 10, 20, 40 (so noise / (noise + policy) = omega).
    np.testing.assert_array_equal(jnp.sum(draw(buffer, omegas).weight, axis=1), [0, 10, 20, 40])
    np.testing.assert_array_equal(jax.vmap(lambda o: num_noise_samples(o, num_policy, max_samples))(omegas), [0, 10, 20, 40])


def test_expert_and_policy_variant_pools_the_expert_trajectories():
    config = IRLConfig(noise_variant="expert_and_policy")
    rng = np.random.default_rng(7)
    # Three expert demos of lengths 6, 2 and 4 (padded to 6): only their first T = 4 steps are used.
    lengths = np.array([6, 2, 4])
    length = lengths.max()
    valid = np.arange(length)[None, :] < lengths[:, None]
    states = (3.0 + rng.standard_normal((3, length + 1, OBS_SIZE))).astype(np.float32)
    actions = (2.0 + rng.standard_normal((3, length, ACTION_SIZE))).astype(np.float32)
    buffer = init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE, time_major(states[:, :-1]), time_major(actions),
                               time_major(states[:, 1:]), time_major(valid))
    for iteration in range(2):
        buffer = record(buffer, iteration)
    gaussian = fit_noise_gaussian(buffer)

    # Reference: pool the policy trajectories and, per slot, the expert demos that reach it (slot t + 1 = s'_t).
    policy_states = np.concatenate([iteration_data(i)[0] for i in range(2)])
    policy_actions = np.concatenate([iteration_data(i)[1] for i in range(2)])
    for t in range(T + 1):
        expert_rows = lengths >= max(t, 1)  # slot 0 (s_0) exists for every demo
        pooled = np.concatenate([policy_states[:, t], states[expert_rows, t]]).astype(np.float64)
        np.testing.assert_allclose(gaussian.obs_mean[t], pooled.mean(0), rtol=2e-5, atol=2e-5)
        np.testing.assert_allclose(gaussian.obs_std[t], pooled.std(0), rtol=2e-5, atol=2e-5)
        assert float(gaussian.obs_count[t]) == pooled.shape[0]
    for t in range(T):
        pooled = np.concatenate([policy_actions[:, t], actions[lengths > t, t]]).astype(np.float64)
        np.testing.assert_allclose(gaussian.action_mean[t], pooled.mean(0), rtol=2e-5, atol=2e-5)
        np.testing.assert_allclose(gaussian.action_std[t], pooled.std(0), rtol=2e-5, atol=2e-5)


def test_expert_trajectories_shorter_than_the_horizon_are_padded():
    config = IRLConfig(noise_variant="expert_and_policy")
    rng = np.random.default_rng(8)
    states = rng.standard_normal((2, 3, OBS_SIZE)).astype(np.float32)  # 2 demos of 2 steps (< T = 4)
    actions = rng.standard_normal((2, 2, ACTION_SIZE)).astype(np.float32)
    buffer = init_noise_buffer(config, T, OBS_SIZE, ACTION_SIZE, time_major(states[:, :-1]), time_major(actions),
                               time_major(states[:, 1:]), None)
    np.testing.assert_array_equal(buffer.expert_obs_stats.count, [2, 2, 2, 0, 0])
    np.testing.assert_array_equal(buffer.expert_action_stats.count, [2, 2, 0, 0])
    np.testing.assert_allclose(buffer.expert_obs_stats.mean[2], states[:, 2].mean(0), rtol=1e-6)
