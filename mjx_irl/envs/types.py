"""The environment protocol shared by every task (Brax / MuJoCo Playground style).

An env is an immutable object with pure functions ``reset(key) -> State`` and
``step(state, action) -> State`` that work under ``jax.jit`` and ``jax.vmap``
(vmap over keys / states to get a batch of envs).
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class State:
    """One environment's state. Under ``vmap`` every leaf gains a leading batch axis.

    Attributes:
      data: the simulator state (``mjx.Data`` for the Adroit tasks; any pytree for toy envs). After an Adroit
        task's ``reset`` it holds positions only: contacts, forces and accelerations come with the first step.
      obs: (observation_size,) float32 observation after the last reset/step.
      reward: () float32 dense (engineered) reward of the last step; 0 after reset.
      done: () bool, true when the episode has ended (Adroit tasks end only at the horizon,
        i.e. by truncation; ``info["truncation"]`` tells the two apart).
      metrics: at least ``goal_achieved`` (() bool) and ``step`` (() int32, steps taken since reset).
      info: per-episode task parameters the reset drew (e.g. ``board_height``), plus
        ``truncation`` (() bool: the episode ended at the time limit, not by termination)
        and ``nan_action`` (() bool: the last action held a NaN and was replaced by zeros).
    """

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, jax.Array]


class Env(Protocol):
    observation_size: int
    action_size: int
    episode_length: int
    task_feature_indices: tuple[int, ...]

    def reset(self, key: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...
