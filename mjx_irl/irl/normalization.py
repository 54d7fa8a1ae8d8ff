"""EMA reward normalisation with step beta ([Orbik et al. 2021] Eq. 7).

    mu    <- (1 - beta) mu + beta  mean_w(r)
    nu    <- (1 - beta) nu + beta  mean_w(r^2)
    sigma  = sqrt(max(nu - mu^2, min_variance))
    r_norm = (r - mu) / sigma

with mu_0 = 0, nu_0 = 1 (so sigma_0 = 1), and mean_w the weighted mean over one batch.

Per batch, not per sample: Eq. 7 is written for a single reward r; we apply it once per discriminator fit
to the batch moments of the rewards of that fit's policy and expert samples (the authors' code likewise
updates once per fit from ``np.mean`` of the batch, though it tracks the std itself rather than nu). A
per-sample sequential update would weight a batch's samples by the arbitrary order (1 - beta)^(N - i) and,
with N ~ 5e4 samples a fit and beta = 1e-3, forget all but the last few thousand of them.

beta = 0 leaves (mu, nu) = (0, 1) forever, so r_norm = r exactly: normalisation off. beta may be a traced
array (a ``vmap`` sweep over it works). The state is part of ``IRLState`` and so of the checkpoint.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RewardNormState:
    """Attributes: mean: () mu, the EMA of the reward; second_moment: () nu, the EMA of the squared reward."""

    mean: jax.Array
    second_moment: jax.Array


def init_reward_normalizer() -> RewardNormState:
    """mu_0 = 0, nu_0 = 1 (sigma_0 = 1)."""
    return RewardNormState(mean=jnp.zeros((), jnp.float32), second_moment=jnp.ones((), jnp.float32))


def update_reward_normalizer(
    state: RewardNormState, rewards: jax.Array, step: jax.Array | float, weights: jax.Array | None = None
) -> RewardNormState:
    """One Eq. 7 step with the weighted batch moments of ``rewards`` (N,); no change if the weights sum to 0."""
    rewards = rewards.reshape(-1).astype(jnp.float32)
    weights = jnp.ones_like(rewards) if weights is None else weights.reshape(-1).astype(jnp.float32)
    total = jnp.sum(weights)
    safe_total = jnp.maximum(total, jnp.finfo(jnp.float32).tiny)
    batch_mean = jnp.sum(weights * rewards) / safe_total
    batch_second_moment = jnp.sum(weights * rewards**2) / safe_total
    step = jnp.where(total > 0.0, jnp.asarray(step, jnp.float32), 0.0)
    return RewardNormState(
        mean=(1.0 - step) * state.mean + step * batch_mean,
        second_moment=(1.0 - step) * state.second_moment + step * batch_second_moment,
    )


def reward_std(state: RewardNormState, min_variance: float = 1e-8) -> jax.Array:
    """sigma = sqrt(max(nu - mu^2, min_variance)); the floor guards tiny or (by rounding) negative variance."""
    return jnp.sqrt(jnp.maximum(state.second_moment - state.mean**2, min_variance))


def normalize_reward(state: RewardNormState, rewards: jax.Array, min_variance: float = 1e-8) -> jax.Array:
    """(r - mu) / sigma, elementwise, any shape."""
    return (rewards - state.mean) / reward_std(state, min_variance)
