"""Resume: a stopped or SIGKILLed run, resumed, equals the uninterrupted run bit for bit (CPU); sweeps are
vmapped members whose results equal separate runs, chunked with padding, summarised over seeds.

All runs are the paper's method ("ours") on the hidden point-mass task at 4 envs, so the modules share one
compiled training step through the persistent compilation cache.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_irl import checkpoint, run, runlog
from child_process import metrics_rows, wait_until
from test_run_cli import TINY, cache_env, call, point_mass_demos

ITERATIONS = 4


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return point_mass_demos(tmp_path_factory.mktemp("demos") / "point_mass.npz")


def ours(demos, out, *extra):
    return TINY + ["--demos", demos, "--checkpoint-every", "2", "--out", out, *extra]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, demos):
    """An uninterrupted run of ITERATIONS iterations (the reference of the resume tests)."""
    out = tmp_path_factory.mktemp("runs") / "uninterrupted"
    status = run.main([str(a) for a in ours(demos, out, "--iterations", ITERATIONS)])
    assert status == 0
    return out


def jsonl_rows(run_dir: Path) -> list[str]:
    return (run_dir / "metrics.jsonl").read_text().splitlines()


def final_state(run_dir: Path):
    """The newest checkpoint's state, restored with the template of the run's own trainer."""
    options, saved = run.load_run_config(run_dir)
    trainer = run.build_trainer(options, run.load_demo_set(options), None, saved["chunk_size"])
    return checkpoint.restore_latest(run_dir / "checkpoints", trainer.state_template())


def assert_same_state(a, b):
    assert a.step == b.step
    leaves_a, tree_a = jax.tree_util.tree_flatten(a.state)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b.state)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_stop_and_resume_equals_the_uninterrupted_run_bit_for_bit(tmp_path, demos, uninterrupted, capsys):
    out = tmp_path / "stopped"
    status, _, _ = call(ours(demos, out, "--iterations", 2), capsys)
    assert status == 0 and len(jsonl_rows(out)) == 2
    # As a run started before --cone and --eval-episodes existed: its config.json has no options.cone (resumed
    # as pyramidal) and no options.evaluation_episodes or train.evaluation_episodes (resumed as none); nor,
    # from before 2026-12-18, the nested train.npg.cg_initial_guess and train.bc.exploration_std or their flags.
    config = json.loads((out / "config.json").read_text())
    del config["options"]["cone"], config["options"]["evaluation_episodes"], config["train"]["evaluation_episodes"]
    del config["train"]["npg"]["cg_initial_guess"], config["train"]["bc"]["exploration_std"]
    del config["options"]["sim"], config["sim"]  # (before 2026-12-24's thirtieth session)
    for name in ("exploration_std", "min_log_std", "cg_initial_guess", "cg_iterations", "npg_step_size",
                 "discriminator_loss_threshold"):  # (the last one from before 2026-12-21's twentieth session)
        del config["options"][name]
    (out / "config.json").write_text(json.dumps(config))
    status, stdout, _ = call(["--resume", "--out", out, "--iterations", ITERATIONS], capsys)
    assert status == 0 and f"resuming {out} from iteration 2" in stdout
    # Every metric of every iteration, as written (JSON floats round-trip float32 exactly).
    assert jsonl_rows(out) == jsonl_rows(uninterrupted)
    assert_same_state(final_state(out), final_state(uninterrupted))
    assert json.loads((out / "config.json").read_text())["options"]["iterations"] == ITERATIONS
    # timing.json: one session per start, each with its own iterations' seconds
    sessions = json.loads((out / "timing.json").read_text())["sessions"]
    assert [(s["first_iteration"], len(s["iteration_seconds"])) for s in sessions] == [(0, 2), (2, 2)]
    assert all(s["setup_seconds"] > 0 and min(s["iteration_seconds"]) > 0 for s in sessions)
    assert "wall time " in stdout and "; 2 iterations at" in stdout
    # A run that is done resumes to nothing new and still reports.
    status, stdout, _ = call(["--resume", "--out", out], capsys)
    assert status == 0 and f"after {ITERATIONS} iterations: success rate" in stdout
    assert jsonl_rows(out) == jsonl_rows(uninterrupted)


def test_sigkill_mid_run_then_resume_equals_the_uninterrupted_run(tmp_path, demos, uninterrupted, capsys):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "mjx_irl.run", *map(str, ours(demos, out, "--iterations", ITERATIONS)),
               "--sleep-per-iteration", "2"]
    process = subprocess.Popen(command, env=cache_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_until(process, (out / "checkpoints" / "step_00000002" / "manifest.json").exists, 300, "checkpoint")
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    assert not (out / "checkpoints" / f"step_{ITERATIONS:08d}").exists()  # it really died mid-run
    status, _, _ = call(["--resume", "--out", out], capsys)
    assert status == 0
    assert jsonl_rows(out) == jsonl_rows(uninterrupted)
    assert_same_state(final_state(out), final_state(uninterrupted))


def test_sigterm_saves_the_last_completed_iteration_and_the_plots_then_resume_equals(tmp_path, demos,
                                                                                      uninterrupted, capsys):
    """SIGTERM (a scheduler's notice; Ctrl-C takes the same path) between checkpoints loses no iteration."""
    out = tmp_path / "terminated"
    command = [sys.executable, "-m", "mjx_irl.run", *map(str, ours(demos, out, "--iterations", ITERATIONS)),
               "--checkpoint-every", str(ITERATIONS), "--sleep-per-iteration", "2"]
    process = subprocess.Popen(command, env=cache_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_until(process, lambda: metrics_rows(out) == 3, 300, "third iteration")
        os.kill(process.pid, signal.SIGTERM)
        stderr = process.communicate(timeout=120)[1].decode()
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr[-2000:]
    last_line = stderr.strip().splitlines()[-1]
    assert last_line.startswith("error: interrupted after 3 of 4 iterations") and "--resume --out" in last_line
    # Saved although 3 is not a multiple of --checkpoint-every.
    assert sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.startswith("step_")) == ["step_00000003"]
    assert (out / "plots" / "curves.png").stat().st_size > 0
    status, stdout, _ = call(["--resume", "--out", out], capsys)
    assert status == 0 and f"resuming {out} from iteration 3" in stdout
    assert jsonl_rows(out) == jsonl_rows(uninterrupted)
    assert_same_state(final_state(out), final_state(uninterrupted))


# --------------------------------------------------------------------------------------------------
# sweeps


BETAS, SEEDS = (0.0, 0.5), (0, 1)
COMPARED = ("success_rate", "return_original", "return_learned", "discriminator_loss",
            "discriminator_accuracy_expert", "discriminator_accuracy_policy", "discriminator_accuracy_noise",
            "reward_norm_mean", "reward_norm_std", "policy_kl", "value_loss", "num_noise_samples")
SWEEP_ITERATIONS = 2


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, demos):
    """beta in BETAS x seeds SEEDS = 4 members in chunks of 3 (the second chunk padded), one compiled step."""
    out = tmp_path_factory.mktemp("runs") / "sweep"
    status = run.main([str(a) for a in ours(demos, out, "--iterations", SWEEP_ITERATIONS, "--sweep",
                                            "beta=" + ",".join(map(str, BETAS)), "--seeds", "0-1",
                                            "--sweep-chunk", "3")])
    assert status == 0
    return out


def test_sweep_members_equal_separate_runs_and_the_table_summarises_seeds(tmp_path, demos, sweep, capsys):
    config = json.loads((sweep / "config.json").read_text())
    assert config["chunk_size"] == 3 and len(config["members"]) == 4
    npg_step_size = config["train"]["npg"]["normalized_step_size"]
    rows = runlog.read_metrics(sweep / "metrics.jsonl")
    assert [(r["iteration"], r["config"], r["seed"]) for r in rows] == [
        (i, f"beta={beta!r}", seed) for i in range(SWEEP_ITERATIONS) for beta in BETAS for seed in SEEDS]
    by_member = {(r["iteration"], r["config"], r["seed"]): r for r in rows}
    # beta really differs between members: the normaliser moves only with beta > 0.
    assert by_member[(0, "beta=0.0", 0)]["reward_norm_mean"] == 0.0
    assert by_member[(0, "beta=0.5", 0)]["reward_norm_mean"] != 0.0

    for beta in BETAS:
        for seed in SEEDS:
            out = tmp_path / f"beta{beta}-seed{seed}"
            status, _, _ = call(ours(demos, out, "--iterations", SWEEP_ITERATIONS, "--beta", beta, "--seed", seed),
                                capsys)
            assert status == 0
            for single in runlog.read_metrics(out / "metrics.jsonl"):
                member = by_member[(single["iteration"], f"beta={beta!r}", seed)]
                # Iteration 0 starts from the same state: the vmapped and the unbatched program agree to
                # rounding. Later, their rounding differences have passed through an NPG step whose direction,
                # with 200 samples for ~1.4K policy weights (a rank-deficient Fisher, CG residual ~1e-2), is
                # sensitive to them (measured: ~3e-3 relative in the KL after one step), and accuracies may
                # flip a sample (1/392 of the expert set). An accuracy may flip one sample at iteration 0 too: the
                # vmapped step runs the fit inside a branch (train.cond_per_member), which XLA fuses differently
                # from the unbatched program, and a logit within rounding of 0 can change sign (seen: expert
                # accuracy 0.5765 vs 0.5740 while the fit's loss agreed to 1e-5).
                rtol, atol = (1e-5, 1e-6) if single["iteration"] == 0 else (2e-2, 1e-2)
                for name in COMPARED:
                    one_sample = 1.01 / 392 if name.startswith("discriminator_accuracy") else 0.0
                    # The KL of a later iteration's own NPG step is the one figure that comes out of that step's
                    # CG (10 iterations, unconverged on this rank-deficient Fisher), and it is chaotic in its
                    # inputs: measured (2026-12-21, CPU, beta 0 seed 1, iteration 1) a 4e-6 relative difference
                    # in the discriminator loss gave CG residuals 0.053 vs 0.0074 and KLs 0.0545 vs 0.0414
                    # (24 %). Both steps are still NPG steps of about the normalised size, which is what this
                    # bound checks; the policy a step produces is compared (at 2e-2) through the next
                    # iteration's figures, for every step but the last.
                    if name == "policy_kl" and single["iteration"] > 0:
                        assert 0.2 * npg_step_size < member[name] < 2 * npg_step_size, member[name]
                        np.testing.assert_allclose(member[name], single[name], rtol=0.5, err_msg=name)
                        continue
                    np.testing.assert_allclose(member[name], single[name], rtol=rtol, atol=max(atol, one_sample),
                                               err_msg=name)

    # The table: mean and (population) std over the seeds of each configuration's final values.
    with open(sweep / "plots" / "summary.csv", newline="") as file:
        table = list(csv.DictReader(file))
    assert [(row["configuration"], row["n_seeds"]) for row in table] == [(f"beta={beta!r}", "2") for beta in BETAS]
    for row, beta in zip(table, BETAS):
        for key in ("success_rate", "return_original"):
            finals = [by_member[(SWEEP_ITERATIONS - 1, f"beta={beta!r}", seed)][key] for seed in SEEDS]
            np.testing.assert_allclose([float(row[f"{key}_mean"]), float(row[f"{key}_std"])],
                                       [np.mean(finals), np.std(finals)], rtol=1e-6, err_msg=key)
    assert (sweep / "plots" / "summary.md").is_file() and (sweep / "plots" / "sweep.png").stat().st_size > 0


def test_sweep_resume_equals_the_uninterrupted_sweep(tmp_path, demos, sweep, capsys):
    out = tmp_path / "sweep"
    argv = ours(demos, out, "--sweep", "beta=" + ",".join(map(str, BETAS)), "--seeds", "0-1", "--sweep-chunk", "3")
    status, _, _ = call(argv + ["--iterations", 1], capsys)
    assert status == 0
    status, _, _ = call(["--resume", "--out", out, "--iterations", SWEEP_ITERATIONS], capsys)
    assert status == 0
    assert jsonl_rows(out) == jsonl_rows(sweep)


def test_all_members_export_holds_each_members_checkpointed_policy_and_reward(tmp_path, sweep, capsys):
    """``export --all-members`` of the padded 4-member sweep: member I's export holds member I's slice of the
    newest checkpoint (member 3 sits alone in the second chunk), labelled with its configuration and seed."""
    from mjx_irl import export
    from mjx_irl.rl.policy import policy_to_numpy

    status, stdout, _ = call([sweep, "--all-members", "--out", tmp_path / "exports"], capsys, module=export)
    assert status == 0 and stdout.count("exported the policy and reward") == 4
    members = json.loads((sweep / "config.json").read_text())["members"]
    restored = final_state(sweep)
    for index, member in enumerate(members):
        policy, reward, spec = export.load_export(tmp_path / "exports" / f"member{index}")
        chunk, slot = divmod(index, 3)
        state = jax.tree.map(lambda x: x[slot], restored.state[chunk])
        assert spec["source"]["member"] == index and spec["source"]["iteration"] == restored.step
        ((name, beta),) = member["values"]
        assert name == "beta"
        assert (spec["source"]["configuration"], spec["source"]["seed"]) == (f"beta={beta!r}", member["seed"])
        expected, written = policy_to_numpy(state.policy), policy_to_numpy(policy)
        assert sorted(expected) == sorted(written)
        for key in expected:
            np.testing.assert_array_equal(written[key], expected[key], err_msg=key)
        # The normaliser moved with beta only (beta=0.0 members keep mu = 0), so the members' rewards differ.
        assert (float(reward.reward_normalizer.mean) == 0.0) == (beta == 0.0)
        np.testing.assert_array_equal(np.asarray(reward.reward_normalizer.mean),
                                      np.asarray(state.irl.reward.reward_normalizer.mean))
