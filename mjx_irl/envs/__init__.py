"""The four Adroit hand tasks on MuJoCo MJX: ``make(task)``."""

from __future__ import annotations

from mjx_irl.envs.hand import (AdroitHandEnv, SimConfig, sim_changes, sim_config, sim_config_from_json,
                              sim_differences)
from mjx_irl.envs.types import Env, State

TASKS = ("hammer", "door", "pen", "relocate")


def env_class(task: str) -> type[AdroitHandEnv]:
    """The env class of an Adroit task, unbuilt: its class attributes (``episode_length``) cost no model load.
    Raises ValueError for an unknown name."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of: {', '.join(TASKS)}")
    if task == "hammer":
        from mjx_irl.envs.hammer import HammerEnv as cls
    elif task == "door":
        from mjx_irl.envs.door import DoorEnv as cls
    elif task == "pen":
        from mjx_irl.envs.pen import PenEnv as cls
    else:
        from mjx_irl.envs.relocate import RelocateEnv as cls
    return cls


def default_sim(task: str) -> SimConfig:
    """The MJX settings ``make(task)`` simulates: ``SimConfig()``'s defaults with the task's own set
    (``AdroitHandEnv.sim_defaults``). Raises ValueError for an unknown name."""
    return env_class(task).default_sim()


def make(task: str, sim: SimConfig | None = None) -> AdroitHandEnv:
    """Build the MJX env of an Adroit task; ``sim`` None: the task's ``default_sim``. Raises ValueError for an
    unknown name."""
    return env_class(task)(sim)


__all__ = ["TASKS", "env_class", "default_sim", "make", "AdroitHandEnv", "SimConfig", "sim_changes", "sim_config",
           "sim_config_from_json", "sim_differences", "Env", "State"]
