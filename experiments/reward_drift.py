"""Does each policy step of an IRL run follow its learned reward, and where does that reward lead?

    python experiments/reward_drift.py runs/hammer-refirl-ours-seed1 [--sampled-episodes 8] [--mean-episodes 4]

For a run of ``experiments/reference_dapg.py`` with an IRL method, which saves with each policy
``policies/policy_k.npz`` the export ``exports/export_k/`` (policy k and the learned reward whose fit the step
k-1 -> k used), and for every k whose policy k-1 is saved too: the mean per-step learned reward g_k (before
normalisation, which leaves every comparison below unchanged) of the demonstrations' steps and of episodes of
policy k-1 and of policy k, sampled (mean + exp(log_std) * noise, the episodes a policy step learns from) and with
mean actions (the policy as evaluated); and those episodes' success rates. Both policies of a pair run from the
same resets with the same noise draws, on CPU MuJoCo simulating ``--model`` (default: the run's own).

A step that follows its reward raises g_k from policy k-1's sampled episodes to policy k's; a reward that leads
away from the task shows as such a rise while the success falls.

Which of the reward's input dims carry a step's change of g_k on the sampled episodes: each dim's value swapped
alone from policy k's episodes into policy k-1's at the same step (``swap_attribution``).

Writes ``RUN_DIR/plots/reward_drift.md`` (the table), ``reward_drift_dims.md`` (the dims), ``reward_drift.png``
(the curves) and ``reward_drift.json`` (every figure, both policies' success rates and every dim's effect too);
refuses to replace them without ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from mjx_irl import run as run_cli
from mjx_irl import runlog
from mjx_irl.cli import UsageError
from mjx_irl.demos import DemoError
from mjx_irl.envs import env_class
from mjx_irl.export import ExportError, load_export
from mjx_irl.irl.discriminator import unnormalized_reward
from mjx_irl.rl.policy import load_policy_npz
from mjx_irl.rl.rollout import success_rate, success_min_steps
from planner_fidelity import MODELS  # experiments/planner_fidelity.py
from reference_dapg import ReferencePool, reference_rollout  # experiments/reference_dapg.py

COLUMNS = ("iteration", "g_demos", "g_sampled_before", "g_sampled_after", "g_mean_before", "g_mean_after",
           "success_sampled_after", "success_mean_after")


def mean_reward(fixed_reward, obs: np.ndarray, actions: np.ndarray) -> float:
    """Mean of g(s, a) over steps; obs (..., obs_dim), actions (..., act_dim)."""
    values = unnormalized_reward(fixed_reward.spec, fixed_reward.discriminator_params,
                                 jnp.asarray(obs.reshape(-1, obs.shape[-1])),
                                 jnp.asarray(actions.reshape(-1, actions.shape[-1])))
    return float(jnp.mean(values))


def swap_attribution(fixed_reward, obs_before: np.ndarray, obs_after: np.ndarray,
                     actions_before: np.ndarray) -> dict[int, float]:
    """Per reward-input dim i: the change of mean g when only dim i of the earlier episodes' states takes the later
    episodes' value at the same step (actions kept), i.e. how much of the step's change of g dim i carries alone;
    key -1: all reward-input dims swapped at once (for a state-only reward the whole change). obs (T, N, obs_dim)."""
    base = mean_reward(fixed_reward, obs_before, actions_before)
    indices = tuple(fixed_reward.spec.reward_feature_indices)
    effects = {}
    for dims in [(i,) for i in indices] + [indices]:
        swapped = obs_before.copy()
        swapped[..., list(dims)] = obs_after[..., list(dims)]
        effects[dims[0] if len(dims) == 1 else -1] = mean_reward(fixed_reward, swapped, actions_before) - base
    return effects


def saved_iterations(run_dir: Path) -> list[int]:
    """The k with exports/export_k, policies/policy_k and policies/policy_{k-1}, ascending."""
    exports = {int(p.name.split("_")[1]) for p in (run_dir / "exports").glob("export_[0-9][0-9][0-9][0-9]")}
    policies = {int(p.stem.split("_")[1]) for p in (run_dir / "policies").glob("policy_[0-9][0-9][0-9][0-9].npz")}
    return sorted(k for k in exports if k in policies and k - 1 in policies)


def write_table(rows: list[dict], path: Path) -> None:
    header = ("| iteration k | g_k demos | g_k sampled, policy k-1 | g_k sampled, policy k | g_k mean actions, "
              "policy k-1 | g_k mean actions, policy k | success sampled, policy k | success mean actions, "
              "policy k |")
    lines = [header, "|" + "---:|" * len(COLUMNS)]
    lines += ["| " + " | ".join(f"{row[c]:.3f}" if c.startswith("success") else
                                f"{row[c]:.2f}" if c != "iteration" else str(row[c]) for c in COLUMNS) + " |"
              for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_dims_table(rows: list[dict], path: Path, shown: int = 3) -> None:
    lines = ["Per iteration k: the change of g_k from policy k-1's sampled episodes to policy k's, and the",
             "reward-input dims that carry it when swapped in alone (`swap_attribution`; obs dim: change of g_k).", "",
             "| iteration k | change of g_k | largest rises | largest falls |", "|---:|---:|---|---|"]
    for row in rows:
        effects = sorted(((effect, int(dim)) for dim, effect in row["dims_sampled"].items() if dim != "-1"),
                         reverse=True)
        cell = lambda part: ", ".join(f"{dim}: {effect:+.2f}" for effect, dim in part)  # noqa: E731
        lines.append(f"| {row['iteration']} | {row['g_sampled_after'] - row['g_sampled_before']:+.2f} | "
                     f"{cell(effects[:shown])} | {cell(effects[::-1][:shown])} |")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def plot(rows: list[dict], path: Path, title: str) -> None:
    from matplotlib.figure import Figure

    k = [row["iteration"] for row in rows]
    figure = Figure(figsize=(10, 3.6), layout="constrained")
    reward_axis, success_axis = figure.subplots(1, 2)
    for name, label in (("g_demos", "demonstrations"), ("g_sampled_before", "policy k-1, sampled"),
                        ("g_sampled_after", "policy k, sampled"), ("g_mean_before", "policy k-1, mean actions"),
                        ("g_mean_after", "policy k, mean actions")):
        reward_axis.plot(k, [row[name] for row in rows], label=label, linewidth=1.2,
                         linestyle="--" if name.endswith("before") else "-")
    reward_axis.set(xlabel="iteration k (the reward of fit k-1)", ylabel="mean learned reward per step g_k")
    reward_axis.legend(fontsize=7)
    for name, label in (("success_sampled_after", "sampled"), ("success_mean_after", "mean actions")):
        success_axis.plot(k, [row[name] for row in rows], label=label, linewidth=1.2)
    success_axis.set(xlabel="iteration k", ylabel="success rate of policy k", ylim=(-0.02, 1.02))
    success_axis.legend(fontsize=7)
    for axis in (reward_axis, success_axis):
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    runlog.save_figure_atomically(figure, path)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a reference_dapg.py IRL run")
    parser.add_argument("--sampled-episodes", type=int, default=8, help="sampled episodes per policy (default 8)")
    parser.add_argument("--mean-episodes", type=int, default=4, help="mean-action episodes per policy (default 4)")
    parser.add_argument("--model", choices=MODELS, help="the model CPU MuJoCo simulates (default: the run's)")
    parser.add_argument("--seed", type=int, default=0, help="resets and noise draws (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="processes stepping the envs (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier run")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run_dir = args.run_dir
    try:
        if args.sampled_episodes < 1 or args.mean_episodes < 0 or args.workers < 1:
            raise UsageError("--sampled-episodes and --workers must be >= 1, --mean-episodes >= 0")
        options, saved = run_cli.load_run_config(run_dir)
        if "reference" not in saved:
            raise UsageError(f"{run_dir} is not a run of experiments/reference_dapg.py")
        iterations = saved_iterations(run_dir)
        if not iterations:
            raise UsageError(f"{run_dir} has no exports/export_k with policies k-1 and k (an IRL run of "
                             "reference_dapg.py saves them with each policy since 2026-12-21)")
        outputs = [run_dir / "plots" / name for name in ("reward_drift.md", "reward_drift.png", "reward_drift.json",
                                                         "reward_drift_dims.md")]
        existing = [str(p) for p in outputs if p.exists()]
        if existing and not args.overwrite:
            raise UsageError(f"{', '.join(existing)} exist; pass --overwrite to replace them")
        demo_set = run_cli.load_demo_set(options)
        if demo_set is None:
            raise UsageError(f"{run_dir} names no demonstrations")
        rewards = {k: load_export(run_dir / "exports" / f"export_{k:04d}")[1] for k in iterations}
    except (UsageError, DemoError, ExportError) as error:
        print(f"reward_drift: error: {error}", file=sys.stderr)
        return 2

    horizon = env_class(options.task).episode_length
    min_steps = success_min_steps(options.task)
    demos = demo_set.flat()
    batch = args.sampled_episodes + args.mean_episodes
    rng = np.random.default_rng(args.seed)
    reset_seeds = rng.integers(0, 2**31 - 1, size=batch)
    model = args.model or saved["reference"]["model"]
    # The same noise draws for every policy: a pair's sampled episodes differ only by the policies.
    noise = np.random.default_rng([args.seed, 1]).standard_normal(
        (horizon, args.sampled_episodes, demos["actions"].shape[-1])).astype(np.float32)
    sampled, mean = slice(0, args.sampled_episodes), slice(args.sampled_episodes, batch)
    pool = ReferencePool(options.task, model, batch, args.workers)
    episodes = {}

    def episodes_of(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Policy k's episodes: obs (T, B, obs_dim), actions (T, B, act_dim), goal_achieved (T, B)."""
        if k not in episodes:
            policy = load_policy_npz(run_dir / "policies" / f"policy_{k:04d}.npz")
            trajectory = reference_rollout(pool, policy, reset_seeds, noise, horizon)
            episodes[k] = tuple(np.asarray(x) for x in (trajectory.obs, trajectory.actions, trajectory.goal_achieved))
        return episodes[k]

    rows = []
    try:
        for k in iterations:
            before, after = episodes_of(k - 1), episodes_of(k)
            reward = rewards[k]
            row = {"iteration": k, "g_demos": mean_reward(reward, demos["observations"], demos["actions"])}
            for name, (obs, actions, goals) in (("before", before), ("after", after)):
                row[f"g_sampled_{name}"] = mean_reward(reward, obs[:, sampled], actions[:, sampled])
                row[f"g_mean_{name}"] = (mean_reward(reward, obs[:, mean], actions[:, mean]) if args.mean_episodes
                                         else float("nan"))
                row[f"success_sampled_{name}"] = float(success_rate(goals[:, sampled], min_steps))
                row[f"success_mean_{name}"] = (float(success_rate(goals[:, mean], min_steps)) if args.mean_episodes
                                               else float("nan"))
            (obs_before, actions_before, _), (obs_after, _, _) = before, after
            row["dims_sampled"] = {str(i): effect for i, effect in swap_attribution(
                reward, obs_before[:, sampled], obs_after[:, sampled], actions_before[:, sampled]).items()}
            rows.append(row)
            episodes.pop(k - 1)
            print(" ".join(f"{c} {row[c]:.3g}" for c in COLUMNS), flush=True)
    finally:
        pool.close()
    out_md, out_png, out_json, out_dims = outputs
    out_md.parent.mkdir(parents=True, exist_ok=True)
    write_table(rows, out_md)
    write_dims_table(rows, out_dims)
    plot(rows, out_png, f"{options.task} {options.method}: each step's learned reward ({run_dir.name})")
    out_json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    print(f"wrote {out_md}, {out_dims}, {out_png}, {out_json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
