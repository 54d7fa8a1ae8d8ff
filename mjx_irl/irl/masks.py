"""Reward-input masking [Orbik et al. 2021]: the reward model sees only the task features of the observation.

The policy always sees the full observation; only the discriminator's reward network (g, f or the GAIL
classifier) is fed ``obs[..., reward_feature_indices]``, and AIRL's shaping potential h (on ``obs`` and
``next_obs``) as well if ``IRLConfig.mask_shaping`` (the authors' code feeds h the whole observation).
Masking off gives plain AIRL on the full observation. The indices are static Python ints, so the selection
is a fixed gather that works under ``jit`` and ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def reward_feature_indices(
    use_feature_mask: bool, task_feature_indices: tuple[int, ...], observation_size: int
) -> tuple[int, ...]:
    """The observation dims the reward model sees: the env's task features, or all dims when masking is off."""
    if not use_feature_mask:
        return tuple(range(observation_size))
    indices = tuple(int(i) for i in task_feature_indices)
    if not indices:
        raise ValueError("feature masking is on but the env declares no task_feature_indices")
    if len(set(indices)) != len(indices) or min(indices) < 0 or max(indices) >= observation_size:
        raise ValueError(f"task_feature_indices {indices} are not distinct dims of a {observation_size}-dim obs")
    return indices


def select_reward_features(obs: jax.Array, feature_indices: tuple[int, ...]) -> jax.Array:
    """Reward-model input: ``obs[..., feature_indices]``; (..., obs_size) -> (..., len(feature_indices))."""
    if feature_indices == tuple(range(obs.shape[-1])):
        return obs
    return jnp.take(obs, np.asarray(feature_indices, dtype=np.int32), axis=-1)
