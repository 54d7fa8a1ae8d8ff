"""Run directories, config JSON, metrics files, TensorBoard events, plots, sweep tables, progress."""

from __future__ import annotations

import csv
import dataclasses
import enum
import gzip
import io
import json
import struct
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from mjx_irl import runlog
from mjx_irl.cli import UsageError


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.relative_to(directory).as_posix(): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------------------------------
# run directory


def test_prepare_run_dir_fresh_refuse_resume_overwrite(tmp_path):
    out = tmp_path / "nested" / "run"
    fresh = runlog.prepare_run_dir(out)
    assert fresh.path == out and out.is_dir() and not fresh.resumed and fresh.moved_aside is None
    assert runlog.prepare_run_dir(out).path == out  # still empty: fine
    assert not runlog.prepare_run_dir(out, resume=True).resumed  # nothing to resume: a fresh run

    (out / "metrics.jsonl").write_text('{"iteration": 0}\n')
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "x").write_text("state")
    before = _snapshot(out)
    with pytest.raises(UsageError, match="is not empty; pass --resume .* or --overwrite"):
        runlog.prepare_run_dir(out)
    with pytest.raises(UsageError, match="exclude each other"):
        runlog.prepare_run_dir(out, resume=True, overwrite=True)
    assert _snapshot(out) == before and sorted(p.name for p in out.parent.iterdir()) == ["run"]

    resumed = runlog.prepare_run_dir(out, resume=True)
    assert resumed.resumed and _snapshot(out) == before

    overwritten = runlog.prepare_run_dir(out, overwrite=True)
    assert overwritten.path == out and list(out.iterdir()) == []
    aside = overwritten.moved_aside
    assert aside.parent == out.parent and aside.name.startswith("run.old-") and _snapshot(aside) == before
    (out / "again").write_text("y")
    second = runlog.prepare_run_dir(out, overwrite=True)  # same second: a distinct name, nothing lost
    assert second.moved_aside != aside and _snapshot(second.moved_aside) == {"again": b"y"}
    assert _snapshot(aside) == before


def test_prepare_run_dir_rejects_a_file_and_creates_nothing(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    with pytest.raises(UsageError, match="is not a directory"):
        runlog.prepare_run_dir(a_file)
    with pytest.raises(UsageError, match="exclude each other"):
        runlog.prepare_run_dir(tmp_path / "new", resume=True, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


# --------------------------------------------------------------------------------------------------
# config


class _Mode(enum.Enum):
    DAPG = "dapg"


@dataclasses.dataclass(frozen=True)
class _Inner:
    hidden_sizes: tuple[int, ...] = (32, 32)
    step_size: np.float32 = np.float32(0.25)


@dataclasses.dataclass(frozen=True)
class _Config:
    inner: _Inner = _Inner()
    seeds: tuple[int, ...] = (0, 1)
    count: np.int64 = np.int64(7)
    weights: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.5, 2.0], np.float32))
    demos: Path = Path("../shared/demos/door.npz")
    mode: _Mode = _Mode.DAPG
    flag: np.bool_ = np.bool_(True)
    nothing: None = None
    sweep: tuple[tuple[str, tuple[float, ...]], ...] = (("beta", (0.1, 0.2)),)


def test_config_json_round_trip_and_differences(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    data = runlog.write_config(run_dir, _Config())
    expected = {
        "inner": {"hidden_sizes": [32, 32], "step_size": 0.25},
        "seeds": [0, 1],
        "count": 7,
        "weights": [1.5, 2.0],
        "demos": "../shared/demos/door.npz",
        "mode": "dapg",
        "flag": True,
        "nothing": None,
        "sweep": [["beta", [0.1, 0.2]]],
    }
    assert data == expected
    assert json.loads(run_dir.config_json.read_text()) == expected
    assert type(data["count"]) is int and type(data["flag"]) is bool and type(data["inner"]["step_size"]) is float

    changed = runlog.config_to_json(dataclasses.replace(_Config(), inner=_Inner(hidden_sizes=(64,)), seeds=(0,)))
    assert runlog.config_differences(expected, changed) == ["inner.hidden_sizes", "seeds"]
    assert runlog.config_differences(expected, {**expected, "extra": 1}) == ["extra"]
    assert runlog.config_differences(expected, expected) == []

    @dataclasses.dataclass(frozen=True)
    class Bad:
        inner: dict = dataclasses.field(default_factory=lambda: {"fn": object()})

    with pytest.raises(TypeError, match=r"config\.inner\.fn: cannot write object"):
        runlog.config_to_json(Bad())
    with pytest.raises(TypeError, match="dataclass instance"):
        runlog.config_to_json({"a": 1})


# --------------------------------------------------------------------------------------------------
# metrics files


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def test_metrics_writer_rows_columns_and_types(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    losses = np.array([0.7, 0.65, 1 / 3], np.float32)
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for i, loss in enumerate(losses):
            # deliberately unsorted keys, jax-like 0-d arrays, ints and bools
            metrics = {"z_success": np.bool_(i == 2), "discriminator_loss": np.asarray(loss), "env_steps": np.int64(100 * i)}
            writer.write(i, metrics)
    rows = [json.loads(line) for line in run_dir.metrics_jsonl.read_text().splitlines()]
    assert [list(row) for row in rows] == [["iteration", "discriminator_loss", "env_steps", "z_success"]] * 3
    for i, row in enumerate(rows):
        assert row["iteration"] == i and row["env_steps"] == 100 * i and row["z_success"] is (i == 2)
        assert row["discriminator_loss"] == float(losses[i])  # exact: float32 -> float64 is lossless
    header, csv_rows = _read_csv(run_dir.metrics_csv)
    assert header == ["iteration", "discriminator_loss", "env_steps", "z_success"]
    assert [np.float32(float(r["discriminator_loss"])) for r in csv_rows] == list(losses)
    assert [r["z_success"] for r in csv_rows] == ["False", "False", "True"]


def test_metrics_writer_new_metric_warns_and_bad_input_raises(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        writer.write(0, {"a": 1.0})
        with pytest.warns(UserWarning, match="'b' is not a column"):
            writer.write(1, {"a": 2.0, "b": 3.0})
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # warned once only
            writer.write(2, {"b": 4.0})
        with pytest.raises(ValueError, match="use write_batch"):
            writer.write(3, {"a": np.ones(2)})
        with pytest.raises(ValueError, match="reserved 'iteration'"):
            writer.write(3, {"iteration": 1.0})
        with pytest.raises(ValueError, match=r"\['seed'\]"):
            writer.write(3, {"seed": 1.0}, {"seed": 0})
    assert [json.loads(line) for line in run_dir.metrics_jsonl.read_text().splitlines()] == [
        {"iteration": 0, "a": 1.0},
        {"iteration": 1, "a": 2.0, "b": 3.0},
        {"iteration": 2, "b": 4.0},
    ]
    assert run_dir.metrics_csv.read_text() == "iteration,a\n0,1.0\n1,2.0\n2,\n"


def test_metrics_writer_resume_truncates_rows_past_checkpoint(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for i in range(5):
            writer.write(i, {"loss": np.float32(1.0 / (i + 1))})
    full_jsonl, full_csv = run_dir.metrics_jsonl.read_text(), run_dir.metrics_csv.read_text()
    # a SIGKILL in the middle of iteration 5's row
    with open(run_dir.metrics_jsonl, "a") as f:
        f.write('{"iteration": 5, "lo')
    with open(run_dir.metrics_csv, "a") as f:
        f.write("5,0.1")

    with runlog.MetricsWriter(run_dir, completed_iterations=3, tensorboard=False) as writer:
        assert run_dir.metrics_jsonl.read_text() == "".join(full_jsonl.splitlines(True)[:3])
        assert run_dir.metrics_csv.read_text() == "".join(full_csv.splitlines(True)[:4])  # header + 3 rows
        for i in range(3, 5):
            writer.write(i, {"loss": np.float32(1.0 / (i + 1))})
    assert run_dir.metrics_jsonl.read_text() == full_jsonl
    assert run_dir.metrics_csv.read_text() == full_csv

    with runlog.MetricsWriter(run_dir, completed_iterations=0, tensorboard=False) as writer:
        writer.write(0, {"other": 1})  # nothing survived, so the header is redefined
    assert run_dir.metrics_csv.read_text() == "iteration,other\n0,1\n"


def test_write_batch_and_read_metrics(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    labels = [{"config": "beta=0.1", "seed": 0}, {"config": "beta=0.1", "seed": 1}, {"config": "beta=0.5", "seed": 0}]
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        writer.write_batch(0, {"loss": np.array([1.0, 2.0, 3.0], np.float32)}, labels)
        with pytest.raises(ValueError, match=r"expected \(3,\)"):
            writer.write_batch(1, {"loss": np.ones((3, 2))}, labels)
    rows = runlog.read_metrics(run_dir.metrics_jsonl)
    assert rows == [{"iteration": 0, **label, "loss": value} for label, value in zip(labels, [1.0, 2.0, 3.0])]
    header, csv_rows = _read_csv(run_dir.metrics_csv)
    assert header == ["iteration", "config", "seed", "loss"] and csv_rows[2]["config"] == "beta=0.5"


def test_an_archived_gzipped_metrics_file_reads_like_the_plain_one(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    labels = [{"config": "default", "seed": 0}, {"config": "default", "seed": 1}]
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for t in range(3):
            writer.write_batch(t, {"success_rate": np.array([0.1 * t, 0.2 * t])}, labels)
    assert runlog.metrics_file(run_dir.path) == run_dir.metrics_jsonl
    plain = runlog.read_metrics(run_dir.metrics_jsonl)
    archived = tmp_path / "archived"
    archived.mkdir()
    # What ``gzip -n`` writes, with an unfinished last line as a SIGKILL leaves it (skipped, as in plain files).
    with gzip.open(archived / "metrics.jsonl.gz", "wb") as f:
        f.write(run_dir.metrics_jsonl.read_bytes() + b'{"iteration": 3, "config": "def')
    assert runlog.metrics_file(archived) == archived / "metrics.jsonl.gz"
    assert runlog.read_metrics(archived / "metrics.jsonl.gz") == plain and len(plain) == 6
    assert runlog.metrics_file(tmp_path) is None


def _tensorboard_scalars(logdir: Path) -> tuple[list[tuple[str, int, float]], list[int]]:
    """(tag, step, value) of every scalar, and the steps of SessionLog START events, by reading
    the TFRecord framing (u64 length, u32 crc, payload, u32 crc) of every event file."""
    from tensorboardX.proto.event_pb2 import Event, SessionLog

    scalars, starts = [], []
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data, offset = path.read_bytes(), 0
        while offset < len(data):
            (length,) = struct.unpack_from("<Q", data, offset)
            event = Event.FromString(data[offset + 12 : offset + 12 + length])
            offset += 12 + length + 4
            if event.HasField("session_log") and event.session_log.status == SessionLog.START:
                starts.append(event.step)
            for value in event.summary.value:
                scalars.append((value.tag, event.step, value.simple_value))
    return scalars, starts


def test_tensorboard_events_and_purge_on_resume(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    with runlog.MetricsWriter(run_dir) as writer:
        writer.write(0, {"loss": 0.5})
        with pytest.warns(UserWarning, match="not a column"):  # labels the first row did not have
            writer.write(1, {"loss": 0.25}, {"config": "beta=0.1", "seed": 2})
    scalars, starts = _tensorboard_scalars(run_dir.tensorboard_dir)
    # tensorboardX replaces '=' and ',' in tags by '_'
    assert scalars == [("loss", 0, 0.5), ("loss/config_beta_0.1/seed_2", 1, 0.25)] and starts == []
    with runlog.MetricsWriter(run_dir, completed_iterations=1) as writer:
        writer.write(1, {"loss": 0.125})
    scalars, starts = _tensorboard_scalars(run_dir.tensorboard_dir)
    assert ("loss", 1, 0.125) in scalars and starts == [1]  # TensorBoard hides older events at step >= 1


def test_missing_tensorboardx_warns_and_continues(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # makes `import tensorboardX` fail
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    with pytest.warns(UserWarning, match="tensorboardX is not installed"):
        writer = runlog.MetricsWriter(run_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        writer.write(0, {"loss": 1.0})
        writer.write(1, {"loss": 2.0})
    writer.close()
    assert len(runlog.read_metrics(run_dir.metrics_jsonl)) == 2 and not run_dir.tensorboard_dir.exists()


# --------------------------------------------------------------------------------------------------
# sweeps: curves, plots, table


def _sweep_values():
    """values[config, seed, iteration] of two metrics, for 2 configurations x 3 seeds x 6 iterations."""
    rng = np.random.default_rng(0)
    success = rng.uniform(size=(2, 3, 6)).astype(np.float32)
    loss = rng.normal(size=(2, 3, 6)).astype(np.float32)
    return ["beta=0.1", "beta=0.5"], success, loss


def _write_sweep(run_dir: runlog.RunDir):
    configs, success, loss = _sweep_values()
    labels = [{"config": c, "seed": s} for c in configs for s in range(3)]
    with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
        for t in range(6):
            writer.write_batch(t, {"success_rate": success[:, :, t].ravel(), "loss": loss[:, :, t].ravel()}, labels)
    return configs, success, loss


def test_aggregate_curves_match_numpy_over_seeds(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    configs, success, _ = _write_sweep(run_dir)
    rows = runlog.read_metrics(run_dir.metrics_jsonl)
    curves = runlog.aggregate_curves(rows, "success_rate", group_by="config")
    assert list(curves) == configs
    for c, config in enumerate(configs):
        values = success[c].astype(np.float64)  # (seeds, iterations)
        np.testing.assert_array_equal(curves[config].iterations, np.arange(6))
        np.testing.assert_allclose(curves[config].mean, values.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(curves[config].std, values.std(axis=0), rtol=1e-12)
        np.testing.assert_array_equal(curves[config].count, np.full(6, 3))
    pooled = runlog.aggregate_curves(rows, "success_rate", group_by=None, ddof=1)
    np.testing.assert_allclose(pooled["all"].std, success.reshape(6, 6).std(axis=0, ddof=1), rtol=1e-6)
    assert runlog.aggregate_curves(rows, "absent") == {}


def test_plot_sweep_and_curves_write_pngs(tmp_path):
    from matplotlib.image import imread

    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    configs, _, loss = _write_sweep(run_dir)
    out = run_dir.plots_dir / "sweep.png"
    drawn = runlog.plot_sweep(run_dir.metrics_jsonl, out, ["success_rate", "loss", "absent", "success_rate"])
    image = imread(out)
    assert image.shape[:2] == (2 * 320, 3 * 450)  # 2x3 panels of 4.5x3.2 inches at 100 dpi
    assert image.reshape(-1, image.shape[-1]).std(axis=0).max() > 0.05  # something was drawn
    np.testing.assert_allclose(drawn["loss"][configs[1]].mean, loss[1].astype(np.float64).mean(axis=0), rtol=1e-12)
    assert drawn["absent"] == {}

    single = tmp_path / "single"
    single_dir = runlog.prepare_run_dir(single)
    with runlog.MetricsWriter(single_dir, tensorboard=False) as writer:
        for t in range(4):
            writer.write(t, {"loss": float(t) ** 2})
    curves = runlog.plot_curves(single_dir.metrics_jsonl, single / "curves.png", ["loss"])
    np.testing.assert_array_equal(curves["loss"].mean, [0.0, 1.0, 4.0, 9.0])
    assert imread(single / "curves.png").shape[:2] == (320, 450)


def test_saved_figures_are_palette_pngs_that_look_like_the_rendered_figure(tmp_path):
    """``save_figure_atomically`` writes a 256-colour palette PNG (a third of RGBA's bytes, for the GPU machine's
    carry cap); decoded, it matches the figure as Agg renders it except for colours the palette rounds."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    figure = Figure(figsize=(4.5, 3.2))
    axis = figure.add_subplot()
    x = np.linspace(0, 1, 200)
    for shift in range(6):  # six lines with shaded bands, as in a sweep's curves
        axis.plot(x, np.sin(6 * x + shift) + shift, label=f"config {shift}")
        axis.fill_between(x, np.sin(6 * x + shift) + shift - 0.3, np.sin(6 * x + shift) + shift + 0.3, alpha=0.2)
    axis.legend()
    canvas = FigureCanvasAgg(figure)
    figure.set_dpi(100)
    canvas.draw()
    rendered = np.asarray(canvas.buffer_rgba())[..., :3].astype(np.int16)
    out = tmp_path / "plots" / "figure.png"
    runlog.save_figure_atomically(figure, out)
    with Image.open(out) as image:
        assert image.mode == "P" and image.size == (450, 320)
        decoded = np.asarray(image.convert("RGB")).astype(np.int16)
    error = np.abs(decoded - rendered).max(axis=-1)
    # measured (2026-12-24): mean 0.39, 99th percentile 11 of 255, the largest at anti-aliased edges
    assert error.mean() < 1.0 and np.percentile(error, 99) < 16, (error.mean(), np.percentile(error, 99))
    assert sorted(p.name for p in out.parent.iterdir()) == ["figure.png"]  # no temporary file left


def test_line_colors_distinct_beyond_the_default_cycle():
    import matplotlib

    default_cycle = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    assert len(default_cycle) == 10  # why line_colors exists: an 11th line would repeat the first colour
    assert runlog.line_colors(10) == [None] * 10
    for count in (11, 12, 20):
        colors = runlog.line_colors(count)
        assert len(colors) == count and len(set(colors)) == count
    assert len(set(runlog.line_colors(21))) == 20  # tab20 has 20: the 21st line repeats the first


def test_summary_table_mean_std_over_seeds(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    configs, success, loss = _write_sweep(run_dir)
    table = runlog.summary_table(run_dir.metrics_jsonl, tmp_path / "t.csv", ["success_rate", "loss"], last_n=2)
    # reference: each seed's mean over its last 2 iterations, then mean/std over the 3 seeds
    for entry, s_values, l_values, config in zip(table, success, loss, configs):
        s_scores = s_values[:, -2:].astype(np.float64).mean(axis=1)
        l_scores = l_values[:, -2:].astype(np.float64).mean(axis=1)
        assert entry["configuration"] == config and entry["n_seeds"] == 3
        np.testing.assert_allclose(
            [entry["success_rate_mean"], entry["success_rate_std"], entry["loss_mean"], entry["loss_std"]],
            [s_scores.mean(), s_scores.std(), l_scores.mean(), l_scores.std()],
            rtol=1e-12,
        )
    header, csv_rows = _read_csv(tmp_path / "t.csv")
    assert header == ["configuration", "n_seeds", "success_rate_mean", "success_rate_std", "loss_mean", "loss_std"]
    assert [float(r["loss_std"]) for r in csv_rows] == [e["loss_std"] for e in table]

    runlog.summary_table(run_dir.metrics_jsonl, tmp_path / "t.md", ["success_rate"], last_n=2, precision=2)
    lines = (tmp_path / "t.md").read_text().splitlines()
    first = table[0]
    assert lines[0] == "| configuration | seeds | success_rate |"
    assert lines[2] == f"| beta=0.1 | 3 | {first['success_rate_mean']:.2f} ± {first['success_rate_std']:.2f} |"
    with pytest.raises(ValueError, match=".md or .csv"):
        runlog.summary_table(run_dir.metrics_jsonl, tmp_path / "t.txt", ["loss"])

    # score="max": each seed's best iteration (Orbik et al.'s Table I), then mean/std over the seeds
    best = runlog.summary_table(run_dir.metrics_jsonl, tmp_path / "m.csv", ["loss"], score="max")
    for entry, l_values in zip(best, loss):
        l_scores = l_values.astype(np.float64).max(axis=1)
        np.testing.assert_allclose([entry["loss_mean"], entry["loss_std"]], [l_scores.mean(), l_scores.std()],
                                   rtol=1e-12)
    nan_run = runlog.prepare_run_dir(tmp_path / "diverged")
    with runlog.MetricsWriter(nan_run, tensorboard=False) as writer:
        for t, value in enumerate([1.0, 3.0, float("nan")]):
            writer.write(t, {"loss": value})
    (entry,) = runlog.summary_table(nan_run.metrics_jsonl, tmp_path / "n.csv", ["loss"], score="max")
    assert entry["loss_mean"] == 3.0
    with pytest.raises(ValueError, match="'last' or 'max'"):
        runlog.summary_table(run_dir.metrics_jsonl, tmp_path / "m.csv", ["loss"], score="min")


def test_summary_table_over_separate_runs_counts_each_file_as_a_seed(tmp_path):
    paths = []
    for seed, final in enumerate([0.2, 0.6]):
        run_dir = runlog.prepare_run_dir(tmp_path / f"seed{seed}")
        with runlog.MetricsWriter(run_dir, tensorboard=False) as writer:
            writer.write(0, {"success_rate": 0.0})
            writer.write(1, {"success_rate": final})
        paths.append(run_dir.metrics_jsonl)
    (entry,) = runlog.summary_table(paths, tmp_path / "t.csv", ["success_rate"], group_by=None)
    assert entry["n_seeds"] == 2
    np.testing.assert_allclose([entry["success_rate_mean"], entry["success_rate_std"]], [0.4, 0.2], rtol=1e-12)


def test_timing_record_keeps_sessions_and_the_summary_reads_the_last(tmp_path):
    run_dir = runlog.prepare_run_dir(tmp_path / "run")
    assert runlog.timing_summary(run_dir) is None
    first = runlog.TimingRecord(run_dir, setup_seconds=12.0, first_iteration=0, env_steps_per_iteration=1000)
    first.iteration_done()
    first.iteration_done()
    runlog.TimingRecord(run_dir, setup_seconds=3.0, first_iteration=2, env_steps_per_iteration=1000)
    sessions = json.loads(run_dir.timing_json.read_text())["sessions"]
    assert [(s["setup_seconds"], s["first_iteration"], len(s["iteration_seconds"])) for s in sessions] == [
        (12.0, 0, 2), (3.0, 2, 0)]
    assert runlog.timing_summary(run_dir) == "wall time 0:00:03 (setup and compilation 3 s)"
    sessions[-1]["iteration_seconds"] = [1.0, 3.0]
    run_dir.timing_json.write_text(json.dumps({"sessions": sessions}))
    assert runlog.timing_summary(run_dir) == (
        "wall time 0:00:07 (setup and compilation 3 s; 2 iterations at 2.00 s each, 500 env steps/s)")
    sessions[-1]["iteration_seconds"] = [4.0]
    run_dir.timing_json.write_text(json.dumps({"sessions": sessions}))
    assert runlog.timing_summary(run_dir) == (
        "wall time 0:00:07 (setup and compilation 3 s; 1 iteration at 4.00 s each, 250 env steps/s)")


# --------------------------------------------------------------------------------------------------
# progress


class _Clock:
    def __init__(self, times):
        self._times = iter(times)

    def __call__(self):
        return next(self._times)


def test_progress_plain_lines_when_not_a_terminal():
    stream = io.StringIO()
    clock = _Clock([10.0, 12.0, 14.0, 15.0])
    progress = runlog.Progress(6, initial_iteration=2, env_steps_per_iteration=1000, stream=stream, log_every=2, clock=clock)
    metrics = {"success_rate": np.array([0.25, 0.75]), "discriminator_loss": np.float32(0.693), "other": 1.0}
    for completed in (3, 4, 5, 6):
        progress.update(completed, metrics)
    progress.close()
    # rates are measured from the first update (iteration 3 at t=10): 1 it / 2 s, then 2 it / 4 s, then 3 it / 5 s
    assert stream.getvalue().splitlines() == [
        "iteration 4/6 | env_steps/s 500 | success 0.5 | disc_loss 0.693 | ETA 0:00:04",
        "iteration 6/6 | env_steps/s 600 | success 0.5 | disc_loss 0.693 | ETA 0:00:00",
    ]


def test_progress_of_a_one_iteration_run_has_no_rate_yet():
    stream = io.StringIO()
    progress = runlog.Progress(1, env_steps_per_iteration=1000, stream=stream, clock=_Clock([3.0]))
    progress.update(1, {"success_rate": 0.75})
    progress.close()
    assert stream.getvalue().splitlines() == ["iteration 1/1 | env_steps/s n/a | success 0.75 | ETA 0:00:00"]


def test_progress_bar_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream = Terminal()
    with runlog.Progress(4, env_steps_per_iteration=10, stream=stream, clock=_Clock([0.0, 1.0, 2.0, 3.0])) as progress:
        for completed in range(1, 5):
            progress.update(completed, {"success_rate": 1.0, "discriminator_loss": 0.5})
    text = stream.getvalue()
    assert "4/4" in text and "env_steps/s=10" in text and "success=1" in text and "disc_loss=0.5" in text
