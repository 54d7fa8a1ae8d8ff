"""Reward landscape (Orbik et al., Fig. 3): a learned reward against the object-target distance, as a PNG.

    python experiments/reward_landscape.py EXPORT [--task relocate] [--episodes 64] [--demos FILE]
        [--distance-dims 36:39] [--bins 20] --out landscape.png

EXPORT is a directory of ``python -m mjx_irl.export`` holding a learned reward (an IRL run). The states are those
the export's policy visits in MJX (``--episodes`` episodes, mean actions), plus, with ``--demos``, the
demonstrations' states. For each state-action pair the script computes the reward the policy was trained on (the
normalised learned reward, ``train.fixed_reward_value``) and the distance ``|obs[distance-dims]|``: for relocate
the default dims 36:39 are the object-minus-target vector of the observation. The PNG shows the pairs as points
and their mean per distance bin (with a +/- std band), next to the task's engineered (v0) reward on the same
states for comparison; a CSV with the binned means is written next to it (``<out>.csv``).

A reward without bias towards the task should fall as the distance grows; the paper's point is that plain AIRL's
does not. Existing outputs are kept unless ``--overwrite`` is given.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl import runlog, train
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.demos import load_demos
from mjx_irl.envs import TASKS, make
from mjx_irl.export import ExportError, load_export
from mjx_irl.rl.rollout import rollout

DEFAULT_DISTANCE_DIMS = {"relocate": (36, 39)}  # relocate obs: qpos[:-6], palm-obj, palm-target, obj-target


def binned_mean(distance: np.ndarray, values: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                               np.ndarray]:
    """Per equal-width distance bin over [min, max]: (centres (B,), mean (B,), std (B,), count (B,)).

    Empty bins have mean and std NaN and count 0; the last bin includes its right edge.
    """
    edges = np.linspace(distance.min(), distance.max(), bins + 1)
    index = np.clip(np.digitize(distance, edges[1:-1], right=False), 0, bins - 1)
    count = np.bincount(index, minlength=bins)
    total = np.bincount(index, weights=values, minlength=bins)
    squares = np.bincount(index, weights=values**2, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / count, np.nan)
        std = np.sqrt(np.maximum(np.where(count > 0, squares / count, np.nan) - mean**2, 0.0))
    return (edges[:-1] + edges[1:]) / 2, mean, std, count


def landscape_samples(env, policy, fixed_reward, episodes: int, distance_dims: tuple[int, int], seed: int = 0,
                      demos=None) -> dict[str, dict[str, np.ndarray]]:
    """``{"policy": {...}, "demos": {...}}`` of flat arrays ``distance``, ``learned``, ``engineered`` (N,).

    ``engineered`` is the env's reward of the step (the demonstrations' recorded rewards for ``demos``).
    """
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    trajectory = jax.jit(lambda p, k: rollout(env, p, k, jax.random.PRNGKey(0), deterministic=True))(policy, keys)
    lo, hi = distance_dims
    learned = jax.jit(lambda o, a: train.fixed_reward_value(fixed_reward, o, a))

    def series(obs, actions, rewards):
        obs, actions = np.asarray(obs).reshape(-1, obs.shape[-1]), np.asarray(actions).reshape(-1, actions.shape[-1])
        return {"distance": np.linalg.norm(obs[:, lo:hi], axis=-1),
                "learned": np.asarray(learned(jnp.asarray(obs), jnp.asarray(actions))),
                "engineered": np.full(len(obs), np.nan) if rewards is None else np.asarray(rewards).reshape(-1)}

    samples = {"policy": series(trajectory.obs, trajectory.actions, trajectory.rewards)}
    if demos is not None:
        samples["demos"] = series(np.concatenate(demos.observations), np.concatenate(demos.actions),
                                  None if demos.rewards is None else np.concatenate(demos.rewards))
    return samples


def plot(samples, bins: int, out_png: Path, title: str) -> list[list]:
    """Draws the PNG and returns the CSV rows (series, quantity, bin centre, mean, std, count)."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 3.8), layout="constrained")
    rows = []
    for column, (quantity, label) in enumerate((("learned", "learned reward (normalised, as the policy sees it)"),
                                                ("engineered", "engineered v0 reward"))):
        axes = figure.add_subplot(1, 2, column + 1)
        for name, data in samples.items():
            every = max(1, data["distance"].size // 4000)  # points: a readable subsample
            points = axes.scatter(data["distance"][::every], data[quantity][::every], s=2, alpha=0.15)
            centres, mean, std, count = binned_mean(data["distance"], data[quantity], bins)
            colour = points.get_facecolor()[0][:3]
            axes.plot(centres, mean, color=colour, label=f"{name} states (bin mean)")
            axes.fill_between(centres, mean - std, mean + std, color=colour, alpha=0.2)
            rows += [[name, quantity, c, m, s, n] for c, m, s, n in zip(centres, mean, std, count)]
        axes.set_xlabel("object-target distance")
        axes.set_title(label, fontsize=10)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    figure.suptitle(title)
    runlog.save_figure_atomically(figure, out_png)
    return rows


def _dims(text: str) -> tuple[int, int]:
    lo, _, hi = text.partition(":")
    try:
        return int(lo), int(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP (e.g. 36:39), got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("export", type=Path, metavar="EXPORT")
    parser.add_argument("--task", default="relocate", choices=TASKS)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--demos", type=Path, help="also plot these demonstrations' states")
    parser.add_argument("--distance-dims", type=_dims,
                        help="observation slice START:STOP whose norm is the distance (default: relocate 36:39)")
    parser.add_argument("--bins", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="PNG path; the binned means go to <out>.csv")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    dims = args.distance_dims or DEFAULT_DISTANCE_DIMS.get(args.task)
    if dims is None:
        parser.exit(2, f"error: {args.task} has no default distance; give --distance-dims START:STOP\n")
    out_csv = args.out.with_suffix(".csv")
    if not args.overwrite and (args.out.exists() or out_csv.exists()):
        parser.exit(2, f"error: {args.out} or {out_csv} exists; pass --overwrite to replace them\n")
    try:
        policy, fixed_reward, spec = load_export(args.export)
    except ExportError as error:
        parser.exit(2, f"error: {error}\n")
    if fixed_reward is None:
        parser.exit(2, f"error: {args.export} holds no learned reward (a dapg/npg run); export an IRL run\n")
    if spec.get("task") != args.task:
        parser.exit(2, f"error: {args.export} was trained on {spec.get('task')!r}, not {args.task!r}\n")
    env = make(args.task)
    demos = load_demos(args.demos, task=args.task) if args.demos else None
    samples = landscape_samples(env, policy, fixed_reward, args.episodes, dims, args.seed, demos)
    source = spec.get("source") or {}
    # A sweep member's export names its configuration (e.g. omega=0.0, which is ours-no-noise) and seed.
    member = ", ".join(f"{key} {source[key]}" for key in ("configuration", "seed")
                       if source.get(key) not in (None, "default"))
    what = f"{spec.get('method')}" + (f", {member}" if member else "")
    title = f"{args.task}: reward of {args.export.name} ({what}) vs object-target distance"
    rows = plot(samples, args.bins, args.out, title)
    with open(out_csv, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["states", "reward", "distance_bin_centre", "mean", "std", "count"])
        writer.writerows(rows)
    print(f"wrote {args.out} and {out_csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
