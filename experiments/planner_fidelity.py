"""Fidelity by planning: MPPI's success in the reference env against the reference env simulating other models.

    python experiments/planner_fidelity.py --task pen --seeds 0,1,5 [--models reference,ours] [--out FILE]

A task with no expert policy (pen, relocate) has no policy-level fidelity check; the planner is one. MPPI
(``mjx_irl/mppi.py``, the settings that made the shipped demonstrations) plans and acts in the reference env's own
code (reset, reward, success), while the physics comes from one of these models, all in CPU MuJoCo:

- ``reference``: the shipped model, as the reference env builds it;
- ``reference-no-noslip``: the same without its noslip solver (MJX has none);
- ``ours``: our edited model (``make(task).mj_model``: stand-in geometry, explicit contact pairs, no noslip) with
  the reference's solver iterations, since MJX's 3-4 Newton iterations converge like them (RESULTS.md);
- ``ours-elliptic``: the same with elliptic friction cones (``SimConfig.cone``).

A model on which the planner succeeds far less (or far more) than on the reference is harder (easier) to
manipulate than the task; far more is how the pen's mis-scaled prism twin was found (RESULTS.md, 2026-12-16:
the pen fell through the palm). Reports the goal steps of each episode (the demos'
success needs 20 of 100 on pen) and the mean. Episodes take 20-100 s each on this project's 2 CPU cores.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime
import statistics

from mjx_irl import mppi
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.envs import default_sim, make
from mjx_irl.envs.reference import make_reference, use_model
from report import finish_report, git_commit  # experiments/report.py


def model_factory(name: str, task: str):
    """``make_env`` for ``plan_episode``: the reference env of ``task`` simulating model ``name``. Our model is
    built once; each env gets its own copy, since the reference's resets write task parameters (pen's target,
    relocate's target, door's frame, hammer's board) into the model: envs alive at once must not share one."""
    model = None
    if name.startswith("ours"):
        sim = dataclasses.replace(default_sim(task), cone={"ours": "pyramidal", "ours-elliptic": "elliptic"}[name])
        model = make(task, sim).mj_model

    def make_env(task: str):
        env = make_reference(task)
        if name == "reference-no-noslip":
            env.model.opt.noslip_iterations = 0
        elif model is not None:
            own = copy.deepcopy(model)
            own.opt.iterations, own.opt.ls_iterations = env.model.opt.iterations, env.model.opt.ls_iterations
            use_model(env, own)
        return env

    return make_env


MODELS = ("reference", "reference-no-noslip", "ours", "ours-elliptic")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pen", choices=sorted(mppi.PLANNERS))
    parser.add_argument("--seeds", default="0,1,5", help="reset seeds (default 0,1,5)")
    parser.add_argument("--models", default="reference,ours", help=f"comma-separated, of {', '.join(MODELS)}")
    parser.add_argument("--out", help="append the Markdown table to this file")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    models = args.models.split(",")
    if unknown := sorted(set(models) - set(MODELS)):
        parser.error(f"unknown --models {unknown}; known: {', '.join(MODELS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    horizon = make(args.task).episode_length
    lines = [f"### MPPI goal steps per episode — {args.task}, CPU MuJoCo, {datetime.date.today()}, "
             f"commit {git_commit()}", "", "| model | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |",
             "|---|" + "---|" * (len(seeds) + 1)]
    for name in models:
        steps, make_env = [], model_factory(name, args.task)
        for seed in seeds:
            result = mppi.plan_episode(args.task, seed, horizon, make_env=make_env)
            steps.append(int(result["goal_achieved"].sum()))
            print(f"{name} seed {seed}: goal on {steps[-1]} of {horizon} steps ({result['seconds']:.0f} s)", flush=True)
        lines.append(f"| {name} | " + " | ".join(map(str, steps)) + f" | {statistics.mean(steps):.1f} |")
    finish_report(lines, args.out)


if __name__ == "__main__":
    main()
