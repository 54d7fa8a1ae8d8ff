"""``experiments/compare_runs.py``: the table's figures against numpy over hand-written run directories."""

import gzip
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_irl import run, runlog
import plot_layout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import compare_runs  # noqa: E402


def _run_dir(path: Path, method: str, success: np.ndarray, returns: np.ndarray,
             eval_success: np.ndarray | None, first_seed: int = 0) -> Path:
    """A run of ``success.shape[0]`` seeds (from ``first_seed``) and ``success.shape[1]`` iterations with these
    metrics (and the learned reward's correlation with the original return, which every run logs)."""
    seeds, iterations = success.shape
    run_dir = runlog.prepare_run_dir(path)
    seed_values = tuple(range(first_seed, first_seed + seeds))
    options = run.RunOptions(task="relocate", method=method, preset="paper", iterations=iterations, num_envs=200,
                             checkpoint_every=5, seeds=seed_values)
    runlog.write_config(run_dir, run.RunConfig(options=options, train=run.train_config_of(options),
                                               members=run.members_of(options), chunk_size=seeds))
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for t in range(iterations):
            metrics = {"success_rate": success[:, t], "return_original": returns[:, t],
                       compare_runs.CORRELATION_KEY: np.ones(seeds)}
            if eval_success is not None:
                metrics["eval_success_rate"] = eval_success[:, t]
            writer.write_batch(t, metrics, [{"config": "default", "seed": s} for s in seed_values])
    return run_dir.path


def test_the_table_reports_final_and_best_values_and_the_mean_action_column_when_every_run_has_it(tmp_path, capsys):
    rng = np.random.default_rng(0)
    success = rng.random((2, 3, 4)) * 0.5  # (runs, seeds, iterations)
    success[0, :, 2:] = 0.95  # run 0's seed mean first reaches 0.9 at its third iteration
    returns = rng.normal(size=(2, 3, 4)) * 10
    eval_success = rng.random((2, 3, 4)) * 0.5
    eval_success[1, :, 1:] = 0.92  # run 1's mean-action seed mean first reaches 0.9 at its second iteration
    dirs = [_run_dir(tmp_path / f"r{i}", "dapg", success[i], returns[i], eval_success[i]) for i in range(2)]
    out = tmp_path / "cmp"
    assert compare_runs.main([*map(str, dirs), "--out", str(out), "--label", "a", "--label", "b"]) == 0
    lines = (out / "table.md").read_text(encoding="utf-8").splitlines()
    assert "final success, mean actions" in lines[0] and (out / "curves.png").is_file()
    for i, label in enumerate("ab"):
        cells = [cell.strip() for cell in lines[2 + i].strip("|").split("|")]
        final, final_eval = success[i, :, -1], eval_success[i, :, -1]
        best = returns[i].max(axis=1)
        assert cells[:3] == [label, "3", "4"]
        assert cells[3] == f"{final.mean():.3f} ± {final.std():.3f}"
        assert cells[4] == f"{final_eval.mean():.3f} ± {final_eval.std():.3f}"
        assert cells[5] == f"{returns[i, :, -1].mean():.1f} ± {returns[i, :, -1].std():.1f}"
        assert cells[6] == f"{best.mean():.1f} ± {best.std():.1f}"
        assert cells[7] == ("3" if i == 0 else "not reached")
        assert cells[8] == ("not reached" if i == 0 else "2")

    # The same run archived (metrics.jsonl gzipped, as in experiments/runs/) gives the same table.
    first_table = (out / "table.md").read_text(encoding="utf-8")
    plain = dirs[0] / "metrics.jsonl"
    (dirs[0] / "metrics.jsonl.gz").write_bytes(gzip.compress(plain.read_bytes()))
    plain.unlink()
    assert compare_runs.main([*map(str, dirs), "--out", str(out), "--label", "a", "--label", "b",
                              "--overwrite"]) == 0
    assert (out / "table.md").read_text(encoding="utf-8") == first_table

    # --until 2: both runs taken at iterations 0-1 only, so the final values are those of iteration 1.
    assert compare_runs.main([*map(str, dirs), "--out", str(out), "--label", "a", "--label", "b", "--until", "2",
                              "--overwrite"]) == 0
    lines = (out / "table.md").read_text(encoding="utf-8").splitlines()
    for i, label in enumerate("ab"):
        cells = [cell.strip() for cell in lines[2 + i].strip("|").split("|")]
        assert cells[:3] == [label, "3", "2"]
        assert cells[3] == f"{success[i, :, 1].mean():.3f} ± {success[i, :, 1].std():.3f}"
        assert cells[6] == f"{returns[i, :, :2].max(axis=1).mean():.1f} ± {returns[i, :, :2].max(axis=1).std():.1f}"
        assert cells[7] == "not reached"  # run 0 reaches 0.9 only at its third iteration
    with pytest.raises(SystemExit) as exit_info:
        compare_runs.main([*map(str, dirs), "--out", str(out), "--until", "0", "--overwrite"])
    assert exit_info.value.code == 2 and "--until must be at least 1" in capsys.readouterr().err

    # A run without mean-action episodes (before --eval-episodes, or 0 of them): no such column for any run.
    dirs[1] = _run_dir(tmp_path / "old", "dapg", success[1], returns[1], None)
    assert compare_runs.main([*map(str, dirs), "--out", str(out), "--label", "a", "--label", "b",
                              "--overwrite"]) == 0
    lines = (out / "table.md").read_text(encoding="utf-8").splitlines()
    assert "mean actions" not in lines[0] and len(lines[2].strip("|").split("|")) == 7
    capsys.readouterr()


def test_the_correlation_panel_appears_only_where_every_run_learnt_a_reward(tmp_path, capsys):
    rng = np.random.default_rng(1)
    success, returns = rng.random((3, 4)), rng.normal(size=(3, 4))
    dapg = _run_dir(tmp_path / "dapg", "dapg", success, returns, rng.random((3, 4)))
    ours = _run_dir(tmp_path / "ours", "ours", success, returns, rng.random((3, 4)))
    airl = _run_dir(tmp_path / "airl", "airl", success, returns, rng.random((3, 4)))
    # 3 panels (success, return, mean-action success) fit one row; the correlation makes a fourth, a second row.
    for runs, panel_rows in (([dapg, ours], 1), ([ours, airl], 2)):
        out = tmp_path / f"cmp-{panel_rows}"
        assert compare_runs.main([*map(str, runs), "--out", str(out)]) == 0
        assert plot_layout.panel_rows(out / "curves.png") == panel_rows
    capsys.readouterr()


def test_runs_given_one_label_are_one_configurations_seeds_and_its_curve_stops_where_the_shortest_does(
        tmp_path, capsys):
    rng = np.random.default_rng(3)
    lengths = (6, 6, 3)  # three separately run seeds of airl, the last stopped after 3 iterations
    success = [rng.random((1, n)) * 0.5 for n in lengths]
    for seed in (0, 1):
        success[seed][0, 4] = 1.0  # past seed 2's end the two seeds still running reach 90 %, all three never do
    returns = [rng.normal(size=(1, n)) * 10 for n in lengths]
    dirs = [_run_dir(tmp_path / f"airl-s{seed}", "airl", success[seed], returns[seed], None, first_seed=seed)
            for seed in range(3)]
    dirs.append(_run_dir(tmp_path / "gail", "gail", rng.random((2, 6)), rng.normal(size=(2, 6)), None))
    out = tmp_path / "cmp"
    labels = ["--label", "airl"] * 3 + ["--label", "gail"]
    assert compare_runs.main([*map(str, dirs), "--out", str(out), *labels]) == 0
    lines = (out / "table.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) == 4  # header, rule, one row per label
    cells = [cell.strip() for cell in lines[2].strip("|").split("|")]
    final = np.array([s[0, -1] for s in success])  # each seed's own last iteration
    final_return = np.array([r[0, -1] for r in returns])
    best = np.array([r[0].max() for r in returns])
    assert cells == ["airl", "3", "3-6", f"{final.mean():.3f} ± {final.std():.3f}",
                     f"{final_return.mean():.1f} ± {final_return.std():.1f}", f"{best.mean():.1f} ± {best.std():.1f}",
                     "not reached"]
    assert lines[3].split("|")[1:4] == [" gail ", " 2 ", " 6 "]

    # Not one configuration: another method under the label, or a seed twice; and default labels never merge.
    bad = (([dirs[0], dirs[3]], ["--label", "x"] * 2, "the runs labelled x are relocate/airl and relocate/gail"),
           ([dirs[0], _run_dir(tmp_path / "again", "airl", success[0], returns[0], None)], ["--label", "x"] * 2,
            "two runs labelled x share seed 0"),
           (dirs[:2], [], "two runs share a label (relocate/airl, relocate/airl)"))
    for run_dirs, given, message in bad:
        with pytest.raises(SystemExit) as exit_info:
            compare_runs.main([*map(str, run_dirs), "--out", str(tmp_path / "bad"), *given])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
