"""Exports: files and spec of an exported IRL run, the reward against a numpy forward pass of the saved
weights, refusal of malformed exports, training on a frozen exported reward, and evaluate's export checks,
action-noise flag and video pieces."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_irl import checkpoint, evaluate, export, run, runlog, train
from mjx_irl.envs import SimConfig
from mjx_irl.envs.point_mass import PointMass
from mjx_irl.rl.policy import PolicyConfig, init_policy, policy_to_numpy
from test_run_cli import TINY, assert_one_error_line, call, point_mass_demos

BETA = 0.5  # a non-trivial normaliser (mu != 0, sigma != 1) after the first fit


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """An "ours" run on the point mass (2 iterations) and its export (through the CLI)."""
    root = tmp_path_factory.mktemp("export")
    demos = point_mass_demos(root / "point_mass.npz")
    out = root / "run"
    assert run.main([str(a) for a in TINY + ["--demos", demos, "--iterations", 2, "--beta", BETA, "--out", out]]) == 0
    assert export.main([str(out)]) == 0
    return out, out / "export"


def restored_member(run_dir: Path):
    options, saved = run.load_run_config(run_dir)
    trainer = run.build_trainer(options, run.load_demo_set(options), run.load_fixed_reward(options),
                                saved["chunk_size"])
    restored = checkpoint.restore_latest(run_dir / "checkpoints", trainer.state_template())
    return trainer, restored.step, jax.tree.map(lambda x: x[0], restored.state[0])


def numpy_relu_mlp(arrays: dict, prefix: str, x: np.ndarray) -> np.ndarray:
    """h_{i+1} = relu(h_i W_i + b_i), the last layer linear, one output unit (float64)."""
    count = len({key.split("/")[2] for key in arrays if key.startswith(prefix)})
    h = x.astype(np.float64)
    for i in range(count):
        h = h @ arrays[f"{prefix}fc{i}/kernel"] + arrays[f"{prefix}fc{i}/bias"]
        h = np.maximum(h, 0.0) if i < count - 1 else h
    return h[..., 0]


def test_export_files_and_spec(trained):
    run_dir, out = trained
    assert sorted(p.name for p in out.iterdir()) == ["policy.npz", "reward.npz", "spec.json"]
    spec = json.loads((out / "spec.json").read_text())
    env = PointMass()
    assert (spec["task"], spec["observation_size"], spec["action_size"], spec["method"]) == ("point_mass", 6, 2, "ours")
    assert spec["episode_length"] == env.episode_length and spec["package_version"] == "0.1.0"
    assert spec["policy"]["layer_sizes"] == [6, 32, 32, 2] and spec["policy"]["activation"] == "tanh"
    reward = spec["reward"]
    assert reward["kind"] == "airl_state_only" and reward["feature_indices"] == list(env.task_feature_indices)
    assert reward["reward_hidden_sizes"] == [64, 64] and reward["shaping_hidden_sizes"] == [48, 48]
    assert reward["shaping_feature_indices"] == list(range(6))  # h sees the whole observation (authors' code)
    assert spec["sim"] is None  # the point mass has no MJX settings
    trainer, step, state = restored_member(run_dir)
    assert spec["source"] == {"run_dir": str(run_dir), "iteration": step, "member": 0, "configuration": "default",
                              "seed": 123}
    normalizer = state.irl.reward.reward_normalizer
    mean, second = float(normalizer.mean), float(normalizer.second_moment)
    assert mean != 0.0  # beta > 0 moved it
    assert reward["normalizer"]["mu"] == pytest.approx(mean, rel=1e-6)
    assert reward["normalizer"]["sigma"] == pytest.approx(np.sqrt(second - mean**2), rel=1e-5)
    # Both files load without pickle; the policy is the checkpoint's, bit for bit.
    with np.load(out / "policy.npz", allow_pickle=False) as policy_npz:
        saved = {key: policy_npz[key] for key in policy_npz.files}
    for key, value in policy_to_numpy(state.policy).items():
        np.testing.assert_array_equal(saved[key], value, err_msg=key)
    with np.load(out / "reward.npz", allow_pickle=False) as reward_npz:
        assert sorted(reward_npz.files) == sorted(
            ["normalizer/mean", "normalizer/second_moment"]
            + [f"{net}/params/fc{i}/{p}" for net in ("reward", "shaping") for i in range(3) for p in ("kernel", "bias")])


def test_exported_reward_equals_a_numpy_forward_pass_of_the_saved_weights(trained):
    run_dir, out = trained
    policy, fixed, spec = export.load_export(out)
    with np.load(out / "reward.npz", allow_pickle=False) as reward_npz:
        arrays = {key: reward_npz[key].astype(np.float64) for key in reward_npz.files}
    obs = np.random.default_rng(0).normal(size=(64, 6)).astype(np.float32)
    actions = np.random.default_rng(1).uniform(-1, 1, size=(64, 2)).astype(np.float32)
    mu, nu = arrays["normalizer/mean"], arrays["normalizer/second_moment"]
    expected = (numpy_relu_mlp(arrays, "reward/params/", obs[:, spec["reward"]["feature_indices"]]) - mu) / np.sqrt(
        nu - mu**2)
    np.testing.assert_allclose(np.asarray(train.fixed_reward_value(fixed, obs, actions)), expected, rtol=1e-4,
                               atol=1e-5)
    # ... and equals the live reward of the restored training state
    trainer, _, state = restored_member(run_dir)
    live = train.fixed_reward_from_irl_state(trainer.config.train, state)
    np.testing.assert_array_equal(np.asarray(train.fixed_reward_value(live, obs, actions)),
                                  np.asarray(train.fixed_reward_value(fixed, obs, actions)))
    assert spec["reward"]["normalizer"]["min_variance"] == fixed.reward_norm_min_variance


def test_an_export_from_before_the_shaping_entry_reads_with_a_masked_shaping_potential(trained, tmp_path):
    """Exports from before 2026-12-21 have no shaping_feature_indices: their h saw the reward's features, so
    their reward.npz holds a shaping kernel of that many inputs, which loads; today's full-width one does not."""
    _, out = trained
    old = tmp_path / "old"
    shutil.copytree(out, old)
    spec = json.loads((old / "spec.json").read_text())
    indices = spec["reward"].pop("shaping_feature_indices")
    (old / "spec.json").write_text(json.dumps(spec))
    with pytest.raises(export.ExportError, match="does not hold the weights the spec describes"):
        export.load_export(old)
    features = spec["reward"]["feature_indices"]
    assert len(features) < len(indices)
    with np.load(old / "reward.npz", allow_pickle=False) as reward_npz:
        kernel = reward_npz["shaping/params/fc0/kernel"]
    _rewrite_reward(old, **{"shaping/params/fc0/kernel": kernel[features]})
    _, fixed, _ = export.load_export(old)
    assert fixed.spec.shaping_feature_indices == tuple(features)


def _rewrite_reward(export_dir: Path, **changes) -> None:
    """Replaces arrays of reward.npz and fixes the checksum in spec.json (a consistent but bad export)."""
    with np.load(export_dir / "reward.npz", allow_pickle=False) as reward_npz:
        arrays = {key: reward_npz[key] for key in reward_npz.files}
    np.savez(export_dir / "reward.npz", **{**arrays, **changes})
    spec = json.loads((export_dir / "spec.json").read_text())
    spec["sha256"]["reward.npz"] = export._sha256(export_dir / "reward.npz")
    (export_dir / "spec.json").write_text(json.dumps(spec))


@pytest.mark.parametrize("damage, fragment", [
    ("no_spec", "is not an export (no spec.json)"),
    ("tampered", "does not match the checksum"),
    ("pickle", "is not a plain npz"),
    ("shapes", "does not hold the weights the spec describes"),
    ("version", "format_version 2"),
])
def test_load_export_refuses_malformed_exports(trained, tmp_path, damage, fragment):
    bad = shutil.copytree(trained[1], tmp_path / "bad")
    if damage == "no_spec":
        (bad / "spec.json").unlink()
    elif damage == "tampered":
        (bad / "reward.npz").write_bytes((bad / "reward.npz").read_bytes() + b"\0")
    elif damage == "pickle":
        _rewrite_reward(bad, **{"normalizer/mean": np.array([{"evil": 1}], object)})
    elif damage == "shapes":
        _rewrite_reward(bad, **{"reward/params/fc0/kernel": np.zeros((5, 64), np.float32)})
    else:
        spec = json.loads((bad / "spec.json").read_text())
        (bad / "spec.json").write_text(json.dumps({**spec, "format_version": 2}))
    with pytest.raises(export.ExportError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        export.load_export(bad)


def test_export_cli_refuses_with_one_line(trained, tmp_path, capsys):
    run_dir, out = trained
    status, _, err = call([run_dir], capsys, module=export)  # the default export directory exists already
    assert status == 2
    assert_one_error_line(err, "exists; pass --overwrite")
    status, _, err = call([tmp_path / "nothing"], capsys, module=export)
    assert status == 2
    assert_one_error_line(err, "no run in")
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    config = json.loads((run_dir / "config.json").read_text())
    (sweep / "config.json").write_text(json.dumps({**config, "members": config["members"] * 3}))
    status, _, err = call([sweep], capsys, module=export)
    assert status == 2
    assert_one_error_line(err, "the run has 3 members; pass --member I (0..2")


def test_npg_on_the_frozen_exported_reward(trained, tmp_path, capsys):
    _, source = trained
    frozen, env_reward = tmp_path / "frozen", tmp_path / "env"
    status, _, _ = call(TINY + ["--fixed-reward", source, "--iterations", 2, "--out", frozen], capsys)
    assert status == 0
    config = json.loads((frozen / "config.json").read_text())
    assert config["options"]["method"] == "npg" and config["options"]["demos"] is None  # from scratch
    status, _, _ = call(TINY + ["--method", "npg", "--iterations", 1, "--out", env_reward], capsys)
    assert status == 0
    rows = runlog.read_metrics(frozen / "metrics.jsonl")
    assert all(np.isfinite(row[key]) for row in rows for key in ("return_original", "return_learned", "policy_kl"))
    first = runlog.read_metrics(env_reward / "metrics.jsonl")[0]
    # Same seed, same initial policy: the same first rollout; only the reward it is scored with differs.
    assert rows[0]["return_original"] == first["return_original"]
    assert first["return_learned"] == first["return_original"] and rows[0]["return_learned"] != first["return_learned"]
    # The reward stayed frozen: exporting the new run gives back the same reward weights.
    assert export.main([str(frozen)]) == 0
    _, again, spec = export.load_export(frozen / "export")
    _, original, _ = export.load_export(source)
    assert spec["method"] == "npg"
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(original)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# --------------------------------------------------------------------------------------------------
# evaluate: export checks and the video pieces


@pytest.fixture(scope="module")
def door_policy_export(tmp_path_factory):
    """A policy-only export for door (untrained policy): enough for evaluate's checks."""
    policy = init_policy(PolicyConfig(), jax.random.PRNGKey(0), 39, 28)
    return export.write_export(tmp_path_factory.mktemp("door") / "export", policy, None, task="door", method="npg",
                               episode_length=200)


def test_evaluate_checks_the_export_spec_against_the_task(trained, door_policy_export, tmp_path, capsys):
    status, _, err = call([trained[1], "--task", "door"], capsys, module=evaluate)
    assert status == 2
    assert_one_error_line(err, "is for task point_mass (6 obs, 2 actions), not door (39 obs, 28 actions)")
    status, _, err = call([door_policy_export, "--task", "hammer"], capsys, module=evaluate)
    assert status == 2
    assert_one_error_line(err, "is for task door (39 obs, 28 actions), not hammer (46 obs, 26 actions)")
    broken = shutil.copytree(door_policy_export, tmp_path / "broken")
    (broken / "spec.json").write_text("{not json")
    status, _, err = call([broken, "--task", "door"], capsys, module=evaluate)
    assert status == 2
    assert_one_error_line(err, "spec.json is unreadable")


def test_an_export_carries_its_runs_mjx_settings_and_evaluate_simulates_with_them(trained, tmp_path, monkeypatch,
                                                                                    capsys):
    """The SimConfig a run trained under travels with its export; evaluate (and transfer.py) build the MJX env with
    it, --sim changes a field on top; a policy npz or an export from before 2026-12-24 gets the task's defaults
    (hammer's 3 Newton iterations, SimConfig's elsewhere)."""
    trained_under = SimConfig(ls_iterations=6, max_contact_points=24)
    monkeypatch.setattr(PointMass, "sim", trained_under, raising=False)  # as if the run's env were an Adroit one
    (out,) = export.export_members(trained[0], [0], [tmp_path / "export"])
    spec = export.read_spec(out)
    assert spec["sim"] == dataclasses.asdict(trained_under)
    assert export.recorded_sim(spec, SimConfig()) == trained_under
    for task in ("door", "hammer"):  # the recorded settings, whatever the task's defaults
        assert evaluate.mjx_sim_config(task, out) == trained_under
    assert evaluate.mjx_sim_config("door", out, ["solver_iterations=2"]) == dataclasses.replace(trained_under,
                                                                                                solver_iterations=2)
    assert evaluate.mjx_sim_config("door", out / "policy.npz") == SimConfig()
    assert evaluate.mjx_sim_config("hammer", out / "policy.npz") == SimConfig(solver_iterations=3)

    def edited(source: Path, name: str, **changes):
        copy = shutil.copytree(source, tmp_path / name)
        written = export.read_spec(source)
        entry = {key: value for key, value in written["sim"].items() if key not in changes}
        entry.update({key: value for key, value in changes.items() if value is not None})
        (copy / "spec.json").write_text(json.dumps({**written, "sim": entry}))
        return copy

    old = shutil.copytree(out, tmp_path / "old")
    (old / "spec.json").write_text(json.dumps({key: value for key, value in spec.items() if key != "sim"}))
    assert evaluate.mjx_sim_config("door", old) == SimConfig()
    assert evaluate.mjx_sim_config("hammer", old) == SimConfig(solver_iterations=3)
    # A field added to SimConfig after the export was written takes the task's default; one this version lacks is
    # refused.
    assert evaluate.mjx_sim_config("door", edited(out, "older", solver=None)) == trained_under
    assert evaluate.mjx_sim_config("hammer", edited(out, "older-hammer", solver_iterations=None)) == \
        dataclasses.replace(trained_under, solver_iterations=3)
    with pytest.raises(export.ExportError, match="not this version's SimConfig"):
        evaluate.mjx_sim_config("door", edited(out, "newer", warp_drive=1))

    # The CLI (evaluate's --task takes the Adroit tasks only: a door export written the same way).
    door = export.write_export(tmp_path / "door", init_policy(PolicyConfig(), jax.random.PRNGKey(0), 39, 28), None,
                               task="door", method="dapg", episode_length=200, sim=trained_under)
    simulated = []

    def fake_evaluate_mjx(task, policy_path, episodes, seed, sim, action_noise_std):
        simulated.append(sim)
        return {"task": task, "backend": "mjx", "episodes": episodes, "success_rate": 1.0, "return_mean": 0.0,
                "return_std": 0.0}

    monkeypatch.setattr(evaluate, "evaluate_mjx", fake_evaluate_mjx)
    status, printed, _ = call([door, "--task", "door", "--episodes", "1", "--sim", "solver_iterations=2"], capsys,
                              module=evaluate)
    assert status == 0 and simulated == [dataclasses.replace(trained_under, solver_iterations=2)]
    assert "door [mjx, solver_iterations=2,ls_iterations=6,max_contact_points=24] 1 episodes" in printed
    for argv, fragment in [(["--sim", "warp_drive=1"], "unknown field 'warp_drive'"),
                           (["--sim", "ls_iterations=6", "--backend", "mujoco"], "the mujoco backend simulates")]:
        status, _, err = call([door, "--task", "door"] + argv, capsys, module=evaluate)
        assert status == 2
        assert_one_error_line(err, fragment)
    status, _, err = call([edited(door, "door-newer", warp_drive=1), "--task", "door"], capsys, module=evaluate)
    assert status == 2
    assert_one_error_line(err, "not this version's SimConfig")
    assert len(simulated) == 1  # no refused call simulated anything


def test_evaluate_action_noise_flag(door_policy_export, tmp_path, capsys):
    for bad in ("-0.1", "nan", "inf", "sampled"):
        status, _, err = call([door_policy_export, "--task", "door", "--action-noise-std", bad], capsys,
                              module=evaluate)
        assert status == 2
        assert_one_error_line(err, "--action-noise-std", "finite number >= 0 or 'policy'", repr(bad))
    result = tmp_path / "result.json"
    status, out, _ = call([door_policy_export, "--task", "door", "--backend", "mujoco", "--episodes", "1",
                           "--action-noise-std", "policy", "--json", result], capsys, module=evaluate)
    assert status == 0 and "1 episodes, the policy's own action noise: success" in out
    assert json.loads(result.read_text())["action_noise_std"] == "policy"


def test_evaluate_video_without_offscreen_rendering_exits_2(door_policy_export, tmp_path, monkeypatch, capsys):
    def unavailable(*args, **kwargs):
        raise evaluate.RenderingUnavailable("offscreen rendering is unavailable here (MUJOCO_GL=none: test)")

    monkeypatch.setattr(evaluate, "make_renderer", unavailable)
    status, _, err = call([door_policy_export, "--task", "door", "--video", tmp_path / "v.mp4"], capsys,
                          module=evaluate)
    assert status == 2
    assert_one_error_line(err, "offscreen rendering is unavailable here")
    assert list(tmp_path.iterdir()) == []


RENDER_SCRIPT = """
import sys, jax, numpy as np
from mjx_irl import evaluate
from mjx_irl.envs import make
env = make("door")
try:
    renderer = evaluate.make_renderer(env.mj_model, 96, 64)
except evaluate.RenderingUnavailable as error:
    print("UNAVAILABLE", error); sys.exit(0)
params = jax.device_get(env.sample_params(jax.random.PRNGKey(0)))
moved = {"door_body_pos": params["door_body_pos"] + np.float32([0.0, 0.0, 0.08])}
q0 = np.asarray(env.mj_model.qpos0); q1 = q0.copy(); q1[:6] += 0.3
frames = evaluate.render_frames(env, renderer, np.stack([q0, q1, q0]), params)
frames_moved = evaluate.render_frames(env, renderer, q0[None], moved)
np.savez(sys.argv[1], frames=frames, moved=frames_moved)
"""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # imageio's plugin discovery imports deprecated plugins
def test_render_frames_and_frame_writers(tmp_path):
    result = subprocess.run([sys.executable, "-c", RENDER_SCRIPT, str(tmp_path / "frames.npz")], capture_output=True,
                            text=True, env={**__import__("os").environ, "MUJOCO_GL": "egl"}, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    if "UNAVAILABLE" in result.stdout:
        pytest.skip(result.stdout.strip())
    with np.load(tmp_path / "frames.npz") as data:
        frames, moved = data["frames"], data["moved"]
    assert frames.shape == (3, 64, 96, 3) and frames.dtype == np.uint8 and frames.std() > 0
    np.testing.assert_array_equal(frames[0], frames[2])  # a state renders the same every time
    assert np.abs(frames[0].astype(int) - frames[1]).mean() > 0.1  # the arm moved
    assert np.abs(frames[0].astype(int) - moved[0]).mean() > 0.1  # the episode's door position is drawn
    written, note = evaluate.write_frames(frames, tmp_path / "v.gif", fps=100)
    assert (written, note) == (tmp_path / "v.gif", None) and written.stat().st_size > 0
    written, note = evaluate.write_frames(frames, tmp_path / "v.mp4", fps=100)
    if note is None:  # imageio has an mp4 plugin here
        assert written == tmp_path / "v.mp4" and written.stat().st_size > 0
    else:
        assert written == tmp_path / "v_frames" and "cannot write .mp4" in note
        assert sorted(p.name for p in written.iterdir()) == [f"frame_{i:05d}.png" for i in range(3)]
