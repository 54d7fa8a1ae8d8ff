"""Compare finished (or interrupted) runs: learning curves in one PNG and a table like Orbik et al.'s Table I.

    python experiments/compare_runs.py RUN_DIR [RUN_DIR ...] --out DIR [--target-success 0.9] [--until N]
        [--overwrite]

Each RUN_DIR is a directory of ``python -m mjx_irl.run`` (its ``config.json`` and ``metrics.jsonl``, or the
``metrics.jsonl.gz`` of a run archived in ``experiments/runs/``); runs with several seeds (``--seeds``) contribute
one curve, the mean over their seeds with a +/- std band (population std, ddof 0). Each run is labelled
``task/method`` from its ``config.json`` (``--label`` renames them, in order); a sweep contributes one curve per
configuration, labelled ``<label>/<configuration>``. Runs given one label are the seeds of one configuration (seeds
run separately, e.g. one ``reference_dapg.py`` process each): they must be of one task and method and share no
seed. Their curve stops at the last iteration all of them logged, since past it the mean would be over the seeds
still running (runs stopped early are often the ones that collapsed); the table's final and best values take each
seed's own iterations, and its iterations cell gives the range (``52-100``). ``--until N`` cuts every run to
iterations 0..N-1 first. Writes:

* ``DIR/curves.png``: success rate and original-reward return against iteration, one line per run (and, where
  every run learnt a reward and logged it, the learned reward's correlation with the original return over each
  batch's episodes; a dapg or npg run's learned reward is the original one, so its correlation is 1);
* ``DIR/table.md``: per run the seeds, iterations logged, final success and original return (mean +/- std over
  seeds of each seed's last iteration), the maximum original return (mean +/- std over seeds of each seed's best
  iteration, the statistic of the paper's Table I), and the first iteration at which the mean success over
  seeds reaches ``--target-success`` (the DAPG paper's 90 %); where every run logged mean-action episodes
  (``--eval-episodes``), also their final success (``eval_success_rate``, plotted as well) and the first iteration
  at which its seed mean reaches the target.

Existing outputs are kept unless ``--overwrite`` is given.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from mjx_irl import runlog
from mjx_irl.irl.config import METHODS as IRL_METHODS
from mjx_irl.run import load_run_config

KEYS = ("success_rate", "return_original")
EVAL_KEY = "eval_success_rate"  # runs since 2026-12-17 (eighth session) log it when --eval-episodes > 0
CORRELATION_KEY = "return_learned_original_correlation"  # every run since 2026-12-21 (nineteenth session)


def reached_cell(curve: runlog.CurveStats, target: float) -> str:
    """The table's "first iteration at target" cell of a curve."""
    reached = first_iteration_reaching(curve, target)
    return "not reached" if reached is None else str(reached)


def relabelled_metrics(run_rows: list[list[dict]], labels: list[str], folder: Path) -> tuple[list[Path], list[str]]:
    """Copies of each run's metrics rows with ``config`` set to the curve's name: the run's label, or
    ``label/configuration`` for each configuration of a sweep. Returns the files and the curve names in order."""
    paths, curves = [], []
    for index, (rows, label) in enumerate(zip(run_rows, labels)):
        configurations = list(dict.fromkeys(str(row.get("config", "default")) for row in rows))
        names = {c: label if len(configurations) == 1 else f"{label}/{c}" for c in configurations}
        path = folder / f"{index}.jsonl"
        path.write_text("".join(json.dumps({**row, "config": names[str(row.get("config", "default"))]}) + "\n"
                                for row in rows), encoding="utf-8")
        paths.append(path)
        curves += names.values()
    return paths, curves


def shared_label_problem(labels: list[str], run_options: list) -> str | None:
    """Why the runs that share a label cannot be the seeds of one configuration, or None if they can."""
    by_label: dict[str, list] = {}
    for label, options in zip(labels, run_options):
        by_label.setdefault(label, []).append(options)
    for label, group in by_label.items():
        kinds = sorted({f"{options.task}/{options.method}" for options in group})
        if len(kinds) > 1:
            return f"the runs labelled {label} are {' and '.join(kinds)}; give each its own --label"
        seen: set[int] = set()
        for options in group:
            if common := seen & set(options.seeds):
                return f"two runs labelled {label} share seed {min(common)}; give each its own --label"
            seen |= set(options.seeds)
    return None


def common_iterations(run_rows: list[list[dict]], labels: list[str]) -> list[list[dict]]:
    """Each run's rows up to the last iteration that every run of its label logged."""
    last: dict[str, int] = {}
    for rows, label in zip(run_rows, labels):
        end = max(int(row["iteration"]) for row in rows)
        last[label] = min(last.get(label, end), end)
    return [[row for row in rows if int(row["iteration"]) <= last[label]] for rows, label in zip(run_rows, labels)]


def iterations_cell(paths: list[Path]) -> dict[str, str]:
    """Curve name -> the iterations its seeds logged: ``100``, or ``52-100`` where they differ."""
    lengths: dict[str, list[int]] = {}
    for path in paths:
        ends: dict[tuple, int] = {}
        for row in runlog.read_metrics(path):
            seed = (row["config"], row.get("seed"))
            ends[seed] = max(ends.get(seed, -1), int(row["iteration"]))
        for (name, _), end in ends.items():
            lengths.setdefault(name, []).append(end + 1)
    return {name: str(min(n)) if min(n) == max(n) else f"{min(n)}-{max(n)}" for name, n in lengths.items()}


def first_iteration_reaching(curve: runlog.CurveStats, target: float) -> int | None:
    """The first iteration (1-based count of iterations done) whose seed-mean reaches ``target``."""
    for iteration, mean in zip(curve.iterations, curve.mean):
        if mean >= target:
            return int(iteration) + 1
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--out", type=Path, required=True, help="folder for curves.png and table.md")
    parser.add_argument("--label", action="append",
                        help="a run's name in the plot and table (repeat, in order; runs given one name are the "
                             "seeds of one configuration)")
    parser.add_argument("--target-success", type=float, default=0.9,
                        help="success rate whose first iteration the table reports (default 0.9: DAPG paper)")
    parser.add_argument("--until", type=int, metavar="N",
                        help="compare iterations 0..N-1 only: runs stopped at different lengths, taken at one "
                             "length (final values are then those of iteration N-1 or each run's last before it)")
    parser.add_argument("--title")
    parser.add_argument("--overwrite", action="store_true", help="replace curves.png and table.md in --out")
    args = parser.parse_args(argv)
    if args.until is not None and args.until < 1:
        parser.exit(2, f"error: --until must be at least 1, got {args.until}\n")
    run_rows, run_options = [], []
    for run_dir in args.run_dirs:
        metrics = runlog.metrics_file(run_dir)
        if not (run_dir / "config.json").is_file() or metrics is None:
            parser.exit(2, f"error: {run_dir} is not a run directory (no config.json or metrics.jsonl)\n")
        run_rows.append([row for row in runlog.read_metrics(metrics)
                         if args.until is None or row["iteration"] < args.until])
        if not run_rows[-1]:
            parser.exit(2, f"error: {run_dir} has no iteration in its metrics.jsonl yet\n")
        run_options.append(load_run_config(run_dir)[0])
    labels = args.label or [f"{options.task}/{options.method}" for options in run_options]
    if len(labels) != len(args.run_dirs):
        parser.exit(2, f"error: {len(labels)} --label for {len(args.run_dirs)} runs\n")
    if args.label is None and len(set(labels)) != len(labels):  # only a label given on purpose merges runs
        parser.exit(2, f"error: two runs share a label ({', '.join(labels)}); name them with --label\n")
    if (problem := shared_label_problem(labels, run_options)) is not None:
        parser.exit(2, f"error: {problem}\n")
    png, table_md = args.out / "curves.png", args.out / "table.md"
    existing = [str(path) for path in (png, table_md) if path.exists()]
    if existing and not args.overwrite:
        parser.exit(2, f"error: {', '.join(existing)} exist; pass --overwrite to replace them\n")

    evaluated = all(any(EVAL_KEY in row for row in rows) for rows in run_rows)
    keys = (*KEYS, EVAL_KEY) if evaluated else KEYS
    # Plotted only, as it is logged: a learned reward's agreement with the task's, per iteration; a flat 1 for
    # runs that learnt none, so the panel appears only where every run did.
    learnt_rewards = all(options.method in IRL_METHODS for options in run_options)
    correlated = learnt_rewards and all(any(CORRELATION_KEY in row for row in rows) for rows in run_rows)
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "all").mkdir()
        (Path(folder) / "common").mkdir()
        paths, names = relabelled_metrics(run_rows, labels, Path(folder) / "all")
        common_paths, _ = relabelled_metrics(common_iterations(run_rows, labels), labels, Path(folder) / "common")
        curves = runlog.plot_sweep(common_paths, png, (*keys, CORRELATION_KEY) if correlated else keys,
                                   title=args.title)
        final = {row["configuration"]: row for row in runlog.summary_table(paths, Path(folder) / "final.csv", keys)}
        best = {row["configuration"]: row
                for row in runlog.summary_table(paths, Path(folder) / "best.csv", ["return_original"], score="max")}
        iterations = iterations_cell(paths)
    eval_header, eval_rule = (" final success, mean actions |", "---:|") if evaluated else ("", "")
    eval_reached_header = f" first iteration at {args.target_success:.0%}, mean actions |" if evaluated else ""
    lines = [
        f"| run | seeds | iterations | final success |{eval_header} final original return | max original return | "
        f"first iteration at {args.target_success:.0%} success |{eval_reached_header}",
        f"|---|---:|---:|---:|{eval_rule}---:|---:|---:|{eval_rule}",
    ]
    for label in dict.fromkeys(names):
        last, top, success = final[label], best[label], curves["success_rate"][label]
        eval_cell = eval_reached_cell = ""
        if evaluated:
            eval_cell = f" {last[EVAL_KEY + '_mean']:.3f} ± {last[EVAL_KEY + '_std']:.3f} |"
            eval_reached_cell = f" {reached_cell(curves[EVAL_KEY][label], args.target_success)} |"
        lines.append(
            f"| {label} | {last['n_seeds']} | {iterations[label]} | {last['success_rate_mean']:.3f} ± "
            f"{last['success_rate_std']:.3f} |{eval_cell} {last['return_original_mean']:.1f} ± {last['return_original_std']:.1f} "
            f"| {top['return_original_mean']:.1f} ± {top['return_original_std']:.1f} | "
            f"{reached_cell(success, args.target_success)} |{eval_reached_cell}")
    table_md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    print(f"wrote {png} and {table_md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
