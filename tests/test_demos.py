"""Tests of mjx_irl.demos: the npz format, its validation, the DAPG importers, padding and the CLI."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_irl
from mjx_irl import demos
from mjx_irl.demos import DemoError, DemoSet
from mjx_irl.envs.types import State

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
DOOR_NPZ = SHARED / "demos" / "dapg_human" / "door.npz"
HAMMER_POLICY = SHARED / "reference" / "dapg_policies" / "hammer.npz"


# ------------------------------------------------------------------------------------------------
# Fixtures: a small demo set and a hand-written npz in the documented layout.


def small_demoset(lengths=(5, 2, 7), obs_dim=4, act_dim=3, seed=0, metadata=None) -> DemoSet:
    rng = np.random.default_rng(seed)
    return DemoSet(
        observations=[rng.normal(size=(t, obs_dim)).astype(np.float32) for t in lengths],
        actions=[rng.uniform(-1.5, 1.5, size=(t, act_dim)).astype(np.float32) for t in lengths],
        rewards=[rng.normal(size=t).astype(np.float32) for t in lengths],
        goal_achieved=[rng.uniform(size=t) < 0.5 for t in lengths],
        reset_params=[{"board_height": np.float32(rng.uniform()),
                       "obj_pos": rng.normal(size=3)} for _ in lengths],
        metadata={"source": "unit-test", "seed": seed} if metadata is None else metadata,
    )


def raw_arrays(num=2, length=3, obs_dim=39, act_dim=28, metadata=None) -> dict[str, np.ndarray]:
    """A valid format-1 file written key by key from the module docstring's table (not by save_demos)."""
    arrays = {
        "format_version": np.array(1, np.int64),
        "num_trajectories": np.array(num, np.int64),
        "metadata": np.array(json.dumps(metadata or {"source": "hand-written"})),
    }
    for i in range(num):
        arrays[f"traj{i}/observations"] = np.full((length, obs_dim), i, np.float32)
        arrays[f"traj{i}/actions"] = np.full((length, act_dim), -i, np.float32)
        arrays[f"traj{i}/rewards"] = np.arange(length, dtype=np.float32)
        arrays[f"traj{i}/init/door_body_pos"] = np.array([0.1, 0.2, 0.3 + i])
    return arrays


def write_raw(path: Path, arrays: dict) -> Path:
    with path.open("wb") as f:
        np.savez(f, **arrays)  # np.savez pickles object arrays: the loader must refuse them
    return path


def assert_demo_error(excinfo, path: Path, *words: str):
    message = str(excinfo.value)
    assert isinstance(excinfo.value, ValueError)
    assert "\n" not in message, message
    assert message.startswith(str(path)), message
    for word in words:
        assert word in message, message


# ------------------------------------------------------------------------------------------------
# Round trip, format and in-memory views.


def test_save_load_round_trip(tmp_path):
    original = small_demoset()
    path = demos.save_demos(tmp_path / "set.npz", original)
    loaded = demos.load_demos(path)
    assert loaded.num_trajectories == 3 and list(loaded.lengths) == [5, 2, 7]
    for field in ("observations", "actions", "rewards", "goal_achieved"):
        for want, got in zip(getattr(original, field), getattr(loaded, field)):
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    for want, got in zip(original.reset_params, loaded.reset_params):
        assert sorted(got) == ["board_height", "obj_pos"]
        for name in want:
            assert got[name].dtype == want[name].dtype and got[name].shape == want[name].shape
            np.testing.assert_array_equal(got[name], want[name])
    assert loaded.metadata == {"source": "unit-test", "seed": 0, "package_version": mjx_irl.__version__}
    with np.load(path, allow_pickle=False) as raw:
        assert int(raw["format_version"]) == 1 and int(raw["num_trajectories"]) == 3
        assert raw["metadata"].dtype.kind == "U" and raw["metadata"].shape == ()
    assert [p.name for p in tmp_path.iterdir()] == ["set.npz"]  # the temp file was renamed, not left
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # readable by others, like any new file


def test_save_refuses_overwrite_unless_asked(tmp_path):
    path = demos.save_demos(tmp_path / "set.npz", small_demoset(seed=0))
    with pytest.raises(DemoError) as excinfo:
        demos.save_demos(path, small_demoset(seed=1))
    assert_demo_error(excinfo, path, "exists")
    np.testing.assert_array_equal(demos.load_demos(path).observations[0], small_demoset(seed=0).observations[0])
    demos.save_demos(path, small_demoset(seed=1), overwrite=True)
    np.testing.assert_array_equal(demos.load_demos(path).observations[0], small_demoset(seed=1).observations[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set.npz"]


def test_hand_written_file_loads_and_task_is_checked(tmp_path):
    path = write_raw(tmp_path / "raw.npz", raw_arrays(num=2, length=3))
    loaded = demos.load_demos(path, task="door")
    assert loaded.task == "door" and loaded.goal_achieved is None
    np.testing.assert_array_equal(loaded.actions[1], -np.ones((3, 28), np.float32))
    np.testing.assert_array_equal(loaded.reset_params[1]["door_body_pos"], [0.1, 0.2, 1.3])
    np.testing.assert_array_equal(loaded.returns(), [3.0, 3.0])  # 0 + 1 + 2


def test_flat_and_padded_match_a_plain_loop():
    demo_set = small_demoset(lengths=(5, 2, 7))
    flat = demo_set.flat()
    assert flat["observations"].shape == (14, 4) and flat["actions"].shape == (14, 3)
    rows = [(o, a) for i in range(3) for o, a in zip(demo_set.observations[i], demo_set.actions[i])]
    np.testing.assert_array_equal(flat["observations"], np.stack([o for o, _ in rows]))
    np.testing.assert_array_equal(flat["actions"], np.stack([a for _, a in rows]))  # raw: |a| up to 1.5 kept
    assert np.abs(flat["actions"]).max() > 1.0

    horizon = 4
    padded = demo_set.padded(horizon)
    assert padded.observations.shape == (3, 4, 4) and padded.actions.shape == (3, 4, 3)
    for i in range(3):
        for t in range(horizon):
            real = t < len(demo_set.observations[i])
            assert padded.mask[i, t] == real
            want_obs = demo_set.observations[i][t] if real else np.zeros(4, np.float32)
            np.testing.assert_array_equal(padded.observations[i, t], want_obs)
            want_reward = demo_set.rewards[i][t] if real else 0.0
            assert padded.rewards[i, t] == want_reward
            assert padded.goal_achieved[i, t] == (demo_set.goal_achieved[i][t] if real else False)

    # The padded pytree (with a None field) goes through jit: masked mean of the first obs entry.
    no_goals = dataclasses.replace(demo_set, goal_achieved=None).padded(horizon)
    masked_mean = jax.jit(lambda p: jnp.sum(p.observations[..., 0] * p.mask) / jnp.sum(p.mask))(no_goals)
    want = np.mean([o[0] for i in range(3) for o in demo_set.observations[i][:horizon]])
    np.testing.assert_allclose(masked_mean, want, rtol=1e-6)


def test_success_uses_the_mj_envs_threshold():
    def with_goal_steps(counts, task):
        goals = [np.arange(40) < c for c in counts]
        return DemoSet(observations=[np.zeros((40, 1), np.float32)] * len(counts),
                       actions=[np.zeros((40, 1), np.float32)] * len(counts),
                       goal_achieved=goals, metadata={"task": task})

    # mj_envs evaluate_success: more than 25 goal steps (pen: more than 20).
    np.testing.assert_array_equal(with_goal_steps([25, 26, 0], "hammer").success(), [False, True, False])
    np.testing.assert_array_equal(with_goal_steps([20, 21], "pen").success(), [False, True])
    goals = jnp.array([[True] * 21 + [False] * 4, [True] * 20 + [False] * 5])
    thresholds = jnp.array([20, 20])
    np.testing.assert_array_equal(jax.jit(jax.vmap(demos.trajectory_success))(goals, thresholds), [True, False])


# ------------------------------------------------------------------------------------------------
# Validation failures: each is a one-line DemoError naming the file.


def test_missing_file(tmp_path):
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(tmp_path / "nope.npz")
    assert_demo_error(excinfo, tmp_path / "nope.npz", "does not exist")


def test_not_a_zip(tmp_path):
    path = tmp_path / "text.npz"
    path.write_text("observations, actions\n1, 2\n")
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path)
    assert_demo_error(excinfo, path, "not an npz")


@pytest.mark.parametrize("arrays, words", [
    ({}, ("empty",)),
    ({**raw_arrays(num=1), "num_trajectories": np.array(0, np.int64)}, ("empty", "0")),
])
def test_empty(tmp_path, arrays, words):
    path = write_raw(tmp_path / "empty.npz", arrays)
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path)
    assert_demo_error(excinfo, path, *words)


class _TouchOnUnpickle:
    """Unpickling this object would create ``marker`` (through os.system); pickling runs nothing."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_object_array_is_refused_without_unpickling(tmp_path):
    marker = tmp_path / "unpickled"
    arrays = raw_arrays(num=1)
    arrays["traj0/observations"] = np.array([_TouchOnUnpickle(marker)], dtype=object)
    path = write_raw(tmp_path / "object.npz", arrays)
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path)
    assert_demo_error(excinfo, path, "traj0/observations", "object array")
    assert not marker.exists()


@pytest.mark.parametrize("mutate, words", [
    (lambda a: a["traj1/observations"].__setitem__((1, 2), np.nan), ("traj1/observations", "non-finite")),
    (lambda a: a["traj0/rewards"].__setitem__(0, np.inf), ("traj0/rewards", "non-finite")),
    (lambda a: a.update({"traj0/observations": a["traj0/observations"].astype(np.float64)}),
     ("traj0/observations", "float64", "float32")),
    (lambda a: a.update({"traj1/actions": a["traj1/actions"][:2]}), ("traj1/actions", "2 steps")),
    (lambda a: a.update({"traj1/observations": a["traj1/observations"][:, :5]}), ("traj1/observations", "width")),
    (lambda a: a.pop("traj1/actions"), ("missing", "traj1/actions")),
    (lambda a: a.update({"traj7/actions": a["traj1/actions"]}), ("unexpected", "traj7/actions")),
    (lambda a: a.update({"format_version": np.array(2, np.int64)}), ("format_version 2",)),
    (lambda a: a.update({"metadata": np.array("{not json")}), ("metadata", "JSON")),
])
def test_inconsistent_contents(tmp_path, mutate, words):
    arrays = raw_arrays(num=2)
    mutate(arrays)
    path = write_raw(tmp_path / "bad.npz", arrays)
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path)
    assert_demo_error(excinfo, path, *words)


def test_sizes_must_match_the_task(tmp_path):
    path = write_raw(tmp_path / "door_sized.npz", raw_arrays(obs_dim=39, act_dim=28))
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path, task="hammer")
    assert_demo_error(excinfo, path, "observation dim 39", "46", "hammer")
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path, task="relocate")  # same obs dim 39 as door, 30 actions
    assert_demo_error(excinfo, path, "action dim 28", "30", "relocate")
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path, expected_act_dim=27)
    assert_demo_error(excinfo, path, "action dim 28", "27")
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(path, task="cartpole")
    assert_demo_error(excinfo, path, "unknown task")

    recorded = write_raw(tmp_path / "recorded.npz", raw_arrays(metadata={"task": "door"}))
    with pytest.raises(DemoError) as excinfo:
        demos.load_demos(recorded, task="pen")
    assert_demo_error(excinfo, recorded, "'door'", "'pen'")


# ------------------------------------------------------------------------------------------------
# DAPG pickles through the restricted unpickler.


def dapg_paths(seed=0):
    rng = np.random.default_rng(seed)
    return [
        {"observations": rng.normal(size=(t, 39)), "actions": rng.normal(size=(t, 28)),
         "rewards": rng.normal(size=t),
         "init_state_dict": {"qpos": np.zeros(30), "qvel": np.zeros(30), "door_body_pos": rng.normal(size=3),
                             "scale": np.float64(2.5)}}
        for t in (4, 6)
    ]


@pytest.mark.parametrize("protocol", [3, 4, 5])
def test_dapg_pickle_of_numpy_arrays_loads(tmp_path, protocol):
    paths = dapg_paths()
    path = tmp_path / "door-v0_demos.pickle"
    path.write_bytes(pickle.dumps(paths, protocol=protocol))
    loaded = demos.load_dapg_pickle(path, task="door")
    assert loaded.task == "door" and loaded.metadata["source"] == "dapg_pickle"
    assert loaded.goal_achieved is None  # DAPG demos carry no goal flags: not invented
    for i, entry in enumerate(paths):
        for field in ("observations", "actions", "rewards"):
            got = getattr(loaded, field)[i]
            assert got.dtype == np.float32
            np.testing.assert_array_equal(got, entry[field].astype(np.float32))
        for name, value in entry["init_state_dict"].items():
            np.testing.assert_array_equal(loaded.reset_params[i][name], value)


def test_dapg_pickle_with_numpy1_module_names_loads(tmp_path):
    # Protocol 3 names globals as "module\nname\n" text; numpy 1 wrote numpy.core.* where numpy 2 writes numpy._core.*.
    data = pickle.dumps(dapg_paths(), protocol=3)
    assert b"numpy._core.multiarray\n" in data
    path = tmp_path / "old.pickle"
    path.write_bytes(data.replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n"))
    np.testing.assert_array_equal(demos.load_dapg_pickle(path).observations[1],
                                  dapg_paths()[1]["observations"].astype(np.float32))


def test_restricted_unpickler_refuses_other_globals(tmp_path):
    marker = tmp_path / "unpickled"
    paths = dapg_paths()
    paths[1]["observations"] = _TouchOnUnpickle(marker)
    path = tmp_path / "evil.pickle"
    path.write_bytes(pickle.dumps(paths))
    with pytest.raises(DemoError) as excinfo:
        demos.load_dapg_pickle(path)
    assert_demo_error(excinfo, path, f"{os.system.__module__}.system", "refusing")
    assert not marker.exists()

    builtins_eval = tmp_path / "eval.pickle"
    builtins_eval.write_bytes(pickle.dumps([{"observations": eval, "actions": eval}]))
    with pytest.raises(DemoError) as excinfo:
        demos.load_dapg_pickle(builtins_eval)
    assert_demo_error(excinfo, builtins_eval, "builtins.eval")


@pytest.mark.parametrize("content, words", [
    (pickle.dumps({"observations": np.zeros((2, 3))}), ("dict", "list")),
    (pickle.dumps([{"observations": np.zeros((2, 3))}]), ("'actions'",)),
    (pickle.dumps([]), ("no trajectories",)),
    (b"\x80\x04garbage", ("not a readable pickle",)),
])
def test_malformed_dapg_pickles(tmp_path, content, words):
    path = tmp_path / "bad.pickle"
    path.write_bytes(content)
    with pytest.raises(DemoError) as excinfo:
        demos.load_dapg_pickle(path)
    assert_demo_error(excinfo, path, *words)


# ------------------------------------------------------------------------------------------------
# The shared DAPG human door demos (facts from ../shared/demos/dapg_human/README.md).


def test_dapg_human_door_npz():
    door = demos.load_demos(DOOR_NPZ, task="door")
    assert door.num_trajectories == 25
    assert door.lengths.min() == 223 and door.lengths.max() == 300 and door.lengths.sum() == 6729
    assert (door.obs_dim, door.act_dim) == (39, 28)
    assert door.goal_achieved is None and door.metadata["source"] == "dapg_npz"
    flat = door.flat()
    assert flat["observations"].shape == (6729, 39) and flat["actions"].shape == (6729, 28)
    # Raw actions are kept (README: min -1.2788, max 1.3662; 5.6 % outside [-1, 1]).
    np.testing.assert_allclose([flat["actions"].min(), flat["actions"].max()], [-1.2788, 1.3662], atol=1e-4)
    np.testing.assert_allclose(np.mean(np.abs(flat["actions"]) > 1), 0.056, atol=0.0005)
    returns = door.returns()
    np.testing.assert_allclose([returns.min(), returns.mean(), returns.max()], [230.1, 794.1, 1496.2], atol=0.05)
    assert sorted(door.reset_params[0]) == ["door_body_pos", "qpos", "qvel"]
    assert all(np.all(p["qpos"] == 0) for p in door.reset_params)
    door_x = [p["door_body_pos"][0] for p in door.reset_params]
    np.testing.assert_allclose([min(door_x), max(door_x)], [-0.293, -0.105], atol=5e-4)


def test_dapg_pickle_and_npz_import_to_the_same_demoset(tmp_path):
    door = demos.load_demos(DOOR_NPZ)
    # The original pickle's layout: float64 arrays in a list of dicts.
    paths = [{"observations": o.astype(np.float64), "actions": a.astype(np.float64), "rewards": r.astype(np.float64),
              "init_state_dict": dict(p)} for o, a, r, p in
             zip(door.observations[:3], door.actions[:3], door.rewards[:3], door.reset_params[:3])]
    path = tmp_path / "door-v0_demos.pickle"
    path.write_bytes(pickle.dumps(paths))
    from_pickle = demos.load_dapg_pickle(path)
    for i in range(3):
        np.testing.assert_array_equal(from_pickle.observations[i], door.observations[i])
        np.testing.assert_array_equal(from_pickle.actions[i], door.actions[i])
        np.testing.assert_array_equal(from_pickle.rewards[i], door.rewards[i])
        np.testing.assert_array_equal(from_pickle.reset_params[i]["door_body_pos"], door.reset_params[i]["door_body_pos"])


# ------------------------------------------------------------------------------------------------
# CLI


def test_info_cli_on_the_human_door_demos(capsys):
    assert demos.main(["info", str(DOOR_NPZ), "--task", "door"]) == 0
    out = capsys.readouterr().out
    assert "trajectories: 25" in out
    assert "223 / 269.16 / 300" in out and "obs dim: 39  action dim: 28" in out
    assert "success fraction: unknown" in out


def test_info_cli_reads_a_dapg_pickle(tmp_path, capsys):
    path = tmp_path / "door-v0_demos.pickle"
    path.write_bytes(pickle.dumps(dapg_paths()))
    assert demos.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "trajectories: 2" in out and "source: dapg_pickle" in out and "4 / 5.00 / 6" in out


def test_info_cli_bad_input_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    result = subprocess.run([sys.executable, "-m", "mjx_irl.demos", "info", str(bad)], capture_output=True,
                            text=True, cwd=REPO, env=env, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"error: {bad}: not an npz (zip) archive"]
    assert "Traceback" not in result.stderr


# ------------------------------------------------------------------------------------------------
# Generating demonstrations: a toy env following the env protocol, with exact (dyadic) arithmetic.


@dataclasses.dataclass(frozen=True)
class ToyEnv:
    """A point at ``position`` moves by 0.25 * clip(action[0]); the goal holds once position >= target - slack.

    reset draws target = 0.25 * randint(0, 8) and a (2,) ``offset`` (a reset parameter that the dynamics ignore).
    obs = [position, target, step, 0, ...]; reward = position - target.
    """

    observation_size: int = 3
    action_size: int = 2
    episode_length: int = 6
    goal_slack: float = 0.0
    task_feature_indices: tuple[int, ...] = (0,)

    def _obs(self, position, target, step):
        head = jnp.stack([position, target, step.astype(jnp.float32)])
        return jnp.zeros(self.observation_size, jnp.float32).at[:3].set(head)

    def reset(self, key):
        target_key, offset_key = jax.random.split(key)
        target = 0.25 * jax.random.randint(target_key, (), 0, 8).astype(jnp.float32)
        info = {"target": target, "offset": jax.random.normal(offset_key, (2,)), "tries": jnp.int32(0),
                "truncation": jnp.bool_(False), "nan_action": jnp.bool_(False)}
        metrics = {"goal_achieved": jnp.bool_(False), "step": jnp.int32(0)}
        return State(jnp.float32(0.0), self._obs(jnp.float32(0.0), target, jnp.int32(0)), jnp.float32(0.0),
                     jnp.bool_(False), metrics, info)

    def step(self, state, action):
        position = state.data + 0.25 * jnp.clip(action[0], -1.0, 1.0)
        target = state.info["target"]
        step = state.metrics["step"] + 1
        goal = position >= target - self.goal_slack
        done = step >= self.episode_length
        return State(position, self._obs(position, target, step), position - target, done,
                     {"goal_achieved": goal, "step": step}, dict(state.info, truncation=done))


def toy_policy(obs):
    """Raw (unclipped) action: 2 * (target - position) + 0.5, then zeros."""
    return jnp.zeros(2, jnp.float32).at[0].set(2.0 * (obs[1] - obs[0]) + 0.5)


def toy_reference_episode(target: float, horizon: int, noise: np.ndarray | None = None):
    """Plain-numpy rollout of ToyEnv + toy_policy; ``noise`` (horizon, 2) is added to the executed actions only."""
    position, rows = np.float32(0.0), []
    for t in range(horizon):
        obs = np.array([position, target, t], np.float32)
        action = np.array([2.0 * (target - position) + 0.5, 0.0], np.float32)
        executed = action if noise is None else action + noise[t]
        position = np.float32(position + 0.25 * np.clip(executed[0], -1.0, 1.0))
        rows.append((obs, action, position - target, position >= target))
    obs, actions, rewards, goals = map(np.array, zip(*rows))
    return obs, actions, rewards.astype(np.float32), goals


def test_generate_keeps_the_first_successful_episodes():
    env, key, batch_size, min_goal_steps = ToyEnv(), jax.random.key(3), 4, 3
    generated = demos.generate_demos(env, toy_policy, key, task="toy", num=3, max_episodes=10,
                                     batch_size=batch_size, min_goal_steps=min_goal_steps,
                                     metadata={"source": "toy"})
    # Reference: the documented reset keys, simulated in numpy, first 3 with more than 3 goal steps.
    kept, rolled, successes = [], 0, 0
    for batch in itertools.count():
        if len(kept) == 3 or rolled == 10:
            break
        batch_keys = jax.random.split(jax.random.fold_in(key, batch), batch_size)
        for episode_key in batch_keys[: min(batch_size, 10 - rolled)]:
            reset = env.reset(episode_key)
            episode = toy_reference_episode(float(reset.info["target"]), env.episode_length)
            rolled += 1
            success = episode[3].sum() > min_goal_steps
            successes += success
            if success and len(kept) < 3:
                kept.append((episode, np.asarray(reset.info["offset"])))
    assert 0 < successes < rolled  # both outcomes occur, so the filter is exercised
    assert generated.num_trajectories == 3
    assert generated.metadata["success_rate"] == successes / rolled
    assert generated.metadata["episodes_rolled_out"] == rolled
    assert generated.metadata["task"] == "toy" and generated.metadata["source"] == "toy"
    for i, ((obs, actions, rewards, goals), offset) in enumerate(kept):
        np.testing.assert_array_equal(generated.observations[i], obs)
        np.testing.assert_array_equal(generated.actions[i], actions)
        np.testing.assert_array_equal(generated.rewards[i], rewards)
        np.testing.assert_array_equal(generated.goal_achieved[i], goals)
        assert sorted(generated.reset_params[i]) == ["offset", "target"]  # floating info entries only
        np.testing.assert_array_equal(generated.reset_params[i]["offset"], offset)

    with pytest.raises(DemoError, match="only .* of 8 episodes succeeded"):
        demos.generate_demos(env, toy_policy, key, task="toy", num=50, max_episodes=8, batch_size=batch_size,
                             min_goal_steps=min_goal_steps)


def test_generate_with_action_noise_executes_noisy_actions_and_stores_the_mean_ones():
    env, key, std = ToyEnv(), jax.random.key(4), 0.3
    generated = demos.generate_demos(env, toy_policy, key, task="toy", num=4, max_episodes=4, batch_size=4,
                                     min_goal_steps=-1, action_noise_std=std)
    assert generated.metadata["execution_noise_std"] == std
    moved_otherwise = 0
    for i, episode_key in enumerate(jax.random.split(jax.random.fold_in(key, 0), 4)):
        target = float(env.reset(episode_key).info["target"])
        # The documented noise: N(0, std^2) from split(fold_in(reset key, 1), horizon), one key per step.
        noise = std * np.stack([np.asarray(jax.random.normal(k, (2,))) for k in
                                jax.random.split(jax.random.fold_in(episode_key, 1), env.episode_length)])
        obs, labels, rewards, goals = toy_reference_episode(target, env.episode_length, noise)
        np.testing.assert_allclose(generated.observations[i], obs, atol=1e-6)  # states of the noisy actions
        np.testing.assert_allclose(generated.actions[i], labels, atol=1e-6)  # the policy's noise-free actions
        np.testing.assert_allclose(generated.rewards[i], rewards, atol=1e-6)
        moved_otherwise += not np.allclose(obs, toy_reference_episode(target, env.episode_length)[0])
    assert moved_otherwise > 0  # the noise changed the visited states (not only the clipped-away part)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="action_noise_std must be a finite number >= 0"):
            demos.generate_demos(env, toy_policy, key, task="toy", num=1, max_episodes=1, batch_size=1,
                                 action_noise_std=bad)


def numpy_dapg_mean_action(policy_npz: Path, obs: np.ndarray) -> np.ndarray:
    """The forward pass of ../shared/reference/dapg_policies/README.md, in numpy float32."""
    with np.load(policy_npz) as p:
        h = (obs.astype(np.float32) - p["in_shift"]) / (p["in_scale"] + np.float32(1e-8))
        h = np.tanh(h @ p["fc0/W"] + p["fc0/b"])
        h = np.tanh(h @ p["fc1/W"] + p["fc1/b"])
        return (h @ p["fc2/W"] + p["fc2/b"]) * p["out_scale"] + p["out_shift"]


def test_generate_cli_with_a_toy_env(tmp_path, monkeypatch, capsys):
    import mjx_irl.envs

    # Hammer-sized toy env whose goal always holds after the first step: every episode succeeds.
    monkeypatch.setattr(mjx_irl.envs, "make",
                        lambda task: ToyEnv(46, 26, episode_length=30, goal_slack=1e6))
    out = tmp_path / "hammer_demos.npz"
    argv = ["generate", "--task", "hammer", "--num", "3", "--out", str(out), "--policy", str(HAMMER_POLICY),
            "--seed", "5", "--batch-size", "2"]
    assert demos.main(argv) == 0
    out_text = capsys.readouterr().out
    assert "wrote" in out_text
    # Progress: one line per batch of 2 (3 kept of 3 needs two batches, the toy env always succeeding).
    assert "batch 1: 2 of at most 12 episodes rolled out, 2 successful, 2 of 3 kept" in out_text
    assert "batch 2: 4 of at most 12 episodes rolled out, 4 successful, 3 of 3 kept" in out_text
    generated = demos.load_demos(out, task="hammer")
    assert generated.num_trajectories == 3 and list(generated.lengths) == [30, 30, 30]
    meta = generated.metadata
    assert meta["policy_checkpoint"] == str(HAMMER_POLICY) and meta["seed"] == 5 and meta["success_rate"] == 1.0
    assert meta["policy_sha256"] == hashlib.sha256(HAMMER_POLICY.read_bytes()).hexdigest()
    assert meta["source"] == "policy_rollout" and meta["package_version"] == mjx_irl.__version__
    for obs, actions in zip(generated.observations, generated.actions):
        # 1e-5: float32 matmuls summed in a different order (XLA vs numpy), nothing more.
        np.testing.assert_allclose(actions, numpy_dapg_mean_action(HAMMER_POLICY, obs), rtol=1e-5, atol=1e-5)

    # Bad input: one line on stderr, exit status 2, nothing written or overwritten.
    door_policy = HAMMER_POLICY.with_name("door.npz")
    for bad_argv, words in [
        (argv, ("exists", "--overwrite")),
        (["generate", "--task", "hammer", "--num", "3", "--out", str(tmp_path / "b.npz"), "--policy",
          str(tmp_path / "none.npz")], ("does not exist",)),
        (["generate", "--task", "hammer", "--num", "3", "--out", str(tmp_path / "b.npz"), "--policy",
          str(door_policy)], ("(39, 28)", "hammer")),
        (["generate", "--task", "hammer", "--num", "3", "--out", str(tmp_path / "b.npz"), "--policy",
          str(HAMMER_POLICY), "--action-noise-std", "nan"], ("--action-noise-std", "finite number >= 0")),
        # A missing output folder is refused first (here before the missing policy), not after the rollouts.
        (["generate", "--task", "hammer", "--num", "3", "--out", str(tmp_path / "no" / "b.npz"), "--policy",
          str(tmp_path / "none.npz")], ("folder", "does not exist")),
    ]:
        assert demos.main(bad_argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and all(w in err for w in words), err
    assert not (tmp_path / "b.npz").exists()


def test_generate_with_the_mjx_hammer_env_on_a_tiny_horizon():
    """Compiles the MJX hammer env (1-3 min on 2 CPU cores): the one test of generate on a real task."""
    from mjx_irl.envs import make
    from mjx_irl.rl import policy

    env = make("hammer")
    params = policy.load_policy_npz(HAMMER_POLICY)
    # min_goal_steps=-1 keeps every episode: 3 steps cannot show the expert's success.
    generated = demos.generate_demos(env, functools.partial(policy.mean_action, params), jax.random.key(0),
                                     task="hammer", num=2, max_episodes=2, batch_size=2, horizon=3,
                                     min_goal_steps=-1)
    assert list(generated.lengths) == [3, 3] and (generated.obs_dim, generated.act_dim) == demos.TASK_SIZES["hammer"]
    assert "board_height" in generated.reset_params[0]
    for obs, actions in zip(generated.observations, generated.actions):
        np.testing.assert_allclose(actions, numpy_dapg_mean_action(HAMMER_POLICY, obs), rtol=1e-5, atol=1e-5)
        assert not np.array_equal(obs[0], obs[1])  # the simulation advanced


# ------------------------------------------------------------------------------------------------
# The shipped policy-rollout demonstrations (assets/demos/README.md)

SHIPPED_ROLLOUTS = [  # file, task, trajectories, horizon, reset seed of the generate run
    ("hammer.npz", "hammer", 25, 200, 0),
    ("door.npz", "door", 25, 200, 0),
    ("pen.npz", "pen", 25, 100, 0),
    ("pen_gpu_dapg.npz", "pen", 25, 100, 0),
    ("pen_100.npz", "pen", 100, 100, 1),
    ("relocate.npz", "relocate", 25, 200, 0),
    ("relocate_100.npz", "relocate", 100, 200, 1),
    ("relocate_dart_100.npz", "relocate", 100, 200, 1),
]


@pytest.mark.parametrize("name, task, count, horizon, seed", SHIPPED_ROLLOUTS, ids=[r[0] for r in SHIPPED_ROLLOUTS])
def test_shipped_rollout_demos_are_successful_full_length_episodes_of_their_task(name, task, count, horizon, seed):
    shipped = demos.load_demos(REPO / "assets" / "demos" / name, task=task)
    assert shipped.metadata["source"] == "policy_rollout" and shipped.metadata["seed"] == seed
    assert shipped.num_trajectories == count and set(shipped.lengths) == {horizon}
    assert shipped.success(task).all()  # recomputed from the goal flags, not read from the metadata
    assert all(np.isfinite(r).all() for r in shipped.rewards)


@pytest.mark.parametrize("name, task, policy, execution_noise_std", [
    ("relocate_dart_100.npz", "relocate", "relocate_dart.npz", 0.05),  # DART: the executed actions were noisy
    ("pen_100.npz", "pen", "pen_reference_dapg_bc.npz", 0.0),
])
def test_shipped_demos_store_their_named_policys_noise_free_actions(name, task, policy, execution_noise_std):
    shipped = demos.load_demos(REPO / "assets" / "demos" / name, task=task)
    policy_npz = REPO / "assets" / "policies" / policy
    meta = shipped.metadata
    assert meta["execution_noise_std"] == execution_noise_std
    assert meta["policy_checkpoint"] == f"assets/policies/{policy}"
    assert meta["policy_sha256"] == hashlib.sha256(policy_npz.read_bytes()).hexdigest()
    for obs, actions in list(zip(shipped.observations, shipped.actions))[:10]:
        # 1e-5: float32 matmuls summed in a different order (XLA vs numpy), as for generate's own test.
        np.testing.assert_allclose(actions, numpy_dapg_mean_action(policy_npz, obs), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("task, drawn", [("relocate", ("obj_pos", "target_pos")), ("pen", ("desired_orien",))])
def test_the_100_demos_come_from_other_resets_than_the_25(task, drawn):
    def starts(name):
        shipped = demos.load_demos(REPO / "assets" / "demos" / name, task=task)
        return {tuple(np.round(np.concatenate([p[k] for k in drawn]), 6)) for p in shipped.reset_params}

    first, more = starts(f"{task}.npz"), starts(f"{task}_100.npz")
    assert len(first) == 25 and len(more) == 100 and not first & more
