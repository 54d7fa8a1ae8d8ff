"""Batched episode collection: vmapped ``env.reset`` then a ``lax.scan`` of vmapped ``env.step``.

Every episode runs exactly ``env.episode_length`` steps from its reset (Adroit episodes end only by
truncation), so all arrays are dense (T, N, ...) with no padding or auto-reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mjx_irl.envs.types import Env, State
from mjx_irl.rl.policy import PolicyParams, log_prob, mean_action, sample_action

# mj_envs ``evaluate_success``: an episode succeeds if goal_achieved holds on more than this many steps.
_SUCCESS_MIN_STEPS = {"pen": 20}  # mj_envs pen_v0.py evaluate_success
_DEFAULT_SUCCESS_MIN_STEPS = 25  # mj_envs hammer/door/relocate evaluate_success


@struct.dataclass
class Trajectory:
    """A batch of N episodes of T steps, time-major.

    Attributes:
      obs: (T, N, obs_dim) observation before step t.
      actions: (T, N, act_dim) action taken (as sampled, before the env's clipping).
      rewards: (T, N) the env's engineered reward of step t.
      next_obs: (T, N, obs_dim) observation after step t.
      done, truncation, goal_achieved: (T, N) bool, after step t.
      step: (T, N) int32 step index of ``obs`` (0 .. T-1 from a reset).
      log_probs: (T, N) log pi(action | obs) under the policy that acted.
      contact_cap_reached: (T, N) bool, the step's physics may have dropped a contact (``AdroitHandEnv``'s
        contact cap was full; always False for envs without one).
    """

    obs: jax.Array
    actions: jax.Array
    rewards: jax.Array
    next_obs: jax.Array
    done: jax.Array
    truncation: jax.Array
    goal_achieved: jax.Array
    step: jax.Array
    log_probs: jax.Array
    contact_cap_reached: jax.Array


def rollout(
    env: Env,
    policy_params: PolicyParams,
    env_states_or_keys: State | jax.Array,
    key: jax.Array,
    deterministic: bool = False,
    batch_sharding: jax.sharding.Sharding | None = None,
    mean_action_envs: int = 0,
) -> Trajectory:
    """Run N episodes of ``env.episode_length`` steps.

    Args:
      env: an env of the protocol in ``mjx_irl.envs.types``.
      policy_params: unbatched policy (shared by the N envs).
      env_states_or_keys: a batched ``State`` (leading axis N) to start from, or N PRNG keys to reset with.
      key: PRNG key for the action noise.
      deterministic: act with the mean action (evaluation) instead of sampling (static).
      batch_sharding: None, or how to split the N envs over devices (``mjx_irl.parallel.env_batch_sharding``):
        the env states are constrained to it at the reset and after every step, so each device simulates its
        share of the batch; XLA partitions what follows (GAE, the gradients' sums) from there.
      mean_action_envs: the last this many of the N envs act with the mean action (evaluation episodes in the
        same scan as the sampled ones, so that they cost no extra sequential steps); the first N - this many
        draw the same noise as a rollout of those envs alone (static; ignored when ``deterministic``).
    """
    constrain = (lambda tree: tree) if batch_sharding is None else (
        lambda tree: jax.lax.with_sharding_constraint(tree, batch_sharding))
    if isinstance(env_states_or_keys, State):
        states = env_states_or_keys
    else:
        states = jax.vmap(env.reset)(constrain(env_states_or_keys))
    states = constrain(states)

    def one_step(state: State, step_key: jax.Array):
        obs = state.obs
        if deterministic:
            actions = mean_action(policy_params, obs)
        elif mean_action_envs:
            sampled = obs.shape[0] - mean_action_envs
            actions = jnp.concatenate([sample_action(policy_params, obs[:sampled], step_key),
                                       mean_action(policy_params, obs[sampled:])])
        else:
            actions = sample_action(policy_params, obs, step_key)
        next_state = constrain(jax.vmap(env.step)(state, actions))
        record = Trajectory(
            obs=obs,
            actions=actions,
            rewards=next_state.reward,
            next_obs=next_state.obs,
            done=jnp.asarray(next_state.done, bool),
            truncation=jnp.asarray(next_state.info["truncation"], bool),
            goal_achieved=jnp.asarray(next_state.metrics["goal_achieved"], bool),
            step=jnp.asarray(state.metrics["step"], jnp.int32),
            log_probs=log_prob(policy_params, obs, actions),
            contact_cap_reached=jnp.broadcast_to(
                jnp.asarray(next_state.metrics.get("contact_cap_reached", False), bool), next_state.done.shape
            ),
        )
        return next_state, record

    _, trajectory = jax.lax.scan(one_step, states, jax.random.split(key, env.episode_length))
    return trajectory


def success_min_steps(task: str) -> int:
    """Goal steps an episode needs (strictly more than this) to count as a success, per mj_envs."""
    return _SUCCESS_MIN_STEPS.get(task, _DEFAULT_SUCCESS_MIN_STEPS)


def episode_success(goal_achieved: jax.Array, min_goal_steps: int) -> jax.Array:
    """goal_achieved (T, N) bool -> (N,) bool: goal held on more than ``min_goal_steps`` steps."""
    return jnp.sum(goal_achieved.astype(jnp.int32), axis=0) > min_goal_steps


def success_rate(goal_achieved: jax.Array, min_goal_steps: int) -> jax.Array:
    """goal_achieved (T, N) bool -> () float32 fraction of successful episodes (mj_envs criterion)."""
    return jnp.mean(episode_success(goal_achieved, min_goal_steps).astype(jnp.float32))
