import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.rl.gae import generalized_advantage_estimation


def reference_gae(rewards, values, next_values, done, truncation, gamma, lam):
    """Per-env backward loop with explicit episode-boundary branches."""
    T, N = rewards.shape
    adv = np.zeros((T, N))
    for n in range(N):
        running = 0.0
        for t in reversed(range(T)):
            if done[t, n]:
                running = 0.0  # nothing flows back across an episode end
                bootstrap = next_values[t, n] if truncation[t, n] else 0.0
            else:
                bootstrap = next_values[t, n]
            delta = rewards[t, n] + gamma * bootstrap - values[t, n]
            running = delta + gamma * lam * running
            adv[t, n] = running
    return adv


def reference_returns(rewards, next_values, done, truncation, gamma):
    """Discounted return-to-go, cut at episode ends, bootstrapped where truncated and at the batch end."""
    T, N = rewards.shape
    ret = np.zeros((T, N))
    for n in range(N):
        future = next_values[T - 1, n]
        for t in reversed(range(T)):
            if done[t, n]:
                future = next_values[t, n] if truncation[t, n] else 0.0
            future = rewards[t, n] + gamma * future
            ret[t, n] = future
    return ret


def random_batch(seed, T=13, N=6):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    next_values = rng.normal(size=(T, N)).astype(np.float32)
    done = rng.random((T, N)) < 0.25
    truncation = done & (rng.random((T, N)) < 0.5)
    # The batch is not cut at an episode end: the last step continues (bootstraps from next_values).
    done[-1, 0] = False
    truncation[-1, 0] = False
    assert (done & ~truncation).any() and truncation.any()
    return rewards, values, next_values, done, truncation


def test_gae_matches_python_loop():
    rewards, values, next_values, done, truncation = random_batch(0)
    got, lambda_returns = jax.jit(generalized_advantage_estimation)(
        rewards, values, next_values, done, truncation, 0.995, 0.97
    )
    expected = reference_gae(rewards, values, next_values, done, truncation, 0.995, 0.97)
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(lambda_returns), expected + values, rtol=1e-4, atol=1e-4)


def test_lambda_one_returns_are_discounted_returns():
    rewards, values, next_values, done, truncation = random_batch(1)
    # A real trajectory continues where it did not end: V(s'_t) = V(s_{t+1}); only then does GAE(1) telescope.
    continuing = ~done[:-1]
    next_values[:-1][continuing] = values[1:][continuing]
    _, returns = generalized_advantage_estimation(rewards, values, next_values, done, truncation, 0.9, 1.0)
    expected = reference_returns(rewards, next_values, done, truncation, 0.9)
    np.testing.assert_allclose(np.asarray(returns), expected, rtol=1e-4, atol=1e-4)


def test_gae_vmaps_over_traced_gamma_and_lambda():
    rewards, values, next_values, done, truncation = random_batch(2)
    gammas = jnp.array([0.9, 0.995])
    lambdas = jnp.array([0.5, 0.97])
    batched = jax.vmap(generalized_advantage_estimation, in_axes=(None, None, None, None, None, 0, 0))
    got, _ = jax.jit(batched)(rewards, values, next_values, done, truncation, gammas, lambdas)
    for i in range(2):
        expected = reference_gae(rewards, values, next_values, done, truncation, float(gammas[i]), float(lambdas[i]))
        np.testing.assert_allclose(np.asarray(got[i]), expected, rtol=1e-4, atol=1e-4)
