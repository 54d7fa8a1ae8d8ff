"""Training on episodes simulated by CPU MuJoCo: the trainer's own update, the reference env's physics.

    python experiments/reference_dapg.py --task pen --method dapg --demos assets/demos/pen.npz \
        --init-policy assets/policies/pen_dapg.npz --num-envs 200 --iterations 100 --eval-episodes 32 \
        --workers 2 --model ours --out runs/pen-reference-dapg

Each iteration rolls out ``--num-envs`` sampled and ``--eval-episodes`` mean-action episodes in the
Gymnasium-Robotics env (``mjx_irl.envs.reference``: its reset, observation, dense v0 reward and success flag),
stepped in lockstep by ``--workers`` processes, and hands them to ``train.learn_stage``: the same reward stage
(``train.resolve_reward_stage``: the engineered reward for NPG / DAPG, a frozen one with ``--fixed-reward``, for
the IRL methods the discriminator fit, noise samples and reward normalisation), GAE, value fit and NPG / DAPG
step, jitted, as ``python -m mjx_irl.run``. Nothing of the update is re-implemented here.

Why: on this machine's 2 CPU cores MJX steps pen at about 140 env steps/s, CPU MuJoCo at about 2,300 per core
(RESULTS.md), so an iteration of the paper's 200 pen trajectories takes seconds instead of minutes. It makes
teachers for the tasks without an expert (pen) and answers CPU questions at the paper's batch size; it is not the
product (that is the MJX trainer) and its figures are not MJX figures.

Flags: the training flags of ``python -m mjx_irl.run`` (``--task``, ``--method`` (default dapg; the IRL methods
ours, ours-no-noise, airl, gail too), ``--beta``, ``--omega``, ``--mask``, ``--demos``, ``--demo-weight``,
``--demo-weight-decay``, ``--bc-epochs``, ``--exploration-std``, ``--min-log-std``, ``--cg-start``,
``--npg-step-size``, ``--seed``, ``--iterations``, ``--num-envs``, ``--eval-episodes``, ``--checkpoint-every``,
``--fixed-reward`` (default method then npg), ``--out``, ``--overwrite``; the rest are refused), plus
``--init-policy NPZ`` (start from this policy instead of behaviour cloning; ``--exploration-std`` then sets its
std), ``--model`` (the model CPU MuJoCo simulates: ``experiments/planner_fidelity.MODELS``; ``ours`` is our
MJX-edited model) and ``--workers``.

Writes into ``--out``: ``config.json`` (run.py's layout plus a ``reference`` entry, so
``experiments/compare_runs.py`` reads it), ``metrics.jsonl`` / ``.csv`` (run.py's metric names),
``policies/policy_NNNN.npz`` every ``--checkpoint-every`` iterations and at the end (``NNNN`` = iterations done;
DAPG-expert layout, ``python -m mjx_irl.evaluate`` takes them) and ``plots/curves.png``. There is no resume: a
continuation starts from a saved policy with ``--init-policy`` and a fresh value function. Ctrl-C or SIGTERM stops
the run after the iteration in progress, saves that iteration's policy and draws the curves (exit 130). An IRL
run also writes ``export/`` (``mjx_irl.export``'s layout: the last policy and learned reward) at its end or
interruption, for ``experiments/reward_landscape.py`` and ``--fixed-reward`` (here or in run.py), and with each saved
policy ``exports/export_NNNN/`` (that policy and the reward whose fit the step to it used); a continuation
with ``--init-policy`` starts a new discriminator. ``--fixed-reward EXPORT`` trains NPG / DAPG on that frozen
reward, as run.py's.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import signal
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl import cli, export, runlog, train
from mjx_irl import run as run_cli
from mjx_irl.cli import UsageError
from mjx_irl.demos import DemoError
from mjx_irl.rl.policy import load_policy_npz, log_prob, mean_action, policy_sizes, save_policy_npz, with_log_std
from mjx_irl.rl.rollout import Trajectory
from planner_fidelity import MODELS, model_factory  # experiments/planner_fidelity.py
from report import git_commit  # experiments/report.py

# run.py flags this script does not take: they concern MJX, sweeps or run.py's checkpoints.
REFUSED_FLAGS = ("cone", "sim", "sweep", "sweep_chunk", "devices", "resume", "seeds", "preset", "cg_iterations")
_mean_action, _log_prob = jax.jit(mean_action), jax.jit(log_prob)


@dataclasses.dataclass(frozen=True)
class ReferenceSettings:
    model: str  # planner_fidelity.MODELS
    workers: int
    init_policy: str | None  # absolute path, None: behaviour cloning on the demos (or none, npg)
    commit: str


@dataclasses.dataclass(frozen=True)
class ReferenceRunConfig:
    """``config.json``: run.py's ``options`` and ``train`` entries (compare_runs reads them) and this script's own."""

    options: run_cli.RunOptions
    train: train.TrainConfig
    reference: ReferenceSettings


def _worker(connection, task: str, model: str, num_envs: int) -> None:
    """Holds ``num_envs`` reference envs; answers ("reset", seeds (n,)) with obs (n, obs_dim) and ("step",
    actions (n, act_dim)) with (obs (n, obs_dim), v0 rewards (n,), success flags (n,))."""
    from mjx_irl.envs.reference import v0_reward

    # Ctrl-C in a terminal reaches the whole process group; the parent decides when to stop (after the iteration
    # in progress) and then sends "close".
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    make_env = model_factory(model, task)
    envs = [make_env(task) for _ in range(num_envs)]
    while True:
        try:
            command, payload = connection.recv()
        except (EOFError, ConnectionError):  # the parent is gone (killed): nothing left to answer
            return
        if command == "reset":
            connection.send(np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, payload)]))
        elif command == "step":
            observations, rewards, success = [], [], []
            for env, action in zip(envs, payload):
                obs, reward, _, _, info = env.step(np.asarray(action, np.float64))
                observations.append(obs)
                rewards.append(v0_reward(task, env, reward))
                success.append(bool(info["success"]))
            connection.send((np.stack(observations), np.asarray(rewards), np.asarray(success)))
        else:
            connection.close()
            return


class ReferencePool:
    """``num_envs`` reference envs split over ``workers`` processes, stepped in lockstep."""

    def __init__(self, task: str, model: str, num_envs: int, workers: int):
        context = multiprocessing.get_context("spawn")  # no fork of a process that has started JAX
        self.shares = [len(s) for s in np.array_split(np.arange(num_envs), min(workers, num_envs))]
        self.connections, self.processes = [], []
        for share in self.shares:
            parent, child = context.Pipe()
            process = context.Process(target=_worker, args=(child, task, model, share), daemon=True)
            process.start()
            self.connections.append(parent)
            self.processes.append(process)
        self.bounds = np.cumsum([0] + self.shares)

    def _scatter(self, command: str, batch: np.ndarray) -> list:
        for connection, lo, hi in zip(self.connections, self.bounds[:-1], self.bounds[1:]):
            connection.send((command, batch[lo:hi]))
        return [connection.recv() for connection in self.connections]

    def reset(self, seeds: np.ndarray) -> np.ndarray:
        return np.concatenate(self._scatter("reset", seeds))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        parts = self._scatter("step", actions)
        return tuple(np.concatenate([part[i] for part in parts]) for i in range(3))

    def close(self) -> None:
        for connection in self.connections:
            connection.send(("close", None))
        for process in self.processes:
            process.join(timeout=10)


def reference_rollout(pool: ReferencePool, policy, reset_seeds: np.ndarray, noise: np.ndarray,
                      horizon: int) -> Trajectory:
    """Episodes from ``env.reset(seed=reset_seeds[i])``: the first ``noise.shape[1]`` act with
    mean + exp(log_std) * noise[t] (``policy.sample_action`` with the noise given), the rest with the mean.

    Args:
      reset_seeds: (B,) ints; noise: (T, N, act_dim) standard normal draws, N <= B.

    Returns:
      a ``Trajectory`` (T, B, ...) as ``rl.rollout.rollout`` records it (rewards: the dense v0 reward; done and
      truncation at the horizon only: the reference envs do not terminate early, nor do ours).
    """
    sampled = noise.shape[1]
    std = np.exp(np.asarray(policy.trainable["log_std"], np.float32))
    obs = pool.reset(reset_seeds).astype(np.float32)
    observations, actions, rewards, next_observations, goals = [], [], [], [], []
    for t in range(horizon):
        action = np.array(_mean_action(policy, obs), np.float32)
        action[:sampled] += std * noise[t]
        next_obs, reward, goal = pool.step(action)
        next_obs = next_obs.astype(np.float32)
        observations.append(obs)
        actions.append(action)
        rewards.append(reward.astype(np.float32))
        next_observations.append(next_obs)
        goals.append(goal)
        obs = next_obs
    batch = len(reset_seeds)
    end = np.zeros((horizon, batch), bool)
    end[-1] = True
    obs_tb, actions_tb = jnp.asarray(np.stack(observations)), jnp.asarray(np.stack(actions))
    return Trajectory(
        obs=obs_tb,
        actions=actions_tb,
        rewards=jnp.asarray(np.stack(rewards)),
        next_obs=jnp.asarray(np.stack(next_observations)),
        done=jnp.asarray(end),
        truncation=jnp.asarray(end),
        goal_achieved=jnp.asarray(np.stack(goals)),
        step=jnp.asarray(np.broadcast_to(np.arange(horizon, dtype=np.int32)[:, None], (horizon, batch))),
        log_probs=_log_prob(policy, obs_tb, actions_tb),
        contact_cap_reached=jnp.zeros((horizon, batch), bool),
    )


def iteration_draws(seed: int, iteration: int, batch: int, horizon: int, sampled: int, action_size: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(reset seeds (batch,), action noise (T, sampled, act_dim)) of one iteration, from (seed, iteration) alone."""
    rng = np.random.default_rng([seed, iteration])
    return rng.integers(0, 2**31 - 1, batch), rng.standard_normal((horizon, sampled, action_size), np.float32)


def build_parser() -> argparse.ArgumentParser:
    parser = run_cli.build_parser()
    parser.prog = "python experiments/reference_dapg.py"
    parser.description = __doc__.split("\n\n")[0]
    parser.epilog = ("Exit status: 0 done, 2 bad input (nothing written), 130 interrupted (Ctrl-C or SIGTERM: after "
                     "the iteration in progress, whose policy is saved; --init-policy continues from it, for an IRL "
                     "method with a new discriminator).")
    parser.add_argument("--init-policy", type=Path, metavar="NPZ",
                        help="start from this policy (DAPG-expert npz layout) instead of behaviour cloning")
    parser.add_argument("--model", choices=MODELS, default="ours",
                        help="the model CPU MuJoCo simulates (default ours: our MJX-edited model, with the "
                             "reference's solver iterations; reference: the shipped one, noslip included)")
    parser.add_argument("--workers", type=int, default=2, help="processes stepping the envs (default 2)")
    return parser


def write_run_export(out: Path, state, config, options, env, run_dir, done: int, model: str) -> None:
    """``mjx_irl.export``'s layout for an IRL run's state after ``done`` iterations: its policy and learned reward."""
    export.write_export(out, state.policy, train.fixed_reward_from_irl_state(config, state), task=options.task,
                        method=options.method, episode_length=env.episode_length,
                        source={"run_dir": str(run_dir.path), "iteration": done, "simulator": "CPU MuJoCo",
                                "model": model})


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        given = [name for name in REFUSED_FLAGS if getattr(args, name, None) not in (None, False, ())]
        if given:
            raise UsageError(f"not taken here: --{given[0].replace('_', '-')} (see --help)")
        args.preset = "paper"  # 200 trajectories unless --num-envs, DAPG's iteration count unless --iterations
        args.method = args.method or ("npg" if args.fixed_reward is not None else "dapg")  # run.py's default too
        options = run_cli.resolve_options(args, None, "gpu")
        if args.init_policy is not None and not args.init_policy.is_file():
            raise UsageError(f"--init-policy {args.init_policy}: no such file")
        if args.workers < 1:
            raise UsageError(f"--workers must be at least 1, got {args.workers}")
        demo_set = run_cli.load_demo_set(options)
        fixed_reward = run_cli.load_fixed_reward(options)
        try:
            initial_policy = None if args.init_policy is None else load_policy_npz(args.init_policy)
        except (ValueError, KeyError, OSError) as error:
            raise UsageError(f"--init-policy {args.init_policy}: not a policy npz ({error})") from None
        sizes = run_cli.task_sizes(options.task)
        given = None if initial_policy is None else policy_sizes(initial_policy)
        if given is not None and given != sizes:
            raise UsageError(f"--init-policy {args.init_policy}: maps {given[0]} observations to {given[1]} "
                             f"actions; {options.task} has {sizes[0]} and {sizes[1]}")
        out = args.out or Path("runs") / f"{options.task}-reference-{options.method}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir = runlog.prepare_run_dir(out, overwrite=args.overwrite, resumable=False)
    except (UsageError, DemoError) as error:
        print(f"reference_dapg: error: {error}", file=sys.stderr)
        return 2

    config = run_cli.train_config_of(options)
    env = run_cli.make_env(options.task)
    raw_demos = None if demo_set is None else train.demos_for_training(demo_set, env.episode_length)
    init_fn, _ = train.make_train(config, env, raw_demos, fixed_reward=fixed_reward)
    demos = train.check_demos(config, env, raw_demos)
    state = jax.jit(init_fn)(jax.random.PRNGKey(config.seed))
    if initial_policy is not None:
        policy = initial_policy
        if options.exploration_std is not None:
            policy = with_log_std(policy, options.exploration_std)
        state = state.replace(policy=policy)
    init_policy = None if args.init_policy is None else str(args.init_policy.absolute())
    runlog.write_config(run_dir, ReferenceRunConfig(options, config, ReferenceSettings(
        args.model, args.workers, init_policy, git_commit())))
    reward_stage = train.resolve_reward_stage(config, env, demos, fixed_reward)
    learn = jax.jit(lambda s, trajectory, evaluation, keys: train.learn_stage(
        config, reward_stage, demos, s, trajectory, evaluation, keys))
    (run_dir.path / "policies").mkdir(exist_ok=True)
    sampled, evaluation_episodes = config.num_trajectories, config.evaluation_episodes
    pool = ReferencePool(options.task, args.model, sampled + evaluation_episodes, args.workers)
    print(f"{options.task} {options.method} on CPU MuJoCo ({args.model} model), {sampled} + {evaluation_episodes} "
          f"episodes per iteration, {args.workers} workers -> {run_dir.path}", flush=True)
    done = 0
    try:
        with runlog.MetricsWriter(run_dir, tensorboard=False) as writer, cli.DeferredInterrupt() as interrupt:
            for iteration in range(config.iterations):
                start = time.perf_counter()
                seeds, noise = iteration_draws(config.seed, iteration, sampled + evaluation_episodes,
                                               env.episode_length, sampled, env.action_size)
                batch = reference_rollout(pool, state.policy, seeds, noise, env.episode_length)
                rollout_seconds = time.perf_counter() - start
                trajectory, evaluation = train.split_evaluation(config, batch)
                # Four keys as train_step splits them, in another order (the runs of RESULTS.md used this one);
                # the first is unused: the rollout draws its resets and noise from (seed, iteration).
                _, reward_key, value_key, next_key = jax.random.split(state.key, 4)
                state, metrics = learn(state, trajectory, evaluation, (reward_key, value_key, next_key))
                metrics = {name: float(value) for name, value in jax.device_get(metrics).items()
                           if name != "iteration"}  # the writer's own column
                seconds = time.perf_counter() - start
                metrics.update(iteration_seconds=seconds, rollout_seconds=rollout_seconds,
                               env_steps_per_second=(sampled + evaluation_episodes) * env.episode_length / seconds)
                writer.write(iteration, metrics)
                done = iteration + 1
                policy_path = run_dir.path / "policies" / f"policy_{done:04d}.npz"
                if done % options.checkpoint_every == 0 or done == config.iterations or interrupt.requested:
                    save_policy_npz(state.policy, policy_path)
                    if config.is_irl:  # the reward of this iteration's fit, which the step to this policy used
                        write_run_export(run_dir.path / "exports" / f"export_{done:04d}", state, config, options,
                                         env, run_dir, done, args.model)
                evaluation_text = (f" eval {metrics['eval_success_rate']:.2f}" if evaluation_episodes else "")
                reward_text = (f"  disc loss {metrics['discriminator_loss']:.3f} "
                               f"({metrics['discriminator_updates']:.0f} updates)  learned-original r "
                               f"{metrics['return_learned_original_correlation']:+.2f}" if config.is_irl else "")
                print(f"iteration {iteration:4d}  success {metrics['success_rate']:.2f}{evaluation_text}  return "
                      f"{metrics['return_original']:9.1f}{reward_text}  kl {metrics['policy_kl']:.4f}  "
                      f"{seconds:5.1f} s", flush=True)
                if interrupt.requested:
                    break
    finally:
        pool.close()
    if config.is_irl:  # the learned reward, for reward_landscape.py and --fixed-reward (paper Fig. 3, Table I)
        write_run_export(run_dir.path / "export", state, config, options, env, run_dir, done, args.model)
    keys = (["success_rate", "return_original"] + (["eval_success_rate"] if evaluation_episodes else [])
            + (["return_learned", "return_learned_original_correlation", "discriminator_loss"] if config.is_irl
               else []))
    runlog.plot_curves(run_dir.metrics_jsonl, run_dir.plots_dir / "curves.png", keys,
                       title=f"{options.task} {options.method}, CPU MuJoCo ({args.model} model)")
    print(f"written: {run_dir.path}")
    if done < config.iterations:
        print(f"reference_dapg: interrupted after {done} of {config.iterations} iterations; its policy: {policy_path} "
              f"(continue with --init-policy {policy_path})", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
