"""Env throughput: env steps/s of ``jit(vmap(step))`` per task and batch size, next to the reference CPU env.

    python experiments/bench_env.py [--tasks hammer,door,pen,relocate] [--batches 1024,4096,16384]
        [--steps 50] [--variants [--variant-tasks hammer] [--variant-batches 1600,8192] [--variant-names A,B]]
        [--policy NPZ] [--reference] [--out results.md]

Each measurement jit-compiles a ``lax.scan`` of ``--steps`` env steps of ``vmap(step)`` under uniform random actions
in [-1, 1] (drawn inside the compiled function), runs it once to warm up, then times ``--repeats`` runs and reports
the median (env steps/s = batch * steps / seconds; one env step = 5 physics substeps). ``--policy`` acts with a
policy's mean actions instead (one task only): a policy that solves the task reaches the grasps and strikes that
random actions never do, and MJX's Newton loop stops once every env of the batch has converged, so those states
may cost more solver iterations (the IRL run's rollout costs more a step than this bench's random steps: RESULTS.md,
"The 200-iteration hammer IRL run whole"). ``--variants`` also times
``--variant-tasks`` at ``--variant-batches`` under alternative settings (each setting's gain goes into RESULTS.md).
All programs are compiled first, a few at a time (``--compile-workers``), then timed one at a time.
``--reference`` times the Gymnasium-Robotics env on one CPU core.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import statistics
import time
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.envs import SimConfig, default_sim, make
from mjx_irl.envs.hand import mjx
from mjx_irl.demos import TASK_SIZES
from mjx_irl.rl.policy import PolicyParams, load_policy_npz, mean_action, policy_sizes
from report import (compile_all, finish_report, git_commit, gpu_timing_lock, in_worker,  # experiments/report.py
                    report_even_if_stopped)

# Each variant sets these fields on the task's defaults (envs.default_sim).
VARIANTS = {
    "no contact cap": {"max_contact_points": -1},
    "contact cap 32": {"max_contact_points": 32},  # the default until 2026-12-24 (16 now: RESULTS.md, "Contact cap 16")
    "contact cap 24": {"max_contact_points": 24},
    "contact cap 16": {"max_contact_points": 16},
    "ls_iterations=12": {"ls_iterations": 12},  # the default until 2026-12-15 (4 now: RESULTS.md)
    "ls_iterations=6": {"ls_iterations": 6},  # the default from 2026-12-15 to 2026-12-24 (RESULTS.md, "Line search 4")
    # one Newton iteration less per physics step: at 3 the released hammer and door experts and our relocate policy
    # keep their MJX success, our pen policy drops from 84 % to 68 % (2 loses the experts, 1 diverges: RESULTS.md,
    # "Small batches"); these tell how the small-batch time scales with the solver loop. Hammer's default is 3
    # since 2026-12-25 (RESULTS.md, "Newton 3 for hammer"): 4 is the others' default and hammer's until then.
    "solver_iterations=4": {"solver_iterations": 4},
    "solver_iterations=3": {"solver_iterations": 3},
    "solver_iterations=2": {"solver_iterations": 2},
    "no hand self-collisions": {"hand_self_collisions": False},
    # MJX's broad phase cull (SimConfig.max_geom_pairs): the larger groups' narrow phase on 8 or 12 pairs only
    "max_geom_pairs=8": {"max_geom_pairs": 8},
    "max_geom_pairs=12": {"max_geom_pairs": 12},
    # MuJoCo's CG solver (SimConfig.solver): no Hessian Cholesky per iteration, but more iterations to converge;
    # the released experts need 16 of them in MJX (4 and 8 lose them: RESULTS.md, "MuJoCo's CG solver in MJX")
    "cg solver 16 iterations": {"solver": "cg", "solver_iterations": 16},
    # the candidate noslip stand-in (RESULTS.md, door transfer); its self-collisions are condim 3
    "elliptic cones": {"cone": "elliptic"},
    "elliptic cones, no hand self-collisions": {"cone": "elliptic", "hand_self_collisions": False},
}


@dataclasses.dataclass
class Job:
    task: str
    batch: int
    setting: str
    sim: SimConfig
    policy: PolicyParams | None = None  # act with its mean actions; None: uniform random actions
    env: object = None
    compiled: object = None
    compile_s: float = 0.0


def compile_job(job: Job, steps: int) -> Job:
    """Trace and compile (ahead of time) a scan of ``steps`` env steps of ``vmap(step)`` at ``job.batch``."""
    env = make(job.task, job.sim)
    batch = job.batch

    def run(key):
        states = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(states, k):
            if job.policy is None:
                actions = jax.random.uniform(k, (batch, env.action_size), jnp.float32, -1.0, 1.0)
            else:
                actions = mean_action(job.policy, states.obs)
            states = jax.vmap(env.step)(states, actions)
            return states, states.reward.mean()

        states, rewards = jax.lax.scan(body, states, jax.random.split(key, steps))
        return rewards, jnp.all(jnp.isfinite(states.data.qpos))

    start = time.perf_counter()
    job.compiled = jax.jit(run).lower(jax.random.PRNGKey(0)).compile()
    job.compile_s = time.perf_counter() - start
    job.env = env
    return job


def time_job(job: Job, steps: int, repeats: int) -> dict:
    jax.block_until_ready(job.compiled(jax.random.PRNGKey(0)))  # warm-up run
    times = []
    finite = True
    for r in range(repeats):
        start = time.perf_counter()
        _, ok = jax.block_until_ready(job.compiled(jax.random.PRNGKey(r + 1)))
        times.append(time.perf_counter() - start)
        finite &= bool(ok)
    # The timed region includes the batched reset: positions only since 2026-12-25 (before, one mjx.forward
    # per env, about one substep's work in 5 x steps).
    seconds = statistics.median(times)
    data = mjx.make_data(job.env.mjx_model)
    return {
        "task": job.task,
        "setting": job.setting,
        "batch": job.batch,
        "steps_per_s": job.batch * steps / seconds,
        "compile_s": job.compile_s,
        "finite": finite,
        "contact_pairs": int(job.env.mj_model.npair),
        "contact_slots": int(data._impl.contact.dist.shape[0]),
        "constraint_rows": int(data._impl.efc_J.shape[0]),
    }


def load_policy(parser: argparse.ArgumentParser, path: str, task: str) -> PolicyParams:
    """The policy of ``--policy``, or the parser's one-line error if it cannot act in ``task``."""
    try:
        policy = load_policy_npz(path)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
        parser.error(f"--policy {path}: {error}")
    sizes, task_sizes = policy_sizes(policy), TASK_SIZES[task]  # the sizes without building the env
    if sizes != task_sizes:
        parser.error(f"--policy {path} maps {sizes[0]} observations to {sizes[1]} actions; {task} has "
                     f"{task_sizes[0]} and {task_sizes[1]}")
    return policy


def policy_setting(setting: str, policy_path: str) -> str:
    """A table's setting cell for ``setting`` under ``--policy policy_path``."""
    return f"{setting}, mean actions of {policy_path}"


def time_reference(task: str, steps: int = 2000) -> float:
    from mjx_irl.envs.reference import make_reference

    ref = make_reference(task)
    ref.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, ref.action_space.shape[0]))
    start = time.perf_counter()
    for a in actions:
        ref.step(a)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default="hammer,door,pen,relocate")
    parser.add_argument("--batches", default="1024,4096,16384", help="MJX batch sizes ('' for none)")
    parser.add_argument("--steps", type=int, default=50, help="env steps per timed run (default: 50)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--variants", action="store_true", help="also time the settings of VARIANTS")
    parser.add_argument("--variant-tasks", default="hammer,relocate", help="tasks timed under --variants")
    parser.add_argument("--variant-batches", default="8192", help="batch sizes timed under --variants")
    parser.add_argument("--variant-names", help="comma-separated subset of VARIANTS (default: all)")
    # H100, 2026-12-14 (RESULTS.md): 2 env programs compiled together in 69 s, but 22 on 16 threads did not finish
    # in 430 s, nor 5 training steps on 8 threads in 510 s (XLA autotunes on the one GPU). Keep this small.
    parser.add_argument("--compile-workers", type=int, default=2,
                        help="programs compiled at once (default: 2; on one GPU, 4 compiled none of 8 programs in "
                             "330 s, 2026-12-24, RESULTS.md)")
    parser.add_argument("--policy", help="act with this policy's mean actions (npz, DAPG layout; one task only) "
                                         "instead of uniform random ones")
    parser.add_argument("--reference", action="store_true", help="time the reference CPU env on one core")
    parser.add_argument("--out", help="append the Markdown table to this file")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend

    device = jax.devices()[0].device_kind
    flags = os.environ.get("XLA_FLAGS", "")
    lines = [f"### Env throughput — {device}, {datetime.date.today()}, commit {git_commit()}"
             + (f", XLA_FLAGS={flags}" if flags else ""), "",
             "| task | setting | batch | env steps/s | compile s | contact pairs | contact slots | constraint rows "
             "| finite |", "|---|---|---|---|---|---|---|---|---|"]

    jobs = [Job(task, batch, "default", default_sim(task))
            for task in args.tasks.split(",") for batch in (int(b) for b in args.batches.split(",") if b)]
    if args.variants:
        names = args.variant_names.split(",") if args.variant_names else list(VARIANTS)
        unknown = sorted(set(names) - set(VARIANTS))
        if unknown:
            parser.error(f"unknown --variant-names {unknown}; known: {', '.join(VARIANTS)}")
        # A variant that only restates a task's defaults (hammer's solver_iterations=3) would time its default again.
        jobs += [Job(task, batch, name, sim)
                 for task in args.variant_tasks.split(",") for batch in (int(b) for b in args.variant_batches.split(","))
                 for name in names
                 if (sim := dataclasses.replace(default_sim(task), **VARIANTS[name])) != default_sim(task)]
    if args.policy:
        tasks = sorted({job.task for job in jobs})
        if len(tasks) != 1:
            parser.error(f"--policy acts in one task; the programs asked for are of {', '.join(tasks) or 'none'}")
        policy = load_policy(parser, args.policy, tasks[0])
        jobs = [dataclasses.replace(job, setting=policy_setting(job.setting, args.policy), policy=policy)
                for job in jobs]
    # XLA compiles outside the GIL, so a few programs compile at once (see --compile-workers). A signal (the call's
    # time limit) still writes the rows timed so far, without waiting for the compilations in flight.
    with report_even_if_stopped(lambda: lines, args.out):
        jobs = compile_all(lambda job: compile_job(job, args.steps), jobs, args.compile_workers)
        with gpu_timing_lock():
            for job in jobs:
                row = in_worker(time_job, job, args.steps, args.repeats)  # a signal need not wait for it
                lines.append(f"| {row['task']} | {row['setting']} | {row['batch']} | {row['steps_per_s']:,.0f} | "
                             f"{row['compile_s']:.0f} | {row['contact_pairs']} | {row['contact_slots']} | "
                             f"{row['constraint_rows']} | {row['finite']} |")
                print(lines[-1], flush=True)
                job.compiled = None  # free the executable before the next one runs
        if args.reference:
            lines += ["", "| task | reference CPU env steps/s (1 core, random actions) |", "|---|---|"]
            for task in args.tasks.split(","):
                lines.append(f"| {task} | {time_reference(task):,.0f} |")
                print(lines[-1], flush=True)
    finish_report(lines, args.out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
