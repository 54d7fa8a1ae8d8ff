import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.rl.value import ValueConfig, fit_value, init_value, predict_value, value_features


def test_features_match_mjrl_baseline_features():
    config = ValueConfig()
    rng = np.random.default_rng(0)
    obs = rng.normal(scale=8.0, size=(7, 5)).astype(np.float32)  # some entries beyond the +-10 clip
    step = np.arange(7) * 30
    got = np.asarray(value_features(config, obs, step))
    t = step / 1000.0
    expected = np.concatenate([np.clip(obs, -10, 10) / 10, np.stack([t, t**2, t**3, t**4], axis=1)], axis=1)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)


def test_fit_value_regresses_a_smooth_target():
    config = ValueConfig()
    key = jax.random.PRNGKey(0)
    obs = jax.random.uniform(key, (2048, 4), minval=-5.0, maxval=5.0)
    step = jax.random.randint(jax.random.PRNGKey(1), (2048,), 0, 200)
    # A return-like target: decreasing in time, smooth in the observation.
    targets = 3.0 * jnp.sin(obs[:, 0] / 3.0) + obs[:, 1] - 0.02 * step
    initial = init_value(config, jax.random.PRNGKey(2), 4)
    initial_mse = float(jnp.mean((predict_value(config, initial.params, obs, step) - targets) ** 2))
    fit = jax.jit(lambda s, k: fit_value(config, s, obs, step, targets, k))
    state, metrics = fit(initial, jax.random.PRNGKey(10))
    np.testing.assert_allclose(float(metrics["value_mse_before"]), initial_mse, rtol=1e-5)
    for i in range(14):  # the Adam state carries over between fits, as mjrl's baseline optimiser does
        state, metrics = fit(state, jax.random.PRNGKey(11 + i))
    variance = float(jnp.var(targets))  # MSE of the best constant predictor
    assert float(metrics["value_mse_after"]) < 0.05 * variance, (float(metrics["value_mse_after"]), variance)
    predictions = predict_value(config, state.params, obs, step)
    np.testing.assert_allclose(float(jnp.mean((predictions - targets) ** 2)), float(metrics["value_mse_after"]),
                               rtol=1e-5)


def test_fit_value_takes_epochs_times_minibatches_adam_steps():
    config = ValueConfig(batch_size=64, epochs=2)
    state = init_value(config, jax.random.PRNGKey(0), 3)
    obs = jnp.ones((200, 3))
    state, _ = fit_value(config, state, obs, jnp.zeros(200, jnp.int32), jnp.zeros(200), jax.random.PRNGKey(1))
    counts = [leaf for leaf in jax.tree.leaves(state.opt_state) if jnp.ndim(leaf) == 0]
    assert counts and all(int(c) == 2 * (200 // 64) for c in counts)
