"""Policy transfer: evaluate one policy in the reference Gymnasium-Robotics env and in our MJX env.

    python experiments/transfer.py --task hammer --policy ../shared/reference/dapg_policies/hammer.npz \
        [--episodes 50] [--backends mujoco,mjx] [--reference-option noslip_iterations=0] [--reference-model ours] \
        [--sim solver_iterations=1] [--json results.json]

The test that matters for the env port: a policy that solves a task in the reference env should solve it in ours
at a similar rate (issue: target >= 90 % for the released DAPG hammer and door experts, which succeed 50/50 in the
reference). Prints one line per backend and, with --json, writes both results. ``--reference-option NAME=VALUE``
(repeatable) sets a field of the reference model's ``opt`` first, to probe what a transfer gap comes from (RESULTS.md:
the MJX-trained door policy's gap is mostly the reference's noslip solver, which MJX lacks). ``--reference-model``
makes the reference env simulate another model in CPU MuJoCo (``planner_fidelity.MODELS``; ``ours``: our edited
model, with the reference's solver iterations unless ``--reference-option`` sets them), to tell the model edits'
share of a gap from MJX's own. ``--sim NAME=VALUE`` (repeatable) sets a field of the MJX env's ``SimConfig``, to
judge a faster solver setting by whether the policy still succeeds there; the MJX backend starts from the settings
an export records, as ``python -m mjx_irl.evaluate`` does (``evaluate.mjx_sim_config``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.evaluate import evaluate_mjx, evaluate_reference, mjx_sim_config
from mjx_irl.export import ExportError
from planner_fidelity import MODELS, model_factory  # experiments/planner_fidelity.py


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--policy", required=True, help="policy npz in the DAPG layout, or an export directory")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per backend (default: 50)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backends", default="mujoco,mjx", help="comma-separated subset of mujoco,mjx")
    parser.add_argument("--reference-option", action="append", default=[], metavar="NAME=VALUE",
                        help="set the reference model's opt.NAME to VALUE (repeatable), e.g. noslip_iterations=0")
    parser.add_argument("--reference-model", default="reference", choices=MODELS,
                        help="the model the mujoco backend simulates (default: reference, the shipped one)")
    parser.add_argument("--sim", action="append", default=[], metavar="NAME=VALUE",
                        help="set the MJX env's SimConfig.NAME to VALUE (repeatable), e.g. solver_iterations=1")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args()
    try:
        sim = mjx_sim_config(args.task, args.policy, args.sim)
    except (ValueError, ExportError) as error:
        parser.error(str(error))
    options = {}
    for item in args.reference_option:
        name, _, value = item.partition("=")
        try:
            options[name] = float(value)
        except ValueError:
            parser.error(f"--reference-option {item!r}: expected NAME=NUMBER")
    backends = args.backends.split(",")
    if unknown := [b for b in backends if b not in ("mujoco", "mjx")]:
        parser.error(f"--backends: unknown {', '.join(map(repr, unknown))} (choose from mujoco, mjx)")
    if "mjx" in backends:
        avoid_cpu_cholesky_deadlock()
    results = []
    for backend in backends:
        if backend == "mujoco":
            try:
                result = evaluate_reference(args.task, args.policy, args.episodes, args.seed, options,
                                            make_env=model_factory(args.reference_model, args.task))
            except ValueError as error:
                parser.error(str(error))
            result["reference_options"] = options
            result["reference_model"] = args.reference_model
        else:
            result = evaluate_mjx(args.task, args.policy, args.episodes, args.seed, sim=sim)
        result["policy"] = str(args.policy)
        results.append(result)
        print(f"{args.task:9s} {backend:7s} episodes {result['episodes']:4d}  success {result['success_rate']:6.1%}  "
              f"return {result['return_mean']:9.1f} ± {result['return_std']:7.1f}  ({result['seconds']:.1f} s)"
              + (f"  contact cap reached on {result['contact_cap_reached_fraction']:.2%} of steps"
                 if "contact_cap_reached_fraction" in result else ""),
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
