"""Error paths of the command line: exit statuses, one-line messages, nothing written on refusal.

``_demo_main`` below is a miniature ``python -m mjx_irl.run`` built only from the pieces in
``mjx_irl.cli`` / ``mjx_irl.runlog`` (it "trains" by writing made-up metrics); the file doubles as
its script, so the subprocess tests see real exit statuses and stderr.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_irl import cli, runlog
from mjx_irl.cli import UsageError
from mjx_irl.demos import DemoError

REPO_ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class _DemoConfig:
    beta: float = 0.1
    omega: float = 0.5
    seeds: tuple[int, ...] = (0,)
    sweep: tuple[tuple[str, tuple[float, ...]], ...] = ()


def _demo_main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(prog="demo")
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=cli.parse_seeds, default=(0,))
    parser.add_argument("--beta", type=cli.validate_beta, default=0.1)
    parser.add_argument("--omega", type=cli.validate_omega, default=0.5)
    sweepable = {"beta": cli.validate_beta, "omega": cli.validate_omega}
    parser.add_argument("--sweep", type=lambda text: cli.parse_sweep(text, sweepable), action="append", default=[])
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--demos", default=None)
    parser.add_argument("--diverge-at", type=int, default=-1)
    parser.add_argument("--iterations", type=int, default=3)
    args = parser.parse_args(argv)
    grid = cli.sweep_grid(args.sweep)
    if args.demos is not None:
        raise DemoError(f"{args.demos}: no such demo file\n(expected an .npz)")
    run_dir = runlog.prepare_run_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    runlog.write_config(run_dir, _DemoConfig(args.beta, args.omega, args.seeds, tuple(args.sweep)))
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for iteration in range(args.iterations):
            loss = np.float32(np.nan if iteration == args.diverge_at else 1.0 / (iteration + 1))
            metrics = {"discriminator_loss": loss, "success_rate": np.float32(0.5), "configs": len(grid)}
            writer.write(iteration, metrics)
            cli.check_finite(metrics, iteration)
    return 0


def _call(argv, capsys):
    """Runs _demo_main like the CLI would; returns (exit status, stderr)."""
    guarded = cli.main_guard(_demo_main, usage_errors=cli.USAGE_ERRORS + (DemoError,))
    try:
        status = guarded(argv)
    except SystemExit as exit_info:
        status = exit_info.code
    return status, capsys.readouterr().err


def _assert_one_error_line(stderr: str, *fragments: str) -> None:
    assert stderr.startswith("error: ") and stderr.endswith("\n") and stderr.count("\n") == 1, repr(stderr)
    assert "Traceback" not in stderr
    for fragment in fragments:
        assert fragment in stderr, (fragment, stderr)


# --------------------------------------------------------------------------------------------------
# parsers


def test_parse_seeds_accepts_ranges_lists_and_mixes():
    assert cli.parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert cli.parse_seeds("0,2,5") == (0, 2, 5)
    assert cli.parse_seeds(" 3 , 0-1 ") == (3, 0, 1)
    assert cli.parse_seeds("7") == (7,)
    assert cli.parse_seeds("4294967295") == (2**32 - 1,)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("", "'' is not a seed"),
        ("a", "'a' is not a seed"),
        ("0,,2", "'' is not a seed"),
        ("-1", "'-1' is not a seed"),
        ("1-x", "'1-x' is not a seed"),
        ("0-1-2", "'0-1-2' is not a seed"),
        ("3-1", "range '3-1' is reversed"),
        ("1,1", "seed 1 is repeated"),
        ("0-2,1", "seed 1 is repeated"),
        ("4294967296", "seeds must be in [0, 4294967295]"),
        ("0-70000", "more than 65536 seeds"),
    ],
)
def test_parse_seeds_rejects_bad_text(text, fragment):
    with pytest.raises(UsageError) as error:
        cli.parse_seeds(text)
    assert fragment in str(error.value)


def test_parse_sweep_and_grid():
    assert cli.parse_sweep("beta=0.1,0.5, 1") == ("beta", (0.1, 0.5, 1.0))
    assert cli.parse_sweep("omega=0", {"omega": cli.validate_omega}) == ("omega", (0.0,))
    sweeps = [("beta", (0.1, 0.5)), ("omega", (0.0, 0.25, 0.5))]
    expected = []
    for beta in (0.1, 0.5):  # the last sweep varies fastest
        for omega in (0.0, 0.25, 0.5):
            expected.append({"beta": beta, "omega": omega})
    assert cli.sweep_grid(sweeps) == expected
    assert cli.sweep_grid([]) == [{}]
    with pytest.raises(UsageError, match="more than once for beta"):
        cli.sweep_grid([("beta", (0.1,)), ("beta", (0.2,))])


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("beta", "not of the form name=v1,v2"),
        ("=0.1", "not of the form name=v1,v2"),
        ("beta=", "lists no values"),
        ("beta=0.1,x", "'x' is not a number"),
        ("beta=0.1,,0.2", "has an empty value"),
        ("beta=nan", "'nan' is not finite"),
        ("beta=0.1,0.1", "repeats the value 0.1"),
        ("gamma=0.1", "cannot sweep 'gamma'; sweepable: beta, omega"),
        ("beta=0.5,1.5", "beta (reward-normalisation step) must be in [0, 1], got 1.5"),
        ("omega=0.5,1", "omega (noise-sample ratio) must be in [0, 1), got 1.0"),
    ],
)
def test_parse_sweep_rejects_bad_text(text, fragment):
    with pytest.raises(UsageError) as error:
        cli.parse_sweep(text, {"beta": cli.validate_beta, "omega": cli.validate_omega})
    assert fragment in str(error.value)


def test_validate_beta_and_omega_bounds():
    assert cli.validate_beta("0") == 0.0 and cli.validate_beta(1.0) == 1.0 and cli.validate_beta("0.25") == 0.25
    assert cli.validate_omega(0.0) == 0.0 and cli.validate_omega("0.999") == 0.999
    for bad in (-0.01, 1.01, float("nan"), "x", "inf"):
        with pytest.raises(UsageError, match="beta"):
            cli.validate_beta(bad)
    for bad in (-0.01, 1.0, float("nan"), "x"):
        with pytest.raises(UsageError, match="omega"):
            cli.validate_omega(bad)


def test_configuration_label_is_distinct_for_distinct_values():
    assert cli.configuration_label({"beta": 0.1, "omega": 0.5}) == "beta=0.1,omega=0.5"
    assert cli.configuration_label({}) == "default"
    close = [1e-4 + i * 1e-12 for i in range(3)]  # equal to 6 significant digits
    assert len({cli.configuration_label({"beta": value}) for value in close}) == 3


def test_check_finite_names_first_bad_metric_and_iteration():
    cli.check_finite({"a": np.float32(1.0), "n": np.int32(-5), "flag": np.bool_(True), "v": np.ones(3)}, 0)
    with pytest.raises(cli.TrainingDiverged) as error:
        cli.check_finite({"ok": 1.0, "policy_loss": np.float32(np.inf), "disc_loss": np.nan}, 7)
    assert (error.value.iteration, error.value.quantity, error.value.value) == (7, "policy_loss", np.inf)
    assert str(error.value) == "training diverged at iteration 7: policy_loss is inf"
    with pytest.raises(cli.TrainingDiverged) as error:
        cli.check_finite({"returns": np.array([[0.0, 1.0], [np.nan, 2.0]], np.float32)}, 12)
    assert error.value.quantity == "returns[1,0]" and np.isnan(error.value.value)


# --------------------------------------------------------------------------------------------------
# main_guard and the parser, in process


def test_main_guard_maps_errors_to_exit_statuses(capsys):
    def raising(error):
        def fn():
            raise error

        return fn

    cases = [
        (UsageError("bad\n  value"), cli.USAGE_ERRORS, 2, "error: bad value\n"),
        (DemoError("door.npz: missing key 'obs'"), cli.USAGE_ERRORS + (DemoError,), 2,
         "error: door.npz: missing key 'obs'\n"),
        (cli.TrainingDiverged(4, "physics_qpos", float("nan")), cli.USAGE_ERRORS, 3,
         "error: training diverged at iteration 4: physics_qpos is nan\n"),
        (KeyboardInterrupt(), cli.USAGE_ERRORS, 130, "error: interrupted\n"),
    ]
    for error, usage_errors, status, stderr in cases:
        with pytest.raises(SystemExit) as exit_info:
            cli.main_guard(raising(error), usage_errors=usage_errors)()
        assert exit_info.value.code == status
        assert capsys.readouterr().err == stderr
    # DemoError without being listed is not a usage error, and bugs keep their traceback
    with pytest.raises(DemoError):
        cli.main_guard(raising(DemoError("x")))()
    with pytest.raises(ZeroDivisionError):
        cli.main_guard(lambda: 1 / 0)()
    assert cli.main_guard(lambda x: x + 1)(1) == 2
    with pytest.raises(SystemExit) as exit_info, cli.error_exit():
        raise UsageError("from the context form")
    assert exit_info.value.code == 2 and capsys.readouterr().err == "error: from the context form\n"


@pytest.mark.parametrize(
    "argv, fragments",
    [
        ([], ["the following arguments are required: --out"]),
        (["--bogus"], ["unrecognized arguments: --bogus"]),
        (["--seeds", "0-x"], ["argument --seeds:", "'0-x' is not a seed"]),
        (["--seeds", "2-0"], ["argument --seeds:", "reversed"]),
        (["--beta", "1.5"], ["argument --beta:", "must be in [0, 1], got 1.5"]),
        (["--omega", "1"], ["argument --omega:", "must be in [0, 1), got 1"]),
        (["--sweep", "beta=0.1,abc"], ["argument --sweep:", "'abc' is not a number"]),
        (["--sweep", "lr=0.1"], ["argument --sweep:", "cannot sweep 'lr'"]),
        (["--sweep", "beta=0.1", "--sweep", "beta=0.2"], ["--sweep given more than once for beta"]),
        (["--iterations", "many"], ["argument --iterations: invalid int value: 'many'"]),
        (["--resume", "--overwrite"], ["--resume and --overwrite exclude each other"]),
        (["--demos", "missing.npz"], ["missing.npz: no such demo file (expected an .npz)"]),
    ],
)
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, fragments):
    out = tmp_path / "run"
    full_argv = ["--out", str(out), *argv] if argv else []
    status, stderr = _call(full_argv, capsys)
    assert status == 2
    _assert_one_error_line(stderr, *fragments)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_run_directory_in_the_way_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert _call(["--out", str(out), "--iterations", "2"], capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    status, stderr = _call(["--out", str(out)], capsys)
    assert status == 2
    _assert_one_error_line(stderr, f"run directory {out} is not empty", "--resume", "--overwrite")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]

    a_file = tmp_path / "file"
    a_file.write_text("x")
    status, stderr = _call(["--out", str(a_file)], capsys)
    assert status == 2
    _assert_one_error_line(stderr, "exists and is not a directory")
    assert a_file.read_text() == "x"


def test_divergence_exits_3_naming_iteration_and_quantity(tmp_path, capsys):
    out = tmp_path / "run"
    status, stderr = _call(["--out", str(out), "--iterations", "5", "--diverge-at", "3"], capsys)
    assert status == 3
    assert stderr == "error: training diverged at iteration 3: discriminator_loss is nan\n"
    # the diverged row is logged before the check, so the curves show where it went wrong
    assert [row["iteration"] for row in runlog.read_metrics(out / "metrics.jsonl")] == [0, 1, 2, 3]


# --------------------------------------------------------------------------------------------------
# the same, as a real process


def _run_script(*argv: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    return subprocess.run(
        [sys.executable, __file__, *argv], capture_output=True, text=True, env=env, timeout=60, cwd=REPO_ROOT
    )


def test_subprocess_exit_statuses_and_stderr(tmp_path):
    out = tmp_path / "run"
    bad = _run_script("--out", str(out), "--seeds", "0-x")
    assert bad.returncode == 2 and bad.stdout == ""
    _assert_one_error_line(bad.stderr, "argument --seeds:")
    assert not out.exists()

    diverged = _run_script("--out", str(out), "--diverge-at", "1")
    assert diverged.returncode == 3
    assert diverged.stderr == "error: training diverged at iteration 1: discriminator_loss is nan\n"

    again = _run_script("--out", str(out))
    assert again.returncode == 2
    _assert_one_error_line(again.stderr, "is not empty")

    overwritten = _run_script("--out", str(out), "--overwrite", "--sweep", "beta=0.1,0.2", "--seeds", "0-1")
    assert overwritten.returncode == 0, overwritten.stderr
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("run.old-")]
    assert len(aside) == 1 and (aside[0] / "metrics.jsonl").exists()  # the diverged run, moved aside
    config = json.loads((out / "config.json").read_text())
    assert config["seeds"] == [0, 1] and config["sweep"] == [["beta", [0.1, 0.2]]]


if __name__ == "__main__":
    sys.exit(cli.main_guard(_demo_main, usage_errors=cli.USAGE_ERRORS + (DemoError,))())


def test_compilation_cache_folder_follows_the_environment(tmp_path):
    """JAX_COMPILATION_CACHE_DIR wins, then MJX_IRL_JAX_CACHE; a program compiled with the cache on is stored."""
    script = ("import jax, jax.numpy as jnp, time; from mjx_irl.cli import enable_compilation_cache; "
              "folder = enable_compilation_cache(); jax.config.update('jax_persistent_cache_min_compile_time_secs', 0); "
              "jax.jit(lambda x: jnp.sin(x) * 3)(jnp.ones(7)).block_until_ready(); print(folder)")
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "MJX_IRL_JAX_CACHE")}
    ours = tmp_path / "ours"
    out = subprocess.run([sys.executable, "-c", script], env={**env, "MJX_IRL_JAX_CACHE": str(ours)},
                         capture_output=True, text=True, check=True).stdout.split()[-1]
    assert out == str(ours) and any(ours.iterdir())
    theirs = tmp_path / "theirs"
    out = subprocess.run([sys.executable, "-c", script],
                         env={**env, "MJX_IRL_JAX_CACHE": str(ours), "JAX_COMPILATION_CACHE_DIR": str(theirs)},
                         capture_output=True, text=True, check=True).stdout.split()[-1]
    assert out == str(theirs)


def test_avoid_cpu_cholesky_deadlock_sets_one_thread_for_cpu_runs_on_old_jaxlib_only():
    lines = []
    env = {"JAX_PLATFORMS": "cpu"}
    note = cli.avoid_cpu_cholesky_deadlock(env, jaxlib_version="0.10.2", log=lines.append)
    assert env["PJRT_NPROC"] == "1" and "PJRT_NPROC=1" in note and "jaxlib 0.10.2" in note and lines == [note]
    env = {"JAX_PLATFORMS": "cpu", "PJRT_NPROC": "2"}  # the user's choice stands
    assert not cli.avoid_cpu_cholesky_deadlock(env, jaxlib_version="0.10.2", log=lines.append)
    assert env["PJRT_NPROC"] == "2" and len(lines) == 1
    for version in ("0.11.0", "0.11.2", "1.0.0.dev20270101"):  # the fan-out runs inline there (cli.py)
        env = {"JAX_PLATFORMS": "cpu"}
        assert not cli.avoid_cpu_cholesky_deadlock(env, jaxlib_version=version) and "PJRT_NPROC" not in env
    env = {}  # a GPU machine: not the CPU's problem
    assert not cli.avoid_cpu_cholesky_deadlock(env, gpu_plugin=True, jaxlib_version="0.10.2")
    assert "PJRT_NPROC" not in env
    assert cli.avoid_cpu_cholesky_deadlock(env, gpu_plugin=False, jaxlib_version="0.10.2", log=None)
    assert env["PJRT_NPROC"] == "1"
    env = {"JAX_PLATFORMS": "cuda"}
    assert not cli.avoid_cpu_cholesky_deadlock(env, gpu_plugin=False, jaxlib_version="0.10.2")
    # By default it reads the installed jaxlib's version (this machine's and CI's: 0.10.2, which needs it).
    installed = tuple(int(part) for part in importlib.metadata.version("jaxlib").split(".")[:2])
    applied = cli.avoid_cpu_cholesky_deadlock({"JAX_PLATFORMS": "cpu"}, log=None) is not None
    assert applied == (installed < cli.CPU_DEADLOCK_FIXED_JAXLIB)


def test_request_deterministic_gpu_ops_adds_xla_flag_once_and_refuses_a_contradiction():
    env = {}
    assert cli.request_deterministic_gpu_ops(env) == "--xla_gpu_deterministic_ops=true" == env["XLA_FLAGS"]
    env = {"XLA_FLAGS": "--xla_gpu_autotune_level=0"}  # the user's other flags stay, in front
    assert cli.request_deterministic_gpu_ops(env) == "--xla_gpu_autotune_level=0 --xla_gpu_deterministic_ops=true"
    # Already on, in the spellings XLA accepts (jaxlib 0.10.2 on the CPU took all of these and refused "=yes" and a
    # bare "="); where it is given twice the last one counts.
    for already in ("--xla_gpu_deterministic_ops=true", "--xla_gpu_deterministic_ops",
                    '--xla_gpu_deterministic_ops="true"', "--a=1 --xla_gpu_deterministic_ops=TRUE",
                    "--xla_gpu_deterministic_ops=0 --xla_gpu_deterministic_ops=1"):
        env = {"XLA_FLAGS": already}
        assert cli.request_deterministic_gpu_ops(env) is None and env["XLA_FLAGS"] == already
    for other in ("--xla_gpu_deterministic_ops_x=1", "--b--xla_gpu_deterministic_ops"):  # not the flag itself
        env = {"XLA_FLAGS": other}
        assert cli.request_deterministic_gpu_ops(env) == other + " --xla_gpu_deterministic_ops=true"
    for off, why in (("--xla_gpu_deterministic_ops=false --b=2", "turn it off"),
                     ("--xla_gpu_deterministic_ops=1 --xla_gpu_deterministic_ops=0", "turn it off"),
                     ("--xla_gpu_deterministic_ops=yes", "a value XLA refuses"),
                     ("--xla_gpu_deterministic_ops=", "a value XLA refuses")):
        env = {"XLA_FLAGS": off}
        with pytest.raises(cli.UsageError, match=f"deterministic GPU ops asked for, but XLA_FLAGS .*{why}"):
            cli.request_deterministic_gpu_ops(env)
        assert env["XLA_FLAGS"] == off


# The reproduction of experiments/RESULTS.md ("batched Cholesky deadlock"): 4 independent batched Cholesky
# factorizations of f32[200, 30, 30] in one program, 300 times; on 2 cores with jaxlib 0.10.2's two-thread CPU
# pool it hangs within 30 s. A watchdog thread turns a hang into exit status 3.
_CHOLESKY_BATCH_PROGRAM = """
import os, sys, threading, time
from mjx_irl import cli
assert cli.avoid_cpu_cholesky_deadlock(log=None), "the guard did not apply"
import jax, jax.numpy as jnp
threading.Thread(target=lambda: (time.sleep(60), print("HANG", flush=True), os._exit(3)), daemon=True).start()
a = jax.random.normal(jax.random.PRNGKey(0), (200, 30, 30))
a = a @ jnp.swapaxes(a, 1, 2) + 30 * jnp.eye(30)
f = jax.jit(lambda x: [jnp.linalg.cholesky(x * (1.0 + i)) for i in range(4)]).lower(a).compile()
for _ in range(300):
    jax.block_until_ready(f(a))
print("OK", os.environ["PJRT_NPROC"], flush=True)
os._exit(0)
"""


def test_the_guard_keeps_a_big_batched_cholesky_from_deadlocking_the_cpu_pool():
    env = {key: value for key, value in os.environ.items() if key != "PJRT_NPROC"}
    env["JAX_PLATFORMS"] = "cpu"
    done = subprocess.run([sys.executable, "-c", _CHOLESKY_BATCH_PROGRAM], env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0 and done.stdout.split() == ["OK", "1"], done.stdout + done.stderr[-2000:]
