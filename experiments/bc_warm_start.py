"""How good a warm start behaviour cloning gives: success of the cloned policy in the reference env, by
demonstration set and BC epochs.

    python experiments/bc_warm_start.py --task relocate --demos assets/demos/relocate.npz,assets/demos/relocate_100.npz \
        --epochs 5,20,60 [--episodes 50] [--out results.md] [--save-policies DIR]

Each cell runs train's own warm start (``train.warm_start_stage``: BC with Adam lr 1e-3, batch 32, the demo
transforms and log-std of hand_dapg) with ``TrainConfig``'s defaults but the epochs, from the same initial policy
(key 0) and minibatch key (1) in every cell, then runs the clone's mean action for ``--episodes`` episodes of
the Gymnasium-Robotics reference env (``env.reset(seed=i)``, ``evaluate.evaluate_reference``). CPU is enough:
about 15 s per cell. Prints one Markdown table (appended to --out).
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path

from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from report import finish_report, git_commit  # experiments/report.py


def clone_path(folder: str, demos: str, epochs: int | str) -> Path:
    return Path(folder) / f"{Path(demos).stem}_bc{int(epochs)}.npz"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--demos", required=True, help="comma list of demonstration files")
    parser.add_argument("--epochs", default="5", help="comma list of BC epochs (default: 5, the DAPG paper's)")
    parser.add_argument("--episodes", type=int, default=50, help="reference episodes per cell (default: 50)")
    parser.add_argument("--out")
    parser.add_argument("--save-policies", metavar="DIR",
                        help="also save each clone as DIR/<demos file stem>_bc<epochs>.npz (DAPG-expert layout), "
                             "for python -m mjx_irl.evaluate or --init-policy")
    args = parser.parse_args()
    if args.save_policies:
        targets = [clone_path(args.save_policies, demos, epochs)
                   for demos in args.demos.split(",") for epochs in args.epochs.split(",")]
        taken = [str(target) for target in targets if target.exists()]
        if taken:
            parser.error(f"--save-policies would overwrite {', '.join(taken)}")
        Path(args.save_policies).mkdir(parents=True, exist_ok=True)
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    import jax

    from mjx_irl import train
    from mjx_irl.demos import load_demos
    from mjx_irl.evaluate import evaluate_reference
    from mjx_irl.rl.bc import BCConfig
    from mjx_irl.rl.policy import init_policy, save_policy_npz

    lines = [f"### Behaviour-cloning warm start, {args.task} — reference env, {args.episodes} episodes, "
             f"{datetime.date.today()}, commit {git_commit()}", "",
             "| demonstrations | trajectories | pairs | BC epochs | BC loss after | reference success | return |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for path in args.demos.split(","):
        demoset = load_demos(path, task=args.task)
        flat = demoset.flat()
        observations, actions = flat["observations"], flat["actions"]
        for epochs in (int(e) for e in args.epochs.split(",")):
            config = train.TrainConfig(task=args.task, method="dapg", bc=BCConfig(epochs=epochs))
            initial = init_policy(config.policy, jax.random.PRNGKey(0), observations.shape[1], actions.shape[1])
            cloned, metrics = train.warm_start_stage(config, initial, flat, jax.random.PRNGKey(1))
            if args.save_policies:
                save_policy_npz(cloned, clone_path(args.save_policies, path, epochs))
            result = evaluate_reference(args.task, cloned, args.episodes, 0)
            lines.append(f"| `{path}` | {demoset.num_trajectories} | {observations.shape[0]} | {epochs} | "
                         f"{float(metrics['bc_loss_after']):.4f} | {result['success_rate']:.0%} | "
                         f"{result['return_mean']:.1f} ± {result['return_std']:.1f} |")
            print(lines[-1], flush=True)
    finish_report(lines, args.out)


if __name__ == "__main__":
    main()
