"""EMA reward normaliser (Orbik et al. Eq. 7, one step per batch) against a plain Python loop."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.irl.normalization import (
    RewardNormState,
    init_reward_normalizer,
    normalize_reward,
    reward_std,
    update_reward_normalizer,
)

MIN_VARIANCE = 1e-8


def reference_normalizer(batches, weights, beta):
    """Plain-Python Eq. 7 applied once per batch to its weighted mean of r and of r^2."""
    mu, nu = 0.0, 1.0
    for rewards, weight in zip(batches, weights):
        total = sum(weight)
        if total == 0:
            continue
        mean = sum(w * r for r, w in zip(rewards, weight)) / total
        second = sum(w * r * r for r, w in zip(rewards, weight)) / total
        mu = (1 - beta) * mu + beta * mean
        nu = (1 - beta) * nu + beta * second
    return mu, nu


def make_sequence():
    rng = np.random.default_rng(0)
    batches = [list(rng.normal(3.0 + k, 0.5 + 0.2 * k, size=7)) for k in range(6)]
    weights = [list((rng.random(7) > 0.3).astype(float)) for _ in range(6)]
    weights[2] = [0.0] * 7  # an empty batch leaves the state alone
    return batches, weights


def run(beta, batches, weights):
    state = init_reward_normalizer()
    for rewards, weight in zip(batches, weights):
        state = update_reward_normalizer(state, jnp.asarray(rewards, jnp.float32), beta, jnp.asarray(weight, jnp.float32))
    return state


def test_matches_python_loop_over_a_sequence():
    batches, weights = make_sequence()
    for beta in (0.05, 0.3, 1.0):
        state = jax.jit(run, static_argnums=(1, 2))(beta, tuple(map(tuple, batches)), tuple(map(tuple, weights)))
        mu, nu = reference_normalizer(batches, weights, beta)
        np.testing.assert_allclose([state.mean, state.second_moment], [mu, nu], rtol=1e-5)
        sigma = math.sqrt(nu - mu * mu)
        np.testing.assert_allclose(reward_std(state, MIN_VARIANCE), sigma, rtol=1e-4)
        rewards = jnp.array([0.0, 2.5, -1.0])
        np.testing.assert_allclose(normalize_reward(state, rewards, MIN_VARIANCE), (np.array([0.0, 2.5, -1.0]) - mu) / sigma,
                                   rtol=1e-4, atol=1e-5)
    # beta = 1 keeps only the last non-empty batch: its mean and population std.
    last = np.array(batches[-1])[np.array(weights[-1]) > 0]
    state = run(1.0, batches, weights)
    np.testing.assert_allclose([state.mean, reward_std(state)], [last.mean(), last.std()], rtol=1e-4)


def test_beta_zero_is_the_identity_and_beta_can_be_traced():
    batches, weights = make_sequence()
    betas = jnp.array([0.0, 0.05, 0.3])
    states = jax.jit(jax.vmap(lambda b: run(b, batches, weights)))(betas)
    assert float(states.mean[0]) == 0.0 and float(states.second_moment[0]) == 1.0
    rewards = jnp.array([-3.0, 0.0, 7.25])
    identity = normalize_reward(jax.tree.map(lambda x: x[0], states), rewards)
    np.testing.assert_array_equal(identity, rewards)
    for i, beta in enumerate((0.05, 0.3)):
        mu, nu = reference_normalizer(batches, weights, beta)
        np.testing.assert_allclose([states.mean[i + 1], states.second_moment[i + 1]], [mu, nu], rtol=1e-5)


def test_sigma_is_guarded_against_tiny_or_negative_variance():
    # nu < mu^2 can arise from rounding; sigma falls back to sqrt(min_variance), never NaN.
    state = RewardNormState(mean=jnp.float32(2.0), second_moment=jnp.float32(3.9))
    assert float(reward_std(state, 1e-4)) == np.float32(0.01)
    assert np.isfinite(np.asarray(normalize_reward(state, jnp.array([2.0, 5.0]), 1e-4))).all()
    # A constant reward stream drives the variance to 0 in the limit: still finite.
    constant = init_reward_normalizer()
    for _ in range(50):
        constant = update_reward_normalizer(constant, jnp.full((4,), 5.0), 1.0)
    assert np.isfinite(float(normalize_reward(constant, jnp.float32(5.0), MIN_VARIANCE)))
