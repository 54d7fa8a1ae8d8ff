"""The IRL state pytree and the two stages the trainer calls: one reward-learning update, and the reward.

``update_irl`` is one discriminator fit, composed of the stages of this package in the order of the
authors' ``AIRL.fit``:
  1. (noise methods) record this fit's policy trajectories in the noise ring buffer and draw the noise samples;
  2. fill log pi(a|s) of the current policy for the expert, policy and noise samples;
  3. fit the discriminator (``fit.fit_discriminator``);
  4. update the reward normaliser from the new rewards of the policy and expert samples (noise excluded).
``learned_reward`` is the normalised reward the policy optimises.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.irl.discriminator import (
    DiscriminatorSpec,
    LogProbFn,
    Transitions,
    init_discriminator_params,
    make_transitions,
    unnormalized_reward,
    with_log_prob,
)
from mjx_irl.irl.fit import FitMetrics, fit_discriminator, make_discriminator_optimizer
from mjx_irl.irl.noise import (
    NoiseBuffer,
    copy_policy_path_actions,
    init_noise_buffer,
    max_noise_samples,
    sample_noise_transitions,
    update_noise_buffer,
)
from mjx_irl.irl.normalization import (
    RewardNormState,
    init_reward_normalizer,
    normalize_reward,
    reward_std,
    update_reward_normalizer,
)


@struct.dataclass
class IRLState:
    """Everything reward learning carries between iterations (and checkpoints).

    Attributes:
      discriminator_params: ``{"reward": ..., "shaping": ...}`` (see ``discriminator.init_discriminator_params``).
      optimizer_state: the discriminator's Adam state.
      reward_normalizer: mu, nu of the EMA reward normaliser.
      noise_buffer: ring buffer of the recent policy trajectories' per-time-step moments.
    """

    discriminator_params: Any
    optimizer_state: optax.OptState
    reward_normalizer: RewardNormState
    noise_buffer: NoiseBuffer


def init_irl_state(
    config: IRLConfig,
    spec: DiscriminatorSpec,
    key: jax.Array,
    observation_size: int,
    action_size: int,
    episode_length: int,
    expert_trajectories: tuple[jax.Array, jax.Array, jax.Array, jax.Array] | None = None,
) -> IRLState:
    """Fresh state. ``expert_trajectories`` = time-major (obs, action, next_obs (L, E, dim), valid (L, E))
    (``discriminator.demo_steps``) is needed only by the ``expert_and_policy`` noise variant."""
    params = init_discriminator_params(spec, key, action_size)
    return IRLState(
        discriminator_params=params,
        optimizer_state=make_discriminator_optimizer(config).init(params),
        reward_normalizer=init_reward_normalizer(),
        noise_buffer=init_noise_buffer(
            config, episode_length, observation_size, action_size, *(expert_trajectories or ())
        ),
    )


def learned_reward(
    config: IRLConfig, spec: DiscriminatorSpec, state: IRLState, obs: jax.Array, action: jax.Array
) -> jax.Array:
    """The policy's reward: the discriminator's reward, normalised. obs (..., obs_size), action (..., act) -> (...,)."""
    raw = unnormalized_reward(spec, state.discriminator_params, obs, action)
    return normalize_reward(state.reward_normalizer, raw, config.reward_norm_min_variance)


def update_irl(
    config: IRLConfig,
    spec: DiscriminatorSpec,
    hyperparams: IRLHyperparams,
    state: IRLState,
    key: jax.Array,
    expert: Transitions,
    policy_obs: jax.Array,
    policy_action: jax.Array,
    policy_next_obs: jax.Array,
    log_prob_fn: LogProbFn,
) -> tuple[IRLState, dict[str, jax.Array]]:
    """One reward-learning update (see the module docstring).

    Args:
      expert: flat expert transitions (weight 0 on padding); their log_prob is recomputed here.
      policy_obs, policy_action, policy_next_obs: this fit's policy rollouts, time-major (T, num_envs, dim)
        like ``rl.rollout.Trajectory``.
      log_prob_fn: (obs (N, obs_size), action (N, act)) -> (N,) log pi(a|s) of the current policy.
    Returns:
      the new state and scalar metrics (``FitMetrics`` fields, plus ``num_noise_samples``,
      ``reward_mean`` and ``reward_std`` of the normaliser).
    """
    noise_key, fit_key = jax.random.split(key)
    policy = with_log_prob(make_transitions(policy_obs, policy_action, policy_next_obs), log_prob_fn)
    expert = with_log_prob(expert, log_prob_fn)
    buffer, noise = state.noise_buffer, None
    num_policy = policy.weight.shape[0]
    noise_count = jnp.zeros((), jnp.float32)
    if config.uses_noise_samples:
        buffer = update_noise_buffer(buffer, policy_obs, policy_action, policy_next_obs)
        copies_paths = config.noise_actions == "policy_path"
        if copies_paths:  # a key of its own; the fit's and the "gaussian" draws stay as they were
            noise_key, path_key = jax.random.split(noise_key)
        noise = sample_noise_transitions(
            noise_key, buffer, hyperparams.noise_sample_ratio, num_policy, max_noise_samples(config, num_policy),
            config.noise_std_coefficient, None if copies_paths else log_prob_fn,
        )
        if copies_paths:
            noise = copy_policy_path_actions(path_key, noise, policy_action,
                                             policy.log_prob.reshape(policy_action.shape[:2]))
        noise_count = jnp.sum(noise.weight)

    params, optimizer_state, fit_metrics = fit_discriminator(
        config, spec, state.discriminator_params, state.optimizer_state, fit_key, expert, policy, noise
    )
    rewards = jnp.concatenate([
        unnormalized_reward(spec, params, policy.obs, policy.action),
        unnormalized_reward(spec, params, expert.obs, expert.action),
    ])
    normalizer = update_reward_normalizer(
        state.reward_normalizer, rewards, hyperparams.reward_norm_step, jnp.concatenate([policy.weight, expert.weight])
    )
    new_state = IRLState(
        discriminator_params=params, optimizer_state=optimizer_state, reward_normalizer=normalizer, noise_buffer=buffer
    )
    metrics = {name: getattr(fit_metrics, name) for name in FitMetrics.__dataclass_fields__}
    metrics.update(
        num_noise_samples=noise_count,
        reward_mean=normalizer.mean,
        reward_std=reward_std(normalizer, config.reward_norm_min_variance),
    )
    return new_state, metrics
