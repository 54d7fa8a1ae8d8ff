"""Generalised advantage estimation (Schulman et al. 2016) over time-major (T, N) batches.

With ``terminated_t = done_t and not truncation_t``::

  delta_t = r_t + gamma * (1 - terminated_t) * V(s'_t) - V(s_t)
  A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}        (A_T = 0)
  G_t     = A_t + V(s_t)                                             (the lambda-return)

s'_t is the observation reached by step t (``next_obs``): on truncation we bootstrap from the value of that
final observation, on termination the future is worth 0, and in both cases the recursion does not run
across the episode boundary. With lambda = 1, G_t is the discounted Monte-Carlo return (bootstrapped only
at truncations), which is what mjrl fits its baseline to.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class GAEConfig:
    gamma: float = 0.995  # DAPG paper (Rajeswaran et al. 2018); hand_dapg dapg.txt rl_gamma
    gae_lambda: float = 0.97  # DAPG paper; hand_dapg dapg.txt rl_gae
    value_target_lambda: float = 1.0  # mjrl fits the baseline to discounted returns (process_samples.compute_returns)


def generalized_advantage_estimation(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    done: jax.Array,
    truncation: jax.Array,
    gamma: float | jax.Array,
    gae_lambda: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """GAE advantages and lambda-returns (see module docstring).

    Args:
      rewards: (T, N) reward of step t.
      values: (T, N) V(s_t) of the observation before step t.
      next_values: (T, N) V(s'_t) of the observation after step t.
      done: (T, N) bool, the episode ended at step t (terminated or truncated).
      truncation: (T, N) bool, the end at step t was a time limit (implies done).
      gamma, gae_lambda: discount and GAE lambda (may be traced).

    Returns:
      advantages (T, N) and lambda-returns (T, N).
    """
    done = jnp.asarray(done, bool)
    terminated = jnp.logical_and(done, jnp.logical_not(truncation))
    deltas = rewards + gamma * (1.0 - terminated.astype(rewards.dtype)) * next_values - values
    carry_on = gamma * gae_lambda * (1.0 - done.astype(rewards.dtype))

    def backward(next_advantage, inputs):
        delta, continuation = inputs
        advantage = delta + continuation * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(rewards[0]), (deltas, carry_on), reverse=True)
    return advantages, advantages + values
