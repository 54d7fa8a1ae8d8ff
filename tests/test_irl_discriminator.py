"""Discriminator logits, losses and rewards against hand-computed values for fixed tiny parameters."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.discriminator import (
    Transitions,
    airl_f,
    binary_cross_entropy,
    demo_steps,
    discriminator_logits,
    discriminator_loss,
    init_discriminator_params,
    make_discriminator,
    make_transitions,
    unnormalized_reward,
    weighted_accuracy,
)

OBS_SIZE, ACTION_SIZE = 4, 1
TASK_FEATURES = (2, 3)  # the reward networks see obs dims 2 and 3 only


def dense_params(*layers):
    """Flax params of an MLP from (kernel, bias) pairs."""
    return {"params": {f"fc{i}": {"kernel": jnp.asarray(k, jnp.float32), "bias": jnp.asarray(b, jnp.float32)}
                       for i, (k, b) in enumerate(layers)}}


# g(x) = 2 relu(x0 - x1) + 0.5 and h(x) = 3 relu(x0 + x1 - 1) on the task features x = obs[2:4].
G_PARAMS = dense_params(([[1.0], [-1.0]], [0.0]), ([[2.0]], [0.5]))
H_PARAMS = dense_params(([[1.0], [1.0]], [-1.0]), ([[3.0]], [0.0]))
# c(x, a) = relu(x0 + x1 + a0) - 2 on (task features, action).
C_PARAMS = dense_params(([[1.0], [1.0], [1.0]], [0.0]), ([[1.0]], [-2.0]))

# Two transitions; obs dims 0 and 1 are masked out (deliberately large values).
BATCH = Transitions(
    obs=jnp.array([[9.0, -9.0, 2.0, 1.0], [5.0, 5.0, 0.0, 3.0]]),
    action=jnp.array([[1.0], [-4.0]]),
    next_obs=jnp.array([[7.0, 7.0, 1.0, 1.0], [-3.0, 2.0, 0.5, 0.0]]),
    log_prob=jnp.array([-1.5, 0.5]),
    weight=jnp.ones((2,)),
)
# By hand: sample 0: g = 2*1 + .5 = 2.5, h(s) = 3*2 = 6, h(s') = 3*1 = 3;
#          sample 1: g = 2*0 + .5 = .5, h(s) = 3*2 = 6, h(s') = 3*relu(-.5) = 0.
G_HAND = np.array([2.5, 0.5])
H_S_HAND, H_NEXT_HAND = np.array([6.0, 6.0]), np.array([3.0, 0.0])
# The authors' h sees the whole observation: h(s) = 3 relu(0.1 s0 + s2 + s3 - 1), which reads masked-out dim 0.
# By hand: sample 0: h(s) = 3*2.9 = 8.7, h(s') = 3*1.7 = 5.1; sample 1: h(s) = 3*2.5 = 7.5, h(s') = 3*relu(-.8) = 0.
H_FULL_PARAMS = dense_params(([[0.1], [0.0], [1.0], [1.0]], [-1.0]), ([[3.0]], [0.0]))
H_FULL_S_HAND, H_FULL_NEXT_HAND = np.array([8.7, 7.5]), np.array([5.1, 0.0])


def small_config(**overrides):
    sizes = dict(reward_hidden_sizes=(1,), shaping_hidden_sizes=(1,), state_action_hidden_sizes=(1,), gail_hidden_sizes=(1,))
    return IRLConfig.for_method(overrides.pop("method", "ours"), **sizes, **overrides)


def test_state_only_airl_logits_match_hand_computation():
    for discount in (1.0, 0.5):
        for mask_shaping, h_params, h_s, h_next in ((True, H_PARAMS, H_S_HAND, H_NEXT_HAND),
                                                    (False, H_FULL_PARAMS, H_FULL_S_HAND, H_FULL_NEXT_HAND)):
            config = small_config(discriminator_discount=discount, mask_shaping=mask_shaping)
            spec = make_discriminator(config, OBS_SIZE, TASK_FEATURES)
            params = {"reward": G_PARAMS, "shaping": h_params}
            f_hand = G_HAND + discount * h_next - h_s  # discount 1: [-.5, -5.5] masked h, [-1.1, -7] full h
            np.testing.assert_allclose(airl_f(spec, params, BATCH.obs, BATCH.action, BATCH.next_obs), f_hand,
                                       rtol=1e-6)
            logits = discriminator_logits(spec, params, BATCH)
            np.testing.assert_allclose(logits, f_hand - np.array([-1.5, 0.5]), rtol=1e-6)
    masked_h = make_discriminator(small_config(mask_shaping=True), OBS_SIZE, TASK_FEATURES)
    np.testing.assert_allclose(discriminator_logits(masked_h, {"reward": G_PARAMS, "shaping": H_PARAMS}, BATCH),
                               [1.0, -6.0], rtol=1e-6)
    full_h = make_discriminator(small_config(), OBS_SIZE, TASK_FEATURES)  # the default: h on the whole obs
    np.testing.assert_allclose(discriminator_logits(full_h, {"reward": G_PARAMS, "shaping": H_FULL_PARAMS}, BATCH),
                               [0.4, -7.5], rtol=1e-6)
    # The policy's reward is g(s) alone.
    np.testing.assert_allclose(unnormalized_reward(spec, params, BATCH.obs, BATCH.action), G_HAND, rtol=1e-6)


def test_airl_logit_is_the_log_odds_of_exp_f_over_exp_f_plus_pi():
    spec = make_discriminator(small_config(), OBS_SIZE, TASK_FEATURES)
    params = {"reward": G_PARAMS, "shaping": H_FULL_PARAMS}
    f = np.asarray(airl_f(spec, params, BATCH.obs, BATCH.action, BATCH.next_obs), np.float64)
    pi = np.exp(np.asarray(BATCH.log_prob, np.float64))
    d_reference = np.exp(f) / (np.exp(f) + pi)
    np.testing.assert_allclose(jax.nn.sigmoid(discriminator_logits(spec, params, BATCH)), d_reference, rtol=1e-5)


def test_state_action_airl_and_gail_match_hand_computation():
    # c on sample 0: relu(2 + 1 + 1) - 2 = 2; sample 1: relu(0 + 3 - 4) - 2 = -2.
    c_hand = np.array([2.0, -2.0])
    airl_sa = make_discriminator(small_config(reward_form="state_action"), OBS_SIZE, TASK_FEATURES)
    assert airl_sa.kind == "airl_state_action" and airl_sa.shaping_network is None
    params = {"reward": C_PARAMS}
    np.testing.assert_allclose(discriminator_logits(airl_sa, params, BATCH), c_hand - np.array([-1.5, 0.5]), rtol=1e-6)
    np.testing.assert_allclose(unnormalized_reward(airl_sa, params, BATCH.obs, BATCH.action), c_hand, rtol=1e-6)

    gail = make_discriminator(small_config(method="gail", use_feature_mask=True), OBS_SIZE, TASK_FEATURES)
    assert gail.kind == "gail"
    # GAIL ignores log pi: the logit is c itself, and the reward is -log(1 - sigmoid(c)).
    np.testing.assert_allclose(discriminator_logits(gail, params, BATCH), c_hand, rtol=1e-6)
    reward_hand = [math.log(1 + math.exp(2.0)), math.log(1 + math.exp(-2.0))]  # = -log(1 - D)
    np.testing.assert_allclose(unnormalized_reward(gail, params, BATCH.obs, BATCH.action), reward_hand, rtol=1e-6)


def test_binary_cross_entropy_matches_hand_computation():
    logits = jnp.array([0.0, 2.0, 0.0, -1.0, 30.0])
    labels = jnp.array([1.0, 1.0, 0.0, 0.0, 0.0])
    weights = jnp.array([1.0, 1.0, 1.0, 2.0, 0.0])  # the last (a confident mistake) is a padding slot
    hand = (math.log(2) + math.log(1 + math.exp(-2)) + math.log(2) + 2 * math.log(1 + math.exp(-1))) / 5
    np.testing.assert_allclose(binary_cross_entropy(logits, labels, weights), hand, rtol=1e-6)
    # All weights zero: a defined 0, not NaN.
    assert float(binary_cross_entropy(logits, labels, jnp.zeros(5))) == 0.0


def test_discriminator_loss_labels_expert_one_and_generator_zero():
    spec = make_discriminator(small_config(mask_shaping=True), OBS_SIZE, TASK_FEATURES)
    params = {"reward": G_PARAMS, "shaping": H_PARAMS}
    expert = BATCH  # logits [1, -6]
    generator = BATCH.replace(log_prob=jnp.array([-0.5, -6.0]), weight=jnp.array([1.0, 0.0]))  # logits [0, .5]
    hand = (math.log(1 + math.exp(-1.0)) + math.log(1 + math.exp(6.0)) + math.log(2.0)) / 3
    np.testing.assert_allclose(discriminator_loss(spec, params, expert, generator), hand, rtol=1e-6)
    # Expert accuracy: logit 1 right, -6 wrong; generator accuracy counts only the weighted sample (logit 0: not < 0).
    assert float(weighted_accuracy(discriminator_logits(spec, params, expert), True, expert.weight)) == 0.5
    assert float(weighted_accuracy(discriminator_logits(spec, params, generator), False, generator.weight)) == 0.0


@pytest.mark.parametrize(
    "method, reward_form, kind, shapes",
    [
        # h sees the whole observation (4 dims), g the 2 task features
        ("ours", "state_only", "airl_state_only", {"reward": [(2, 64), (64, 64), (64, 1)], "shaping": [(4, 48), (48, 48), (48, 1)]}),
        ("airl", "state_action", "airl_state_action", {"reward": [(4 + 1, 63), (63, 63), (63, 1)]}),
        ("gail", "state_only", "gail", {"reward": [(4 + 1, 32), (32, 32), (32, 1)]}),
    ],
)
def test_default_architectures(method, reward_form, kind, shapes):
    spec = make_discriminator(IRLConfig.for_method(method, reward_form=reward_form), OBS_SIZE, TASK_FEATURES)
    assert spec.kind == kind and spec.discount == 1.0
    params = init_discriminator_params(spec, jax.random.PRNGKey(0), ACTION_SIZE)
    assert set(params) == set(shapes)
    for name, kernel_shapes in shapes.items():
        layers = params[name]["params"]
        assert [layers[f"fc{i}"]["kernel"].shape for i in range(len(layers))] == kernel_shapes


def test_make_transitions_flattens_rollouts():
    obs = jnp.arange(2 * 3 * 4, dtype=jnp.float32).reshape(2, 3, 4)
    batch = make_transitions(obs, obs[..., :1], obs + 1.0)
    assert batch.obs.shape == (6, 4) and batch.action.shape == (6, 1) and batch.weight.shape == (6,)
    np.testing.assert_array_equal(batch.obs[4], obs[1, 1])
    np.testing.assert_array_equal(batch.next_obs[4], obs[1, 1] + 1.0)


def test_demo_steps_pairs_each_step_with_its_successor():
    # Two padded demos (N = 2, H = 4) of lengths 4 and 2; obs value = 10 * demo + step, action = -obs.
    observations = np.array([[[0.0], [1.0], [2.0], [3.0]], [[10.0], [11.0], [0.0], [0.0]]])
    mask = np.array([[True, True, True, True], [True, True, False, False]])
    obs, action, next_obs, valid = demo_steps(observations, -observations, mask)
    assert obs.shape == (3, 2, 1) and valid.shape == (3, 2)
    np.testing.assert_array_equal(obs[:, 0, 0], [0, 1, 2])
    np.testing.assert_array_equal(next_obs[:, 0, 0], [1, 2, 3])
    np.testing.assert_array_equal(action[:, 1, 0], [-10, -11, 0])
    # Demo 1's last real step (11) has no successor: only its step 0 -> 11 is a valid transition.
    np.testing.assert_array_equal(valid, [[True, True], [True, False], [True, False]])
    batch = make_transitions(obs, action, next_obs, valid)
    np.testing.assert_array_equal(batch.obs[batch.weight > 0, 0], [0, 10, 1, 2])
    np.testing.assert_array_equal(batch.next_obs[batch.weight > 0, 0], [1, 11, 2, 3])
