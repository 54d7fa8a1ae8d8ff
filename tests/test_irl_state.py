"""IRLConfig presets and validation; ``update_irl`` under jit and vmap over (beta, omega)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.irl.discriminator import make_discriminator, make_transitions, unnormalized_reward
from mjx_irl.irl.state import init_irl_state, learned_reward, update_irl

OBS_SIZE, ACTION_SIZE, HORIZON, NUM_ENVS = 5, 2, 6, 4
TASK_FEATURES = (2, 3, 4)


def test_method_presets_and_validation():
    ours = IRLConfig()
    assert (ours.method, ours.discriminator_kind, ours.use_feature_mask, ours.uses_noise_samples) == (
        "ours", "airl_state_only", True, True)
    assert (ours.noise_sample_ratio, ours.noise_history_iterations, ours.minibatches_per_fit, ours.loss_threshold) == (
        0.2, 10, 30, 0.01)
    no_noise = IRLConfig.for_method("ours-no-noise")
    assert no_noise.use_feature_mask and no_noise.noise_sample_ratio == 0.0 and not no_noise.uses_noise_samples
    airl = IRLConfig.for_method("airl")
    assert not airl.use_feature_mask and airl.noise_sample_ratio == 0.0 and airl.discriminator_kind == "airl_state_only"
    assert IRLConfig.for_method("gail").discriminator_kind == "gail"
    assert IRLConfig.for_method("airl", reward_form="state_action").discriminator_kind == "airl_state_action"
    for bad in (dict(method="airl"), dict(method="gail"), dict(noise_sample_ratio=0.6), dict(method="sac"),
                dict(noise_variant="uniform"), dict(min_policy_updates=5)):
        with pytest.raises(ValueError):
            IRLConfig(**bad)
    with pytest.raises(ValueError):
        IRLConfig.for_method("airl", use_feature_mask=True)
    hyperparams = IRLHyperparams.from_config(ours)
    assert float(hyperparams.noise_sample_ratio) == np.float32(0.2) and float(hyperparams.reward_norm_step) == 0.0


def make_data(key):
    keys = jax.random.split(key, 6)
    shape = (HORIZON, NUM_ENVS)  # time-major, like rl.rollout.Trajectory
    policy_obs = jax.random.normal(keys[0], shape + (OBS_SIZE,))
    policy_action = jax.random.normal(keys[1], shape + (ACTION_SIZE,))
    policy_next_obs = policy_obs + 0.1 * jax.random.normal(keys[2], shape + (OBS_SIZE,))
    expert_obs = 1.0 + jax.random.normal(keys[3], (HORIZON, 3, OBS_SIZE))
    expert = make_transitions(expert_obs, jax.random.normal(keys[4], (HORIZON, 3, ACTION_SIZE)),
                              expert_obs + 0.1, weight=jnp.arange(3 * HORIZON) < 15)  # 3 padding slots
    return expert, policy_obs, policy_action, policy_next_obs


def log_prob_fn(obs, action):
    return -0.5 * jnp.sum((action - 0.1 * obs[:, :ACTION_SIZE]) ** 2, axis=-1)


def test_update_irl_under_vmap_over_beta_and_omega():
    config = IRLConfig(reward_hidden_sizes=(8,), shaping_hidden_sizes=(8,), minibatches_per_fit=3,
                       expert_minibatch_size=8, policy_minibatch_size=8)
    spec = make_discriminator(config, OBS_SIZE, TASK_FEATURES)
    state = init_irl_state(config, spec, jax.random.PRNGKey(0), OBS_SIZE, ACTION_SIZE, HORIZON)
    expert, policy_obs, policy_action, policy_next_obs = make_data(jax.random.PRNGKey(1))
    hyperparams = IRLHyperparams(reward_norm_step=jnp.array([0.0, 0.5]), noise_sample_ratio=jnp.array([0.0, 0.2]))

    @jax.jit
    @jax.vmap
    def update(hp):
        return update_irl(config, spec, hp, state, jax.random.PRNGKey(2), expert, policy_obs, policy_action,
                          policy_next_obs, log_prob_fn)

    new_states, metrics = update(hyperparams)
    # omega 0 -> no noise; 0.2 -> round(0.25 * 24) = 6 noise samples.
    np.testing.assert_array_equal(metrics["num_noise_samples"], [0, 6])
    np.testing.assert_array_equal(metrics["num_updates"], [3, 3])
    np.testing.assert_array_equal(new_states.noise_buffer.iterations_recorded, [1, 1])
    np.testing.assert_array_equal(new_states.noise_buffer.obs_stats.count[:, 0], NUM_ENVS)

    # beta 0: the normaliser stays at (0, 1). beta 0.5: one Eq. 7 step with the new rewards of the policy
    # samples and the 15 real expert samples.
    assert float(new_states.reward_normalizer.mean[0]) == 0.0
    assert float(new_states.reward_normalizer.second_moment[0]) == 1.0
    second = jax.tree.map(lambda x: x[1], new_states)
    params = second.discriminator_params
    rewards = np.concatenate([
        np.ravel(unnormalized_reward(spec, params, policy_obs, policy_action)),
        np.asarray(unnormalized_reward(spec, params, expert.obs, expert.action))[:15],
    ]).astype(np.float64)
    np.testing.assert_allclose(second.reward_normalizer.mean, 0.5 * rewards.mean(), rtol=1e-5)
    np.testing.assert_allclose(second.reward_normalizer.second_moment, 0.5 + 0.5 * np.mean(rewards**2), rtol=1e-5)
    mu, nu = 0.5 * rewards.mean(), 0.5 + 0.5 * np.mean(rewards**2)
    expected = (np.asarray(unnormalized_reward(spec, params, policy_obs, policy_action)) - mu) / np.sqrt(nu - mu**2)
    np.testing.assert_allclose(learned_reward(config, spec, second, policy_obs, policy_action), expected, rtol=1e-4, atol=1e-5)
    # The discriminator did move.
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), params, state.discriminator_params)
    assert max(jax.tree.leaves(moved)) > 0.0


def test_update_irl_without_noise_leaves_the_buffer_alone():
    config = IRLConfig.for_method("airl", reward_hidden_sizes=(8,), shaping_hidden_sizes=(8,), minibatches_per_fit=2,
                                  expert_minibatch_size=8, policy_minibatch_size=8)
    spec = make_discriminator(config, OBS_SIZE, TASK_FEATURES)
    assert spec.reward_feature_indices == tuple(range(OBS_SIZE))
    state = init_irl_state(config, spec, jax.random.PRNGKey(0), OBS_SIZE, ACTION_SIZE, HORIZON)
    expert, policy_obs, policy_action, policy_next_obs = make_data(jax.random.PRNGKey(1))
    new_state, metrics = jax.jit(lambda s: update_irl(
        config, spec, IRLHyperparams.from_config(config), s, jax.random.PRNGKey(2), expert, policy_obs, policy_action,
        policy_next_obs, log_prob_fn))(state)
    assert int(new_state.noise_buffer.iterations_recorded) == 0 and float(metrics["num_noise_samples"]) == 0.0
    assert float(metrics["noise_accuracy"]) == 0.0 and int(metrics["num_updates"]) == 2


@pytest.mark.parametrize("mask, method", [(True, "ours-no-noise"), (False, "airl")])
def test_ours_at_a_traced_omega_of_zero_is_the_method_without_noise_bit_for_bit(mask, method):
    # Why it matters: an omega sweep {0, 0.2} of `ours` (with or without the mask) then trains ours-no-noise (or
    # airl) as its omega-0 member, so one vmapped program covers two rows of the paper's Table I. The noise stage
    # still runs at omega 0 (zero-weight samples, its own keys), and must change nothing else.
    sizes = dict(reward_hidden_sizes=(8,), shaping_hidden_sizes=(8,), minibatches_per_fit=3, expert_minibatch_size=8,
                 policy_minibatch_size=8)
    expert, policy_obs, policy_action, policy_next_obs = make_data(jax.random.PRNGKey(1))

    def fit(config, omega):
        spec = make_discriminator(config, OBS_SIZE, TASK_FEATURES)
        state = init_irl_state(config, spec, jax.random.PRNGKey(0), OBS_SIZE, ACTION_SIZE, HORIZON)
        hyperparams = IRLHyperparams(reward_norm_step=jnp.float32(0.5), noise_sample_ratio=jnp.float32(omega))
        return jax.jit(lambda s: update_irl(config, spec, hyperparams, s, jax.random.PRNGKey(2), expert, policy_obs,
                                            policy_action, policy_next_obs, log_prob_fn))(state)

    ours = IRLConfig(use_feature_mask=mask, **sizes)
    ours_state, ours_metrics = fit(ours, 0.0)
    other_state, other_metrics = fit(IRLConfig.for_method(method, **sizes), 0.0)
    assert ours_state.noise_buffer.iterations_recorded == 1 and other_state.noise_buffer.iterations_recorded == 0
    for ours_leaf, other_leaf in zip(jax.tree.leaves(ours_state.discriminator_params),
                                     jax.tree.leaves(other_state.discriminator_params), strict=True):
        np.testing.assert_array_equal(ours_leaf, other_leaf)
    np.testing.assert_array_equal(ours_state.reward_normalizer.mean, other_state.reward_normalizer.mean)
    assert {k: float(v) for k, v in ours_metrics.items()} == {k: float(v) for k, v in other_metrics.items()}
    assert int(ours_metrics["num_updates"]) == 3
    # At omega 0.2 the same fit differs, so the equality above is not vacuous.
    noisy_state, noisy_metrics = fit(ours, 0.2)
    assert float(noisy_metrics["num_noise_samples"]) == 6.0
    assert not np.array_equal(jax.tree.leaves(noisy_state.discriminator_params)[0],
                              jax.tree.leaves(other_state.discriminator_params)[0])
