"""Run directories, metrics files, TensorBoard events, learning-curve plots, sweep tables and progress.

A run directory (``--out DIR``) holds::

    config.json     the resolved configuration (``write_config``)
    metrics.jsonl   one JSON object per row (``MetricsWriter``)
    metrics.csv     the same rows with a fixed column order
    tensorboard/    TensorBoard event files (if tensorboardX is installed)
    checkpoints/    see ``mjx_irl.checkpoint``
    plots/          learning curves (``plot_curves`` / ``plot_sweep``) and tables (``summary_table``)

A run archived in ``experiments/runs/`` may keep its metrics as ``metrics.jsonl.gz`` (``gzip -n``: about a sixth
of the size, which the device's carry cap needs); every reader here takes either (``metrics_file``).

A metrics row is ``{"iteration": i, <labels>..., <metric>: value, ...}``: ``i`` is the 0-based index of the
training iteration, and the optional labels (e.g. ``config`` and ``seed``) tell apart the members of a
sweep trained together under ``vmap`` (one row per member). A checkpoint at step ``n`` holds the state
after ``n`` iterations, i.e. after rows ``0 .. n-1``; resuming from it drops rows with ``iteration >= n``.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import gzip
import io
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mjx_irl.cli import UsageError

PathLike = str | os.PathLike


# --------------------------------------------------------------------------------------------------
# Run directory and config


@dataclasses.dataclass(frozen=True)
class RunDir:
    """Paths of one run directory.

    Attributes:
      path: the (absolute) run directory; it exists.
      resumed: the directory already held a run and ``resume=True`` asked to continue it.
      moved_aside: where ``overwrite=True`` moved the previous contents (``DIR.old-<timestamp>``).
    """

    path: Path
    resumed: bool = False
    moved_aside: Path | None = None

    @property
    def config_json(self) -> Path:
        return self.path / "config.json"

    @property
    def metrics_jsonl(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def metrics_csv(self) -> Path:
        return self.path / "metrics.csv"

    @property
    def tensorboard_dir(self) -> Path:
        return self.path / "tensorboard"

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / "checkpoints"

    @property
    def plots_dir(self) -> Path:
        return self.path / "plots"

    @property
    def timing_json(self) -> Path:
        return self.path / "timing.json"


def _aside_path(path: Path) -> Path:
    stem = f"{path.name}.old-{time.strftime('%Y%m%d-%H%M%S')}"
    candidate, counter = path.with_name(stem), 1
    while candidate.exists():
        candidate, counter = path.with_name(f"{stem}-{counter}"), counter + 1
    return candidate


def prepare_run_dir(
    out: PathLike, *, resume: bool = False, overwrite: bool = False, resumable: bool = True
) -> RunDir:
    """Creates (or reopens) the run directory ``out``; checks everything before touching the disk.

    * missing or empty: created, a fresh run (``resume`` is then a no-op, so a requeued job that
      always passes ``--resume`` also works on its first start);
    * non-empty with ``resume``: reused as is (the caller restores the latest checkpoint);
    * non-empty with ``overwrite``: renamed to ``<out>.old-<YYYYmmdd-HHMMSS>`` (nothing is deleted)
      and a fresh empty directory is made;
    * non-empty otherwise: ``UsageError`` (its message offers ``--resume`` only if the caller is ``resumable``:
      ``experiments/reference_dapg.py`` has no resume).

    Raises:
      UsageError: both flags, ``out`` is a file, the directory is in the way, or it cannot be made.
    """
    if resume and overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    path = Path(out).expanduser().absolute()
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {path} exists and is not a directory")
    moved_aside = None
    try:
        non_empty = path.is_dir() and any(path.iterdir())
        if non_empty and resume:
            return RunDir(path, resumed=True)
        if non_empty and not overwrite:
            hint = "--resume to continue it or --overwrite" if resumable else "--overwrite"
            raise UsageError(f"run directory {path} is not empty; pass {hint} to move it aside")
        if non_empty:
            moved_aside = _aside_path(path)
            path.rename(moved_aside)
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UsageError(f"cannot prepare run directory {path}: {error.strerror or error}") from error
    return RunDir(path, moved_aside=moved_aside)


def _jsonable(obj: Any, where: str) -> Any:
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return _jsonable(obj.value, where)
    if isinstance(obj, np.generic):
        return _jsonable(obj.item(), where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, Mapping):
        for key in obj:
            if not isinstance(key, str):
                raise TypeError(f"{where}: JSON object keys must be strings, got {key!r}")
        return {key: _jsonable(value, f"{where}.{key}") for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(value, f"{where}[{i}]") for i, value in enumerate(obj)]
    if hasattr(obj, "__array__"):  # numpy and jax arrays
        return _jsonable(np.asarray(obj).tolist(), where)
    raise TypeError(f"{where}: cannot write {type(obj).__name__} to JSON")


def config_to_json(config: Any) -> dict[str, Any]:
    """A (possibly nested) dataclass instance as a JSON-ready dict.

    Tuples become lists, numpy scalars and arrays Python numbers and lists, enums their value,
    paths strings. Non-finite floats stay floats (``json`` writes them as ``NaN``/``Infinity``).
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"config must be a dataclass instance, got {type(config).__name__}")
    return _jsonable(dataclasses.asdict(config), "config")


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_config(run_dir: RunDir, config: Any) -> dict[str, Any]:
    """Writes ``config`` (a dataclass) to ``config.json`` atomically; returns the JSON-ready dict."""
    data = config_to_json(config)
    _atomic_write_text(run_dir.config_json, json.dumps(data, indent=2) + "\n")
    return data


def config_differences(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted names of the entries that differ between two ``config_to_json`` dicts (sorted).

    For refusing to resume a run with a changed configuration.
    """
    differences = []
    for key in sorted(set(old) | set(new)):
        name = f"{prefix}{key}"
        if key not in old or key not in new:
            differences.append(name)
        elif isinstance(old[key], Mapping) and isinstance(new[key], Mapping):
            differences.extend(config_differences(old[key], new[key], f"{name}."))
        elif old[key] != new[key]:
            differences.append(name)
    return differences


# --------------------------------------------------------------------------------------------------
# Metrics files and TensorBoard


def _complete_lines(path: Path) -> list[str]:
    """Lines of ``path`` (gzip-compressed if it ends in ``.gz``) that end with a newline (a SIGKILL can leave
    the last one unfinished)."""
    if not path.exists():
        return []
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="utf-8", newline="") as f:
        return [line for line in f.readlines() if line.endswith("\n")]


def metrics_file(run_dir: PathLike) -> Path | None:
    """A run directory's ``metrics.jsonl``, or the ``metrics.jsonl.gz`` of an archived run; None if neither."""
    for name in ("metrics.jsonl", "metrics.jsonl.gz"):
        if (path := Path(run_dir) / name).is_file():
            return path
    return None


def _truncate_jsonl(path: Path, completed_iterations: int) -> None:
    kept = []
    for line in _complete_lines(path):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("iteration"), int):
            if row["iteration"] < completed_iterations:
                kept.append(line)
    if path.exists():
        _atomic_write_text(path, "".join(kept))


def _truncate_csv(path: Path, completed_iterations: int) -> list[str] | None:
    """Drops CSV rows with ``iteration >= completed_iterations``; returns the header if rows remain."""
    lines = _complete_lines(path)
    if not lines:
        if path.exists():
            _atomic_write_text(path, "")
        return None
    header = next(csv.reader([lines[0]]))
    kept = []
    for line in lines[1:]:
        cells = next(csv.reader([line]), [])
        if len(cells) == len(header) and cells[0].isdigit() and int(cells[0]) < completed_iterations:
            kept.append(line)
    # with no rows left, the next row written may define new columns
    _atomic_write_text(path, "".join([lines[0], *kept]) if kept else "")
    return header if kept else None


def _scalar(value: Any, name: str) -> bool | int | float:
    array = np.asarray(value)
    if array.ndim != 0:
        raise ValueError(f"metric {name!r} has shape {array.shape}; use write_batch for batched metrics")
    if array.dtype == np.bool_:
        return bool(array)
    if np.issubdtype(array.dtype, np.integer):
        return int(array)
    if np.issubdtype(array.dtype, np.floating):
        return float(array)
    raise ValueError(f"metric {name!r} has dtype {array.dtype}, not a number")


def _label_value(value: Any, name: str) -> str | int | float | bool:
    if isinstance(value, np.generic):
        value = value.item()
    if not isinstance(value, (str, int, float, bool)) or (isinstance(value, str) and "\n" in value):
        raise ValueError(f"label {name!r} must be a one-line string or a number, got {value!r}")
    return value


def _open_tensorboard(logdir: Path, purge_step: int | None):
    try:
        from tensorboardX import SummaryWriter  # lazy: optional and slow to import
    except ImportError:
        warnings.warn("tensorboardX is not installed; not writing TensorBoard events", stacklevel=3)
        return None
    # purge_step makes TensorBoard discard events a previous, interrupted process wrote past the
    # checkpoint we resumed from, so curves are not drawn twice
    return SummaryWriter(logdir=str(logdir), purge_step=purge_step, flush_secs=10)


class MetricsWriter:
    """Appends metrics rows to ``metrics.jsonl`` and ``metrics.csv`` (and TensorBoard).

    Every row is written with one ``write`` call and flushed, so killing the process loses at most
    the row being written. On opening, rows with ``iteration >= completed_iterations`` (and any
    unfinished last line) are removed, so a resumed run does not repeat rows.

    The CSV columns are ``iteration``, the label keys, then the metric names sorted, as fixed by the
    first row (or the existing header on resume); a metric that appears later is kept in the JSONL
    file and TensorBoard but left out of the CSV, with a warning.
    """

    def __init__(self, run_dir: RunDir, *, completed_iterations: int = 0, tensorboard: bool = True):
        """
        Args:
          run_dir: from ``prepare_run_dir``.
          completed_iterations: iterations the restored state has done (0 for a fresh run).
          tensorboard: also write TensorBoard events (skipped with a warning without tensorboardX).
        """
        self._jsonl_path, self._csv_path = run_dir.metrics_jsonl, run_dir.metrics_csv
        _truncate_jsonl(self._jsonl_path, completed_iterations)
        self._columns = _truncate_csv(self._csv_path, completed_iterations)
        self._jsonl = open(self._jsonl_path, "a", encoding="utf-8", newline="")
        self._csv_file = open(self._csv_path, "a", encoding="utf-8", newline="")
        self._csv = csv.writer(self._csv_file, lineterminator="\n")
        self._left_out_of_csv: set[str] = set()
        self._tensorboard = (
            _open_tensorboard(run_dir.tensorboard_dir, completed_iterations or None) if tensorboard else None
        )

    def write(self, iteration: int, metrics: Mapping[str, Any], labels: Mapping[str, Any] | None = None) -> None:
        """Writes one row.

        Args:
          iteration: 0-based index of the training iteration.
          metrics: name -> scalar (jax/numpy/Python; float, int or bool).
          labels: optional identifiers of a sweep member, e.g. ``{"config": "beta=0.1", "seed": 0}``.
        """
        labels = {name: _label_value(value, name) for name, value in (labels or {}).items()}
        values = {name: _scalar(metrics[name], name) for name in sorted(metrics)}
        clashes = sorted(({"iteration"} | labels.keys()) & values.keys() | ({"iteration"} & labels.keys()))
        if clashes:
            raise ValueError(f"names used twice in a metrics row (or the reserved 'iteration'): {clashes}")
        row = {"iteration": int(iteration), **labels, **values}
        self._jsonl.write(json.dumps(row) + "\n")
        self._jsonl.flush()
        if self._columns is None:
            self._columns = list(row)
            self._csv.writerow(self._columns)
        for name in row.keys() - set(self._columns) - self._left_out_of_csv:
            self._left_out_of_csv.add(name)
            warnings.warn(f"{name!r} is not a column of {self._csv_path}; it is only in the JSONL file", stacklevel=2)
        self._csv.writerow(["" if row.get(c) is None else row[c] for c in self._columns])
        self._csv_file.flush()
        if self._tensorboard is not None:
            # e.g. loss/config=beta=0.1/seed=0 (tensorboardX turns '=' and ',' into '_')
            suffix = "".join(f"/{name}={value}" for name, value in labels.items())
            for name, value in values.items():
                self._tensorboard.add_scalar(f"{name}{suffix}", value, int(iteration))

    def write_batch(
        self, iteration: int, metrics: Mapping[str, Any], member_labels: Sequence[Mapping[str, Any]]
    ) -> None:
        """Writes one row per sweep member from batched metrics.

        Args:
          iteration: 0-based index of the training iteration.
          metrics: name -> (B,) array, member b's value at index b (flatten a (configs, seeds) grid first).
          member_labels: B label dicts, e.g. ``[{"config": "beta=0.1", "seed": 0}, ...]``.
        """
        arrays = {name: np.asarray(value) for name, value in metrics.items()}
        for name, array in arrays.items():
            if array.shape[:1] != (len(member_labels),) or array.ndim != 1:
                raise ValueError(f"metric {name!r} has shape {array.shape}, expected ({len(member_labels)},)")
        for member, labels in enumerate(member_labels):
            self.write(iteration, {name: array[member] for name, array in arrays.items()}, labels)

    def close(self) -> None:
        self._jsonl.close()
        self._csv_file.close()
        if self._tensorboard is not None:
            self._tensorboard.close()

    def __enter__(self) -> MetricsWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _load_rows(metrics_jsonl: PathLike | Sequence[PathLike]) -> list[tuple[int, dict[str, Any]]]:
    """``(file index, row)`` for every complete row of one or several metrics files."""
    paths = [metrics_jsonl] if isinstance(metrics_jsonl, (str, os.PathLike)) else list(metrics_jsonl)
    rows = []
    for file_index, path in enumerate(paths):
        for line_number, line in enumerate(_complete_lines(Path(path)), start=1):
            try:
                rows.append((file_index, json.loads(line)))
            except json.JSONDecodeError:
                warnings.warn(f"{path}:{line_number}: skipping a line that is not JSON", stacklevel=3)
    return rows


def read_metrics(metrics_jsonl: PathLike | Sequence[PathLike]) -> list[dict[str, Any]]:
    """All complete rows of one or several ``metrics.jsonl`` files, in file order."""
    return [row for _, row in _load_rows(metrics_jsonl)]


# --------------------------------------------------------------------------------------------------
# Aggregation over seeds, plots and tables


class CurveStats(NamedTuple):
    """One configuration's learning curve aggregated over seeds (rows at the same iteration).

    Attributes:
      iterations: (T,) int, sorted.
      mean: (T,) float, mean over the seeds that logged the metric at that iteration.
      std: (T,) float, their standard deviation (numpy's ``ddof`` convention).
      count: (T,) int, how many seeds contributed.
    """

    iterations: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: np.ndarray


def _group_of(row: Mapping[str, Any], group_by: str | None) -> str:
    return str(row[group_by]) if group_by is not None and group_by in row else "all"


def aggregate_curves(
    rows: Sequence[Mapping[str, Any]], key: str, *, group_by: str | None = "config", ddof: int = 0
) -> dict[str, CurveStats]:
    """Learning curve of ``key`` per configuration: mean and std over the rows sharing an iteration.

    Each row is one seed's value at one iteration (the layout ``MetricsWriter`` writes, also when
    the rows of separately run seeds are concatenated). Rows without ``key`` are ignored.

    Args:
      rows: metrics rows (``read_metrics``).
      key: the metric.
      group_by: the label naming the configuration; ``None`` treats all rows as one configuration.
      ddof: delta degrees of freedom of the std (0: population std, numpy's default).

    Returns:
      configuration -> ``CurveStats``, in order of first appearance.
    """
    samples: dict[str, dict[int, list[float]]] = {}
    for row in rows:
        if key in row and row[key] is not None:
            samples.setdefault(_group_of(row, group_by), {}).setdefault(int(row["iteration"]), []).append(
                float(row[key])
            )
    curves = {}
    for group, by_iteration in samples.items():
        iterations = np.array(sorted(by_iteration), dtype=np.int64)
        values = [np.asarray(by_iteration[i], dtype=np.float64) for i in iterations]
        curves[group] = CurveStats(
            iterations=iterations,
            mean=np.array([v.mean() for v in values]),
            std=np.array([v.std(ddof=ddof) if v.size > ddof else math.nan for v in values]),
            count=np.array([v.size for v in values], dtype=np.int64),
        )
    return curves


def save_figure_atomically(figure, out_png: Path) -> None:
    """Writes a matplotlib ``Figure`` (no pyplot state) as a PNG at 100 dpi, replacing ``out_png`` atomically.

    The PNG holds a 256-colour palette, not RGBA: line plots and shaded bands on white look the same and take
    about a third of the bytes (284 KB -> 100 KB for a four-panel comparison), and archived run directories
    travel to the GPU machine under a 64 MiB cap (experiments/RESULTS.md, "Next GPU session")."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    FigureCanvasAgg(figure)
    rendered = io.BytesIO()
    figure.savefig(rendered, format="png", dpi=100)
    rendered.seek(0)
    image = Image.open(rendered).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_png.with_name(f".{out_png.name}.tmp-{os.getpid()}")
    image.save(tmp, format="png", optimize=True)
    os.replace(tmp, out_png)


PANEL_COLUMNS = 3  # panels per row of plot_sweep's figure: three read side by side on a laptop screen
PANEL_SIZE_INCHES = (4.5, 3.2)  # (width, height) of one panel


def plot_sweep(
    metrics_jsonl: PathLike | Sequence[PathLike],
    out_png: PathLike,
    keys: Sequence[str],
    *,
    group_by: str | None = "config",
    ddof: int = 0,
    title: str | None = None,
) -> dict[str, dict[str, CurveStats]]:
    """Learning curves, one panel per metric vs iteration, one line per configuration (mean, with a
    +/- std band over seeds where several seeds logged).

    Uses matplotlib's Agg canvas directly (no pyplot state, no display needed).

    Args:
      metrics_jsonl: one metrics file or several (e.g. one per separately run seed).
      out_png: where to write the PNG (written atomically; parent directories are made).
      keys: the metrics to draw.
      group_by: the label naming the configuration (``None``: one line for all rows).
      ddof: std convention, see ``aggregate_curves``.
      title: figure title.

    Returns:
      key -> configuration -> the ``CurveStats`` drawn.
    """
    from matplotlib.figure import Figure

    if not keys:
        raise ValueError("plot_sweep needs at least one metric key")
    rows = read_metrics(metrics_jsonl)
    columns = min(len(keys), PANEL_COLUMNS)
    panel_rows = math.ceil(len(keys) / columns)
    width, height = PANEL_SIZE_INCHES
    figure = Figure(figsize=(width * columns, height * panel_rows), layout="constrained")
    axes = figure.subplots(panel_rows, columns, squeeze=False).ravel()
    drawn = {}
    for axis, key in zip(axes, keys):
        drawn[key] = curves = aggregate_curves(rows, key, group_by=group_by, ddof=ddof)
        for (group, stats), color in zip(curves.items(), line_colors(len(curves))):
            (line,) = axis.plot(stats.iterations, stats.mean, label=group, linewidth=1.2, color=color)
            if stats.count.max() > 1:
                axis.fill_between(
                    stats.iterations, stats.mean - stats.std, stats.mean + stats.std, color=line.get_color(), alpha=0.2
                )
        if not curves:
            axis.text(0.5, 0.5, "no data", ha="center", va="center", transform=axis.transAxes)
        axis.set_title(key)
        axis.set_xlabel("iteration")
        axis.grid(alpha=0.3)
        if len(curves) > 1:
            axis.legend(fontsize="small")
    for axis in axes[len(keys) :]:
        axis.set_visible(False)
    if title:
        figure.suptitle(title)
    save_figure_atomically(figure, Path(out_png))
    return drawn


def line_colors(count: int) -> list:
    """Colours for ``count`` lines of one panel: matplotlib's default cycle (``None``) up to 10 lines, beyond that
    the 20 of ``tab20``, since the default cycle repeats after 10 and would give two configurations one colour
    (repeating only beyond 20)."""
    if count <= 10:
        return [None] * count
    import matplotlib

    palette = matplotlib.colormaps["tab20"].colors
    return [palette[index % len(palette)] for index in range(count)]


def plot_curves(
    metrics_jsonl: PathLike | Sequence[PathLike], out_png: PathLike, keys: Sequence[str], *, title: str | None = None
) -> dict[str, CurveStats]:
    """Learning curves of a single configuration: ``plot_sweep`` with every row in one group.

    Returns:
      key -> the ``CurveStats`` drawn.
    """
    drawn = plot_sweep(metrics_jsonl, out_png, keys, group_by=None, title=title)
    return {key: curves.get("all", CurveStats(*(np.zeros(0),) * 4)) for key, curves in drawn.items()}


def _max_ignoring_nan(values: Sequence[float]) -> float:
    """The largest value; a diverged seed's NaN row does not hide its best iteration (NaN if all are NaN)."""
    array = np.asarray(values, dtype=np.float64)
    return math.nan if np.isnan(array).all() else float(np.nanmax(array))


def summary_table(
    metrics_jsonl: PathLike | Sequence[PathLike],
    out_path: PathLike,
    keys: Sequence[str],
    *,
    group_by: str | None = "config",
    seed_key: str = "seed",
    last_n: int = 1,
    score: str = "last",
    ddof: int = 0,
    precision: int = 3,
) -> list[dict[str, Any]]:
    """Table of mean +/- std over seeds per configuration (like Table II of Orbik et al.).

    Each seed's score is the mean of the metric over its last ``last_n`` logged iterations
    (``score="last"``), or its maximum over all iterations (``score="max"``, the statistic of Orbik et
    al.'s Table I); the table reports the mean and std of these scores over seeds. A seed is identified
    by the file it came from and its ``seed_key`` label.

    Args:
      metrics_jsonl: one metrics file or several.
      out_path: ``.md`` for a Markdown table (``mean ± std`` cells), ``.csv`` for
        ``configuration,n_seeds,<key>_mean,<key>_std,...``.
      keys: the metrics (table columns).
      group_by: the label naming the configuration (``None``: one row for everything).
      seed_key: the label naming the seed.
      last_n: how many final iterations to average per seed (``score="last"``).
      score: ``"last"`` or ``"max"``, see above.
      ddof: std convention, see ``aggregate_curves``.
      precision: decimals in the Markdown table.

    Returns:
      one dict per configuration (first-appearance order): ``configuration``, ``n_seeds`` and
      ``<key>_mean`` / ``<key>_std`` for each key.
    """
    out_path = Path(out_path)
    if out_path.suffix not in (".md", ".csv"):
        raise ValueError(f"summary_table writes .md or .csv, not {out_path.name!r}")
    if last_n < 1:
        raise ValueError(f"last_n must be >= 1, got {last_n}")
    if score not in ("last", "max"):
        raise ValueError(f"score is 'last' or 'max', not {score!r}")
    # configuration -> seed -> key -> [(iteration, value)]
    series: dict[str, dict[tuple[int, Any], dict[str, list[tuple[int, float]]]]] = {}
    for file_index, row in _load_rows(metrics_jsonl):
        seed = (file_index, row.get(seed_key))
        per_key = series.setdefault(_group_of(row, group_by), {}).setdefault(seed, {})
        for key in keys:
            if row.get(key) is not None:
                per_key.setdefault(key, []).append((int(row["iteration"]), float(row[key])))
    table = []
    for group, seeds in series.items():
        entry: dict[str, Any] = {"configuration": group, "n_seeds": len(seeds)}
        for key in keys:
            per_seed = [points.get(key) for points in seeds.values()]
            if score == "max":
                scores = np.array([_max_ignoring_nan([value for _, value in p]) for p in per_seed if p])
            else:
                scores = np.array([np.mean([value for _, value in sorted(p)[-last_n:]]) for p in per_seed if p])
            entry[f"{key}_mean"] = float(scores.mean()) if scores.size else math.nan
            entry[f"{key}_std"] = float(scores.std(ddof=ddof)) if scores.size > ddof else math.nan
        table.append(entry)
    if out_path.suffix == ".md":
        lines = [
            "| configuration | seeds | " + " | ".join(keys) + " |",
            "|---|---:|" + "---:|" * len(keys),
            *(
                f"| {e['configuration']} | {e['n_seeds']} | "
                + " | ".join(f"{e[f'{k}_mean']:.{precision}f} ± {e[f'{k}_std']:.{precision}f}" for k in keys)
                + " |"
                for e in table
            ),
        ]
        text = "\n".join(lines) + "\n"
    else:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        columns = ["configuration", "n_seeds", *(f"{k}_{stat}" for k in keys for stat in ("mean", "std"))]
        writer.writerow(columns)
        writer.writerows([[e[c] for c in columns] for e in table])
        text = buffer.getvalue()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write_text(out_path, text)
    return table


# --------------------------------------------------------------------------------------------------
# Progress


# display name -> metric name, as the trainer is expected to name them; pass display_keys to change
DEFAULT_PROGRESS_KEYS: Mapping[str, str] = {"success": "success_rate", "disc_loss": "discriminator_loss"}


def _format_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


def _format_number(value: Any) -> str:
    array = np.asarray(value, dtype=np.float64)
    return f"{float(array.mean()) if array.size else math.nan:.3g}"  # sweeps: mean over members


class TimingRecord:
    """Wall-clock time of a run, kept in ``timing.json`` (rewritten atomically after every iteration).

    One entry per session (the first run and each ``--resume``): when it started, ``setup_seconds`` (building,
    compiling and initialising before its first iteration), its first iteration and the seconds of each iteration
    it did (host clock, checkpointing included). Kept apart from ``metrics.jsonl``, whose rows a resumed run
    reproduces bit for bit. An iteration that diverged (exit 3) is counted, though no checkpoint holds it: a
    resumed session then repeats it, and its ``first_iteration`` is below the previous session's end.
    """

    def __init__(self, run_dir: RunDir, *, setup_seconds: float, first_iteration: int, env_steps_per_iteration: int):
        self._path = run_dir.timing_json
        sessions = []
        if self._path.exists():
            try:
                sessions = json.loads(self._path.read_text(encoding="utf-8"))["sessions"]
            except (ValueError, KeyError, TypeError):
                warnings.warn(f"{self._path}: unreadable, starting it anew", stacklevel=2)
        self._session = {
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "setup_seconds": round(setup_seconds, 3),
            "first_iteration": first_iteration,
            "env_steps_per_iteration": env_steps_per_iteration,
            "iteration_seconds": [],
        }
        self._sessions = [*sessions, self._session]
        self._last = time.perf_counter()
        self._save()

    def iteration_done(self) -> None:
        now = time.perf_counter()
        self._session["iteration_seconds"].append(round(now - self._last, 4))
        self._last = now
        self._save()

    def _save(self) -> None:
        _atomic_write_text(self._path, json.dumps({"sessions": self._sessions}, indent=1) + "\n")


def timing_summary(run_dir: RunDir) -> str | None:
    """One line on the last session of ``timing.json``: setup, iterations, s/iteration, env steps/s."""
    try:
        session = json.loads(run_dir.timing_json.read_text(encoding="utf-8"))["sessions"][-1]
        seconds = session["iteration_seconds"]
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
    text = (f"wall time {_format_duration(session['setup_seconds'] + sum(seconds))} (setup and compilation "
            f"{session['setup_seconds']:.0f} s")
    if seconds:
        per_iteration = sum(seconds) / len(seconds)
        text += (f"; {iterations(len(seconds))} at {per_iteration:.2f} s each, "
                 f"{session['env_steps_per_iteration'] / per_iteration:,.0f} env steps/s")
    return text + ")"


def iterations(count: int) -> str:
    """``"1 iteration"``, ``"20 iterations"``: for the lines a run prints."""
    return f"{count} iteration" + ("" if count == 1 else "s")


class Progress:
    """Progress display: a tqdm bar on a terminal, plain log lines every ``log_every`` iterations otherwise.

    Shows the iteration, env steps/s, the metrics named in ``display_keys`` (batched sweep metrics
    are averaged over members) and the ETA. Rates are measured from the first ``update`` on, so the
    first iteration's compilation does not distort them.
    """

    def __init__(
        self,
        total_iterations: int,
        *,
        initial_iteration: int = 0,
        env_steps_per_iteration: int = 0,
        display_keys: Mapping[str, str] = DEFAULT_PROGRESS_KEYS,
        stream=None,
        log_every: int = 10,
        clock=time.monotonic,
    ):
        """
        Args:
          total_iterations: iterations of the whole run.
          initial_iteration: iterations already done (resume).
          env_steps_per_iteration: environment steps one iteration simulates (all envs, all members).
          display_keys: display name -> metric name.
          stream: where to write (default ``sys.stderr``).
          log_every: iterations between plain log lines (non-terminal streams).
          clock: seconds, monotonic (injectable for tests).
        """
        self._total = int(total_iterations)
        self._steps_per_iteration = int(env_steps_per_iteration)
        self._display_keys = dict(display_keys)
        self._stream = stream if stream is not None else sys.stderr
        self._log_every = max(1, int(log_every))
        self._clock = clock
        self._start: tuple[float, int] | None = None  # (time, iteration) at the first update
        self._bar = None
        isatty = getattr(self._stream, "isatty", None)
        if isatty is not None and isatty():
            from tqdm import tqdm

            self._bar = tqdm(
                total=self._total, initial=int(initial_iteration), file=self._stream, unit="it", dynamic_ncols=True
            )

    def _fields(self, completed: int, metrics: Mapping[str, Any]) -> dict[str, str]:
        now = self._clock()
        if self._start is None:
            self._start = (now, completed)
        elapsed, done_since_start = now - self._start[0], completed - self._start[1]
        iterations_per_second = done_since_start / elapsed if elapsed > 0 and done_since_start > 0 else math.nan
        # The first update has no rate yet (its iteration included the compilation): "n/a", not "nan".
        rate = iterations_per_second * self._steps_per_iteration
        fields = {"env_steps/s": f"{rate:.3g}" if math.isfinite(rate) else "n/a"}
        for display, name in self._display_keys.items():
            if name in metrics:
                fields[display] = _format_number(metrics[name])
        remaining = self._total - completed
        fields["ETA"] = _format_duration(remaining / iterations_per_second if remaining > 0 else 0.0)
        return fields

    def update(self, completed_iterations: int, metrics: Mapping[str, Any]) -> None:
        """Reports that ``completed_iterations`` iterations are done; ``metrics`` are the latest ones."""
        fields = self._fields(completed_iterations, metrics)
        if self._bar is not None:
            del fields["ETA"]  # tqdm shows its own
            self._bar.set_postfix(fields, refresh=False)
            self._bar.update(completed_iterations - self._bar.n)
        elif completed_iterations % self._log_every == 0 or completed_iterations >= self._total:
            parts = [f"iteration {completed_iterations}/{self._total}"]
            parts += [f"{name} {value}" for name, value in fields.items()]
            print(" | ".join(parts), file=self._stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
