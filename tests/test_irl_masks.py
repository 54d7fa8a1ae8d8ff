"""Reward-input masking: masked-out obs dims change nothing the reward model outputs, kept dims do, the
policy term (log pi on the full observation) is untouched, and AIRL's shaping potential h sees the whole
observation unless ``mask_shaping``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.envs import env_class
from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.discriminator import (
    Transitions,
    airl_f,
    discriminator_logits,
    init_discriminator_params,
    make_discriminator,
    unnormalized_reward,
    with_log_prob,
)
from mjx_irl.irl.masks import reward_feature_indices, select_reward_features

OBS_SIZE, ACTION_SIZE = 6, 2
TASK_FEATURES = (1, 4, 5)
MASKED_OUT, KEPT = 0, 4


def policy_log_prob(obs, action):
    """A stand-in policy log pi(a|s) that depends on every obs dim, including the masked-out ones."""
    mean = jnp.tanh(obs[:, :ACTION_SIZE] + obs[:, 2:2 + ACTION_SIZE])
    return -0.5 * jnp.sum((action - mean) ** 2, axis=-1)


def make_batch(key):
    obs_key, action_key, next_key = jax.random.split(key, 3)
    obs = jax.random.normal(obs_key, (5, OBS_SIZE))
    batch = Transitions(
        obs=obs,
        action=jax.random.normal(action_key, (5, ACTION_SIZE)),
        next_obs=obs + 0.1 * jax.random.normal(next_key, (5, OBS_SIZE)),
        log_prob=jnp.zeros(5),
        weight=jnp.ones(5),
    )
    return with_log_prob(batch, policy_log_prob)


def shift_dim(batch, dim, amount=1.7):
    """The same transitions with obs dim ``dim`` shifted in s and s'; log pi recomputed on the full obs."""
    shifted = batch.replace(obs=batch.obs.at[:, dim].add(amount), next_obs=batch.next_obs.at[:, dim].add(amount))
    return with_log_prob(shifted, policy_log_prob)


def test_feature_indices_and_selection():
    assert reward_feature_indices(True, TASK_FEATURES, OBS_SIZE) == TASK_FEATURES
    assert reward_feature_indices(False, TASK_FEATURES, OBS_SIZE) == tuple(range(OBS_SIZE))
    with pytest.raises(ValueError):
        reward_feature_indices(True, (1, 6), OBS_SIZE)
    obs = jnp.arange(2 * OBS_SIZE, dtype=jnp.float32).reshape(2, OBS_SIZE)
    np.testing.assert_array_equal(select_reward_features(obs, TASK_FEATURES), [[1, 4, 5], [7, 10, 11]])
    assert select_reward_features(obs, tuple(range(OBS_SIZE))) is obs


@pytest.mark.parametrize("method, reward_form, mask_shaping", [
    ("ours", "state_only", True), ("ours", "state_only", False), ("ours", "state_action", False),
    ("gail", "state_only", False)])
def test_masked_out_dims_do_not_reach_the_reward_model(method, reward_form, mask_shaping):
    config = IRLConfig.for_method(method, reward_form=reward_form, use_feature_mask=True, mask_shaping=mask_shaping)
    spec = make_discriminator(config, OBS_SIZE, TASK_FEATURES)
    params = init_discriminator_params(spec, jax.random.PRNGKey(1), ACTION_SIZE)
    batch = make_batch(jax.random.PRNGKey(2))
    masked, kept = shift_dim(batch, MASKED_OUT), shift_dim(batch, KEPT)

    reward = lambda b: unnormalized_reward(spec, params, b.obs, b.action)
    np.testing.assert_array_equal(reward(masked), reward(batch))
    assert np.max(np.abs(reward(kept) - reward(batch))) > 1e-4

    # The policy still sees the masked-out dim: its log pi changed...
    assert np.max(np.abs(masked.log_prob - batch.log_prob)) > 1e-3
    logit_change = discriminator_logits(spec, params, masked) - discriminator_logits(spec, params, batch)
    f = lambda b: airl_f(spec, params, b.obs, b.action, b.next_obs)
    if spec.kind == "gail":
        np.testing.assert_array_equal(logit_change, 0.0)  # GAIL's logit has no policy term
    elif spec.kind == "airl_state_only" and not mask_shaping:
        # ...and, as in the authors' code, the shaping potential h sees the whole observation: f changes by
        # exactly h's change, h(s'+d) - h(s+d) - (h(s') - h(s)), computed here from h's own weights.
        assert spec.shaping_feature_indices == tuple(range(OBS_SIZE))
        assert params["shaping"]["params"]["fc0"]["kernel"].shape == (OBS_SIZE, 48)
        h = lambda o: spec.shaping_network.apply(params["shaping"], o)[..., 0]
        shaping = lambda b: h(b.next_obs) - h(b.obs)
        np.testing.assert_allclose(f(masked) - f(batch), shaping(masked) - shaping(batch), rtol=1e-5, atol=1e-6)
        assert np.max(np.abs(f(masked) - f(batch))) > 1e-4
    else:
        # ...and that is the only way the dim reaches the AIRL logit f - log pi: f itself is unchanged.
        if spec.kind == "airl_state_only":
            assert spec.shaping_feature_indices == TASK_FEATURES
        np.testing.assert_array_equal(f(masked), f(batch))
        np.testing.assert_allclose(logit_change, -(masked.log_prob - batch.log_prob), rtol=1e-5, atol=1e-6)


def test_mask_off_feeds_the_full_observation():
    spec = make_discriminator(IRLConfig.for_method("airl"), OBS_SIZE, TASK_FEATURES)
    params = init_discriminator_params(spec, jax.random.PRNGKey(1), ACTION_SIZE)
    batch = make_batch(jax.random.PRNGKey(3))
    masked = shift_dim(batch, MASKED_OUT)
    f = lambda b: airl_f(spec, params, b.obs, b.action, b.next_obs)
    assert np.max(np.abs(f(masked) - f(batch))) > 1e-4
    # The masked discriminator's layer sizes follow the number of task features.
    masked_spec = make_discriminator(IRLConfig(), OBS_SIZE, TASK_FEATURES)
    masked_params = init_discriminator_params(masked_spec, jax.random.PRNGKey(1), ACTION_SIZE)
    assert masked_params["reward"]["params"]["fc0"]["kernel"].shape == (len(TASK_FEATURES), 64)
    assert params["reward"]["params"]["fc0"]["kernel"].shape == (OBS_SIZE, 64)


# The authors' code (github.com/Jendker/inverse_rl_dexterous_hand, training/helper_functions.py parse_task) sets
# each task's reward input as visible_indices = slice(-n, None) of the v0 observation, which ours reproduces.
AUTHORS_VISIBLE_TRAILING_DIMS = {"hammer": 19, "door": 12, "pen": 21, "relocate": 9}


@pytest.mark.parametrize("task", sorted(AUTHORS_VISIBLE_TRAILING_DIMS))
def test_task_features_are_the_authors_visible_indices(task):
    env = env_class(task)  # the class: its constants, no model built
    authors = np.arange(env.observation_size)[slice(-AUTHORS_VISIBLE_TRAILING_DIMS[task], None)]
    assert env.task_feature_indices == tuple(int(i) for i in authors)
