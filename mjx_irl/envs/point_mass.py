"""A tiny pure-JAX 2-D point mass (a test env of the ``mjx_irl.envs.types`` protocol).

obs = [position (2), velocity (2), target (2)]; action = force in [-1, 1]^2 (clipped). Semi-implicit Euler:

  v' = v + dt (force_scale a - damping v),   x' = x + dt v'

Dense reward -||x' - target||; goal achieved while ||x' - target|| < goal_radius. Like the Adroit tasks the
episode never terminates early: it ends by truncation after ``episode_length`` steps.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mjx_irl.envs.types import State


@dataclasses.dataclass(frozen=True)
class PointMass:
    episode_length: int = 50
    dt: float = 0.1
    force_scale: float = 2.0
    damping: float = 1.0
    goal_radius: float = 0.1
    arena_half_width: float = 1.0  # initial positions and targets are uniform in [-w, w]^2

    observation_size: int = dataclasses.field(default=6, init=False)
    action_size: int = dataclasses.field(default=2, init=False)
    task_feature_indices: tuple[int, ...] = dataclasses.field(default=(0, 1, 4, 5), init=False)

    def reset(self, key: jax.Array) -> State:
        position_key, target_key = jax.random.split(key)
        w = self.arena_half_width
        position = jax.random.uniform(position_key, (2,), jnp.float32, -w, w)
        target = jax.random.uniform(target_key, (2,), jnp.float32, -w, w)
        velocity = jnp.zeros((2,), jnp.float32)
        distance = jnp.linalg.norm(position - target)
        return State(
            data={"position": position, "velocity": velocity},
            obs=jnp.concatenate([position, velocity, target]),
            reward=jnp.zeros((), jnp.float32),
            done=jnp.zeros((), bool),
            metrics={"goal_achieved": distance < self.goal_radius, "step": jnp.zeros((), jnp.int32)},
            info={"target": target, "truncation": jnp.zeros((), bool), "nan_action": jnp.zeros((), bool)},
        )

    def step(self, state: State, action: jax.Array) -> State:
        nan_action = jnp.any(jnp.isnan(action))
        action = jnp.clip(jnp.where(nan_action, 0.0, action), -1.0, 1.0)
        velocity = state.data["velocity"]
        velocity = velocity + self.dt * (self.force_scale * action - self.damping * velocity)
        position = state.data["position"] + self.dt * velocity
        target = state.info["target"]
        distance = jnp.linalg.norm(position - target)
        step = state.metrics["step"] + 1
        truncation = step >= self.episode_length
        return State(
            data={"position": position, "velocity": velocity},
            obs=jnp.concatenate([position, velocity, target]),
            reward=-distance,
            done=truncation,
            metrics={"goal_achieved": distance < self.goal_radius, "step": step},
            info={"target": target, "truncation": truncation, "nan_action": nan_action},
        )
