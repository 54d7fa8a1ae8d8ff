import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.rl.bc import BCConfig, behavior_cloning
from mjx_irl.rl.policy import PolicyConfig, init_policy, mean_action

OBS, ACT = 5, 3


def linear_teacher_data(num_samples, seed):
    """Observations with very different offsets and scales (what the in-transform must undo), linear teacher."""
    rng = np.random.default_rng(seed)
    obs_mean = np.array([3.0, -2.0, 0.0, 10.0, 0.5])
    obs_std = np.array([0.1, 2.0, 1.0, 5.0, 0.02])
    obs = (obs_mean + obs_std * rng.standard_normal((num_samples, OBS))).astype(np.float32)
    teacher = np.random.default_rng(100).normal(size=(OBS, ACT)) * 0.3
    actions = ((obs - obs_mean) / obs_std) @ teacher + np.array([0.2, -0.1, 0.05])
    return obs, actions.astype(np.float32)


def test_bc_recovers_linear_teacher():
    obs, actions = linear_teacher_data(4096, seed=0)
    held_obs, held_actions = linear_teacher_data(1024, seed=1)
    params = init_policy(PolicyConfig(), jax.random.PRNGKey(0), OBS, ACT)
    config = BCConfig(epochs=5)
    cloned, metrics = jax.jit(lambda p, k: behavior_cloning(config, p, obs, actions, k))(params, jax.random.PRNGKey(1))

    held_mse = float(jnp.mean((mean_action(cloned, held_obs) - held_actions) ** 2))
    baseline = float(np.mean((held_actions - held_actions.mean(0)) ** 2))  # the best constant predictor
    # 5 epochs (the paper's setting) give ~1.3-1.5% of the constant predictor's MSE over seeds 0-2.
    assert held_mse < 0.03 * baseline, (held_mse, baseline)
    assert float(metrics["bc_loss_after"]) < 0.1 * float(metrics["bc_loss_before"])

    # Transforms and log_std from the demo statistics (mjrl compute_transformations / set_variance_with_data).
    np.testing.assert_allclose(np.asarray(cloned.transform.in_shift), obs.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(cloned.transform.in_scale), obs.std(0), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(cloned.transform.out_shift), actions.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(cloned.transform.out_scale), actions.std(0), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(cloned.trainable["log_std"]), np.log(actions.std(0)), rtol=1e-4)


def test_bc_without_action_transform_keeps_output_identity_and_log_std():
    obs, actions = linear_teacher_data(512, seed=2)
    params = init_policy(PolicyConfig(), jax.random.PRNGKey(0), OBS, ACT)
    config = BCConfig(epochs=1, set_action_transform=False)
    cloned, metrics = jax.jit(lambda p, k: behavior_cloning(config, p, obs, actions, k))(params, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(cloned.transform.out_shift), np.zeros(ACT))
    np.testing.assert_array_equal(np.asarray(cloned.transform.out_scale), np.ones(ACT))
    np.testing.assert_array_equal(np.asarray(cloned.trainable["log_std"]), np.asarray(params.trainable["log_std"]))
    np.testing.assert_allclose(np.asarray(cloned.transform.in_scale), obs.std(0), rtol=1e-4)
    assert float(metrics["bc_loss_after"]) < float(metrics["bc_loss_before"])


def test_bc_exploration_std_sets_every_dim_and_leaves_the_mean_fit_unchanged():
    obs, actions = linear_teacher_data(512, seed=3)
    params = init_policy(PolicyConfig(), jax.random.PRNGKey(0), OBS, ACT)
    key = jax.random.PRNGKey(1)
    plain, _ = jax.jit(lambda p, k: behavior_cloning(BCConfig(epochs=2), p, obs, actions, k))(params, key)
    config = BCConfig(epochs=2, exploration_std=0.01)
    narrow, _ = jax.jit(lambda p, k: behavior_cloning(config, p, obs, actions, k))(params, key)
    np.testing.assert_allclose(np.exp(np.asarray(narrow.trainable["log_std"])), np.full(ACT, 0.01), rtol=1e-6)
    # The MSE does not see log_std, so the same key gives the same clone of the mean.
    np.testing.assert_array_equal(np.asarray(mean_action(narrow, obs)), np.asarray(mean_action(plain, obs)))
    np.testing.assert_array_equal(np.asarray(narrow.transform.out_scale), np.asarray(plain.transform.out_scale))
    with pytest.raises(ValueError, match="exploration_std"):
        BCConfig(exploration_std=0.0)
