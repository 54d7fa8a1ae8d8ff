"""Members, and a single run's env batch, sharded over devices (``mjx_irl.parallel``), on 2 simulated CPU devices.

The device count of the CPU backend is fixed when jax starts (``XLA_FLAGS``), so the sharded checks run in a
subprocess that sets ``--xla_force_host_platform_device_count=2`` before importing jax. Its reference is the
unsharded program: the same stacked members stepped by ``jit(vmap(train_step))`` on one device. Members are
independent, so splitting them over devices must change nothing but rounding.

One iteration is compared, with a 4-unit policy (``TINY_POLICY``) so that its Fisher matrix is well
conditioned: the programs for 2 and for 4 members per device order float32 reductions differently, and the
conjugate-gradient NPG solve amplifies that (measured: relative differences up to 2e-3 in the step's KL and
step size, where everything computed before the solve agrees to the last bit); after a second iteration the
discriminator fit (a count of classified samples) and the sampled rollouts amplify it further, so later
iterations are no test of the sharding.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_irl import parallel
from test_run_cli import TINY, cache_env, point_mass_demos

REPO_ROOT = Path(__file__).resolve().parents[1]
# Everything computed before the NPG solve agreed bit for bit in the measurement (module docstring); 1e-5
# leaves room for another XLA version.
RTOL, ATOL = 1e-5, 1e-7
# The NPG step's own metrics: measured relative differences up to 2e-3 (module docstring); the members differ
# among themselves by far more (asserted below), so 1e-2 still tells members apart.
SOLVE_METRICS = ("mean_kl", "policy_kl", "npg_g_finv_g", "step_size", "surrogate_improvement",
                 "policy_log_std_mean")
SOLVE_RTOL = 1e-2
# r = b - F x after 10 CG iterations is ~1e-5 in size: rounding noise in every digit (measured 5% apart).
UNCOMPARED = ("cg_residual",)


def assert_metric_matches(actual, reference: dict, name: str, err_msg: str = "") -> None:
    """``actual`` against ``reference[name]`` (the unsplit run's metrics), with the tolerance of its kind.

    The surrogate improvement L(new) - L(old) is the NPG step's first-order gain g^T dx = step_size * g^T F^-1 g
    minus a second-order loss of nearly the same size (measured: a gain of 0.066 leaving -0.0145), so the solve's
    relative error reaches it multiplied by that cancellation (2.4 % of itself on one CPU, 0.5 % of the gain).
    It is held to SOLVE_RTOL of the first-order gain instead of itself.
    """
    desired = np.asarray(reference[name])
    if name == "surrogate_improvement":
        gain = np.abs(np.asarray(reference["step_size"]) * np.asarray(reference["npg_g_finv_g"]))
        np.testing.assert_array_less(np.abs(np.asarray(actual) - desired), SOLVE_RTOL * gain + ATOL,
                                     err_msg=err_msg or name)
        return
    rtol = SOLVE_RTOL if name in SOLVE_METRICS else RTOL
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=ATOL, err_msg=err_msg or name)


CHILD = textwrap.dedent("""
    import json, sys
    import jax
    import numpy as np
    import dataclasses
    from mjx_irl import parallel, run
    from mjx_irl.rl.policy import PolicyConfig

    # TINY_POLICY: 6 -> 4 -> 2 (module docstring); patched where the CLI builds its TrainConfig
    built = run.train_config_of
    run.train_config_of = lambda options: dataclasses.replace(built(options), policy=PolicyConfig(hidden_sizes=(4,)))
    demos, out_dir = sys.argv[1], sys.argv[2]
    result = {"device_count": len(jax.devices())}
    # a 4-member sweep: beta in {0, 0.5} x seeds {0, 1} of the paper's method, built as the CLI builds it
    options = run.RunOptions(task="point_mass", method="ours", preset="cpu-smoke", iterations=1, num_envs=8,
                             checkpoint_every=2, seeds=(0, 1), sweep=(("beta", (0.0, 0.5)),), demos=demos)
    trainer = run.build_trainer(options, run.load_demo_set(options), None, None)
    (initial,) = trainer.initial_state()
    mesh = parallel.member_mesh(2)
    plain_step, sharded_step = jax.jit(trainer.step_chunk), parallel.jit_member_step(trainer.step_chunk, mesh)
    plain, sharded = initial, parallel.shard_members(initial, mesh)
    result["per_device_initial"] = sorted(parallel.members_per_device(sharded).values())
    plain_metrics, sharded_metrics = [], []
    for _ in range(1):
        plain, metrics = plain_step(plain)
        plain_metrics.append({k: np.asarray(v).tolist() for k, v in metrics.items()})
        sharded, metrics = sharded_step(sharded)
        sharded_metrics.append({k: np.asarray(v).tolist() for k, v in metrics.items()})
    result["metrics_replicated"] = all(v.sharding.is_fully_replicated for v in metrics.values())
    result["plain"], result["sharded"] = plain_metrics, sharded_metrics
    result["per_device_final"] = sorted(parallel.members_per_device(sharded).values())
    result["state_spec"] = sorted({tuple(leaf.sharding.spec) for leaf in jax.tree.leaves(sharded)})
    result["first_leaf_shards"] = [[shard.device.id, shard.index[0].start, shard.index[0].stop]
                                   for shard in jax.tree.leaves(sharded)[0].addressable_shards]
    result["max_state_difference"] = max(
        float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)), initial=0.0))
        for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(sharded)))

    # the CLI: 3 seeds on 2 devices (one padding member) against the single-device run
    for devices in ("1", "2"):
        status = run.main([*sys.argv[3:], "--method", "npg", "--iterations", "1", "--seeds", "0-2",
                           "--devices", devices, "--out", f"{out_dir}/devices{devices}"])
        result[f"cli_status_{devices}"] = status
    print("RESULT " + json.dumps(result))
""")


def _run_on_two_devices(script: str, tmp: Path) -> tuple[dict, str]:
    """Runs ``script`` (argv: demos, tmp, TINY...) on 2 simulated CPU devices; (its RESULT dict, its stderr)."""
    demos = point_mass_demos(tmp / "point_mass.npz")
    env = {**cache_env(), "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    completed = subprocess.run([sys.executable, "-c", script, str(demos), str(tmp), *TINY], cwd=REPO_ROOT, env=env,
                               capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr[-4000:]
    line = next(line for line in completed.stdout.splitlines() if line.startswith("RESULT "))
    return json.loads(line[len("RESULT "):]), completed.stderr


@pytest.fixture(scope="module")
def two_device_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("parallel")
    result, _ = _run_on_two_devices(CHILD, tmp)
    return result, tmp


def test_sharded_sweep_computes_what_the_unsharded_sweep_does(two_device_result):
    result, _ = two_device_result
    assert result["device_count"] == 2
    (plain,), (sharded,) = result["plain"], result["sharded"]
    assert plain.keys() == sharded.keys()
    for name in plain.keys() - set(UNCOMPARED):
        assert_metric_matches(sharded[name], plain, name)
    # the members differ (seeds; beta), so a mix-up of members could not pass for rounding
    for name in ("return_original", "mean_kl"):
        values = np.sort(np.asarray(plain[name]))
        assert len(set(np.round(values, 6))) >= 2 and np.max(np.diff(values)) > 10 * SOLVE_RTOL * np.max(values)
    # the new parameters: the NPG step of size ~1 is off by the solve's relative error at most
    assert result["max_state_difference"] < SOLVE_RTOL


def test_each_device_holds_its_share_of_the_members(two_device_result):
    result, _ = two_device_result
    assert result["per_device_initial"] == [2, 2]
    assert result["per_device_final"] == [2, 2]  # the step's output stays split by member
    assert result["state_spec"] == [["members"]]  # every leaf split along its leading (member) axis only
    assert sorted(result["first_leaf_shards"]) == [[0, 0, 2], [1, 2, 4]]  # members 0-1 on device 0, 2-3 on 1
    assert result["metrics_replicated"]


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]


def _final_metrics(run_dir: Path) -> dict[int, dict]:
    rows = _rows(run_dir)
    last = max(row["iteration"] for row in rows)
    return {row["seed"]: row for row in rows if row["iteration"] == last}


def test_cli_devices_flag_pads_the_members_and_matches_one_device(two_device_result):
    result, tmp = two_device_result
    assert result["cli_status_1"] == 0 and result["cli_status_2"] == 0
    one, two = tmp / "devices1", tmp / "devices2"
    assert json.loads((two / "config.json").read_text())["chunk_size"] == 4  # 3 seeds + 1 padding member
    single, split = _final_metrics(one), _final_metrics(two)
    assert sorted(split) == [0, 1, 2]  # the padding member is not reported
    for seed, row in single.items():
        for name in ("success_rate", "return_original", "value_loss", *SOLVE_METRICS):
            assert_metric_matches(split[seed][name], row, name, f"{seed} {name}")


ENV_SPLIT_CHILD = textwrap.dedent("""
    import dataclasses, json, sys
    import jax
    import numpy as np
    from mjx_irl import parallel, run, train
    from mjx_irl.rl.policy import PolicyConfig

    built = run.train_config_of  # TINY_POLICY, as above
    run.train_config_of = lambda options: dataclasses.replace(built(options), policy=PolicyConfig(hidden_sizes=(4,)))
    demos, out_dir = sys.argv[1], sys.argv[2]
    # one run of the paper's method (one member), 8 envs
    options = run.RunOptions(task="point_mass", method="ours", preset="cpu-smoke", iterations=1, num_envs=8,
                             checkpoint_every=2, seeds=(0,), demos=demos)
    demo_set = run.load_demo_set(options)
    mesh = parallel.env_mesh(2)
    plain = run.build_trainer(options, demo_set, None, None)
    split = run.build_trainer(options, demo_set, None, None, env_sharding=parallel.env_batch_sharding(mesh))
    (initial,) = plain.initial_state()
    _, plain_metrics = jax.jit(plain.step_chunk)(initial)
    split_state, split_metrics = parallel.jit_env_parallel_step(split.step_chunk, mesh)(
        jax.device_put(initial, parallel.replicated_sharding(mesh)))
    result = {"plain": {k: np.asarray(v).tolist() for k, v in plain_metrics.items()},
              "split": {k: np.asarray(v).tolist() for k, v in split_metrics.items()},
              "state_replicated": all(leaf.sharding.is_fully_replicated for leaf in jax.tree.leaves(split_state))}
    # where the rollout runs: (T, N, obs) observations, N split over the two devices
    policy = jax.tree.map(lambda x: x[0], initial.policy)
    collect = jax.jit(lambda p, k: train.collect_stage(split.config.train, split.env, p, k,
                                                       parallel.env_batch_sharding(mesh)))
    obs = collect(policy, jax.random.PRNGKey(0)).obs
    result["obs_shards"] = sorted([shard.device.id, shard.index[1].start, shard.index[1].stop]
                                  for shard in obs.addressable_shards)
    # the paper's method from its BC warm start (see the test for why not npg)
    for devices in ("1", "2"):
        result[f"cli_status_{devices}"] = run.main([*sys.argv[3:], "--method", "ours", "--demos", demos,
                                                   "--iterations", "1", "--seed", "0", "--num-envs", "8",
                                                   "--eval-episodes", "2", "--devices", devices,
                                                   "--out", f"{out_dir}/single{devices}"])
    try:
        result["cli_status_odd"] = run.main([*sys.argv[3:], "--method", "npg", "--iterations", "1", "--seed", "0",
                                             "--num-envs", "7", "--devices", "2", "--out", f"{out_dir}/odd"])
    except SystemExit as exit:  # usage errors leave through argparse's convention
        result["cli_status_odd"] = exit.code
    print("RESULT " + json.dumps(result))
""")


@pytest.fixture(scope="module")
def env_split_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("env_split")
    result, stderr = _run_on_two_devices(ENV_SPLIT_CHILD, tmp)
    return result, tmp, stderr


def test_single_run_splits_its_env_batch_and_computes_what_one_device_does(env_split_result):
    result, _, _ = env_split_result
    assert result["obs_shards"] == [[0, 0, 4], [1, 4, 8]]  # envs 0-3 simulated on device 0, 4-7 on device 1
    assert result["state_replicated"]  # parameters, optimiser states and buffers: a whole copy on each device
    plain, split = result["plain"], result["split"]
    assert plain.keys() == split.keys()
    for name in plain.keys() - set(UNCOMPARED):
        assert_metric_matches(split[name], plain, name)


def test_cli_single_run_on_two_devices_matches_one_device(env_split_result):
    """``--devices 2`` on one run of ``ours`` against ``--devices 1``, with 2 mean-action evaluation episodes
    beside the 8 sampled ones (the batch of 10 split 5 / 5).

    Not ``npg`` from scratch: there the tiny policy's Fisher matrix is so ill-conditioned that the split sums
    move the CG solution (measured, 8 envs: step size 0.1 % apart, the step's KL 0.056 vs 0.078), while
    ``ours`` starts from the BC warm start and agrees within SOLVE_RTOL.
    """
    result, tmp, stderr = env_split_result
    assert result["cli_status_1"] == 0 and result["cli_status_2"] == 0
    (single,), (split,) = (_rows(tmp / f"single{d}") for d in (1, 2))
    for name in ("success_rate", "return_original", "value_loss", "eval_success_rate", "eval_return_original",
                 *SOLVE_METRICS):
        assert_metric_matches(split[name], single, name)
    # 7 envs cannot be split over 2 devices: a one-line refusal, nothing written
    assert result["cli_status_odd"] == 2 and not (tmp / "odd").exists()
    assert "multiple of 2" in stderr


def test_chunk_rounding_against_hand_values():
    assert [parallel.chunk_size_for_devices(c, 2) for c in (1, 2, 3, 4, 5)] == [2, 2, 4, 4, 6]
    assert parallel.chunk_size_for_devices(5, 8) == 8
    assert [parallel.devices_for_chunk(c, 4) for c in (1, 2, 3, 4, 6, 7, 8)] == [1, 2, 3, 4, 3, 1, 4]


def test_initialize_distributed_reads_the_launcher_environment():
    calls = []
    record = lambda **kwargs: calls.append(kwargs)  # noqa: E731
    assert not parallel.maybe_initialize_distributed({}, record)
    assert not parallel.maybe_initialize_distributed({"SLURM_NTASKS": "1", "SLURM_STEP_NODELIST": "n1"}, record)
    assert calls == []
    assert parallel.maybe_initialize_distributed(
        {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}, record)
    assert calls == [{"coordinator_address": "10.0.0.1:1234", "num_processes": 2, "process_id": 1}]
    assert parallel.maybe_initialize_distributed({"SLURM_NTASKS": "4", "SLURM_STEP_NODELIST": "n[1-2]"}, record)
    assert calls[-1] == {}  # left to jax's SLURM auto-detection
    with pytest.raises(ValueError, match="JAX_PROCESS_ID"):
        parallel.maybe_initialize_distributed({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2"}, record)


def test_without_a_launcher_nothing_is_initialised():
    launcher = ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")
    environ = {name: value for name, value in os.environ.items() if name not in launcher}
    assert not parallel.maybe_initialize_distributed(environ)  # the real jax.distributed.initialize is not called
    assert not jax.distributed.is_initialized()
