"""Random noise samples for the discriminator's generator side [Orbik et al. 2021].

A fraction omega (default 0.2) of ALL generator samples are noise samples: with n_policy policy samples,

    n_noise = round(omega / (1 - omega) * n_policy),

so that n_noise / (n_noise + n_policy) = omega. They are drawn from a diagonal Gaussian fitted to recent
samples and labelled as generator samples (label 0), which keeps the reward from rising in regions of
state space that neither the expert nor the policy visits. To let omega be a traced array (a ``vmap``
sweep), the arrays have a static upper bound ``max_noise_samples`` (from
``IRLConfig.max_noise_sample_ratio``) and ``Transitions.weight`` marks the first n_noise slots valid.

The Gaussian is per time step t and per dimension (diagonal), fitted to time slot t of trajectories:
obs slot t holds s_t (slot T holds the final s'_{T-1}), action slot t holds a_t. Its std is the
population std (ddof 0) times ``noise_std_coefficient`` (1). Noise sample i uses time step
t_i = i mod T, so the first n_noise samples cover the time steps evenly, as the authors' whole noise
trajectories do; its s ~ N(slot t_i), s' ~ N(slot t_i + 1) and a ~ N(action slot t_i) are independent draws.
Two variants of which samples the Gaussian is fitted to (``IRLConfig.noise_variant``):
  (a) ``"policy_history"`` (the authors' released code, the default): the policy trajectories of the last
      ``noise_history_iterations`` (10) discriminator fits, pooled. A ring buffer keeps each fit's
      per-time-step count, mean and sum of squared deviations; pooling them (Chan et al.'s parallel
      formula) gives exactly the mean and std over all trajectories of those fits.
  (b) ``"expert_and_policy"`` (the paper's wording: fitted on expert and policy samples): the same pool plus
      the expert trajectories' per-time-step moments (their first T steps), fixed at init.
The actions (``IRLConfig.noise_actions``): the authors copy a policy path's actions and action distribution
into each noise trajectory (``"policy_path"``, the default, ``copy_policy_path_actions``): noise trajectory k
(samples i with i // T = k) takes the actions a_t of one policy path of this fit, drawn uniformly, and their
log pi(a_t | s_t) at that path's own states, so the AIRL logit f - log pi of a noise sample differs from a
policy sample's only through f. ``"gaussian"`` draws a ~ N(action slot t_i) and evaluates log pi(a|s) at the
noise state (``log_prob_fn``); those log-probs are lower than the policy's own (by ~10 nats on average for
hammer's 26 action dims), which raises the noise samples' logits: in iterations 1-13 of two hammer runs the
discriminator counted 53-98 % of them as expert, against 26-57 % from iteration 5 on with copied actions
(RESULTS.md, IRL on CPU MuJoCo; those runs' collapse came from the reward-input mask, with either form).
Other differences from the authors' code: they draw 20 % of the number of policy trajectories (n_noise =
0.2 n_policy, not omega / (1 - omega) n_policy) and zero-pad the last s'.

Use: once per discriminator fit, ``update_noise_buffer`` with that fit's policy trajectories, then
``sample_noise_transitions`` (and ``copy_policy_path_actions`` for the default actions).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.discriminator import LogProbFn, Transitions


@struct.dataclass
class MomentStats:
    """Sample moments per slot. Attributes: count (...,); mean (..., D); sum_sq_dev (..., D), the sum of
    squared deviations from the mean (Welford's M2)."""

    count: jax.Array
    mean: jax.Array
    sum_sq_dev: jax.Array


def moments_over_batch(x: jax.Array, valid: jax.Array) -> MomentStats:
    """Moments over the batch axis of time-major x (S, B, D), counting only ``valid`` (S, B) entries:
    shapes (S,) and (S, D)."""
    weight = valid.astype(jnp.float32)[..., None]
    count = jnp.sum(weight, axis=1)
    mean = jnp.sum(weight * x, axis=1) / jnp.maximum(count, 1.0)
    sum_sq_dev = jnp.sum(weight * (x - mean[:, None]) ** 2, axis=1)
    return MomentStats(count=count[..., 0], mean=mean, sum_sq_dev=sum_sq_dev)


def pool_moments(stats: MomentStats) -> MomentStats:
    """Pools moments over the leading axis (Chan et al.):

    N = sum_k n_k,  mean = sum_k n_k m_k / N,  M2 = sum_k [M2_k + n_k (m_k - mean)^2].
    """
    count = jnp.sum(stats.count, axis=0)
    n = stats.count[..., None]
    mean = jnp.sum(n * stats.mean, axis=0) / jnp.maximum(count, 1.0)[..., None]
    sum_sq_dev = jnp.sum(stats.sum_sq_dev + n * (stats.mean - mean) ** 2, axis=0)
    return MomentStats(count=count, mean=mean, sum_sq_dev=sum_sq_dev)


def _moments_std(stats: MomentStats) -> jax.Array:
    """Population std sqrt(M2 / N); 0 where N = 0."""
    return jnp.sqrt(stats.sum_sq_dev / jnp.maximum(stats.count, 1.0)[..., None])


def trajectory_moments(
    obs: jax.Array, action: jax.Array, next_obs: jax.Array, valid: jax.Array | None, episode_length: int
) -> tuple[MomentStats, MomentStats]:
    """Per-time-slot moments of a batch of time-major trajectories, cut or padded to ``episode_length`` = T.

    Args:
      obs: (L, B, obs_size) s_t; action: (L, B, action_size) a_t; next_obs: (L, B, obs_size) s'_t.
      valid: (L, B) bool, which steps are real (None: all); each episode's real steps must come first.
    Returns:
      obs moments with count (T + 1,) (slot 0 = s_0, slot t + 1 = s'_t) and action moments with count (T,).
    """
    length = obs.shape[0]
    if valid is None:
        valid = jnp.ones(obs.shape[:2], bool)
    if length >= episode_length:
        obs, action, next_obs, valid = (x[:episode_length] for x in (obs, action, next_obs, valid))
    else:
        pad_steps = lambda x: jnp.pad(x, [(0, episode_length - length)] + [(0, 0)] * (x.ndim - 1))
        obs, action, next_obs, valid = (pad_steps(x) for x in (obs, action, next_obs, valid))
    obs_slots = jnp.concatenate([obs[:1], next_obs], axis=0)
    obs_valid = jnp.concatenate([valid[:1], valid], axis=0)
    return moments_over_batch(obs_slots, obs_valid), moments_over_batch(action, valid)


@struct.dataclass
class NoiseBuffer:
    """Ring buffer of per-fit, per-time-slot moments of the policy's trajectories (K = history length).

    Attributes:
      obs_stats: count (K, T + 1), mean and sum_sq_dev (K, T + 1, obs_size).
      action_stats: count (K, T), mean and sum_sq_dev (K, T, action_size).
      expert_obs_stats, expert_action_stats: the expert's moments, shapes (T + 1,) and (T,); all counts 0
        in the ``policy_history`` variant, so they add nothing to the pool.
      next_index: () int32, the ring slot the next fit overwrites.
      iterations_recorded: () int32, how many fits have been recorded in total.
    """

    obs_stats: MomentStats
    action_stats: MomentStats
    expert_obs_stats: MomentStats
    expert_action_stats: MomentStats
    next_index: jax.Array
    iterations_recorded: jax.Array


def _empty_moments(shape: tuple[int, ...], dim: int) -> MomentStats:
    return MomentStats(
        count=jnp.zeros(shape, jnp.float32),
        mean=jnp.zeros(shape + (dim,), jnp.float32),
        sum_sq_dev=jnp.zeros(shape + (dim,), jnp.float32),
    )


def init_noise_buffer(
    config: IRLConfig,
    episode_length: int,
    observation_size: int,
    action_size: int,
    expert_obs: jax.Array | None = None,
    expert_action: jax.Array | None = None,
    expert_next_obs: jax.Array | None = None,
    expert_valid: jax.Array | None = None,
) -> NoiseBuffer:
    """An empty ring buffer; the ``expert_and_policy`` variant also needs the time-major expert trajectories
    (L, E, dim) with their (L, E) ``expert_valid`` mask (e.g. from ``discriminator.demo_steps``), of which
    the first T steps are used."""
    history, horizon = config.noise_history_iterations, episode_length
    if config.noise_variant == "expert_and_policy":
        if expert_obs is None or expert_action is None or expert_next_obs is None:
            raise ValueError("the expert_and_policy noise variant needs the expert trajectories")
        expert_obs_stats, expert_action_stats = trajectory_moments(
            expert_obs, expert_action, expert_next_obs, expert_valid, horizon
        )
    else:
        expert_obs_stats = _empty_moments((horizon + 1,), observation_size)
        expert_action_stats = _empty_moments((horizon,), action_size)
    return NoiseBuffer(
        obs_stats=_empty_moments((history, horizon + 1), observation_size),
        action_stats=_empty_moments((history, horizon), action_size),
        expert_obs_stats=expert_obs_stats,
        expert_action_stats=expert_action_stats,
        next_index=jnp.zeros((), jnp.int32),
        iterations_recorded=jnp.zeros((), jnp.int32),
    )


def update_noise_buffer(
    buffer: NoiseBuffer, obs: jax.Array, action: jax.Array, next_obs: jax.Array, valid: jax.Array | None = None
) -> NoiseBuffer:
    """Records one fit's time-major policy trajectories (T, B, dim) (``valid`` (T, B), None: all),
    overwriting the oldest fit in the ring."""
    horizon = buffer.action_stats.count.shape[1]
    obs_stats, action_stats = trajectory_moments(obs, action, next_obs, valid, horizon)
    write = lambda ring, new: ring.at[buffer.next_index].set(new)
    history = buffer.obs_stats.count.shape[0]
    return buffer.replace(
        obs_stats=jax.tree.map(write, buffer.obs_stats, obs_stats),
        action_stats=jax.tree.map(write, buffer.action_stats, action_stats),
        next_index=(buffer.next_index + 1) % history,
        iterations_recorded=buffer.iterations_recorded + 1,
    )


@struct.dataclass
class NoiseGaussian:
    """The fitted per-time-slot diagonal Gaussian. Attributes: obs_mean, obs_std (T + 1, obs_size);
    action_mean, action_std (T, action_size); obs_count (T + 1,), action_count (T,) samples behind each slot."""

    obs_mean: jax.Array
    obs_std: jax.Array
    action_mean: jax.Array
    action_std: jax.Array
    obs_count: jax.Array
    action_count: jax.Array


def fit_noise_gaussian(buffer: NoiseBuffer, std_coefficient: float | jax.Array = 1.0) -> NoiseGaussian:
    """Pools the ring buffer (and the expert moments, empty in the policy_history variant) per time slot."""
    with_expert = lambda ring, expert: jax.tree.map(lambda r, e: jnp.concatenate([r, e[None]], axis=0), ring, expert)
    obs = pool_moments(with_expert(buffer.obs_stats, buffer.expert_obs_stats))
    action = pool_moments(with_expert(buffer.action_stats, buffer.expert_action_stats))
    return NoiseGaussian(
        obs_mean=obs.mean,
        obs_std=std_coefficient * _moments_std(obs),
        action_mean=action.mean,
        action_std=std_coefficient * _moments_std(action),
        obs_count=obs.count,
        action_count=action.count,
    )


def max_noise_samples(config: IRLConfig, num_policy_samples: int) -> int:
    """Static array size for the noise samples: ceil(omega_max / (1 - omega_max) * n_policy)."""
    ratio = config.max_noise_sample_ratio / (1.0 - config.max_noise_sample_ratio)
    return int(math.ceil(ratio * num_policy_samples - 1e-6))


def num_noise_samples(noise_sample_ratio: jax.Array | float, num_policy_samples: int, max_samples: int) -> jax.Array:
    """n_noise = round(omega / (1 - omega) * n_policy), clipped to [0, max_samples]: () int32 (omega may be traced)."""
    omega = jnp.asarray(noise_sample_ratio, jnp.float32)
    count = jnp.round(omega / (1.0 - omega) * num_policy_samples)
    return jnp.clip(count, 0, max_samples).astype(jnp.int32)


def sample_noise_transitions(
    key: jax.Array,
    buffer: NoiseBuffer,
    noise_sample_ratio: jax.Array | float,
    num_policy_samples: int,
    max_samples: int,
    std_coefficient: float | jax.Array = 1.0,
    log_prob_fn: LogProbFn | None = None,
) -> Transitions:
    """Draws ``max_samples`` noise transitions, of which the first n_noise (and only time steps the buffer
    has data for) get weight 1, the rest weight 0. ``log_prob_fn(obs, action)`` fills log pi(a|s) (policy
    on the full noise observation); None leaves log_prob 0 (for GAIL, or for the caller to fill)."""
    gaussian = fit_noise_gaussian(buffer, std_coefficient)
    horizon = gaussian.action_mean.shape[0]
    index = jnp.arange(max_samples)
    step = index % horizon
    obs_key, next_obs_key, action_key = jax.random.split(key, 3)
    draw = lambda k, mean, std: mean + std * jax.random.normal(k, mean.shape, jnp.float32)
    obs = draw(obs_key, gaussian.obs_mean[step], gaussian.obs_std[step])
    next_obs = draw(next_obs_key, gaussian.obs_mean[step + 1], gaussian.obs_std[step + 1])
    action = draw(action_key, gaussian.action_mean[step], gaussian.action_std[step])
    has_data = (gaussian.obs_count[step] > 0) & (gaussian.obs_count[step + 1] > 0) & (gaussian.action_count[step] > 0)
    valid = (index < num_noise_samples(noise_sample_ratio, num_policy_samples, max_samples)) & has_data
    log_prob = jnp.zeros((max_samples,), jnp.float32) if log_prob_fn is None else log_prob_fn(obs, action)
    return Transitions(obs=obs, action=action, next_obs=next_obs, log_prob=log_prob, weight=valid.astype(jnp.float32))


def copy_policy_path_actions(
    key: jax.Array, noise: Transitions, policy_action: jax.Array, policy_log_prob: jax.Array
) -> Transitions:
    """The authors' noise actions: noise trajectory k (the samples i with i // T = k, which hold time steps
    t_i = i mod T) copies the actions of policy path j_k ~ U{0..N-1} and their log pi(a_t | s_t).

    Args:
      noise: ``sample_noise_transitions``' samples (their obs, next_obs and weight are kept).
      policy_action: (T, N, act) this fit's policy actions; policy_log_prob: (T, N) their log pi at the
        path's own states (the policy that the discriminator's logit uses).
    """
    horizon, num_paths = policy_log_prob.shape
    index = jnp.arange(noise.weight.shape[0])
    step = index % horizon
    paths = jax.random.randint(key, (-(-noise.weight.shape[0] // horizon),), 0, num_paths)
    path = paths[index // horizon]
    return noise.replace(action=policy_action[step, path], log_prob=policy_log_prob[step, path])
