"""Demonstration sets: a versioned npz format, importers for the DAPG data, and a CLI.

A demonstration set holds N trajectories of possibly different lengths T_i. In memory it is a
:class:`DemoSet` (host numpy arrays, one per trajectory); for use inside ``jax.jit`` it converts to
fixed shapes with :meth:`DemoSet.padded`, and for behaviour cloning / DAPG to flat step arrays with
:meth:`DemoSet.flat`.

File format (``format_version`` 1, an ``.npz`` that loads with ``allow_pickle=False``):

==============================  ==========================  ===========================================
key                             dtype, shape                meaning
==============================  ==========================  ===========================================
``format_version``              int64 ()                    1
``num_trajectories``            int64 ()                    N >= 1
``metadata``                    unicode ()                  JSON object: task, source, policy
                                                            checkpoint, seed, success rate, package
                                                            version, ...
``traj{i}/observations``        float32 (T_i, obs_dim)      observation before action t
``traj{i}/actions``             float32 (T_i, act_dim)      raw action at t (envs clip to [-1, 1])
``traj{i}/rewards``             float32 (T_i,)              reward of step t (optional, all or none)
``traj{i}/goal_achieved``       bool (T_i,)                 goal flag after step t (optional)
``traj{i}/init/<name>``         float (any shape)           reset parameters of the episode
==============================  ==========================  ===========================================

The DAPG npz export (``../shared/demos/dapg_human/*.npz``) is the same layout without
``format_version``, ``metadata`` and ``goal_achieved``; :func:`load_demos` reads both. DAPG pickles
(a list of dicts) are read by :func:`load_dapg_pickle` through an unpickler that admits only numpy's
array-reconstruction globals.

CLI::

    python -m mjx_irl.demos info FILE [--task TASK]
    python -m mjx_irl.demos generate --task hammer --num 25 --out FILE --policy POLICY_NPZ
    python -m mjx_irl.demos plan --task relocate --num 25 --out FILE [--workers 2]   (MPPI: mjx_irl/mppi.py; pen too)
    python -m mjx_irl.demos plan --task relocate --planner scripted --num 25 --out FILE   (mjx_irl/scripted.py)
    python -m mjx_irl.demos distill --task relocate --out POLICY_NPZ   (DAgger of the scripted controller)
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import importlib
import json
import math
import os
import pickle
import secrets
import sys
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import mjx_irl
from mjx_irl.rl import policy
from mjx_irl.rl.rollout import success_min_steps as success_min_goal_steps  # the mj_envs rule, one place

FORMAT_VERSION = 1

# (observation size, action size) of each Adroit task, from the mj_envs v0 / Gymnasium-Robotics v1
# envs (../shared/reference/dapg_policies/README.md). The lead may later point this at the env modules
# (e.g. ``mjx_irl.envs.<task>.OBSERVATION_SIZE``) so the sizes live in one place.
TASK_SIZES: Mapping[str, tuple[int, int]] = {
    "hammer": (46, 26),
    "door": (39, 28),
    "pen": (45, 24),
    "relocate": (39, 30),
}

# Same prefix as the DAPG npz export, so one reader serves both layouts.
RESET_PARAMS_PREFIX = "init/"

_TOP_LEVEL_KEYS = ("format_version", "num_trajectories", "metadata")


class DemoError(ValueError):
    """A demonstration file or set is missing, malformed or inconsistent (one-line message)."""


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def trajectory_success(goal_achieved: jax.Array | np.ndarray, min_goal_steps: int) -> jax.Array:
    """mj_envs success of episodes: ``sum_t goal_achieved[..., t] > min_goal_steps``.

    Args:
      goal_achieved: (..., T) bool goal flags per step (padding steps must be False).
      min_goal_steps: the task's threshold, see :func:`success_min_goal_steps`.
    Returns:
      (...) bool. Works under ``jit``/``vmap`` (``min_goal_steps`` may be traced).
    """
    return jnp.sum(jnp.asarray(goal_achieved, jnp.int32), axis=-1) > min_goal_steps


def task_from_sizes(obs_dim: int, act_dim: int) -> str | None:
    """The known task with these sizes (the four pairs are distinct), or None."""
    matches = [task for task, sizes in TASK_SIZES.items() if sizes == (obs_dim, act_dim)]
    return matches[0] if len(matches) == 1 else None


@struct.dataclass
class PaddedDemos:
    """Fixed-shape demonstrations for use inside ``jit`` (e.g. IRL expert samples).

    Steps at or beyond a trajectory's length are zeros and have ``mask`` False. :meth:`DemoSet.padded`
    fills it with host numpy arrays; pass it to a jitted function as is (or ``jax.device_put`` it once).

    Attributes:
      observations: (N, horizon, obs_dim) float32.
      actions: (N, horizon, act_dim) float32, raw (not clipped).
      mask: (N, horizon) bool, True on real steps.
      rewards: (N, horizon) float32, or None when the set has no rewards.
      goal_achieved: (N, horizon) bool, or None when the set has no goal flags.
    """

    observations: jax.Array
    actions: jax.Array
    mask: jax.Array
    rewards: jax.Array | None = None
    goal_achieved: jax.Array | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class DemoSet:
    """N demonstration trajectories (host numpy arrays), validated on construction.

    Attributes:
      observations: N arrays (T_i, obs_dim) float32; ``observations[i][t]`` is seen before ``actions[i][t]``.
      actions: N arrays (T_i, act_dim) float32, raw policy/human actions. They are NOT clipped: the
        Adroit envs clip to [-1, 1] themselves (the human door demos have 5.6 % entries outside it);
        behaviour cloning may choose to clip.
      rewards: N arrays (T_i,) float32 (reward of step t), or None when unknown.
      goal_achieved: N arrays (T_i,) bool (goal flag after step t), or None when unknown (DAPG data).
      reset_params: N mappings name -> float array: the parameters the episode's reset drew
        (``board_height``, ``door_body_pos``, ``obj_pos`` / ``target_pos``, ``desired_orien``), or
        for DAPG data its ``init_state_dict``. Same names and shapes in every trajectory.
      metadata: JSON-serialisable mapping (task, source, policy_checkpoint, seed, success_rate,
        package_version, ...).
    """

    observations: Sequence[np.ndarray]
    actions: Sequence[np.ndarray]
    rewards: Sequence[np.ndarray] | None = None
    goal_achieved: Sequence[np.ndarray] | None = None
    reset_params: Sequence[Mapping[str, np.ndarray]] | None = None
    metadata: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        def freeze(seq):
            return None if seq is None else tuple(seq)

        num = len(self.observations)
        reset_params = self.reset_params if self.reset_params is not None else [{}] * num
        object.__setattr__(self, "observations", freeze(self.observations))
        object.__setattr__(self, "actions", freeze(self.actions))
        object.__setattr__(self, "rewards", freeze(self.rewards))
        object.__setattr__(self, "goal_achieved", freeze(self.goal_achieved))
        # np.asarray: numpy/Python scalars become 0-d arrays (dtype kept), so () parameters need no wrapping.
        object.__setattr__(self, "reset_params",
                           tuple({name: np.asarray(value) for name, value in p.items()} for p in reset_params))
        object.__setattr__(self, "metadata", dict(self.metadata))
        _validate(self)

    @property
    def num_trajectories(self) -> int:
        return len(self.observations)

    @property
    def lengths(self) -> np.ndarray:
        """(N,) int64 trajectory lengths."""
        return np.array([len(o) for o in self.observations], dtype=np.int64)

    @property
    def obs_dim(self) -> int:
        return int(self.observations[0].shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions[0].shape[1])

    @property
    def task(self) -> str | None:
        return self.metadata.get("task")

    def returns(self) -> np.ndarray | None:
        """(N,) float64 undiscounted return per trajectory, or None without rewards."""
        if self.rewards is None:
            return None
        return np.array([np.sum(r, dtype=np.float64) for r in self.rewards])

    def success(self, task: str | None = None) -> np.ndarray | None:
        """(N,) bool mj_envs success per trajectory, or None without goal flags.

        Raises DemoError when the set has goal flags but no task is given or recorded.
        """
        if self.goal_achieved is None:
            return None
        task = task or self.task
        if task is None:
            raise DemoError("success needs a task: none given and none recorded in the metadata")
        threshold = success_min_goal_steps(task)
        return np.array([bool(trajectory_success(g, threshold)) for g in self.goal_achieved])

    def flat(self) -> dict[str, np.ndarray]:
        """All steps concatenated (M = sum T_i), for behaviour cloning / DAPG.

        Returns:
          ``observations`` (M, obs_dim) float32 and ``actions`` (M, act_dim) float32 (raw, not
          clipped), plus ``rewards`` (M,) and ``goal_achieved`` (M,) where the set has them.
        """
        flat = {
            "observations": np.concatenate(self.observations, axis=0),
            "actions": np.concatenate(self.actions, axis=0),
        }
        if self.rewards is not None:
            flat["rewards"] = np.concatenate(self.rewards, axis=0)
        if self.goal_achieved is not None:
            flat["goal_achieved"] = np.concatenate(self.goal_achieved, axis=0)
        return flat

    def padded(self, horizon: int) -> PaddedDemos:
        """Fixed-shape (N, horizon, ...) arrays: longer trajectories truncated, shorter zero-padded."""
        if horizon < 1:
            raise DemoError(f"padded: horizon must be >= 1, got {horizon}")
        lengths = np.minimum(self.lengths, horizon)

        def pad(per_traj: Sequence[np.ndarray]) -> np.ndarray:
            out = np.zeros((len(per_traj), horizon) + per_traj[0].shape[1:], per_traj[0].dtype)
            for i, (array, length) in enumerate(zip(per_traj, lengths)):
                out[i, :length] = array[:length]
            return out

        return PaddedDemos(
            observations=pad(self.observations),
            actions=pad(self.actions),
            mask=np.arange(horizon)[None, :] < lengths[:, None],
            rewards=None if self.rewards is None else pad(self.rewards),
            goal_achieved=None if self.goal_achieved is None else pad(self.goal_achieved),
        )


def _validate(demos: DemoSet) -> None:
    """Raises DemoError (without a file name) on the first inconsistency in ``demos``."""
    num = len(demos.observations)
    if num == 0:
        raise DemoError("no trajectories")
    fields = {"actions": demos.actions, "rewards": demos.rewards,
              "goal_achieved": demos.goal_achieved, "reset_params": demos.reset_params}
    for name, seq in fields.items():
        if seq is not None and len(seq) != num:
            raise DemoError(f"{len(seq)} {name} entries for {num} trajectories")
    if not isinstance(demos.metadata, Mapping):
        raise DemoError("metadata is not a mapping")

    def check_array(array, where, dtype, ndim, length=None, width=None):
        if not isinstance(array, np.ndarray):
            raise DemoError(f"{where} is a {type(array).__name__}, expected a numpy array")
        if array.dtype != dtype:
            raise DemoError(f"{where} has dtype {array.dtype}, expected {np.dtype(dtype)}")
        if array.ndim != ndim:
            raise DemoError(f"{where} has shape {array.shape}, expected {ndim} dimensions")
        if length is not None and array.shape[0] != length:
            raise DemoError(f"{where} has {array.shape[0]} steps, observations have {length}")
        if width is not None and array.shape[1] != width:
            raise DemoError(f"{where} has shape {array.shape}, other trajectories have width {width}")
        if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise DemoError(f"{where} holds non-finite values (NaN or inf)")

    obs_dim = act_dim = None
    for i in range(num):
        check_array(demos.observations[i], f"traj{i}/observations", np.float32, 2, width=obs_dim)
        length, obs_dim = demos.observations[i].shape
        if length == 0:
            raise DemoError(f"traj{i} has no steps")
        check_array(demos.actions[i], f"traj{i}/actions", np.float32, 2, length, act_dim)
        act_dim = demos.actions[i].shape[1]
        if demos.rewards is not None:
            check_array(demos.rewards[i], f"traj{i}/rewards", np.float32, 1, length)
        if demos.goal_achieved is not None:
            check_array(demos.goal_achieved[i], f"traj{i}/goal_achieved", np.bool_, 1, length)
        params, first = demos.reset_params[i], demos.reset_params[0]
        if set(params) != set(first):
            raise DemoError(f"traj{i} reset parameters {sorted(params)} differ from traj0's {sorted(first)}")
        for name, value in params.items():
            where = f"traj{i}/{RESET_PARAMS_PREFIX}{name}"
            if value.dtype.kind != "f":
                raise DemoError(f"{where} has dtype {value.dtype}, expected a float dtype")
            check_array(value, where, value.dtype, first[name].ndim)
            if value.shape != first[name].shape:
                raise DemoError(f"{where} has shape {value.shape}, traj0 has {first[name].shape}")


def _check_task(demos: DemoSet, task: str | None, expected_obs_dim: int | None,
                expected_act_dim: int | None) -> DemoSet:
    """Checks sizes against the task (given, else recorded) and records a given task in the metadata."""
    recorded = demos.task
    if task is not None and recorded is not None and task != recorded:
        raise DemoError(f"holds task {recorded!r}, expected {task!r}")
    if task is not None and task not in TASK_SIZES:
        raise DemoError(f"unknown task {task!r} (known: {', '.join(TASK_SIZES)})")
    checks = [(expected_obs_dim, expected_act_dim, "as expected")]
    # A recorded task outside TASK_SIZES (e.g. a toy env) has no known sizes to check.
    if (task or recorded) in TASK_SIZES:
        checks.append((*TASK_SIZES[task or recorded], f"of task {task or recorded!r}"))
    for obs_dim, act_dim, label in checks:
        if obs_dim is not None and demos.obs_dim != obs_dim:
            raise DemoError(f"observation dim {demos.obs_dim} does not match {obs_dim} {label}")
        if act_dim is not None and demos.act_dim != act_dim:
            raise DemoError(f"action dim {demos.act_dim} does not match {act_dim} {label}")
    if task is not None and recorded is None:
        return dataclasses.replace(demos, metadata={**demos.metadata, "task": task})
    return demos


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _check_file(path: Path) -> None:
    if not path.exists():
        raise DemoError(f"{path}: file does not exist")
    if not path.is_file():
        raise DemoError(f"{path}: not a regular file")


def _check_new_file(path: Path, overwrite: bool, how_to_overwrite: str = "pass --overwrite") -> None:
    """Refuses to write ``path`` when it exists (unless ``overwrite``) or its folder is missing, before any work."""
    if path.exists() and not overwrite:
        raise DemoError(f"{path}: file exists ({how_to_overwrite} to replace it)")
    if not path.parent.is_dir():
        raise DemoError(f"{path}: folder {path.parent} does not exist")


def load_demos(path: str | os.PathLike, task: str | None = None, expected_obs_dim: int | None = None,
               expected_act_dim: int | None = None) -> DemoSet:
    """Loads and validates a demonstration npz (format_version 1, or the DAPG npz export).

    Never unpickles (``allow_pickle=False``). Sizes are checked against ``TASK_SIZES[task]`` where
    ``task`` is given or recorded, and against ``expected_*_dim`` where given.

    Raises:
      DemoError: one-line message naming the file and the problem.
    """
    path = Path(path)
    _check_file(path)
    if not zipfile.is_zipfile(path):
        raise DemoError(f"{path}: not an npz (zip) archive")
    try:
        with np.load(path, allow_pickle=False) as archive:
            demos = _demoset_from_npz(archive, path)
        return _check_task(demos, task, expected_obs_dim, expected_act_dim)
    except DemoError as error:
        raise DemoError(f"{path}: {error}") from None
    except (OSError, EOFError, zipfile.BadZipFile) as error:
        raise DemoError(f"{path}: unreadable archive ({_one_line(error)})") from None


def _demoset_from_npz(archive, path: Path) -> DemoSet:
    keys = set(archive.files)
    if not keys:
        raise DemoError("empty archive (no arrays)")

    def read(key: str) -> np.ndarray:
        if key not in keys:
            raise DemoError(f"missing key {key!r}")
        try:
            return archive[key]
        except ValueError as error:
            if "pickle" in str(error):
                raise DemoError(f"key {key!r} holds an object array; refusing to unpickle it") from None
            raise DemoError(f"key {key!r} unreadable ({_one_line(error)})") from None

    def read_int(key: str) -> int:
        value = read(key)
        if value.shape != () or value.dtype.kind not in "iu":
            raise DemoError(f"{key!r} must be an integer scalar, got {value.dtype} {value.shape}")
        return int(value)

    if "format_version" in keys:
        version = read_int("format_version")
        if version != FORMAT_VERSION:
            raise DemoError(f"format_version {version} is not supported (this reader: {FORMAT_VERSION})")
        raw = read("metadata")
        if raw.shape != () or raw.dtype.kind != "U":
            raise DemoError(f"'metadata' must be a unicode scalar, got {raw.dtype} {raw.shape}")
        try:
            metadata = json.loads(str(raw))
        except json.JSONDecodeError as error:
            raise DemoError(f"'metadata' is not valid JSON ({_one_line(error)})") from None
        if not isinstance(metadata, dict):
            raise DemoError("'metadata' JSON is not an object")
    elif "num_trajectories" in keys and "traj0/observations" in keys:
        metadata = {"source": "dapg_npz", "source_file": path.name, "source_sha256": _sha256(path)}
    else:
        raise DemoError("not a demonstration file (no 'format_version' key)")

    num = read_int("num_trajectories")
    if num < 1:
        raise DemoError(f"empty: num_trajectories is {num}")
    expected_keys = set(_TOP_LEVEL_KEYS)
    has_rewards = "traj0/rewards" in keys
    has_goals = "traj0/goal_achieved" in keys
    observations, actions, rewards, goals, reset_params = [], [], [], [], []
    for i in range(num):
        prefix = f"traj{i}/"
        observations.append(read(prefix + "observations"))
        actions.append(read(prefix + "actions"))
        if has_rewards:
            rewards.append(read(prefix + "rewards"))
        if has_goals:
            goals.append(read(prefix + "goal_achieved"))
        param_prefix = prefix + RESET_PARAMS_PREFIX
        names = [k[len(param_prefix):] for k in keys if k.startswith(param_prefix)]
        reset_params.append({name: read(param_prefix + name) for name in sorted(names)})
        expected_keys |= {prefix + "observations", prefix + "actions", prefix + "rewards",
                          prefix + "goal_achieved"} | {param_prefix + name for name in names}
    unexpected = sorted(keys - expected_keys)
    if unexpected:
        raise DemoError(f"unexpected key {unexpected[0]!r} ({len(unexpected)} unexpected in all)")
    return DemoSet(observations, actions, rewards if has_rewards else None,
                   goals if has_goals else None, reset_params, metadata)


def save_demos(path: str | os.PathLike, demos: DemoSet, overwrite: bool = False) -> Path:
    """Writes ``demos`` as a format_version-1 npz, atomically (temp file in the same folder + os.replace).

    Records ``package_version`` (this mjx_irl's) in the metadata when it is not there yet.

    Raises:
      DemoError: the file exists and ``overwrite`` is False, the folder is missing, or the metadata
        is not JSON-serialisable.
    """
    path = Path(path)
    _check_new_file(path, overwrite, "pass overwrite=True")
    metadata = {"package_version": mjx_irl.__version__, **demos.metadata}
    try:
        metadata_json = json.dumps(metadata, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise DemoError(f"{path}: metadata is not JSON-serialisable ({_one_line(error)})") from None
    arrays = {
        "format_version": np.array(FORMAT_VERSION, np.int64),
        "num_trajectories": np.array(demos.num_trajectories, np.int64),
        "metadata": np.array(metadata_json),
    }
    for i in range(demos.num_trajectories):
        arrays[f"traj{i}/observations"] = demos.observations[i]
        arrays[f"traj{i}/actions"] = demos.actions[i]
        if demos.rewards is not None:
            arrays[f"traj{i}/rewards"] = demos.rewards[i]
        if demos.goal_achieved is not None:
            arrays[f"traj{i}/goal_achieved"] = demos.goal_achieved[i]
        for name, value in demos.reset_params[i].items():
            arrays[f"traj{i}/{RESET_PARAMS_PREFIX}{name}"] = value
    temp_name = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    # os.open with mode 0o666 applies the umask (tempfile.mkstemp would leave the file 0o600).
    descriptor = os.open(temp_name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(descriptor, "wb") as temp_file:
            np.savez_compressed(temp_file, **arrays)
        os.replace(temp_name, path)
    except BaseException:
        temp_name.unlink(missing_ok=True)
        raise
    return path


# numpy's array-reconstruction globals, under numpy 1 (numpy.core) and numpy 2 (numpy._core) names.
# `_frombuffer` is what numpy emits for pickle protocol 5 (Python 3.14's default protocol).
_ALLOWED_PICKLE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"): ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"): ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"): ("numpy._core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"): ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"): ("numpy._core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"): ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"): ("numpy", "ndarray"),
    ("numpy", "dtype"): ("numpy", "dtype"),
}


class NumpyOnlyUnpickler(pickle.Unpickler):
    """An unpickler that resolves only numpy's array-reconstruction globals; any other global
    (``os.system``, ``builtins.eval``, ...) raises DemoError before it is looked up."""

    def find_class(self, module: str, name: str):
        target = _ALLOWED_PICKLE_GLOBALS.get((module, name))
        if target is None:
            raise DemoError(f"pickle references {module}.{name}, which is not a numpy array "
                            "global; refusing to load it")
        return getattr(importlib.import_module(target[0]), target[1])


def load_dapg_pickle(path: str | os.PathLike, task: str | None = None,
                     expected_obs_dim: int | None = None,
                     expected_act_dim: int | None = None) -> DemoSet:
    """Imports a DAPG demonstration pickle: a list of dicts with ``observations`` (T, obs_dim),
    ``actions`` (T, act_dim), optional ``rewards`` (T,), ``init_state_dict`` {name: array} and
    mjrl-style ``env_infos`` {"goal_achieved": (T,)}. Other keys are ignored.

    Arrays become float32 (observations, actions, rewards) and float64 (reset parameters). Goal flags
    are left None unless the pickle stores them.

    Raises:
      DemoError: one-line message naming the file and the problem (including refused globals).
    """
    path = Path(path)
    _check_file(path)
    try:
        with path.open("rb") as file:
            # latin1 lets Python-2 numpy pickles load (numpy's documented choice).
            paths = NumpyOnlyUnpickler(file, encoding="latin1").load()
        metadata = {"source": "dapg_pickle", "source_file": path.name, "source_sha256": _sha256(path)}
        demos = _demoset_from_dapg_paths(paths, metadata)
        return _check_task(demos, task, expected_obs_dim, expected_act_dim)
    except DemoError as error:
        raise DemoError(f"{path}: {error}") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError,
            ValueError) as error:
        raise DemoError(f"{path}: not a readable pickle ({type(error).__name__}: {_one_line(error)})") from None


def _demoset_from_dapg_paths(paths: Any, metadata: Mapping[str, Any]) -> DemoSet:
    if not isinstance(paths, list):
        raise DemoError(f"holds a {type(paths).__name__}, expected a list of trajectory dicts")
    if not paths:
        raise DemoError("no trajectories")

    def as_float(value, where, dtype):
        array = np.asarray(value)
        if array.dtype.kind not in "fiub":
            raise DemoError(f"{where} has dtype {array.dtype}, expected numbers")
        return array.astype(dtype)

    observations, actions, rewards, goals, reset_params = [], [], [], [], []
    for i, entry in enumerate(paths):
        if not isinstance(entry, dict):
            raise DemoError(f"trajectory {i} is a {type(entry).__name__}, expected a dict")
        for required in ("observations", "actions"):
            if required not in entry:
                raise DemoError(f"trajectory {i} has no {required!r}")
        observations.append(as_float(entry["observations"], f"traj{i}/observations", np.float32))
        actions.append(as_float(entry["actions"], f"traj{i}/actions", np.float32))
        if "rewards" in entry:
            rewards.append(as_float(entry["rewards"], f"traj{i}/rewards", np.float32))
        env_infos = entry.get("env_infos")
        if isinstance(env_infos, dict) and "goal_achieved" in env_infos:
            goals.append(np.asarray(env_infos["goal_achieved"]).astype(np.bool_))
        init = entry.get("init_state_dict", {})
        if not isinstance(init, dict):
            raise DemoError(f"trajectory {i} init_state_dict is a {type(init).__name__}, expected a dict")
        reset_params.append({str(k): as_float(v, f"traj{i}/init/{k}", np.float64) for k, v in init.items()})
    for name, seq in (("rewards", rewards), ("env_infos.goal_achieved", goals)):
        if 0 < len(seq) < len(paths):
            raise DemoError(f"only {len(seq)} of {len(paths)} trajectories have {name}")
    return DemoSet(observations, actions, rewards or None, goals or None, reset_params, metadata)


# --------------------------------------------------------------------------------------------------
# Generating demonstrations by rolling out a policy in an MJX env.


@struct.dataclass
class Rollout:
    """A batch of B rolled-out episodes of H steps.

    Attributes:
      observations: (B, H, obs_dim) observation before each action.
      actions: (B, H, act_dim) actions the policy chose (before the env's clipping).
      rewards: (B, H) reward of each step.
      goal_achieved: (B, H) bool goal flag after each step.
      reset_params: name -> (B, ...) floating entries of the reset state's ``info``.
    """

    observations: jax.Array
    actions: jax.Array
    rewards: jax.Array
    goal_achieved: jax.Array
    reset_params: dict[str, jax.Array]


def rollout_episodes(env, policy_fn: Callable[[jax.Array], jax.Array], keys: jax.Array,
                     horizon: int, action_noise_std: float = 0.0) -> Rollout:
    """Rolls out one episode per key with ``action_t = policy_fn(obs_t)`` (pure; jit with a partial).

    With ``action_noise_std`` > 0 each step executes ``action_t + action_noise_std * eps_t`` (eps_t ~ N(0, I), from
    ``fold_in(key, 1)`` of the episode's reset key; the env clips it) and records the noise-free ``action_t``:
    DART's data (Laskey et al. 2017, ``mjx_irl.rl.dagger``), the states a noisy policy visits labelled with what
    the policy means to do there.

    Args:
      env: an env following ``mjx_irl.envs.types.Env``.
      policy_fn: (obs_dim,) -> (act_dim,) deterministic policy.
      keys: (B, 2) or (B,) typed PRNG keys, one per episode's reset.
      horizon: number of steps (static).
      action_noise_std: std of the executed actions' noise, normalised action units (static).
    """

    def episode(key):
        first = env.reset(key)

        def step(state, noise_key):
            # Full float32 matmuls (not TF32 on GPU), so actions match the float32 forward pass of
            # the released experts (../shared/reference/dapg_policies/README.md).
            with jax.default_matmul_precision("highest"):
                action = policy_fn(state.obs)
            executed = action
            if action_noise_std > 0.0:
                executed = action + action_noise_std * jax.random.normal(noise_key, action.shape, action.dtype)
            next_state = env.step(state, executed)
            return next_state, (state.obs, action, next_state.reward, next_state.metrics["goal_achieved"])

        noise_keys = jax.random.split(jax.random.fold_in(key, 1), horizon)
        _, (obs, actions, rewards, goals) = jax.lax.scan(step, first, noise_keys)
        reset_params = {name: value for name, value in first.info.items()
                        if jnp.issubdtype(jnp.asarray(value).dtype, jnp.floating)}
        return Rollout(obs, actions, rewards, goals.astype(jnp.bool_), reset_params)

    return jax.vmap(episode)(keys)


def generate_demos(env, policy_fn: Callable[[jax.Array], jax.Array], key: jax.Array, *, task: str,
                   num: int, max_episodes: int, batch_size: int, horizon: int | None = None,
                   min_goal_steps: int | None = None,
                   metadata: Mapping[str, Any] | None = None,
                   log: Callable[[str], None] | None = None, action_noise_std: float = 0.0) -> DemoSet:
    """Rolls out batches of episodes and keeps the first ``num`` successful ones (in rollout order).

    Batch ``c`` resets from ``jax.random.split(jax.random.fold_in(key, c), batch_size)``; at most
    ``max_episodes`` episodes are considered (the last batch is cut). Success is the mj_envs rule
    ``sum_t goal_achieved > min_goal_steps`` (default: the task's, see :func:`success_min_goal_steps`).
    Metadata gets ``success_rate`` (successes / episodes considered) and ``episodes_rolled_out``.
    ``log``, if given, gets one line per batch (progress: the first batch includes compilation).
    ``action_noise_std`` > 0: the episodes execute noisy actions and store the noise-free ones
    (:func:`rollout_episodes`); metadata ``execution_noise_std``.

    Raises:
      DemoError: fewer than ``num`` successes within ``max_episodes``.
    """
    _check_action_noise_std(action_noise_std, "action_noise_std")
    horizon = env.episode_length if horizon is None else horizon
    min_goal_steps = success_min_goal_steps(task) if min_goal_steps is None else min_goal_steps
    rollout = jax.jit(functools.partial(rollout_episodes, env, policy_fn, horizon=horizon,
                                        action_noise_std=action_noise_std))
    kept: list[tuple[np.ndarray, ...]] = []
    rolled = successes = batch_index = 0
    start = time.perf_counter()
    while len(kept) < num and rolled < max_episodes:
        batch = jax.device_get(rollout(jax.random.split(jax.random.fold_in(key, batch_index), batch_size)))
        batch_index += 1
        considered = min(batch_size, max_episodes - rolled)
        rolled += considered
        success = np.asarray(trajectory_success(batch.goal_achieved, min_goal_steps))[:considered]
        successes += int(success.sum())
        for b in np.flatnonzero(success)[: num - len(kept)]:
            params = {name: np.asarray(value[b]) for name, value in batch.reset_params.items()}
            kept.append((batch.observations[b], batch.actions[b], batch.rewards[b], batch.goal_achieved[b], params))
        if log is not None:
            log(f"batch {batch_index}: {rolled} of at most {max_episodes} episodes rolled out, {successes} "
                f"successful, {len(kept)} of {num} kept ({time.perf_counter() - start:.0f} s)")
    if len(kept) < num:
        raise DemoError(f"only {successes} of {rolled} episodes succeeded (needed {num}); "
                        "raise --max-episodes or check the policy")
    observations, actions, rewards, goals, reset_params = zip(*kept)
    return DemoSet(
        observations=[np.asarray(o, np.float32) for o in observations],
        actions=[np.asarray(a, np.float32) for a in actions],
        rewards=[np.asarray(r, np.float32) for r in rewards],
        goal_achieved=[np.asarray(g, np.bool_) for g in goals],
        reset_params=list(reset_params),
        metadata={**(metadata or {}), "task": task, "success_rate": successes / rolled,
                  "episodes_rolled_out": rolled, "horizon": horizon, "min_goal_steps": min_goal_steps,
                  "execution_noise_std": float(action_noise_std)},
    )


# --------------------------------------------------------------------------------------------------
# CLI


def summarize(demos: DemoSet) -> str:
    """A human-readable multi-line summary (what ``info`` prints)."""
    lengths = demos.lengths
    task = demos.task
    guessed = task_from_sizes(demos.obs_dim, demos.act_dim)
    lines = [
        f"task: {task if task else f'(not recorded; sizes match {guessed})' if guessed else '(not recorded)'}",
        f"source: {demos.metadata.get('source', '(not recorded)')}",
        f"trajectories: {demos.num_trajectories}",
        f"length min/mean/max: {lengths.min()} / {lengths.mean():.2f} / {lengths.max()} (total {lengths.sum()} steps)",
        f"obs dim: {demos.obs_dim}  action dim: {demos.act_dim}",
    ]
    returns = demos.returns()
    lines.append("return: unknown (no rewards)" if returns is None else
                 f"return min/mean/max: {returns.min():.1f} / {returns.mean():.1f} / {returns.max():.1f}"
                 f" (std {returns.std():.1f})")
    success_task = task or guessed
    if demos.goal_achieved is None or success_task is None:
        lines.append("success fraction: unknown" + (" (no goal flags)" if demos.goal_achieved is None else " (no task)"))
    else:
        lines.append(f"success fraction: {demos.success(success_task).mean():.3f} "
                     f"(goal on more than {success_min_goal_steps(success_task)} steps)")
    params = demos.reset_params[0]
    lines.append("reset params: " + (", ".join(f"{k} {v.shape}" for k, v in params.items()) or "(none)"))
    lines.append("metadata: " + json.dumps(demos.metadata, sort_keys=True))
    return "\n".join(lines)


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see --help)\n")


def _build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(prog="python -m mjx_irl.demos", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)
    info = commands.add_parser("info", help="summarise a demonstration file",
                               description="Validate a demonstration file (npz, or a DAPG .pickle) and print a summary.")
    info.add_argument("file", type=Path, help="demonstration npz (format_version 1 or DAPG export) or DAPG .pickle")
    info.add_argument("--task", choices=sorted(TASK_SIZES), help="check obs/action sizes against this task")
    generate = commands.add_parser(
        "generate", help="roll out a policy and save its successful episodes",
        description="Roll out a DAPG-layout policy (mean actions) in the MJX env and save the first NUM "
                    "successful episodes (mj_envs success: goal on more than 25 steps, pen 20).")
    generate.add_argument("--task", required=True, choices=sorted(TASK_SIZES), help="Adroit task")
    generate.add_argument("--num", required=True, type=int, help="number of successful trajectories to keep")
    generate.add_argument("--out", required=True, type=Path, help="output npz path")
    generate.add_argument("--policy", required=True, type=Path,
                          help="policy npz in the DAPG layout (../shared/reference/dapg_policies/README.md)")
    generate.add_argument("--seed", type=int, default=0, help="PRNG seed of the resets (default 0)")
    generate.add_argument("--max-episodes", type=int, default=None,
                          help="give up after this many episodes (default 4 * NUM)")
    generate.add_argument("--batch-size", type=int, default=None,
                          help="episodes rolled out in parallel (default min(NUM, 64))")
    generate.add_argument("--action-noise-std", type=float, default=0.0, metavar="STD",
                          help="execute the mean action plus N(0, STD^2) noise per dim and store the mean action "
                               "(DART's data, Laskey et al. 2017): a behaviour-cloning warm start from such "
                               "demonstrations tolerates exploration noise (RESULTS.md, relocate). The stored "
                               "action is then not the one that led to the next state. Default 0")
    generate.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    plan = commands.add_parser(
        "plan", help="plan episodes with MPPI or a scripted controller in the reference env and save the "
                     "successful ones",
        description="For tasks without an expert policy: run MPPI (mjx_irl/mppi.py) or the scripted controller "
                    "(mjx_irl/scripted.py, relocate) in the Gymnasium-Robotics reference env from "
                    "reset(seed=SEED), reset(seed=SEED+1), ... and save the first NUM successful episodes (per "
                    "episode and worker: MPPI about a minute for relocate, 20 s for pen; scripted about a second).")
    plan.add_argument("--task", required=True, choices=("pen", "relocate"),
                      help="Adroit task with a planner (mjx_irl/mppi.py; --planner scripted: mjx_irl/scripted.py)")
    plan.add_argument("--planner", choices=("mppi", "scripted"), default="mppi",
                      help="mppi (default; pen and relocate) or scripted (relocate's reach-grasp-carry controller)")
    plan.add_argument("--num", required=True, type=int, help="number of successful trajectories to keep")
    plan.add_argument("--out", required=True, type=Path, help="output npz path")
    plan.add_argument("--seed", type=int, default=0, help="reset seed of the first episode (default 0)")
    plan.add_argument("--max-episodes", type=int, default=None, help="give up after this many (default 2 * NUM)")
    plan.add_argument("--workers", type=int, default=1, help="episodes planned in parallel processes (default 1)")
    plan.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    from mjx_irl import scripted
    from mjx_irl.rl.dagger import DAggerConfig

    defaults = DAggerConfig()
    distill = commands.add_parser(
        "distill", help="distil the scripted controller into a 2x32 DAPG-layout policy with DAgger",
        description="DAgger (mjx_irl/rl/dagger.py) in the reference env: behaviour cloning on the scripted "
                    "controller's episodes, then rounds of learner episodes labelled with the controller's "
                    "actions. Writes the policy (DAPG-layout npz, for `generate --policy`) and OUT with suffix "
                    ".json, the per-round history. Relocate: about 40 s per round on 2 cores.")
    distill.add_argument("--task", required=True, choices=sorted(scripted.CONTROLLERS),
                         help="a task with a scripted controller (mjx_irl/scripted.py)")
    distill.add_argument("--out", required=True, type=Path, help="output policy path, ending in .npz")
    distill.add_argument("--rounds", type=int, default=defaults.rounds,
                         help=f"aggregation rounds (default {defaults.rounds}, RESULTS.md)")
    distill.add_argument("--episodes-per-round", type=int, default=defaults.episodes_per_round,
                         help=f"learner episodes labelled per round (default {defaults.episodes_per_round})")
    distill.add_argument("--epochs", type=int, default=defaults.bc_epochs,
                         help=f"behaviour cloning epochs per round (default {defaults.bc_epochs})")
    distill.add_argument("--seed", type=int, default=defaults.seed, help=f"seed (default {defaults.seed})")
    distill.add_argument("--action-noise-std", type=float, default=defaults.action_noise_std, metavar="STD",
                         help="Gaussian noise added to every executed action, labels noise-free (DART, Laskey et "
                              "al. 2017), so the policy learns to recover from exploration noise. Default "
                              f"{defaults.action_noise_std} (DAgger as Ross et al. 2011)")
    distill.add_argument("--overwrite", action="store_true", help="replace OUT (and its .json) if they exist")
    return parser


def _make_env(task: str):
    try:
        envs = importlib.import_module("mjx_irl.envs")
    except ImportError as error:
        raise DemoError(f"cannot import mjx_irl.envs ({_one_line(error)})") from None
    make = getattr(envs, "make", None)
    if make is None:
        raise DemoError("mjx_irl.envs.make is not available yet")
    return make(task)


def _check_action_noise_std(std: float, name: str, error: type[Exception] = ValueError) -> None:
    """Raises ``error`` unless ``std`` is a finite number >= 0 (generate's and distill's execution noise)."""
    if not (math.isfinite(std) and std >= 0.0):
        raise error(f"{name} must be a finite number >= 0, got {std}")


def _generate_command(args: argparse.Namespace) -> DemoSet:
    if args.num < 1:
        raise DemoError(f"--num must be >= 1, got {args.num}")
    max_episodes = 4 * args.num if args.max_episodes is None else args.max_episodes
    batch_size = min(args.num, 64) if args.batch_size is None else args.batch_size
    if max_episodes < args.num or batch_size < 1:
        raise DemoError("--max-episodes must be >= --num and --batch-size >= 1")
    _check_action_noise_std(args.action_noise_std, "--action-noise-std", DemoError)
    _check_new_file(args.out, args.overwrite)
    from mjx_irl.cli import avoid_cpu_cholesky_deadlock  # before anything starts JAX's backend

    avoid_cpu_cholesky_deadlock()
    _check_file(args.policy)
    try:
        params = policy.load_policy_npz(args.policy)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise DemoError(f"{args.policy}: not a DAPG-layout policy npz ({type(error).__name__}: "
                        f"{_one_line(error)})") from None
    obs_dim, act_dim = TASK_SIZES[args.task]
    policy_sizes = policy.policy_sizes(params)
    if policy_sizes != (obs_dim, act_dim):
        raise DemoError(f"{args.policy}: policy sizes {policy_sizes} do not match task {args.task!r} {(obs_dim, act_dim)}")
    env = _make_env(args.task)
    if (env.observation_size, env.action_size) != (obs_dim, act_dim):
        raise DemoError(f"env sizes {(env.observation_size, env.action_size)} differ from TASK_SIZES[{args.task!r}]")
    demos = generate_demos(
        env, functools.partial(policy.mean_action, params), jax.random.key(args.seed), task=args.task,
        num=args.num, max_episodes=max_episodes, batch_size=batch_size,
        metadata={"source": "policy_rollout", "policy_checkpoint": str(args.policy),
                  "policy_sha256": _sha256(args.policy), "seed": args.seed, "action": "mean"},
        log=lambda line: print(line, flush=True), action_noise_std=args.action_noise_std)
    save_demos(args.out, demos, overwrite=args.overwrite)
    return demos


def _plan_command(args: argparse.Namespace) -> DemoSet:
    import multiprocessing

    from mjx_irl import mppi

    max_episodes = 2 * args.num if args.max_episodes is None else args.max_episodes
    if args.num < 1 or max_episodes < args.num or args.workers < 1:
        raise DemoError("need --num >= 1, --max-episodes >= --num and --workers >= 1")
    _check_new_file(args.out, args.overwrite)
    if args.planner == "scripted":
        from mjx_irl import scripted

        if args.task not in scripted.CONTROLLERS:
            raise DemoError(f"no scripted controller for task {args.task!r}; scripted tasks: "
                            f"{', '.join(scripted.CONTROLLERS)}")
        controller = scripted.CONTROLLERS[args.task]
        planner_metadata = {"config": dataclasses.asdict(controller.default_config)}
        source, action = "scripted_controller_reference_env", "scripted controller (mjx_irl/scripted.py), in [-1, 1]"
    else:
        controller = mppi.PLANNERS[args.task]
        planner_metadata = {"config": dataclasses.asdict(controller.default_config),
                            "cost": dataclasses.asdict(controller.default_cost), "noise_seed": "1000 + reset seed"}
        source, action = "mppi_planner_reference_env", "mppi plan[0], clipped to [-1, 1]"
    env = _make_env(args.task)
    horizon = env.episode_length
    min_goal_steps = success_min_goal_steps(args.task)
    seeds = range(args.seed, args.seed + max_episodes)
    plan = functools.partial(mppi.plan_episode, args.task, horizon=horizon, config=controller.default_config,
                             controller=controller)
    kept, rolled = [], 0
    # spawn: the parent has JAX's threads running, which a forked child must not inherit.
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for seed, episode in zip(seeds, pool.imap(plan, seeds)):
            rolled += 1
            goal_steps = int(episode["goal_achieved"].sum())
            success = goal_steps > min_goal_steps
            print(f"episode {rolled} (reset seed {seed}): {'success' if success else 'failure'}, goal on "
                  f"{goal_steps} steps, v0 return {episode['rewards'].sum():.1f}, {episode['seconds']:.0f} s",
                  flush=True)
            if success:
                kept.append((seed, episode))
            if len(kept) == args.num:
                pool.terminate()
                break
    if len(kept) < args.num:
        raise DemoError(f"only {len(kept)} of {rolled} planned episodes succeeded (needed {args.num}); "
                        "raise --max-episodes")
    import gymnasium_robotics
    import mujoco

    demos = DemoSet(
        observations=[e["observations"] for _, e in kept], actions=[e["actions"] for _, e in kept],
        rewards=[e["rewards"] for _, e in kept], goal_achieved=[e["goal_achieved"] for _, e in kept],
        reset_params=[env.from_reference_state(e["reset_state"])[2] for _, e in kept],
        metadata={"task": args.task, "source": source,
                  "simulator": f"Gymnasium-Robotics {gymnasium_robotics.__version__} reference env, "
                               f"MuJoCo {mujoco.__version__}",
                  "planner": {"name": args.planner, **planner_metadata},
                  "episode_reset_seeds": [seed for seed, _ in kept],
                  "success_rate": len(kept) / rolled, "episodes_rolled_out": rolled, "horizon": horizon,
                  "min_goal_steps": min_goal_steps, "action": action})
    save_demos(args.out, demos, overwrite=args.overwrite)
    return demos


def _distill_command(args: argparse.Namespace) -> tuple[Path, dict]:
    from mjx_irl import scripted
    from mjx_irl.rl.dagger import DAggerConfig, dagger

    if min(args.rounds, args.episodes_per_round, args.seed) < 0 or args.epochs < 1:
        raise DemoError("need --rounds, --episodes-per-round and --seed >= 0 and --epochs >= 1")
    _check_action_noise_std(args.action_noise_std, "--action-noise-std", DemoError)
    if args.out.suffix != ".npz":
        raise DemoError(f"{args.out}: the policy path must end in .npz (the history goes beside it as .json)")
    history_path = args.out.with_suffix(".json")
    for path in (args.out, history_path):
        _check_new_file(path, args.overwrite)
    config = DAggerConfig(rounds=args.rounds, episodes_per_round=args.episodes_per_round, bc_epochs=args.epochs,
                          seed=args.seed, action_noise_std=args.action_noise_std)
    controller = scripted.CONTROLLERS[args.task]
    params, history = dagger(args.task, controller, config=config, log=lambda line: print(line, flush=True))
    policy.save_policy_npz(params, args.out)
    record = {"task": args.task, "expert": "scripted controller (mjx_irl/scripted.py)",
              "expert_config": dataclasses.asdict(controller.default_config), "dagger": dataclasses.asdict(config),
              "policy": dataclasses.asdict(policy.PolicyConfig()), "package_version": mjx_irl.__version__,
              "rounds": history}
    history_path.write_text(json.dumps(record, indent=1) + "\n")
    return history_path, history[-1]


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (2 with a one-line message on bad input)."""
    args = _build_parser().parse_args(argv)
    try:
        if args.command == "info":
            if args.file.suffix in (".pickle", ".pkl"):
                demos = load_dapg_pickle(args.file, task=args.task)
            else:
                demos = load_demos(args.file, task=args.task)
            print(f"file: {args.file}")
            print(summarize(demos))
        elif args.command == "distill":
            history_path, last = _distill_command(args)
            print(f"wrote {args.out} and {history_path}: after {last['round']} rounds, success rate "
                  f"{last['success_rate']:.3f} in the reference env")
        else:
            demos = _generate_command(args) if args.command == "generate" else _plan_command(args)
            print(f"wrote {args.out}: {demos.num_trajectories} trajectories, "
                  f"success rate {demos.metadata['success_rate']:.3f}")
    except DemoError as error:
        print(f"error: {_one_line(error)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
