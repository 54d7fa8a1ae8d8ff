"""``python -m mjx_irl.run``: bad input (exit 2, one line, nothing written), a real Adroit run and its resume,
divergence (exit 3, last good checkpoint kept), and the host-loop helpers.

Fast runs use the hidden ``--task point_mass`` (the pure-JAX toy env); one test runs the real CLI on hammer
(its shipped demonstrations) at 2 envs, as a subprocess. ``point_mass_demos`` is shared by
test_resume.py and test_export.py: the demonstrations are compiled into the training step as constants, so
identical files let every module hit the persistent compilation cache (tests/conftest.py).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl import cli, run, runlog, train
from mjx_irl.demos import DemoSet, save_demos
from mjx_irl.envs import SimConfig
from mjx_irl.envs.point_mass import PointMass
import plot_layout

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"
DOOR_DEMOS = SHARED / "demos" / "dapg_human" / "door.npz"
TINY = ["--task", "point_mass", "--num-envs", "4"]  # every point-mass run of the three modules


def point_mass_demos(path: Path) -> Path:
    """8 episodes of a PD controller towards the target (the same file every time)."""
    env = PointMass()

    def episode(key):
        def one_step(state, _):
            action = jnp.clip(2.0 * (state.obs[4:] - state.obs[:2]) - state.obs[2:4], -1.0, 1.0)
            return env.step(state, action), (state.obs, action)

        _, (obs, actions) = jax.lax.scan(one_step, env.reset(key), None, length=env.episode_length)
        return obs, actions

    obs, actions = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(100), 8))
    demos = DemoSet([np.asarray(o) for o in obs], [np.asarray(a) for a in actions],
                    metadata={"task": "point_mass", "source": "PD controller (tests)"})
    save_demos(path, demos, overwrite=True)
    return path


def call(argv, capsys, module=run):
    """Runs ``module.main(argv)`` in process; returns (exit status, stdout, stderr)."""
    try:
        status = module.main([str(a) for a in argv])
    except SystemExit as exit_info:
        status = exit_info.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def cache_env() -> dict[str, str]:
    """The environment of a subprocess that shares this session's persistent compilation cache."""
    return {**os.environ, "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir,
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "2"}


def assert_one_error_line(stderr: str, *fragments: str) -> None:
    assert stderr.startswith("error: ") and stderr.count("\n") == 1 and "Traceback" not in stderr, repr(stderr)
    for fragment in fragments:
        assert fragment in stderr, (fragment, stderr)


@pytest.fixture(scope="module")
def pm_demos(tmp_path_factory):
    return point_mass_demos(tmp_path_factory.mktemp("demos") / "point_mass.npz")


# --------------------------------------------------------------------------------------------------
# --help


def test_help_documents_every_flag_with_its_default_and_source(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "2000")  # no line wrapping inside the fragments below
    status, out, _ = call(["--help"], capsys)
    assert status == 0
    text = " ".join(out.split())
    for flag in ("--task", "--method", "--beta", "--omega", "--mask", "--seed", "--seeds", "--iterations",
                 "--num-envs", "--demos", "--out", "--resume", "--overwrite", "--checkpoint-every",
                 "--fixed-reward", "--sweep", "--preset", "--sweep-chunk", "--demo-weight", "--demo-weight-decay",
                 "--bc-epochs", "--exploration-std", "--min-log-std", "--cg-start", "--cg-iterations",
                 "--npg-step-size", "--discriminator-loss-threshold", "--mask-shaping", "--deterministic"):
        assert flag in text, flag
    # the defaults, with where they come from
    for fragment in ("Default 0.0 (authors' code, IRL.yaml normalization_lr)", "Default 0.2 (Orbik et al.",
                     "Default 123 (hand_dapg dapg.txt)", "ours (default; Orbik et al. 2021",
                     "Default assets/demos/<task>.npz", "Default runs/<task>-<method>-<YYYYmmdd-HHMMSS>",
                     "200 trajectories/iteration and 500 iterations (IRL: the authors' 200 outer iterations",
                     "paper on a GPU, else cpu-smoke",
                     "Default 0.1 (DAPG paper; the IRL authors' code", "Default 0.95 (DAPG paper",
                     "Default 5 (DAPG paper and hand_dapg dapg.txt bc_epochs",
                     "Default -3.0 (mjrl gaussian_mlp.py min_log_std", "Default 10 (mjrl npg_cg.py)",
                     "gradient (x0 = g, mjrl npg_cg.py; the default)", "Default 0.1 (DAPG paper)",
                     "Default 0.01 (Orbik et al.); the authors' code stops at 3.5",
                     "Default off: h sees the whole observation, as in the authors' code"):
        assert fragment in text, fragment
    assert "point_mass" not in text and "sleep" not in text  # the test hooks stay hidden


def test_cone_flag_reaches_the_env_and_old_configs_read_as_pyramidal():
    import mujoco

    parser = run.build_parser()
    options = run.resolve_options(parser.parse_args(["--task", "door", "--method", "dapg", "--cone", "elliptic"]),
                                  None, "cpu")
    assert options.cone == "elliptic"
    env = run.make_env(options.task, options.cone)
    assert env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and (env.mj_model.pair_dim > 1).all()
    default = run.resolve_options(parser.parse_args(["--task", "door", "--method", "dapg"]), None, "cpu")
    assert default.cone == "pyramidal"
    stored = runlog.config_to_json(default)
    del stored["cone"]  # a config.json written before the flag existed
    assert run.RunOptions.from_json(stored) == default


def test_sim_flags_reach_the_env_and_the_config_and_old_configs_read_as_the_settings_of_their_time():
    parser = run.build_parser()
    args = ["--task", "door", "--method", "dapg", "--sim", "solver_iterations=3", "--sim", "ls_iterations=6"]
    options = run.resolve_options(parser.parse_args(args), None, "cpu")
    assert options.sim == (("ls_iterations", 6), ("solver_iterations", 3))
    env = run.make_env(options.task, options.cone, options.sim)
    assert (env.mj_model.opt.ls_iterations, env.mj_model.opt.iterations) == (6, 3)
    stored = runlog.config_to_json(options)
    assert run.RunOptions.from_json(stored) == options
    default = run.resolve_options(parser.parse_args(["--task", "door", "--method", "dapg"]), None, "cpu")
    assert default.sim == () and run.make_env(default.task).mj_model.opt.ls_iterations == SimConfig().ls_iterations
    stored = runlog.config_to_json(default)
    del stored["sim"]  # a config.json written before the flag existed: the line search and contact cap of its time
    assert run.RunOptions.from_json(stored) == dataclasses.replace(default, sim=run.LEGACY_SIM)
    legacy = run.sim_config_of("door", "pyramidal", run.LEGACY_SIM)
    assert (legacy.ls_iterations, legacy.max_contact_points, legacy.solver_iterations) == (6, 32, 4)
    # Hammer's own default (3 Newton iterations since 2026-12-25) is what a hammer run simulates unless --sim says
    # otherwise; a run from before --sim existed simulated 4.
    assert run.sim_config_of("hammer") == SimConfig(solver_iterations=3)
    assert run.sim_config_of("hammer", "pyramidal", (("solver_iterations", 4),)) == SimConfig()
    assert run.sim_config_of("hammer", "pyramidal", run.LEGACY_SIM).solver_iterations == 4


def test_a_resume_simulates_what_its_run_recorded_whatever_the_defaults_are_now(tmp_path):
    parser = run.build_parser()
    options = run.resolve_options(parser.parse_args(["--task", "door", "--method", "npg"]), None, "cpu")
    trainer = run.build_trainer(options, None, None, None)
    run_dir = runlog.RunDir(tmp_path)
    saved = runlog.write_config(run_dir, trainer.config)
    assert saved["sim"] == runlog.config_to_json(SimConfig())

    def resumed(edit):
        stored = json.loads(json.dumps(saved))
        edit(stored)
        run_dir.config_json.write_text(json.dumps(stored))
        options, config = run.load_run_config(tmp_path)
        rebuilt = runlog.config_to_json(run.build_trainer(options, None, None, None).config)
        assert runlog.config_differences(config, rebuilt) == []  # what run.prepare checks before it restores
        return options, run.sim_config_of(options.task, options.cone, options.sim)

    assert resumed(lambda stored: None) == (options, SimConfig())
    # A SimConfig field added after the run started (as solver was on 2026-12-24) takes its default.
    assert resumed(lambda stored: stored["sim"].pop("solver")) == (options, SimConfig())
    # A run recorded under other defaults (line search 6 and contact cap 32 until 2026-12-24) keeps them.
    old_options, old_sim = resumed(lambda stored: stored["sim"].update(ls_iterations=6, max_contact_points=32))
    assert old_sim == SimConfig(ls_iterations=6, max_contact_points=32) != SimConfig()
    assert old_options.sim == (("ls_iterations", 6), ("max_contact_points", 32))
    # A hammer run recorded at 4 Newton iterations (every task's default until 2026-12-25) resumes at 4, not at
    # hammer's 3 of today; a field its record lacks takes hammer's default.
    assert run.sim_overrides("hammer", "pyramidal", dataclasses.asdict(SimConfig())) == (("solver_iterations", 4),)
    assert run.sim_overrides("hammer", "pyramidal", dataclasses.asdict(SimConfig(solver_iterations=3))) == ()
    lacking = {name: value for name, value in dataclasses.asdict(SimConfig()).items() if name != "solver_iterations"}
    assert run.sim_overrides("hammer", "pyramidal", lacking) == ()
    # --sim on resume may restate the run's settings (not only the ones it gave), never change them.
    resume = ["--resume", "--out", str(tmp_path)]
    restated = parser.parse_args(resume + ["--sim", "ls_iterations=6", "--sim", "solver_iterations=4"])
    assert run.resolve_options(restated, old_options, "cpu") == old_options
    with pytest.raises(cli.UsageError, match="started with other sim"):
        run.resolve_options(parser.parse_args(resume + ["--sim", "max_contact_points=16"]), old_options, "cpu")
    # On resume, --sim may restate hammer's own default; on a hammer run recorded at 4 it is a change.
    hammer = run.resolve_options(parser.parse_args(["--task", "hammer", "--method", "npg"]), None, "cpu")
    assert hammer.sim == ()
    hammer_restated = parser.parse_args(resume + ["--sim", "solver_iterations=3"])
    assert run.resolve_options(hammer_restated, hammer, "cpu") == hammer
    hammer_at_4 = dataclasses.replace(hammer, sim=(("solver_iterations", 4),))
    with pytest.raises(cli.UsageError, match="started with other sim"):
        run.resolve_options(hammer_restated, hammer_at_4, "cpu")
    # A field this version's SimConfig lacks is refused.
    with pytest.raises(cli.UsageError, match="not a run configuration of this version.*warp_drive"):
        resumed(lambda stored: stored["sim"].update(warp_drive=1))


def test_demo_weight_flags_reach_the_dapg_config_and_old_configs_keep_its_defaults():
    from mjx_irl.rl.npg import DAPGConfig, dapg_demo_weight

    parser = run.build_parser()
    argv = ["--task", "relocate", "--method", "dapg"]
    options = run.resolve_options(parser.parse_args(argv + ["--demo-weight", "0.01", "--demo-weight-decay", "0.99"]),
                                  None, "cpu")
    config = run.train_config_of(options).dapg
    assert (config.lambda0, config.lambda1) == (0.01, 0.99)  # the IRL authors' values
    assert float(dapg_demo_weight(config, 100)) == pytest.approx(0.01 * 0.99**100, rel=1e-5)
    only_decay = run.resolve_options(parser.parse_args(argv + ["--demo-weight-decay", "1"]), None, "cpu")
    assert run.train_config_of(only_decay).dapg == DAPGConfig(lambda0=DAPGConfig.lambda0, lambda1=1.0)
    default = run.resolve_options(parser.parse_args(argv), None, "cpu")
    assert run.train_config_of(default).dapg == DAPGConfig()
    stored = runlog.config_to_json(default)
    del stored["demo_weight"], stored["demo_weight_decay"]  # a config.json written before the flags existed
    assert run.RunOptions.from_json(stored) == default


def test_bc_epochs_flag_reaches_the_warm_start_and_old_configs_keep_its_default():
    from mjx_irl.rl.bc import BCConfig

    parser = run.build_parser()
    argv = ["--task", "relocate", "--method", "dapg"]
    options = run.resolve_options(parser.parse_args(argv + ["--bc-epochs", "20"]), None, "cpu")
    assert run.train_config_of(options).bc == BCConfig(epochs=20)
    default = run.resolve_options(parser.parse_args(argv), None, "cpu")
    assert default.bc_epochs is None and run.train_config_of(default).bc == BCConfig()
    stored = runlog.config_to_json(default)
    del stored["bc_epochs"]  # a config.json written before the flag existed
    assert run.RunOptions.from_json(stored) == default


def test_small_std_flags_reach_the_configs_and_old_configs_keep_their_defaults():
    from mjx_irl.rl.bc import BCConfig
    from mjx_irl.rl.npg import NPGConfig
    from mjx_irl.rl.policy import PolicyConfig

    parser = run.build_parser()
    argv = ["--task", "relocate", "--method", "dapg"]
    flags = ["--exploration-std", "0.01", "--min-log-std", "-5", "--cg-start", "zero", "--cg-iterations", "30",
             "--npg-step-size", "0.5"]
    config = run.train_config_of(run.resolve_options(parser.parse_args(argv + flags), None, "cpu"))
    assert config.bc == BCConfig(exploration_std=0.01)
    assert config.policy == PolicyConfig(min_log_std=-5.0)
    assert config.npg == NPGConfig(cg_initial_guess="zero", cg_iterations=30, normalized_step_size=0.5)
    # An exploration std above the default floor needs no other flag.
    wide = run.resolve_options(parser.parse_args(argv + ["--exploration-std", "0.1"]), None, "cpu")
    assert run.train_config_of(wide).policy == PolicyConfig()
    default = run.resolve_options(parser.parse_args(argv), None, "cpu")
    config = run.train_config_of(default)
    assert (config.bc, config.policy, config.npg) == (BCConfig(), PolicyConfig(), NPGConfig())
    stored = runlog.config_to_json(default)
    for name in ("exploration_std", "min_log_std", "cg_initial_guess", "cg_iterations", "npg_step_size"):
        del stored[name]  # a config.json written before the flags existed
    assert run.RunOptions.from_json(stored) == default


def test_discriminator_loss_threshold_reaches_the_fit_and_old_configs_keep_its_default():
    from mjx_irl.irl.config import IRLConfig

    parser = run.build_parser()
    for method in ("ours", "airl"):
        argv = ["--task", "hammer", "--method", method]
        given = run.resolve_options(parser.parse_args(argv + ["--discriminator-loss-threshold", "3.5"]), None, "cpu")
        irl = run.train_config_of(given).irl
        assert irl == IRLConfig.for_method(method, loss_threshold=3.5)
        default = run.resolve_options(parser.parse_args(argv), None, "cpu")
        assert run.train_config_of(default).irl.loss_threshold == IRLConfig.loss_threshold == 0.01
        stored = runlog.config_to_json(default)
        del stored["discriminator_loss_threshold"]  # a config.json written before the flag existed
        assert run.RunOptions.from_json(stored) == default


def test_mask_shaping_reaches_the_discriminator_and_old_irl_configs_read_as_masked():
    parser = run.build_parser()
    argv = ["--task", "hammer", "--method", "ours"]
    default = run.resolve_options(parser.parse_args(argv), None, "cpu")
    assert default.mask_shaping is None and run.train_config_of(default).irl.mask_shaping is False
    given = run.resolve_options(parser.parse_args(argv + ["--mask-shaping"]), None, "cpu")
    assert run.train_config_of(given).irl.mask_shaping is True
    # An IRL config.json written before the entry existed masked h: it resumes as --mask-shaping...
    stored = runlog.config_to_json(default)
    del stored["mask_shaping"]
    assert run.RunOptions.from_json(stored) == given
    # ...and a dapg one, which has no discriminator, keeps the entry unset.
    dapg = run.resolve_options(parser.parse_args(["--task", "hammer", "--method", "dapg"]), None, "cpu")
    stored = runlog.config_to_json(dapg)
    del stored["mask_shaping"]
    assert run.RunOptions.from_json(stored) == dapg


def test_deterministic_is_recorded_kept_on_resume_and_set_before_the_backend_starts(tmp_path):
    parser = run.build_parser()
    argv = ["--task", "hammer", "--method", "dapg"]
    default = run.resolve_options(parser.parse_args(argv), None, "cpu")
    given = run.resolve_options(parser.parse_args(argv + ["--deterministic"]), None, "cpu")
    assert default.deterministic is False and given.deterministic is True
    stored = runlog.config_to_json(default)
    del stored["deterministic"]  # a config.json written before the flag existed
    assert run.RunOptions.from_json(stored) == default
    resume = ["--resume", "--out", str(tmp_path)]
    assert run.resolve_options(parser.parse_args(resume), given, "cpu") == given
    assert run.resolve_options(parser.parse_args(resume + ["--deterministic"]), given, "cpu") == given
    with pytest.raises(cli.UsageError, match="started with other deterministic"):
        run.resolve_options(parser.parse_args(resume + ["--deterministic"]), default, "cpu")

    # The command line writes XLA_FLAGS before anything starts JAX's backend (XLA reads them then), from the flag or,
    # on resume, from the run's record only. A fresh process, stopped where prepare() first asks for the backend:
    stop_at_the_backend = (
        "import os, sys\n"
        "from jax._src import xla_bridge\n"
        "from mjx_irl import run\n"
        "def default_backend():\n"
        "    print('BACKEND', xla_bridge.backends_are_initialized(), os.environ.get('XLA_FLAGS'), flush=True)\n"
        "    os._exit(0)\n"
        "run.jax.default_backend = default_backend\n"
        "run.main(sys.argv[1:])\n")
    recorded_on, recorded_off = tmp_path / "on", tmp_path / "off"
    for folder, options in ((recorded_on, given), (recorded_off, default)):
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"options": runlog.config_to_json(options), "train": {}}))
    env = {name: value for name, value in cache_env().items() if name != "XLA_FLAGS"}
    on = "BACKEND False --xla_gpu_deterministic_ops=true"
    for args, expected in ((argv, "BACKEND False None"), (argv + ["--deterministic"], on),
                           (["--resume", "--out", recorded_on], on),
                           # refused by resolve_options once the backend is up, with XLA_FLAGS untouched
                           (["--resume", "--out", recorded_off, "--deterministic"], "BACKEND False None")):
        result = subprocess.run([sys.executable, "-c", stop_at_the_backend, *map(str, args)], env=env,
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 0 and expected in result.stdout.splitlines(), (args, result.stdout, result.stderr)


def test_eval_episodes_follow_the_preset_reach_the_config_and_old_configs_read_as_none():
    parser = run.build_parser()
    argv = ["--task", "relocate", "--method", "dapg"]
    assert run.resolve_options(parser.parse_args(argv), None, "gpu").evaluation_episodes == 32  # paper preset
    smoke = run.resolve_options(parser.parse_args(argv), None, "cpu")
    assert smoke.evaluation_episodes == 0 and run.train_config_of(smoke).evaluation_episodes == 0
    given = run.resolve_options(parser.parse_args(argv + ["--eval-episodes", "7"]), None, "cpu")
    assert run.train_config_of(given).evaluation_episodes == 7
    stored = runlog.config_to_json(smoke)
    del stored["evaluation_episodes"]  # a config.json written before the flag existed
    assert run.RunOptions.from_json(stored) == smoke


def test_eval_episodes_are_logged_plotted_and_reported(tmp_path, pm_demos, capsys):
    out = tmp_path / "run"
    status, stdout, _ = call(TINY + ["--method", "dapg", "--demos", pm_demos, "--iterations", "2",
                                     "--eval-episodes", "3", "--out", out], capsys)
    assert status == 0
    rows = runlog.read_metrics(out / "metrics.jsonl")
    assert all(0.0 <= row["eval_success_rate"] <= 1.0 and math.isfinite(row["eval_return_original"]) for row in rows)
    assert "with mean actions" in stdout and (out / "plots" / "curves.png").is_file()
    # A dapg run logs the IRL metrics too (zeros, and the original reward as the learned one); its plot leaves them
    # out: 6 panels, 2 rows of 3 (it drew 14 in 5 rows before).
    assert "discriminator_loss" in rows[0] and "discriminator_loss" in run.plot_keys(rows, is_irl=True)
    assert run.plot_keys(rows, is_irl=False) == [run.SUCCESS_KEY, run.EVAL_SUCCESS_KEY, run.RETURN_KEY,
                                                 run.EVAL_RETURN_KEY, "policy_kl", "value_loss"]
    assert plot_layout.panel_rows(out / "plots" / "curves.png") == 2


# --------------------------------------------------------------------------------------------------
# bad input: exit 2, one line on stderr, nothing written


def _write_npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def _bad_demo_files(tmp: Path, good: Path) -> dict[str, Path]:
    with np.load(good) as archive:
        arrays = {key: archive[key] for key in archive.files}
    nan_obs = arrays["traj0/observations"].copy()
    nan_obs[3, 1] = np.nan
    (tmp / "empty.npz").write_bytes(b"")
    (tmp / "text.npz").write_text("observations, actions\n")
    return {
        "missing": tmp / "missing.npz",
        "empty": tmp / "empty.npz",
        "not_npz": tmp / "text.npz",
        "pickle": _write_npz(tmp / "pickle.npz", **{**arrays, "traj0/observations": np.array([{"a": 1}], object)}),
        "nonfinite": _write_npz(tmp / "nan.npz", **{**arrays, "traj0/observations": nan_obs}),
    }


def untrained_point_mass_policy_and_reward():
    """(env, policy, reward): the point mass with an untrained policy and an untrained learned reward."""
    from mjx_irl.irl.config import IRLConfig
    from mjx_irl.irl.discriminator import init_discriminator_params, make_discriminator
    from mjx_irl.irl.normalization import init_reward_normalizer
    from mjx_irl.rl.policy import PolicyConfig, init_policy

    env = PointMass()
    spec = make_discriminator(IRLConfig(), env.observation_size, env.task_feature_indices)
    reward = train.FixedReward(spec, init_discriminator_params(spec, jax.random.PRNGKey(1), env.action_size),
                               init_reward_normalizer())
    policy = init_policy(PolicyConfig(), jax.random.PRNGKey(0), env.observation_size, env.action_size)
    return env, policy, reward


@pytest.fixture(scope="module")
def fake_point_mass_export(tmp_path_factory):
    """An export (untrained policy and reward) for the point mass, to hand to a run on another task."""
    from mjx_irl import export

    env, policy, reward = untrained_point_mass_policy_and_reward()
    return export.write_export(tmp_path_factory.mktemp("export") / "pm", policy, reward, task="point_mass",
                               method="ours", episode_length=env.episode_length)


def _run_dir_without_checkpoint(tmp: Path, pm_demos: Path) -> Path:
    """A run directory as a run leaves it when killed before its first checkpoint."""
    parser = run.build_parser()
    options = run.resolve_options(parser.parse_args(TINY + ["--method", "npg", "--out", str(tmp / "r")]), None, "cpu")
    trainer = run.build_trainer(options, None, None, None)
    run_dir = runlog.prepare_run_dir(tmp / "r")
    runlog.write_config(run_dir, trainer.config)
    return run_dir.path


BAD_INPUT = [
    # (name, argv after the task flags, fragments of the message)
    ("unknown task", ["--task", "cheese"], ["unknown task 'cheese'", "hammer, door, pen, relocate"]),
    ("unknown method", ["--task", "door", "--method", "sac"], ["--method", "invalid choice: 'sac'"]),
    ("beta above 1", ["--task", "door", "--beta", "1.5"], ["beta (reward-normalisation step) must be in [0, 1]"]),
    ("beta negative", ["--task", "door", "--beta", "-0.1"], ["must be in [0, 1]"]),
    ("omega 1", ["--task", "door", "--omega", "1"], ["omega (noise-sample ratio) must be in [0, 1)"]),
    ("sweep not a number", ["--task", "door", "--sweep", "beta=0.1,x"], ["'x' is not a number"]),
    ("sweep unknown name", ["--task", "door", "--sweep", "gamma=0.1"], ["cannot sweep 'gamma'"]),
    ("sweep bad omega", ["--task", "door", "--sweep", "omega=0.5,1"], ["omega (noise-sample ratio)"]),
    ("sweep twice", ["--task", "door", "--sweep", "beta=0.1", "--sweep", "beta=0.2"], ["more than once for beta"]),
    ("bad seeds", ["--task", "door", "--seeds", "3-1"], ["range '3-1' is reversed"]),
    ("seed and seeds", ["--task", "door", "--seed", "1", "--seeds", "0-1"], ["--seed or --seeds"]),
    ("omega without noise", ["--task", "door", "--method", "airl", "--omega", "0.1"], ["method ours only"]),
    ("mask on airl", ["--task", "door", "--method", "airl", "--mask"], ["--method ours-no-noise"]),
    ("beta on npg", ["--task", "door", "--method", "npg", "--beta", "0.1"], ["not npg"]),
    ("demo weight negative", ["--task", "door", "--method", "dapg", "--demo-weight", "-0.1"], ["must be >= 0"]),
    ("demo weight decay 0", ["--task", "door", "--method", "dapg", "--demo-weight-decay", "0"], ["in (0, 1]"]),
    ("demo weight decay nan", ["--task", "door", "--method", "dapg", "--demo-weight-decay", "nan"], ["not finite"]),
    ("demo weight on ours", ["--task", "door", "--demo-weight", "0.01"], ["apply to method dapg, not ours"]),
    ("zero iterations", ["--task", "door", "--iterations", "0"], ["--iterations", "at least 1"]),
    ("zero bc epochs", ["--task", "door", "--bc-epochs", "0"], ["--bc-epochs", "at least 1"]),
    ("bc epochs without demos", ["--task", "door", "--method", "npg", "--bc-epochs", "3"],
     ["--bc-epochs", "no behaviour-cloning warm start"]),
    ("exploration std below the floor", ["--task", "door", "--exploration-std", "0.01"],
     ["--exploration-std 0.01", "below the log-std floor -3", "--min-log-std -4.61"]),
    ("exploration std 0", ["--task", "door", "--exploration-std", "0"], ["--exploration-std", "must be > 0"]),
    ("exploration std without demos", ["--task", "door", "--method", "npg", "--exploration-std", "0.1"],
     ["--exploration-std", "no behaviour-cloning warm start"]),
    ("min log std not a number", ["--task", "door", "--min-log-std", "low"], ["--min-log-std", "not a number"]),
    ("min log std not below 0", ["--task", "door", "--min-log-std", "800"], ["--min-log-std", "must be < 0"]),
    ("unknown cg start", ["--task", "door", "--cg-start", "previous"], ["--cg-start", "invalid choice"]),
    ("negative npg step size", ["--task", "door", "--npg-step-size", "-0.1"], ["--npg-step-size", "must be > 0"]),
    ("discriminator loss threshold on dapg",
     ["--task", "door", "--method", "dapg", "--discriminator-loss-threshold", "3.5"], ["IRL methods, not dapg"]),
    ("mask shaping on dapg", ["--task", "door", "--method", "dapg", "--mask-shaping"], ["IRL methods, not dapg"]),
    ("discriminator loss threshold 0", ["--task", "door", "--discriminator-loss-threshold", "0"],
     ["--discriminator-loss-threshold", "must be > 0"]),
    ("zero cg iterations", ["--task", "door", "--cg-iterations", "0"], ["--cg-iterations", "at least 1"]),
    ("negative eval episodes", ["--task", "door", "--eval-episodes", "-1"], ["--eval-episodes", "at least 0"]),
    ("sim unknown field", ["--task", "door", "--sim", "solvers=1"], ["argument --sim: 'solvers=1': unknown field"]),
    ("sim not an integer", ["--task", "door", "--sim", "ls_iterations=4.5"], ["ls_iterations takes an integer"]),
    ("sim cone", ["--task", "door", "--sim", "cone=elliptic"], ["the friction cone is --cone"]),
    ("sim bad solver", ["--task", "door", "--sim", "solver=lu"], ["solver must be 'newton' or 'cg'"]),
    ("sim twice", ["--task", "door", "--sim", "ls_iterations=6", "--sim", "ls_iterations=5"],
     ["--sim given more than once for ls_iterations"]),
    ("no task", [], ["--task is required"]),
    ("resume without out", ["--task", "door", "--resume"], ["--resume needs --out"]),
    ("resume and overwrite", ["--task", "door", "--resume", "--overwrite", "--out", "{tmp}/r"], ["exclude"]),
    ("resume of nothing", ["--resume", "--out", "{tmp}/nothing"], ["--resume: no run in", "nothing"]),
]


@pytest.mark.parametrize("name, argv, fragments", BAD_INPUT, ids=[case[0] for case in BAD_INPUT])
def test_bad_flags_exit_2_with_one_line_and_write_nothing(name, argv, fragments, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    status, _, err = call(argv, capsys)
    assert status == 2
    assert_one_error_line(err, *fragments)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind, fragments", [
    ("missing", ["missing.npz", "does not exist"]),
    ("empty", ["empty.npz", "not an npz"]),
    ("not_npz", ["text.npz", "not an npz"]),
    ("pickle", ["pickle.npz", "object array", "refusing to unpickle"]),
    ("nonfinite", ["nan.npz", "non-finite"]),
])
def test_bad_demo_files_exit_2(kind, fragments, tmp_path, pm_demos, capsys):
    demo_dir = tmp_path / "demos"
    demo_dir.mkdir()
    bad = _bad_demo_files(demo_dir, pm_demos)[kind]
    out = tmp_path / "run"
    status, _, err = call(TINY + ["--demos", bad, "--out", out], capsys)
    assert status == 2
    assert_one_error_line(err, *fragments)
    assert not out.exists()


def test_demos_of_another_task_exit_2(tmp_path, pm_demos, capsys):
    status, _, err = call(["--task", "door", "--demos", pm_demos, "--out", tmp_path / "run"], capsys)
    assert status == 2
    assert_one_error_line(err, "holds task 'point_mass', expected 'door'")
    assert not (tmp_path / "run").exists()
    # The DAPG door demos (39 obs, 28 actions) for hammer (46, 26): the sizes are checked.
    if DOOR_DEMOS.is_file():
        status, _, err = call(["--task", "hammer", "--demos", DOOR_DEMOS, "--out", tmp_path / "run"], capsys)
        assert status == 2
        assert_one_error_line(err, "observation dim 39 does not match 46")


def test_missing_shipped_demos_suggest_the_flag(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(run, "SHIPPED_DEMOS_DIR", tmp_path / "assets" / "demos")
    monkeypatch.chdir(tmp_path)
    status, _, err = call(["--task", "pen"], capsys)
    assert status == 2
    assert_one_error_line(err, "no shipped demonstrations for pen", "pass --demos PATH")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    # npg needs none
    assert run.resolve_options(run.build_parser().parse_args(["--task", "pen", "--method", "npg"]), None,
                               "cpu").demos is None


def test_export_of_another_task_exits_2(tmp_path, fake_point_mass_export, capsys):
    status, _, err = call(["--task", "door", "--fixed-reward", fake_point_mass_export, "--out", tmp_path / "r"],
                          capsys)
    assert status == 2
    assert_one_error_line(err, "is for task point_mass (6 obs, 2 actions), not door (39 obs, 28 actions)")
    assert not (tmp_path / "r").exists()
    status, _, err = call(["--task", "door", "--method", "ours", "--fixed-reward", fake_point_mass_export], capsys)
    assert status == 2
    assert_one_error_line(err, "--fixed-reward trains on a frozen reward with npg or dapg")


def test_resume_without_a_checkpoint_exits_2_and_changes_nothing(tmp_path, pm_demos, capsys):
    run_dir = _run_dir_without_checkpoint(tmp_path, pm_demos)
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    status, _, err = call(["--resume", "--out", run_dir], capsys)
    assert status == 2
    assert_one_error_line(err, "--resume: no checkpoint in", "--overwrite")
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    # and a resumed run keeps its settings
    status, _, err = call(["--resume", "--out", run_dir, "--method", "dapg"], capsys)
    assert status == 2
    assert_one_error_line(err, "--resume: the run was started with other method")


# --------------------------------------------------------------------------------------------------
# helpers of the host loop


def test_chunk_size_for_memory():
    assert run.chunk_size_for_memory(100.0, 1000.0, 50) == 8  # floor(0.8 * 1000 / 100)
    assert run.chunk_size_for_memory(100.0, 1000.0, 5) == 5  # never more than the members
    assert run.chunk_size_for_memory(5000.0, 1000.0, 5) == 1  # at least one
    assert run.chunk_size_for_memory(0.0, 1000.0, 7) == 7


def test_check_member_metrics_names_iteration_quantity_and_member():
    members = [run.Member(0, (("beta", 0.1),)), run.Member(1, (("beta", 0.1),))]
    ok = {"loss": np.array([0.5, 0.25], np.float32), "nonfinite": np.zeros(2, np.float32), "n": np.array([1, 2])}
    run.check_member_metrics(ok, 4, members)
    with pytest.raises(cli.TrainingDiverged) as error:
        run.check_member_metrics({**ok, "loss": np.array([0.5, np.inf], np.float32)}, 4, members)
    assert str(error.value) == "training diverged at iteration 4: loss of member beta=0.1 seed 1 is inf"
    with pytest.raises(cli.TrainingDiverged) as error:
        run.check_member_metrics({**ok, "nonfinite": np.array([1.0, 0.0], np.float32)}, 9, members)
    assert error.value.iteration == 9 and error.value.quantity.startswith("nonfinite") and "seed 0" in str(error.value)
    with pytest.raises(cli.TrainingDiverged) as error:
        run.check_member_metrics({"loss": np.array([np.nan], np.float32)}, 0, members[:1])
    assert error.value.quantity == "loss"  # one member: no member in the message


def test_divergence_stops_with_exit_3_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch, capsys):
    real_make_train = train.make_train

    def make_train_that_diverges(*args, **kwargs):
        init_fn, train_step = real_make_train(*args, **kwargs)

        def diverging_step(state):
            state, metrics = train_step(state)
            bad = metrics["iteration"] == 2
            return state, {**metrics, "value_loss": jnp.where(bad, jnp.nan, metrics["value_loss"])}

        return init_fn, diverging_step

    monkeypatch.setattr(train, "make_train", make_train_that_diverges)
    out = tmp_path / "run"
    status, _, err = call(TINY + ["--method", "npg", "--iterations", "5", "--checkpoint-every", "1", "--out", out],
                          capsys)
    assert status == cli.EXIT_DIVERGED
    assert_one_error_line(err.splitlines(keepends=True)[-1], "training diverged at iteration 2: value_loss is nan")
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_00000001", "step_00000002"]
    assert [row["iteration"] for row in runlog.read_metrics(out / "metrics.jsonl")] == [0, 1, 2]


def test_a_signal_mid_iteration_stops_after_it_with_its_states_a_second_stops_at_once():
    """A signal lands while the device computes (where a GPU run spends its time): the loop finishes that
    iteration and saves *its* states; the inputs, which a GPU step donates, are never touched again."""
    members = [run.Member(seed=0)]
    saved, consumed = [], []

    def step(state):  # like a compiled step with donated input: the old state is unusable afterwards
        assert state not in consumed, "a donated state was used again"
        consumed.append(state)
        if state == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # arrives mid-iteration
        return state + 1, {"iteration": jnp.asarray(state), "loss": jnp.asarray([0.5])}

    with pytest.raises(run.RunInterrupted) as stopped:
        run.run_iterations(step, (0,), members, start=0, total=10, checkpoint_every=5,
                           record=lambda i, m: None, save=lambda done, states: saved.append((done, states)))
    assert (stopped.value.completed, stopped.value.total) == (2, 10)
    assert saved == [(2, (2,))]
    assert str(stopped.value) == "interrupted after 2 of 10 iterations"

    def step_signalled_twice(state):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        return state + 1, {"loss": jnp.asarray([0.5])}

    saved.clear()
    with pytest.raises(KeyboardInterrupt) as at_once:
        run.run_iterations(step_signalled_twice, (0,), members, start=0, total=10, checkpoint_every=5,
                           record=lambda i, m: None, save=lambda done, states: saved.append(done))
    assert type(at_once.value) is KeyboardInterrupt and saved == []
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored


# --------------------------------------------------------------------------------------------------
# the real CLI on a real Adroit task (hammer with its shipped demonstrations, 2 envs), then its resume


def test_real_hammer_run_and_resume_through_the_cli(tmp_path):
    out = tmp_path / "hammer-run"
    command = [sys.executable, "-m", "mjx_irl.run", "--task", "hammer", "--num-envs", "2", "--checkpoint-every", "1",
               "--out", str(out)]
    first = subprocess.run(command + ["--iterations", "1"], capture_output=True, text=True, env=cache_env(),
                           cwd=tmp_path, timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "no GPU (JAX backend: cpu): using the cpu-smoke preset" in first.stdout
    assert "after 1 iteration: success rate" in first.stdout and "original-reward return" in first.stdout
    assert f"wrote {out}" in first.stdout

    config = json.loads((out / "config.json").read_text())
    assert config["options"]["method"] == "ours" and config["options"]["preset"] == "cpu-smoke"
    assert config["options"]["demos"] == str(REPO_ROOT / "assets" / "demos" / "hammer.npz")
    irl = config["train"]["irl"]
    assert (irl["method"], irl["use_feature_mask"], irl["noise_sample_ratio"]) == ("ours", True, 0.2)
    assert config["train"]["num_trajectories"] == 2
    rows = runlog.read_metrics(out / "metrics.jsonl")
    assert [row["iteration"] for row in rows] == [0]
    for key in ("success_rate", "return_original", "return_learned", "discriminator_loss", "reward_norm_std",
                "policy_kl", "value_loss"):
        assert np.isfinite(rows[0][key]), key
    assert rows[0]["nonfinite"] == 0.0 and rows[0]["discriminator_fitted"] == 1.0
    assert (out / "metrics.csv").read_text().splitlines()[0].startswith("iteration,")
    assert any((out / "tensorboard").iterdir())
    assert (out / "checkpoints" / "step_00000001" / "manifest.json").is_file()
    assert (out / "plots" / "curves.png").stat().st_size > 0

    second = subprocess.run(command[:3] + ["--resume", "--out", str(out), "--iterations", "2"], capture_output=True,
                            text=True, env=cache_env(), cwd=tmp_path, timeout=900)
    assert second.returncode == 0, second.stderr[-3000:]
    assert f"resuming {out} from iteration 1" in second.stdout and "after 2 iterations" in second.stdout
    resumed = runlog.read_metrics(out / "metrics.jsonl")
    assert [row["iteration"] for row in resumed] == [0, 1] and resumed[0] == rows[0]
    assert (out / "checkpoints" / "step_00000002" / "manifest.json").is_file()
    assert json.loads((out / "config.json").read_text())["options"]["iterations"] == 2


def test_members_are_chunked_to_fit_the_free_device_memory(tmp_path, monkeypatch, capsys):
    # Pretend to be a GPU with room for two members (per member: 3000 B / 3 members; 0.8 * 2600 B / 1000 B = 2).
    monkeypatch.setattr(run, "_free_device_bytes", lambda: 2600.0)
    monkeypatch.setattr(run, "compiled_bytes", lambda compiled: 3000.0)
    out = tmp_path / "seeds"
    status, stdout, _ = call(TINY + ["--method", "npg", "--seeds", "0-2", "--iterations", "1", "--out", out], capsys)
    assert status == 0
    assert "running the 3 members in chunks of 2" in stdout
    config = json.loads((out / "config.json").read_text())
    assert config["chunk_size"] == 2 and [m["seed"] for m in config["members"]] == [0, 1, 2]
    rows = runlog.read_metrics(out / "metrics.jsonl")
    assert [(row["config"], row["seed"]) for row in rows] == [("default", 0), ("default", 1), ("default", 2)]
    assert len({row["return_original"] for row in rows}) == 3  # three different seeds, padding dropped

