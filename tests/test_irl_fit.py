"""Discriminator fit: minibatch sampling, early stop against a plain Python loop, separation of synthetic
expert vs noise data under jit, and the policy-update ramp."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.discriminator import (
    Transitions,
    concatenate_transitions,
    discriminator_loss,
    init_discriminator_params,
    make_discriminator,
)
from mjx_irl.irl.fit import fit_discriminator, policy_updates_per_fit, sample_minibatch
from mjx_irl.irl.noise import init_noise_buffer, sample_noise_transitions, update_noise_buffer

OBS_SIZE, ACTION_SIZE = 4, 2


def gaussian_transitions(key, num, mean, std=0.5, num_valid=None):
    obs_key, next_key, action_key = jax.random.split(key, 3)
    weight = jnp.ones(num) if num_valid is None else (jnp.arange(num) < num_valid).astype(jnp.float32)
    return Transitions(
        obs=mean + std * jax.random.normal(obs_key, (num, OBS_SIZE)),
        action=jax.random.normal(action_key, (num, ACTION_SIZE)),
        next_obs=mean + std * jax.random.normal(next_key, (num, OBS_SIZE)),
        log_prob=jnp.zeros(num),  # a flat policy: the AIRL logit is f itself
        weight=weight,
    )


def test_policy_update_ramp():
    config = IRLConfig()
    # Hand-computed: 1 + floor(3 i / 150) for 0 <= i <= 150, then 4; negative i clamps to 1.
    table = {-5: 1, 0: 1, 1: 1, 49: 1, 50: 2, 99: 2, 100: 3, 149: 3, 150: 4, 151: 4, 10_000: 4}
    ramp = jax.jit(jax.vmap(functools.partial(policy_updates_per_fit, config)))
    np.testing.assert_array_equal(ramp(jnp.array(list(table))), list(table.values()))
    # The authors' int((1 - r) n_min + r n_max), r = i / 150 clamped, at every integer iteration.
    authors = [int((1 - min(i / 150, 1)) * 1 + min(i / 150, 1) * 4) for i in range(301)]
    np.testing.assert_array_equal(ramp(jnp.arange(301)), authors)
    shorter = IRLConfig(min_policy_updates=2, max_policy_updates=3, policy_update_ramp_iterations=10)
    np.testing.assert_array_equal([int(policy_updates_per_fit(shorter, i)) for i in (0, 4, 5, 9, 10, 99)], [2, 2, 2, 2, 3, 3])


def test_paper_preset_runs_the_authors_200_outer_iterations():
    """The authors' loop (Jendker/mjrl train_agent.py) runs, per outer iteration i < 200 (IRL.yaml train.steps),
    int((1 - r) + 4 r) policy updates, r = i / 150, then one fit. Our iterations are policy updates, and a fit is
    due once updates_since_fit + 1 >= policy_updates_per_fit(fits_done) (train.discriminator_stage): the paper
    preset's IRL iterations must be exactly the authors' policy updates, with one fit per outer iteration."""
    from mjx_irl.presets import PAPER

    authors_updates = sum(int((1 - min(i / 150, 1)) + 4 * min(i / 150, 1)) for i in range(200))
    assert authors_updates == 500 == PAPER.irl_iterations
    config, fits, since_fit = IRLConfig(), 0, 0
    for _ in range(PAPER.irl_iterations):
        due = since_fit + 1 >= int(policy_updates_per_fit(config, fits))
        fits, since_fit = fits + due, 0 if due else since_fit + 1
    assert (fits, since_fit) == (200, 0)


def test_sample_minibatch_draws_valid_samples_without_replacement():
    num, num_valid = 20, 8
    batch = gaussian_transitions(jax.random.PRNGKey(0), num, 0.0)
    valid_mask = np.zeros(num, bool)
    valid_mask[[1, 3, 4, 8, 11, 12, 17, 19]] = True
    batch = batch.replace(weight=jnp.asarray(valid_mask, jnp.float32), log_prob=jnp.arange(num, dtype=jnp.float32))
    draw = jax.jit(jax.vmap(lambda k, size: sample_minibatch(k, batch, size), in_axes=(0, None)), static_argnums=1)
    picks = draw(jax.random.split(jax.random.PRNGKey(1), 3000), 3)
    index = np.asarray(picks.log_prob, int)  # log_prob carries each sample's own index
    assert np.all(valid_mask[index]) and np.all(picks.weight == 1.0)
    assert all(len(set(row)) == 3 for row in index)
    # Uniform among the valid ones: each is in a minibatch with probability 3/8 (5 standard errors).
    counts = np.bincount(index.ravel(), minlength=num)[valid_mask]
    expected, se = 3000 * 3 / 8, np.sqrt(3000 * 3 / 8 * 5 / 8)
    assert np.all(np.abs(counts - expected) < 5 * se)
    # Asking for more than are valid: all valid ones once, the surplus with weight 0.
    big = draw(jax.random.split(jax.random.PRNGKey(2), 2), 12)
    for row, weight in zip(np.asarray(big.log_prob, int), np.asarray(big.weight)):
        assert set(row[weight > 0]) == set(np.flatnonzero(valid_mask)) and (weight == 0).sum() == 4


def reference_fit(config, spec, params, key, expert, generator):
    """Plain Python loop over all minibatches (minibatch k from fold_in(key, k)) without early stop:
    returns each minibatch's loss L_k (before its update) and the params after k updates, k = 0..n."""
    optimizer = optax.adam(config.discriminator_lr)

    @jax.jit
    def adam_step(params, optimizer_state, k):
        expert_key, generator_key = jax.random.split(jax.random.fold_in(key, k))
        expert_batch = sample_minibatch(expert_key, expert, config.expert_minibatch_size)
        generator_batch = sample_minibatch(generator_key, generator, config.policy_minibatch_size)
        loss, grads = jax.value_and_grad(lambda p: discriminator_loss(spec, p, expert_batch, generator_batch))(params)
        updates, optimizer_state = optimizer.update(grads, optimizer_state, params)
        return loss, optax.apply_updates(params, updates), optimizer_state

    optimizer_state = optimizer.init(params)
    losses, params_after = [], [params]
    for k in range(config.minibatches_per_fit):
        loss, params, optimizer_state = adam_step(params, optimizer_state, k)
        losses.append(float(loss))
        params_after.append(params)
    return losses, params_after


def test_early_stop_matches_a_python_loop():
    # A high lr and small minibatches (test-size data) so the loss falls within a dozen minibatches.
    config = IRLConfig(use_feature_mask=False, reward_hidden_sizes=(16, 16), shaping_hidden_sizes=(16, 16),
                       discriminator_lr=1e-2, minibatches_per_fit=12, expert_minibatch_size=32, policy_minibatch_size=32)
    spec = make_discriminator(config, OBS_SIZE, ())
    keys = jax.random.split(jax.random.PRNGKey(3), 5)
    params = init_discriminator_params(spec, keys[0], ACTION_SIZE)
    expert = gaussian_transitions(keys[1], 100, 1.0)
    policy = gaussian_transitions(keys[2], 100, -1.0)
    noise = gaussian_transitions(keys[3], 40, -1.0, std=1.5, num_valid=20)
    losses, params_after = reference_fit(config, spec, params, keys[4], expert, concatenate_transitions(policy, noise))

    # Stop at the first minibatch k* >= 3 that sets a new running minimum: with the threshold between it and
    # the earlier minimum, L_k* is the first loss below the threshold, so exactly k* updates are applied.
    stop = next(k for k in range(3, len(losses)) if losses[k] < min(losses[:k]))
    threshold = 0.5 * (losses[stop] + min(losses[:stop]))
    stopping = IRLConfig(**{**config.__dict__, "loss_threshold": threshold})
    fit = jax.jit(lambda p, s, k: fit_discriminator(stopping, spec, p, s, k, expert, policy, noise))
    new_params, _, metrics = fit(params, optax.adam(config.discriminator_lr).init(params), keys[4])
    assert int(metrics.num_updates) == stop
    np.testing.assert_allclose(metrics.final_loss, losses[stop], rtol=1e-5)
    np.testing.assert_allclose(metrics.loss, np.mean(losses[:stop + 1]), rtol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), new_params, params_after[stop])


def test_fit_separates_expert_from_noise_under_jit():
    # Default lr, minibatch sizes and threshold; more minibatches than the default 30 and small nets so
    # that one fit from scratch on this tiny problem gets well past chance.
    config = IRLConfig(use_feature_mask=False, reward_hidden_sizes=(16, 16), shaping_hidden_sizes=(16, 16),
                       minibatches_per_fit=100)
    spec = make_discriminator(config, OBS_SIZE, ())
    keys = jax.random.split(jax.random.PRNGKey(4), 6)
    expert = gaussian_transitions(keys[0], 512, 1.0)
    # "Policy" trajectories around -1 feed the noise buffer; the generator side is these plus noise samples.
    horizon, num_envs = 8, 32
    rollout = gaussian_transitions(keys[1], num_envs * horizon, -1.0)
    to_rollout = lambda x: x.reshape(horizon, num_envs, -1)  # time-major (T, N, dim)
    buffer = update_noise_buffer(init_noise_buffer(config, horizon, OBS_SIZE, ACTION_SIZE),
                                 to_rollout(rollout.obs), to_rollout(rollout.action), to_rollout(rollout.next_obs))
    num_policy = num_envs * horizon

    @jax.jit
    def fit(key):
        noise_key, init_key, fit_key = jax.random.split(key, 3)
        noise = sample_noise_transitions(noise_key, buffer, config.noise_sample_ratio, num_policy, num_policy)
        params = init_discriminator_params(spec, init_key, ACTION_SIZE)
        state = optax.adam(config.discriminator_lr).init(params)
        return fit_discriminator(config, spec, params, state, fit_key, expert, rollout, noise)

    _, _, metrics = fit(keys[2])
    assert int(metrics.num_updates) > 0
    for accuracy in (metrics.expert_accuracy, metrics.policy_accuracy, metrics.noise_accuracy):
        assert float(accuracy) > 0.8
    assert float(metrics.final_loss) < 0.5  # chance is log 2 = 0.69
