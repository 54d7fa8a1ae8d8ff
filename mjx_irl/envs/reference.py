"""The reference CPU envs (Gymnasium-Robotics ``AdroitHand*-v1``), used for parity tests and sim-to-sim checks.

gymnasium-robotics >= 1.2.1 flipped the sign of the 0.1 * |palm - object| term of the hammer, door and relocate
dense rewards (it warns about this at import); our envs keep DAPG ``mj_envs`` v0's -0.1. ``v0_reward`` undoes the
flip, so that everything else compared is the reference's own code.
"""

from __future__ import annotations

import warnings

import numpy as np

ENV_IDS = {
    "hammer": "AdroitHandHammer-v1",
    "door": "AdroitHandDoor-v1",
    "pen": "AdroitHandPen-v1",
    "relocate": "AdroitHandRelocate-v1",
}
# (site, body-or-site) whose distance carries the flipped 0.1 * |.| term; pen has none.
_FLIPPED_TERM = {
    "hammer": (("site", "S_grasp"), ("body", "Object")),
    "door": (("site", "S_grasp"), ("site", "S_handle")),
    "relocate": (("site", "S_grasp"), ("body", "Object")),
}


def make_reference(task: str):
    """The unwrapped reference env of ``task`` (dense reward)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import gymnasium as gym
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        return gym.make(ENV_IDS[task]).unwrapped


def use_model(env, model) -> None:
    """Make the reference env simulate ``model`` (an ``mujoco.MjModel``) with its own reset, observation, reward
    and success code: e.g. our edited model in CPU MuJoCo, to tell the edits' effect from MJX's. The model must
    keep the shipped bodies, sites, joints and actuators, with their ids (our edits do)."""
    import mujoco

    env.model = model
    env.data = mujoco.MjData(model)


def _position(env, kind: str, name: str) -> np.ndarray:
    return env.data.site(name).xpos if kind == "site" else env.data.body(name).xpos


def v0_reward(task: str, env, v1_reward: float) -> float:
    """The DAPG v0 reward from the v1 env's reward of the step just taken (data still as the step left it)."""
    if task not in _FLIPPED_TERM:
        return float(v1_reward)
    a, b = (_position(env, *p) for p in _FLIPPED_TERM[task])
    return float(v1_reward) - 0.2 * float(np.linalg.norm(a - b))


def set_state(env, state: dict) -> None:
    """``env.set_env_state`` with only the keys its state space declares (hammer's ``get_env_state`` adds one)."""
    env.set_env_state({k: np.asarray(state[k], np.float64) for k in env._state_space.spaces})


def evaluate_at_state(task: str, env, state: dict) -> tuple[np.ndarray, float, bool]:
    """(obs, v0 reward, goal_achieved) of the reference at a given env state, with positions freshly computed.

    Runs the reference's own ``step`` with zero physics substeps, so its own observation, reward and success code
    is what gets evaluated.
    """
    set_state(env, state)
    frame_skip = env.frame_skip
    env.frame_skip = 0
    try:
        obs, reward, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    finally:
        env.frame_skip = frame_skip
    return obs, v0_reward(task, env, reward), bool(info["success"])
