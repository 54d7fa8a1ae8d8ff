"""Train a method on an Adroit task: ``python -m mjx_irl.run --task hammer``.

With no other flag this trains the paper's method ("ours": AIRL + reward-input mask + noise samples,
Orbik et al. 2021) on the shipped demonstrations ``assets/demos/<task>.npz``, with the ``paper``
preset on a GPU and the ``cpu-smoke`` preset otherwise (see ``mjx_irl.presets``), and ends by printing
the final success rate, the return under the task's original reward and where everything went.

The run directory (``--out``, default ``runs/<task>-<method>-<timestamp>``) is laid out as in
``mjx_irl.runlog``: ``config.json``, ``metrics.jsonl`` / ``metrics.csv``, ``tensorboard/``,
``checkpoints/`` (the whole stacked TrainState of every member + the config, see
``mjx_irl.checkpoint``) and ``plots/`` (learning curves; for sweeps also ``summary.md`` /
``summary.csv``: mean +/- std over seeds of each configuration's final values, like Table II of the
paper). ``python -m mjx_irl.export RUN_DIR`` turns a run into a self-contained policy + reward export.

Members. Every run trains a list of members (one per sweep configuration and seed; a plain run is one
member) under ``jax.vmap`` in one compiled program: ``vmap(init_fn)`` over PRNG keys and
``IRLHyperparams`` (beta, omega), then ``train.vmap_members(train_step)``. Members are cut into chunks of equal size
(the last one padded with copies of the last member, whose results are dropped), so every chunk runs
the same compiled program; on a GPU the chunk size is the largest that the compiled step's memory
analysis says fits into the free device memory (or ``--sweep-chunk``).

Host loop. ``train_step`` is compiled once and called once per iteration per chunk, rather than as a
``lax.scan`` over the iterations between two checkpoints: one iteration simulates
``num_envs x episode_length`` env steps, so a host round trip per iteration costs nothing measurable,
and it buys per-iteration metrics, progress, a NaN/Inf check after every iteration (the run stops at
the first one, naming iteration and quantity, with the last good checkpoint kept; exit status 3) and
checkpoints at any iteration.

Resume. ``--resume --out DIR`` restores the newest complete checkpoint and continues; the run's
settings come from its ``config.json`` (flags may only repeat them, except ``--iterations`` and
``--checkpoint-every``, which may change). Because a checkpoint holds the whole state, PRNG keys
included, a resumed run's metrics equal an uninterrupted run's bit for bit (on the same machine).

Bad input (unknown task or method, beta outside [0, 1], omega outside [0, 1), a bad demonstrations
file, an unparsable sweep, ``--resume`` without a checkpoint, an export that does not fit the task)
exits with status 2 and one line ``error: ...`` before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import mjx_irl
from mjx_irl import checkpoint, cli, parallel, presets, runlog, train
from mjx_irl.cli import UsageError
from mjx_irl.demos import TASK_SIZES, DemoError, DemoSet, load_dapg_pickle, load_demos
from mjx_irl.export import ExportError
from mjx_irl.envs import TASKS as ADROIT_TASKS
from mjx_irl.irl.config import METHODS as IRL_METHODS
from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.rl.bc import BCConfig
from mjx_irl.rl.npg import CG_INITIAL_GUESSES, DAPGConfig, NPGConfig
from mjx_irl.rl.policy import PolicyConfig

PROG = "python -m mjx_irl.run"
REPO_ROOT = Path(__file__).resolve().parents[1]
SHIPPED_DEMOS_DIR = REPO_ROOT / "assets" / "demos"
# Hidden from --help: a pure-JAX toy env (mjx_irl.envs.point_mass) so that tests run in seconds.
TEST_TASKS = ("point_mass",)
METHODS = train.METHODS
SWEEPABLE = {"beta": cli.validate_beta, "omega": cli.validate_omega}
# Metrics the final report, the progress line and the sweep table show.
SUCCESS_KEY = "success_rate"
RETURN_KEY = "return_original"
EVAL_SUCCESS_KEY = "eval_success_rate"  # of the mean-action episodes (--eval-episodes)
EVAL_RETURN_KEY = "eval_return_original"
# dapg and npg runs log these too (the discriminator's as zeros, the learned reward as the original one): as panels
# of their plots they would only show constants.
IRL_PLOT_KEYS = (
    "return_learned",
    "return_learned_original_correlation",
    "discriminator_loss",
    "discriminator_accuracy_expert",
    "discriminator_accuracy_policy",
    "discriminator_accuracy_noise",
    "reward_norm_mean",
    "reward_norm_std",
)
PLOT_KEYS = (SUCCESS_KEY, EVAL_SUCCESS_KEY, RETURN_KEY, EVAL_RETURN_KEY, *IRL_PLOT_KEYS, "policy_kl", "value_loss")
# disc_updates: a fit whose first minibatch is already under the stop makes none, and the reward stays as it was
PROGRESS_KEYS = {"success": SUCCESS_KEY, "eval_success": EVAL_SUCCESS_KEY, "return": RETURN_KEY,
                 "disc_loss": "discriminator_loss", "disc_updates": "discriminator_updates"}
RL_PROGRESS_KEYS = {"success": SUCCESS_KEY, "eval_success": EVAL_SUCCESS_KEY, "return": RETURN_KEY,
                    "kl": "policy_kl"}  # dapg/npg: no discriminator
# Iteration counters the trainer reports; the metrics files have their own ``iteration`` column.
_DROPPED_METRICS = ("iteration",)
# The fraction of free device memory a chunk of members may plan to use (headroom for fragmentation).
USABLE_MEMORY_FRACTION = 0.8


# --------------------------------------------------------------------------------------------------
# Options: the resolved command line


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """What the run was asked to do, with every default resolved (stored in ``config.json``).

    Attributes:
      task, method, preset: as the flags.
      iterations: training iterations of the whole run.
      num_envs: trajectories (parallel envs) per iteration and member.
      checkpoint_every: iterations between checkpoints.
      seeds: one member per seed (and sweep configuration).
      beta, omega, mask: explicit IRL settings, None where the method's default applies.
      sweep: ``((name, values), ...)`` from ``--sweep``.
      sweep_chunk: members per compiled chunk asked for, None to estimate it.
      demos: absolute path of the demonstrations, None for none (npg).
      fixed_reward: absolute path of a reward export to train on, None to learn or use the env's.
      cone: the MJX contacts' friction cone (``SimConfig.cone``).
      sim: ``((name, value), ...)``, the other ``SimConfig`` fields ``--sim`` set on the task's defaults
        (``envs.default_sim``), sorted by name.
      demo_weight, demo_weight_decay: DAPG's lambda0 and lambda1 (``DAPGConfig``), None for its defaults.
      evaluation_episodes: mean-action episodes per iteration and member (``TrainConfig.evaluation_episodes``).
      bc_epochs: epochs of the behaviour-cloning warm start (``BCConfig.epochs``), None for its default.
      exploration_std: the clone's action std (``BCConfig.exploration_std``), None for the demo actions' std.
      min_log_std: the policy's log-std floor (``PolicyConfig.min_log_std``), None for its default.
      cg_initial_guess, cg_iterations: the NPG step's CG (``NPGConfig``), None for its defaults.
      npg_step_size: the NPG step's normalised step size delta (``NPGConfig``), None for its default.
      mask_shaping: whether AIRL's shaping potential h sees only the masked features too
        (``IRLConfig.mask_shaping``), None for its default.
      discriminator_loss_threshold: a fit stops at the first minibatch whose loss is below it
        (``IRLConfig.loss_threshold``), None for its default.
      deterministic: XLA's deterministic GPU kernels (``cli.request_deterministic_gpu_ops``), so that the same
        command repeats bit for bit on a GPU too.
    """

    task: str
    method: str
    preset: str
    iterations: int
    num_envs: int
    checkpoint_every: int
    seeds: tuple[int, ...]
    beta: float | None = None
    omega: float | None = None
    mask: bool | None = None
    sweep: tuple[tuple[str, tuple[float, ...]], ...] = ()
    sweep_chunk: int | None = None
    demos: str | None = None
    fixed_reward: str | None = None
    cone: str = "pyramidal"  # runs before 2026-12-15 have no such entry in config.json: pyramidal
    demo_weight: float | None = None  # runs before 2026-12-17 have neither entry: DAPGConfig's defaults
    demo_weight_decay: float | None = None
    evaluation_episodes: int = 0  # runs before 2026-12-17's eighth session have no entry: none
    bc_epochs: int | None = None  # runs before 2026-12-17's ninth session have no entry: BCConfig's default
    exploration_std: float | None = None  # runs before 2026-12-18 have none of these five: the config defaults
    min_log_std: float | None = None
    cg_initial_guess: str | None = None
    cg_iterations: int | None = None
    npg_step_size: float | None = None
    discriminator_loss_threshold: float | None = None  # runs before 2026-12-21's twentieth session: the default
    mask_shaping: bool | None = None  # runs before it masked h: from_json reads a missing entry as True
    sim: tuple[tuple[str, Any], ...] = ()  # runs before 2026-12-24's thirtieth session: from_json, LEGACY_SIM
    deterministic: bool = False  # runs before 2026-12-25's thirty-sixth session have no entry: they were not

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunOptions:
        """Inverse of ``runlog.config_to_json`` for this class (lists back to tuples)."""
        data = dict(data)
        data["seeds"] = tuple(data["seeds"])
        data["sweep"] = tuple((name, tuple(values)) for name, values in data["sweep"])
        if "mask_shaping" not in data and data["method"] in IRL_METHODS:
            data["mask_shaping"] = True  # what every IRL run before the entry existed did
        data["sim"] = tuple((name, value) for name, value in data.get("sim", LEGACY_SIM))
        return cls(**data)


# What a run started before ``--sim`` existed simulated, where today's defaults differ (6 line-search iterations
# from 2026-12-15 to 2026-12-24: RESULTS.md, "Line search 4"; a contact cap of 32 until 2026-12-24's thirty-first
# session: "Contact cap 16"; 4 Newton iterations on every task until 2026-12-25, hammer's 3 since: "Newton 3 for
# hammer"), so that resuming it continues the same physics. Runs since record their SimConfig.
LEGACY_SIM = (("ls_iterations", 6), ("max_contact_points", 32), ("solver_iterations", 4))


def sim_overrides(task: str, cone: str, recorded: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """``RunOptions.sim`` that rebuilds a recorded ``SimConfig`` (``config.json``'s "sim", as a dict) under today's
    defaults: its fields, the cone excepted (``--cone``), that differ from them, sorted by name. A field the record
    lacks (added to SimConfig since) takes the task's default; one SimConfig lacks is a ValueError."""
    from mjx_irl.envs import sim_config_from_json, sim_differences

    today = sim_config_of(task, cone)
    changed = sim_differences(sim_config_from_json(recorded, today), today)
    return tuple(sorted((name, value) for name, value in changed if name != "cone"))


@dataclasses.dataclass(frozen=True)
class Member:
    """One trained member: a sweep configuration (``values``, name -> value) and a seed."""

    seed: int
    values: tuple[tuple[str, float], ...] = ()

    @property
    def configuration(self) -> str:
        return cli.configuration_label(dict(self.values))

    def labels(self) -> dict[str, Any]:
        return {"config": self.configuration, "seed": self.seed}


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything ``config.json`` and each checkpoint's ``meta.json`` record.

    Attributes:
      options: the resolved command line.
      train: the trainer's configuration.
      members: the members, in the order of the metrics rows and of the stacked state.
      chunk_size: members per compiled chunk (the checkpoint's state is a tuple of such chunks).
      sim: the env's ``SimConfig`` with every default resolved (None for the test tasks): what the run simulated,
        which a resume continues whatever today's defaults (``load_run_config``).
      package_version: mjx_irl's version.
    """

    options: RunOptions
    train: train.TrainConfig
    members: tuple[Member, ...]
    chunk_size: int
    sim: Any = None
    package_version: str = mjx_irl.__version__

    @property
    def is_sweep(self) -> bool:
        """Several members, or a sweep of one: its metrics rows carry ``config`` and ``seed`` labels."""
        return len(self.members) > 1 or bool(self.options.sweep)


# Options a resumed run may change: they do not alter what is computed, only how long and how often it is saved.
RESUME_MAY_CHANGE = ("iterations", "checkpoint_every")


def _int_at_least(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise UsageError(f"{text!r} is not an integer") from None
    if value < minimum:
        raise UsageError(f"must be at least {minimum}, got {value}")
    return value


def _sim_item(text: str) -> tuple[str, Any]:
    from mjx_irl.envs import sim_changes

    _rejects(text.partition("=")[0] == "cone", f"--sim {text!r}: the friction cone is --cone")
    try:
        ((name, value),) = sim_changes([text]).items()
    except ValueError as error:
        raise UsageError(str(error).removeprefix("--sim ")) from None  # argparse names the flag already
    return name, value


def _positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def _nonnegative_int(text: str) -> int:
    return _int_at_least(text, 0)


def _exploration_std(text: str) -> float:
    return cli.validate_positive(text, "--exploration-std", "the clone's action std")


def _npg_step_size(text: str) -> float:
    return cli.validate_positive(text, "--npg-step-size", "the normalised NPG step size")


def _discriminator_loss_threshold(text: str) -> float:
    return cli.validate_positive(text, "--discriminator-loss-threshold", "the loss that stops a discriminator fit")


def _min_log_std(text: str) -> float:
    # below 0: the floor must lie under a fresh policy's std of 1 (PolicyConfig.init_log_std)
    return cli.validate_negative(text, "--min-log-std", "the policy's log-std floor")


def _task(text: str) -> str:
    if text not in ADROIT_TASKS + TEST_TASKS:
        raise UsageError(f"unknown task {text!r}; expected one of {', '.join(ADROIT_TASKS)}")
    return text


def _sweep(text: str) -> tuple[str, tuple[float, ...]]:
    return cli.parse_sweep(text, SWEEPABLE)


def _devices(text: str) -> int | str:
    return "auto" if text == "auto" else _positive_int(text)


def build_parser() -> argparse.ArgumentParser:
    """The command line; every default is documented with where it comes from.

    All option defaults are None here and resolved by ``resolve_options``, so that a resumed run can tell
    the flags given from the ones left out.
    """
    irl = IRLConfig()
    paper, smoke = presets.PAPER, presets.CPU_SMOKE
    parser = cli.ArgumentParser(
        prog=PROG,
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Exit status: 0 done, 2 bad input (nothing written), 3 training diverged (NaN/Inf), 130 interrupted "
               "(Ctrl-C or SIGTERM: the last completed iteration is checkpointed first; --resume continues).",
    )
    add = parser.add_argument
    add("--task", type=_task, help=f"Adroit task: {', '.join(ADROIT_TASKS)} (required unless --resume)")
    add("--method", choices=METHODS,
        help="ours (default; Orbik et al. 2021: AIRL + reward-input mask + noise samples), ours-no-noise, airl "
             "(Fu et al. 2018), gail (Ho & Ermon 2016), dapg, npg (Rajeswaran et al. 2018); with --fixed-reward "
             "the default is npg")
    add("--preset", choices=tuple(presets.PRESETS),
        help=f"run size (mjx_irl/presets.py): paper = {paper.num_trajectories} trajectories/iteration and "
             f"{paper.irl_iterations} iterations (IRL: the authors' 200 outer iterations of 1-4 policy updates "
             f"each, 200 discriminator fits; {paper.rl_iterations} for dapg/npg) as the paper; gpu = "
             f"{presets.GPU.num_trajectories} trajectories/iteration; cpu-smoke = {smoke.num_trajectories} "
             f"trajectories, {smoke.irl_iterations} iterations, under 10 minutes on 2 CPU cores. "
             "Default: paper on a GPU, else cpu-smoke")
    add("--beta", type=cli.validate_beta,
        help=f"reward-normalisation step beta in [0, 1] (Orbik et al. Eq. 7; 0 = off). Default "
             f"{irl.reward_norm_step} (authors' code, IRL.yaml normalization_lr)")
    add("--omega", type=cli.validate_omega,
        help=f"noise-sample ratio omega in [0, 1) (method ours only). Default {irl.noise_sample_ratio} "
             "(Orbik et al.; authors' code samples_percent 20)")
    add("--discriminator-loss-threshold", type=_discriminator_loss_threshold, metavar="LOSS",
        help=f"IRL methods: a discriminator fit stops at the first minibatch whose loss is below LOSS (> 0). "
             f"Default {irl.loss_threshold} (Orbik et al.); the authors' code stops at 3.5 (AIRL.fit's "
             "minimal_loss default, which their IRL.fit_irl does not override; it is on AIRL's loss scale: "
             "GAIL's cross-entropy starts near 0.69, so at 3.5 a gail fit never updates)")
    add("--mask", action=argparse.BooleanOptionalAction,
        help="feed the reward model only the task features of the observation (Orbik et al.). Default: on for "
             "ours and ours-no-noise, off for airl and gail")
    add("--mask-shaping", action=argparse.BooleanOptionalAction,
        help="with the mask on, feed AIRL's shaping potential h (state-only f = g(s) + h(s') - h(s)) the masked "
             "features too. Default off: h sees the whole observation, as in the authors' code (airl_state.py "
             "Discriminator masks only g's input); this project masked h too before 2026-12-21")
    add("--cone", choices=("pyramidal", "elliptic"),
        help="friction cone of the MJX contacts. Default pyramidal (as shipped); elliptic (the hand "
             "self-collisions become near-frictionless condim 3) stands in for the reference's noslip, which MJX "
             "lacks (experiments/RESULTS.md, door transfer)")
    add("--sim", type=_sim_item, action="append", metavar="NAME=VALUE",
        help="set the MJX env's SimConfig.NAME to VALUE (repeatable), e.g. max_contact_points=32 or "
             "ls_iterations=6 (the defaults until 2026-12-24) or solver_iterations=4 (hammer's until 2026-12-25). "
             "Default: none, the task's values (SimConfig's in mjx_irl/envs/hand.py, each with its source in "
             "experiments/RESULTS.md, hammer's 3 Newton iterations in mjx_irl/envs/hammer.py); the friction cone "
             "is --cone. --resume continues with the settings the run recorded")
    add("--deterministic", action="store_true", default=None,
        help="GPU: XLA's deterministic kernels (XLA_FLAGS=--xla_gpu_deterministic_ops=true), so that the same "
             "command repeats its metrics bit for bit on the same GPU and software. Without it two GPU runs differ "
             "from the first iteration on; with it 3 hammer iterations repeated byte for byte (one H100, "
             "2026-12-25: experiments/RESULTS.md, \"Hammer's Table I on MJX to 100 iterations\"). Its cost in "
             "speed is not measured yet. The CPU repeats either way. --resume keeps the run's setting. Default: off")
    add("--demo-weight", type=cli.validate_demo_weight, metavar="LAMBDA0",
        help=f"dapg: weight of the demonstrations in the policy gradient at iteration 0, lambda0 (>= 0). Default "
             f"{DAPGConfig.lambda0} (DAPG paper; the IRL authors' code and hand_dapg dapg.txt: 0.01)")
    add("--demo-weight-decay", type=cli.validate_demo_weight_decay, metavar="LAMBDA1",
        help=f"dapg: the weight at iteration k is lambda0 * lambda1^k, lambda1 in (0, 1]. Default "
             f"{DAPGConfig.lambda1} (DAPG paper; the IRL authors' code: 0.99)")
    add("--eval-episodes", dest="evaluation_episodes", type=_nonnegative_int, metavar="N",
        help="episodes per iteration and member run with the mean action beside the sampled ones, for the "
             "eval_success_rate / eval_return_original curves (the policy as exported; no update uses them). "
             f"Default: the preset's ({paper.evaluation_episodes} for paper: hand_dapg dapg.txt eval_rollouts 25, "
             "rounded up to a multiple of 8 GPUs; "
             f"{smoke.evaluation_episodes} for cpu-smoke); 0 = none")
    add("--bc-epochs", type=_positive_int, metavar="N",
        help=f"epochs of the behaviour-cloning warm start on the demonstrations. Default {BCConfig.epochs} "
             "(DAPG paper and hand_dapg dapg.txt bc_epochs; their pen used 1)")
    add("--exploration-std", type=_exploration_std, metavar="STD",
        help="the behaviour clone's action std in every dim, instead of the demo actions' std (hand_dapg). "
             "Below exp(--min-log-std) it needs the floor lowered too. Default: the demo actions' std")
    add("--min-log-std", type=_min_log_std, metavar="LOG_STD",
        help=f"floor of the policy's log std. Default {PolicyConfig.min_log_std} (mjrl gaussian_mlp.py "
             "min_log_std: std 0.05)")
    add("--cg-start", dest="cg_initial_guess", choices=CG_INITIAL_GUESSES,
        help="first iterate of the NPG step's conjugate gradient: gradient (x0 = g, mjrl npg_cg.py; the "
             "default) or zero (x0 = 0: the step keeps its KL however far CG is from the solution, which "
             "matters at a small std, mjx_irl/rl/npg.py)")
    add("--cg-iterations", type=_positive_int, metavar="N",
        help=f"conjugate-gradient iterations of the NPG step. Default {NPGConfig.cg_iterations} (mjrl npg_cg.py)")
    add("--npg-step-size", type=_npg_step_size, metavar="DELTA",
        help=f"normalised step size delta of the NPG step (its KL is about delta / 2). Default "
             f"{NPGConfig.normalized_step_size} (DAPG paper)")
    add("--seed", type=int, help=f"PRNG seed. Default {train.TrainConfig.seed} (hand_dapg dapg.txt)")
    add("--seeds", type=cli.parse_seeds,
        help="train several seeds at once, vmapped, e.g. 0-4 or 0,2,5 (replaces --seed)")
    add("--iterations", type=_positive_int,
        help=f"training iterations, one policy update each. Default: the preset's (paper: {paper.irl_iterations} "
             f"for the IRL methods, the policy updates of the authors' IRL.yaml train.steps 200, mjx_irl/presets.py; "
             f"{paper.rl_iterations} for dapg/npg, their default.yaml)")
    add("--num-envs", type=_positive_int,
        help="trajectories (parallel envs) per iteration and member. Default: the preset's "
             f"({paper.num_trajectories} for paper, as the DAPG paper and the authors' default.yaml)")
    add("--demos", type=Path,
        help="demonstrations (.npz of mjx_irl.demos, the DAPG npz export, or a DAPG .pickle). Default "
             "assets/demos/<task>.npz; npg uses none unless given")
    add("--out", type=Path, help="run directory. Default runs/<task>-<method>-<YYYYmmdd-HHMMSS>")
    add("--resume", action="store_true",
        help="continue the run in --out from its newest complete checkpoint, with its settings")
    add("--overwrite", action="store_true", help="move a non-empty --out aside (to <out>.old-<timestamp>) and start anew")
    add("--checkpoint-every", type=_positive_int,
        help="iterations between checkpoints (one is also written at the end). Default: the preset's "
             f"({paper.checkpoint_every} for paper: authors' default.yaml save_freq)")
    add("--fixed-reward", type=Path, metavar="EXPORT",
        help="train the policy from scratch on the frozen reward of an export (python -m mjx_irl.export), as "
             "Table I of the paper; implies --method npg unless dapg is given")
    add("--sweep", type=_sweep, action="append", metavar="NAME=V1,V2,...",
        help="sweep beta or omega over values (repeat for a grid); all members are trained at once, vmapped")
    add("--sweep-chunk", type=_positive_int,
        help="members per compiled chunk. Default: all that fit into free GPU memory (by the compiled step's "
             "memory analysis); all on a CPU")
    add("--devices", type=_devices, metavar="N|auto",
        help="spread the members (sweep configurations x seeds) over N local devices, or all of them (auto); "
             "each chunk is rounded up to a multiple of N with padding members. A single run (one member) "
             "splits its env batch over the N devices instead (--num-envs a multiple of N). "
             "Default 1 (mjx_irl/parallel.py)")
    add("--sleep-per-iteration", type=float, default=0.0, help=argparse.SUPPRESS)  # test hook (SIGKILL test)
    return parser


def _rejects(condition: bool, message: str) -> None:
    if condition:
        raise UsageError(message)


def _absolute(path: Path | str | None) -> str | None:
    return None if path is None else str(Path(path).expanduser().absolute())


def _flags_given(args: argparse.Namespace) -> dict[str, Any]:
    """The RunOptions fields the command line sets explicitly, normalised as RunOptions stores them."""
    given = {field.name: getattr(args, field.name, None) for field in dataclasses.fields(RunOptions)}
    given["seeds"] = args.seeds if args.seeds is not None else (args.seed,) if args.seed is not None else None
    given["sweep"] = tuple(args.sweep) if args.sweep is not None else None
    if args.sim is not None:
        names = [name for name, _ in args.sim]
        repeated = sorted({name for name in names if names.count(name) > 1})
        _rejects(bool(repeated), f"--sim given more than once for {', '.join(repeated)}")
    given["sim"] = tuple(sorted(dict(args.sim).items())) if args.sim is not None else None
    given["demos"], given["fixed_reward"] = _absolute(args.demos), _absolute(args.fixed_reward)
    return {name: value for name, value in given.items() if value is not None}


def resolve_options(args: argparse.Namespace, saved: RunOptions | None, backend: str) -> RunOptions:
    """The run's options: the flags given, else (on resume) the saved run's, else the defaults; then checked.

    Raises:
      UsageError: for contradictory or inapplicable flags, or (on resume) flags that change the run.
    """
    _rejects(args.seed is not None and args.seeds is not None, "give --seed or --seeds, not both")
    flags = _flags_given(args)
    if saved is not None:
        if flags.get("sim") is not None:  # --sim on resume may restate the run's settings, on top of them
            restated = sim_config_of(saved.task, saved.cone, tuple({**dict(saved.sim), **dict(flags["sim"])}.items()))
            if restated == sim_config_of(saved.task, saved.cone, saved.sim):
                flags["sim"] = saved.sim
        changed = [name for name, value in flags.items()
                   if name not in RESUME_MAY_CHANGE and value != getattr(saved, name)]
        _rejects(bool(changed), f"--resume: the run was started with other {', '.join(changed)} "
                                "(a resumed run keeps its settings; start a new run to change them)")
        return dataclasses.replace(saved, **{name: flags[name] for name in RESUME_MAY_CHANGE if name in flags})

    _rejects("task" not in flags, "--task is required")
    task = flags["task"]
    fixed_reward = flags.get("fixed_reward")
    method = flags.get("method", "npg" if fixed_reward is not None else "ours")
    preset = presets.PRESETS[flags.get("preset", presets.default_preset_name(backend))]
    sweep = flags.get("sweep", ())
    cli.sweep_grid(sweep)  # rejects a name swept twice
    beta, omega, mask = flags.get("beta"), flags.get("omega"), flags.get("mask")
    swept = {name for name, _ in sweep}
    irl = method in IRL_METHODS
    _rejects(not irl and (beta is not None or "beta" in swept),
             f"beta applies to the IRL methods ({', '.join(IRL_METHODS)}), not {method}")
    _rejects(not irl and mask is not None, f"--mask applies to the IRL methods, not {method}")
    _rejects(not irl and "mask_shaping" in flags, f"--mask-shaping applies to the IRL methods, not {method}")
    _rejects(not irl and "discriminator_loss_threshold" in flags,
             f"--discriminator-loss-threshold applies to the IRL methods, not {method}")
    _rejects((omega is not None or "omega" in swept) and method != "ours",
             f"omega (noise samples) applies to method ours only, not {method}")
    _rejects(method == "airl" and mask is True,
             "plain airl sees the whole observation; AIRL with the reward-input mask is --method ours-no-noise")
    _rejects(fixed_reward is not None and irl,
             f"--fixed-reward trains on a frozen reward with npg or dapg; method {method} learns its own")
    _rejects(method != "dapg" and ("demo_weight" in flags or "demo_weight_decay" in flags),
             f"--demo-weight and --demo-weight-decay apply to method dapg, not {method}")
    demos = flags.get("demos")
    if demos is None and method != "npg":
        shipped = SHIPPED_DEMOS_DIR / f"{task}.npz"
        _rejects(not shipped.is_file(), f"no shipped demonstrations for {task} ({shipped} is missing); "
                                        "pass --demos PATH")
        demos = str(shipped)
    for flag, name in (("--bc-epochs", "bc_epochs"), ("--exploration-std", "exploration_std")):
        _rejects(demos is None and name in flags,
                 f"{flag}: method {method} without --demos has no behaviour-cloning warm start")
    exploration_std = flags.get("exploration_std")
    min_log_std = flags.get("min_log_std", PolicyConfig.min_log_std)
    if exploration_std is not None:
        log_std = math.log(exploration_std)
        _rejects(log_std < min_log_std,
                 f"--exploration-std {exploration_std:g} (log {log_std:.3g}) is below the log-std floor "
                 f"{min_log_std:g}, which would raise it to {math.exp(min_log_std):.3g}: pass --min-log-std "
                 f"{math.floor(log_std * 100) / 100:g} or lower")
    return RunOptions(
        task=task,
        method=method,
        preset=preset.name,
        iterations=flags.get("iterations", preset.iterations(method)),
        num_envs=flags.get("num_envs", preset.num_trajectories),
        checkpoint_every=flags.get("checkpoint_every", preset.checkpoint_every),
        seeds=flags.get("seeds", (train.TrainConfig.seed,)),
        beta=beta,
        omega=omega,
        mask=mask,
        sweep=sweep,
        sweep_chunk=flags.get("sweep_chunk"),
        demos=demos,
        cone=flags.get("cone", "pyramidal"),
        sim=flags.get("sim", ()),
        fixed_reward=fixed_reward,
        demo_weight=flags.get("demo_weight"),
        demo_weight_decay=flags.get("demo_weight_decay"),
        evaluation_episodes=flags.get("evaluation_episodes", preset.evaluation_episodes),
        bc_epochs=flags.get("bc_epochs"),
        exploration_std=exploration_std,
        min_log_std=flags.get("min_log_std"),
        cg_initial_guess=flags.get("cg_initial_guess"),
        cg_iterations=flags.get("cg_iterations"),
        npg_step_size=flags.get("npg_step_size"),
        discriminator_loss_threshold=flags.get("discriminator_loss_threshold"),
        mask_shaping=flags.get("mask_shaping"),
        deterministic=flags.get("deterministic", False),
    )


# --------------------------------------------------------------------------------------------------
# Building the trainer


def members_of(options: RunOptions) -> tuple[Member, ...]:
    """One member per sweep configuration (the last sweep varies fastest) and seed (fastest)."""
    return tuple(
        Member(seed=seed, values=tuple(values.items()))
        for values in cli.sweep_grid(options.sweep)
        for seed in options.seeds
    )


def irl_config_of(options: RunOptions) -> IRLConfig:
    """The method's IRLConfig with the flags given; omega's static bound widened to the largest omega asked for."""
    overrides: dict[str, Any] = {}
    if options.beta is not None:
        overrides["reward_norm_step"] = options.beta
    if options.omega is not None:
        overrides["noise_sample_ratio"] = options.omega
    if options.mask is not None:
        overrides["use_feature_mask"] = options.mask
    if options.mask_shaping is not None:
        overrides["mask_shaping"] = options.mask_shaping
    if options.discriminator_loss_threshold is not None:
        overrides["loss_threshold"] = options.discriminator_loss_threshold
    omegas = [options.omega or 0.0] + [v for name, values in options.sweep if name == "omega" for v in values]
    if max(omegas) > IRLConfig.max_noise_sample_ratio:
        overrides["max_noise_sample_ratio"] = max(omegas)
    try:
        return IRLConfig.for_method(options.method, **overrides)
    except ValueError as error:
        raise UsageError(str(error)) from None


def train_config_of(options: RunOptions) -> train.TrainConfig:
    fields: dict[str, Any] = dict(
        task=options.task,
        method=options.method,
        num_trajectories=options.num_envs,
        evaluation_episodes=options.evaluation_episodes,
        iterations=options.iterations,
        seed=options.seeds[0],
    )
    if options.method in IRL_METHODS:
        fields["irl"] = irl_config_of(options)
    fields["dapg"] = DAPGConfig(**_given(lambda0=options.demo_weight, lambda1=options.demo_weight_decay))
    fields["bc"] = BCConfig(**_given(epochs=options.bc_epochs, exploration_std=options.exploration_std))
    fields["policy"] = PolicyConfig(**_given(min_log_std=options.min_log_std))
    fields["npg"] = NPGConfig(**_given(cg_initial_guess=options.cg_initial_guess, cg_iterations=options.cg_iterations,
                                       normalized_step_size=options.npg_step_size))
    return train.TrainConfig(**fields)


def _given(**fields: Any) -> dict[str, Any]:
    """The fields that are not None: a config's keyword arguments, the rest left at its defaults."""
    return {name: value for name, value in fields.items() if value is not None}


def task_sizes(task: str) -> tuple[int, int]:
    """(observation size, action size) without building the env."""
    if task in TASK_SIZES:
        return TASK_SIZES[task]
    from mjx_irl.envs.point_mass import PointMass

    env = PointMass()
    return env.observation_size, env.action_size


def sim_config_of(task: str, cone: str = "pyramidal", sim: tuple[tuple[str, Any], ...] = ()):
    """The MJX settings of a run's env: the task's defaults (``envs.default_sim``) with ``cone`` and the ``sim``
    fields set (RunOptions.sim); None for the test tasks, which have none."""
    if task in TEST_TASKS:
        return None
    from mjx_irl.envs import default_sim

    return dataclasses.replace(default_sim(task), cone=cone, **dict(sim))


def make_env(task: str, cone: str = "pyramidal", sim: tuple[tuple[str, Any], ...] = ()):
    if task in TEST_TASKS:
        from mjx_irl.envs.point_mass import PointMass

        return PointMass()
    from mjx_irl.envs import make

    return make(task, sim_config_of(task, cone, sim))


def load_demo_set(options: RunOptions) -> DemoSet | None:
    """The demonstrations, checked against the task's sizes (``DemoError`` on any problem)."""
    if options.demos is None:
        return None
    obs_size, act_size = task_sizes(options.task)
    task = options.task if options.task in TASK_SIZES else None
    loader = load_dapg_pickle if Path(options.demos).suffix in (".pickle", ".pkl") else load_demos
    return loader(options.demos, task=task, expected_obs_dim=obs_size, expected_act_dim=act_size)


def load_fixed_reward(options: RunOptions):
    """The frozen reward of ``--fixed-reward``, its export checked against the task; None without the flag."""
    if options.fixed_reward is None:
        return None
    from mjx_irl import export

    _, fixed_reward, spec = export.load_export(options.fixed_reward)
    export.check_spec(spec, options.task, *task_sizes(options.task), where=options.fixed_reward)
    if fixed_reward is None:
        raise ExportError(f"export {options.fixed_reward} holds no reward (it came from a {spec['method']} run)")
    return fixed_reward


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure functions of one run and what they were built from.

    Attributes:
      config: the run's configuration (members and chunk size included).
      env: the environment.
      init_fn, train_step: the trainer's unbatched pure functions (``train.make_train``).
      member_keys: (B, 2) PRNG key of each member.
      member_hyperparams: (B,) beta and omega of each member.
    """

    config: RunConfig
    env: Any
    init_fn: Callable[[jax.Array, IRLHyperparams], Any]
    train_step: Callable[[Any], tuple[Any, dict[str, jax.Array]]]
    member_keys: jax.Array
    member_hyperparams: IRLHyperparams

    def init_chunk(self, keys: jax.Array, hyperparams: IRLHyperparams) -> Any:
        """(keys (C, 2), hyperparams (C,)) -> stacked TrainState of C members."""
        return train.over_members(self.init_fn, self.config.chunk_size)(keys, hyperparams)

    def step_chunk(self, states: Any) -> tuple[Any, dict[str, jax.Array]]:
        """Stacked TrainState -> (stacked TrainState, metrics {name: (C,)}); pure, not yet jitted."""
        return train.over_members(self.train_step, self.config.chunk_size, train.vmap_members)(states)

    @property
    def num_members(self) -> int:
        return len(self.config.members)

    @property
    def num_chunks(self) -> int:
        return math.ceil(self.num_members / self.config.chunk_size)

    def with_chunk_size(self, chunk_size: int) -> Trainer:
        return dataclasses.replace(self, config=dataclasses.replace(self.config, chunk_size=chunk_size))

    def chunk_inputs(self, chunk: int) -> tuple[jax.Array, IRLHyperparams]:
        """Keys and hyperparams of chunk ``chunk``; the last chunk is padded with copies of the last member."""
        size = self.config.chunk_size
        index = np.minimum(np.arange(chunk * size, (chunk + 1) * size), self.num_members - 1)
        return self.member_keys[index], jax.tree.map(lambda x: x[index], self.member_hyperparams)

    def state_template(self) -> tuple[Any, ...]:
        """Shapes and dtypes of the stacked state (a tuple of chunks), as ``checkpoint.restore_latest`` needs."""
        return tuple(jax.eval_shape(self.init_chunk, *self.chunk_inputs(c)) for c in range(self.num_chunks))

    def initial_state(self) -> tuple[Any, ...]:
        init = jax.jit(self.init_chunk)
        return tuple(init(*self.chunk_inputs(c)) for c in range(self.num_chunks))


def member_hyperparams(irl_config: IRLConfig, members: Sequence[Member]) -> IRLHyperparams:
    """(B,) beta and omega of each member: its sweep values, else the config's."""
    default = IRLHyperparams.from_config(irl_config)

    def column(name: str, fallback: jax.Array) -> jax.Array:
        return jnp.asarray([dict(m.values).get(name, float(fallback)) for m in members], jnp.float32)

    return IRLHyperparams(reward_norm_step=column("beta", default.reward_norm_step),
                          noise_sample_ratio=column("omega", default.noise_sample_ratio))


def chunk_size_for_memory(bytes_per_member: float, free_bytes: float, num_members: int,
                          usable_fraction: float = USABLE_MEMORY_FRACTION) -> int:
    """Members per chunk: as many as fit into ``usable_fraction`` of the free memory (at least 1, at most all).

    chunk = clip(floor(usable_fraction * free_bytes / bytes_per_member), 1, num_members).
    """
    if bytes_per_member <= 0:
        return num_members
    return int(min(num_members, max(1, math.floor(usable_fraction * free_bytes / bytes_per_member))))


def _free_device_bytes() -> float | None:
    """Free memory of the first GPU (None on other backends, whose memory this does not plan)."""
    stats = jax.devices()[0].memory_stats() if jax.default_backend() == "gpu" else None
    if not stats or "bytes_limit" not in stats:
        return None
    return float(stats["bytes_limit"] - stats.get("bytes_in_use", 0))


def compiled_bytes(compiled) -> float:
    """Device memory a compiled program needs: its arguments, outputs and temporaries (aliased ones once)."""
    stats = compiled.memory_analysis()
    if stats is None:
        return 0.0
    return float(stats.argument_size_in_bytes + stats.output_size_in_bytes + stats.temp_size_in_bytes
                 - stats.alias_size_in_bytes)


def build_trainer(options: RunOptions, demo_set: DemoSet | None, fixed_reward, chunk_size: int | None,
                  env_sharding: jax.sharding.Sharding | None = None) -> Trainer:
    """The env, the configuration and the vmapped pure functions of the run (nothing is compiled here).

    ``chunk_size`` None puts all members in one chunk (``compile_step`` may shrink it). ``env_sharding``
    splits each iteration's env batch over devices (``train.make_train``; single runs on several devices).
    """
    env = make_env(options.task, options.cone, options.sim)
    config = train_config_of(options)
    demos = None if demo_set is None else train.demos_for_training(demo_set, env.episode_length)
    try:
        init_fn, train_step = train.make_train(config, env, demos, fixed_reward=fixed_reward,
                                               env_sharding=env_sharding)
    except ValueError as error:  # e.g. demonstrations or a reward the trainer cannot use
        raise UsageError(f"cannot build the trainer: {error}") from None
    members = members_of(options)
    run_config = RunConfig(options=options, train=config, members=members,
                           chunk_size=min(chunk_size or len(members), len(members)),
                           sim=sim_config_of(options.task, options.cone, options.sim))
    keys = jnp.stack([jax.random.PRNGKey(member.seed) for member in members])
    return Trainer(run_config, env, init_fn, train_step, keys, member_hyperparams(config.irl, members))


def compile_step(trainer: Trainer, *, estimate_chunk: bool, mesh=None) -> tuple[Trainer, Callable]:
    """Compiles the chunk step once. With ``estimate_chunk`` on a GPU, first compiles it for all members
    and, if its memory analysis exceeds the free device memory, recompiles for the chunk size that fits.
    With a ``mesh`` (no estimate) the work is split over its devices: the members of a chunk for a
    ``parallel.member_mesh`` (chunk size a multiple of its size; ``parallel.jit_member_step``), the env batch
    of a single run for a ``parallel.env_mesh`` (``parallel.jit_env_parallel_step``)."""
    donate = (0,) if jax.default_backend() == "gpu" else ()  # the CPU backend ignores donation, with a warning
    if mesh is not None:
        split = parallel.jit_env_parallel_step if parallel.splits_envs(mesh) else parallel.jit_member_step
        jitted = split(trainer.step_chunk, mesh, donate_argnums=donate)
        return trainer, jitted.lower(trainer.state_template()[0]).compile()
    jitted = jax.jit(trainer.step_chunk, donate_argnums=donate)
    compiled = jitted.lower(trainer.state_template()[0]).compile()
    free = _free_device_bytes() if estimate_chunk else None
    if free is not None:
        per_member = compiled_bytes(compiled) / trainer.config.chunk_size
        size = chunk_size_for_memory(per_member, free, trainer.num_members)
        if size < trainer.config.chunk_size:
            print(f"running the {trainer.num_members} members in chunks of {size} "
                  f"(~{per_member / 2**20:.0f} MiB each, {free / 2**20:.0f} MiB free)", flush=True)
            trainer = trainer.with_chunk_size(size)
            jitted = jax.jit(trainer.step_chunk, donate_argnums=donate)
            compiled = jitted.lower(trainer.state_template()[0]).compile()
    return trainer, compiled


# --------------------------------------------------------------------------------------------------
# The host loop


def check_member_metrics(metrics: Mapping[str, np.ndarray], iteration: int, members: Sequence[Member]) -> None:
    """Raises ``cli.TrainingDiverged`` for the first NaN/Inf metric, or a set ``nonfinite`` flag.

    Args:
      metrics: name -> (B,) host array, one value per member.
      iteration: 0-based iteration of these metrics.
      members: the B members (named in the message when there are several).
    """
    for index, member in enumerate(members):
        suffix = f" of member {member.configuration} seed {member.seed}" if len(members) > 1 else ""
        row = {name: values[index] for name, values in metrics.items()}
        try:
            cli.check_finite(row, iteration)
        except cli.TrainingDiverged as error:
            raise cli.TrainingDiverged(iteration, error.quantity + suffix, error.value) from None
        flag = row.get("nonfinite")
        if flag is not None and float(flag) != 0.0:
            raise cli.TrainingDiverged(
                iteration, f"nonfinite (a NaN/Inf in observations, rewards, losses or parameters){suffix}",
                float("nan"))


def run_iterations(
    step: Callable[[Any], tuple[Any, Mapping[str, Any]]],
    states: tuple[Any, ...],
    members: Sequence[Member],
    *,
    start: int,
    total: int,
    checkpoint_every: int,
    record: Callable[[int, dict[str, np.ndarray]], None],
    save: Callable[[int, tuple[Any, ...]], None],
    sleep_per_iteration: float = 0.0,
) -> tuple[Any, ...]:
    """Iterations ``start .. total - 1`` of every chunk.

    After iteration i: the metrics of all members (padding dropped, ``(B,)`` each) go to ``record(i, .)``,
    are checked (``check_member_metrics``: a NaN/Inf raises ``TrainingDiverged`` before anything of that
    iteration is saved), and ``save(i + 1, states)`` runs when ``checkpoint.checkpoint_due``.

    Raises:
      RunInterrupted: after the iteration in progress when SIGINT (Ctrl-C) or SIGTERM arrived
        (``cli.DeferredInterrupt``; a second signal raises ``KeyboardInterrupt`` at once, saving nothing), once
        the states of the last completed iteration are saved if no checkpoint holds them yet.
    """
    completed, saved = start, start
    with cli.DeferredInterrupt() as interrupt:
        for iteration in range(start, total):
            outputs = [step(state) for state in states]
            states = tuple(state for state, _ in outputs)
            host = jax.device_get([metrics for _, metrics in outputs])
            metrics = {
                name: np.concatenate([np.asarray(chunk[name]).reshape(-1) for chunk in host])[: len(members)]
                for name in host[0] if name not in _DROPPED_METRICS
            }
            record(iteration, metrics)
            check_member_metrics(metrics, iteration, members)
            completed = iteration + 1
            if checkpoint.checkpoint_due(completed, every=checkpoint_every, total_iterations=total):
                save(completed, states)
                saved = completed
            if sleep_per_iteration:
                time.sleep(sleep_per_iteration)
            if interrupt.requested:
                if completed > saved:
                    save(completed, states)
                raise RunInterrupted(completed, total)
    return states


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during training; a checkpoint holds the ``completed`` of ``total`` iterations."""

    def __init__(self, completed: int, total: int):
        super().__init__(f"interrupted after {completed} of {total} iterations")
        self.completed, self.total = completed, total


# --------------------------------------------------------------------------------------------------
# Reporting


def _final_rows(run_dir: runlog.RunDir) -> list[dict[str, Any]]:
    rows = runlog.read_metrics(run_dir.metrics_jsonl)
    if not rows:
        return []
    last = max(row["iteration"] for row in rows)
    return [row for row in rows if row["iteration"] == last]


def plot_keys(rows: Sequence[dict[str, Any]], is_irl: bool) -> list[str]:
    """The panels of a run's plots: the ``PLOT_KEYS`` its metrics rows hold, less ``IRL_PLOT_KEYS`` for a run that
    learns no reward."""
    return [key for key in PLOT_KEYS
            if any(key in row for row in rows) and (is_irl or key not in IRL_PLOT_KEYS)]


def write_plots(run_dir: runlog.RunDir, config: RunConfig) -> list[dict[str, Any]] | None:
    """Learning curves (``plots/curves.png``); for sweeps also ``plots/sweep.png`` and the summary table.

    Returns:
      the summary table (``runlog.summary_table``) for sweeps, else None.
    """
    rows = runlog.read_metrics(run_dir.metrics_jsonl)
    keys = plot_keys(rows, config.train.is_irl)
    if not rows or not keys:
        return None
    title = f"{config.options.task} / {config.options.method}"
    if not config.is_sweep:
        runlog.plot_curves(run_dir.metrics_jsonl, run_dir.plots_dir / "curves.png", keys, title=title)
        return None
    runlog.plot_sweep(run_dir.metrics_jsonl, run_dir.plots_dir / "sweep.png", keys, title=title)
    table_keys = [key for key in (SUCCESS_KEY, EVAL_SUCCESS_KEY, RETURN_KEY) if key in keys]
    runlog.summary_table(run_dir.metrics_jsonl, run_dir.plots_dir / "summary.csv", table_keys)
    return runlog.summary_table(run_dir.metrics_jsonl, run_dir.plots_dir / "summary.md", table_keys)


def report(run_dir: runlog.RunDir, config: RunConfig, table: list[dict[str, Any]] | None) -> str:
    """The closing lines: final success rate and original-reward return, and where everything is."""
    lines = []
    final = _final_rows(run_dir)
    if table is not None:
        lines.append(f"after {runlog.iterations(final[0]['iteration'] + 1)}, mean ± std over seeds:")
        lines += (run_dir.plots_dir / "summary.md").read_text(encoding="utf-8").splitlines()
    elif final:
        row = final[0]
        mean_action = (f" ({row[EVAL_SUCCESS_KEY]:.3f} with mean actions)" if EVAL_SUCCESS_KEY in row else "")
        lines.append(f"after {runlog.iterations(row['iteration'] + 1)}: success rate {row.get(SUCCESS_KEY, math.nan):.3f}"
                     f"{mean_action}, original-reward return {row.get(RETURN_KEY, math.nan):.2f}")
    timing = runlog.timing_summary(run_dir)
    if timing is not None:
        lines.append(timing)
    lines.append(f"wrote {run_dir.path}: config.json, metrics.jsonl, metrics.csv, timing.json, tensorboard/, "
                 "checkpoints/, plots/")
    lines.append(f"export the policy and reward with: python -m mjx_irl.export {run_dir.path}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# main


def _with_defaults(defaults: Mapping[str, Any], saved: Mapping[str, Any]) -> dict[str, Any]:
    """``saved`` with every key it lacks taken from ``defaults``, recursively into dicts both have."""
    merged = {**defaults, **saved}
    for name, value in saved.items():
        if isinstance(value, Mapping) and isinstance(defaults.get(name), Mapping):
            merged[name] = _with_defaults(defaults[name], value)
    return merged


def load_run_config(run_dir: str | Path) -> tuple[RunOptions, dict[str, Any]]:
    """The options and the whole ``config.json`` of an existing run directory (``UsageError`` if there is none)."""
    config_json = runlog.RunDir(Path(run_dir).expanduser().absolute()).config_json
    _rejects(not config_json.is_file(), f"no run in {run_dir} (no config.json)")
    try:
        saved = json.loads(config_json.read_text(encoding="utf-8"))
        options = RunOptions.from_json(saved["options"])
        # Options and trainer fields added since the run started (cone, 2026-12-15; evaluation_episodes,
        # 2026-12-17; npg.cg_initial_guess and bc.exploration_std, 2026-12-18) take their defaults, which the
        # run had; nested configs are filled field by field.
        # A run resumes with the MJX settings it recorded, whatever today's defaults: options.sim is rebuilt from
        # its "sim" (sim_overrides), a field added to SimConfig since taking the task's default. A run without one
        # (started before --sim existed) simulated LEGACY_SIM's settings, which from_json put in options.sim.
        trainer_defaults = runlog.config_to_json(train.TrainConfig())
        if saved.get("sim") is not None and options.task not in TEST_TASKS:
            options = dataclasses.replace(options, sim=sim_overrides(options.task, options.cone, saved["sim"]))
        sim = sim_config_of(options.task, options.cone, options.sim)
        return options, {**saved, "options": runlog.config_to_json(options),
                         "train": _with_defaults(trainer_defaults, saved["train"]),
                         "sim": None if sim is None else runlog.config_to_json(sim)}
    except (ValueError, KeyError, TypeError) as error:
        raise UsageError(f"{config_json} is not a run configuration of this version ({error})") from None


def _saved_run(args: argparse.Namespace) -> tuple[RunOptions, dict[str, Any]] | None:
    if not args.resume:
        return None
    _rejects(args.overwrite, "--resume and --overwrite exclude each other")
    _rejects(args.out is None, "--resume needs --out DIR (the run to continue)")
    try:
        return load_run_config(args.out)
    except UsageError as error:
        raise UsageError(f"--resume: {error}") from None


def _default_out(options: RunOptions) -> Path:
    return Path("runs") / f"{options.task}-{options.method}-{time.strftime('%Y%m%d-%H%M%S')}"


@dataclasses.dataclass(frozen=True)
class Prepared:
    """A run checked and ready to train: nothing has been written yet.

    Attributes:
      trainer: the run's trainer (its final chunk size included).
      step: the compiled chunk step.
      states: the stacked state to continue from (a tuple of chunks).
      start: iterations already done (0, or the restored checkpoint's step).
      out: the run directory.
      resume, overwrite: as the flags.
      setup_seconds: wall time of ``prepare`` (building, restoring, compiling, initialising).
    """

    trainer: Trainer
    step: Callable[[Any], tuple[Any, dict[str, jax.Array]]]
    states: tuple[Any, ...]
    start: int
    out: Path
    resume: bool
    overwrite: bool
    setup_seconds: float = 0.0


def prepare(args: argparse.Namespace) -> Prepared:
    """Parses, validates, builds, restores (on resume) and compiles everything before the run directory is touched.

    Raises:
      UsageError, DemoError, ExportError: bad input (exit 2), with nothing written.
    """
    started = time.perf_counter()
    saved_run = _saved_run(args)
    saved_options, saved_json = saved_run if saved_run is not None else (None, None)
    # A resumed run keeps what it recorded (resolve_options refuses --deterministic on a run recorded without it).
    if (saved_options.deterministic if saved_options is not None else args.deterministic):
        xla_flags = cli.request_deterministic_gpu_ops()  # before jax.default_backend() starts the backend
        if xla_flags is not None:
            print(f"--deterministic: XLA_FLAGS={xla_flags}", flush=True)
    cli.avoid_cpu_cholesky_deadlock()  # before jax.default_backend() starts the backend
    backend = jax.default_backend()
    options = resolve_options(args, saved_options, backend)
    demo_set = load_demo_set(options)
    fixed_reward = load_fixed_reward(options)
    chunk = saved_json["chunk_size"] if saved_json is not None else options.sweep_chunk
    mesh = None
    try:
        devices = parallel.resolve_device_count(args.devices)
    except ValueError as error:
        raise UsageError(f"--devices: {error}") from None
    single_run_split = devices > 1 and len(members_of(options)) == 1  # split the env batch instead of members
    split_members = devices > 1 and not single_run_split
    if single_run_split:
        batch = options.num_envs + options.evaluation_episodes
        _rejects(batch % devices != 0,
                 f"--devices {devices}: a single run splits its {batch} envs ({options.num_envs} --num-envs + "
                 f"{options.evaluation_episodes} --eval-episodes) over the devices; give a sum that is a multiple "
                 f"of {devices}")
        mesh = parallel.env_mesh(devices)
    trainer = build_trainer(options, demo_set, fixed_reward, chunk,
                            env_sharding=parallel.env_batch_sharding(mesh) if single_run_split else None)
    if saved_json is not None:  # the checkpoint's layout, padded beyond the members if it ran on several devices
        trainer = trainer.with_chunk_size(saved_json["chunk_size"])
    elif split_members:
        trainer = trainer.with_chunk_size(parallel.chunk_size_for_devices(
            trainer.config.chunk_size, min(devices, trainer.num_members)))
    if split_members:
        chunk = trainer.config.chunk_size
        used = parallel.devices_for_chunk(chunk, devices)
        if used > 1:
            mesh = parallel.member_mesh(used)
        if used < devices:
            print(f"using {used} of {devices} devices ({chunk} members per chunk)", flush=True)
    out = Path(args.out) if args.out is not None else _default_out(options)
    start, states = 0, None
    if saved_json is not None:
        changed = [name for name in runlog.config_differences(saved_json, runlog.config_to_json(trainer.config))
                   if name not in ("package_version", "train.iterations", *(f"options.{n}" for n in RESUME_MAY_CHANGE))]
        _rejects(bool(changed), f"--resume: this version builds another configuration than the run's "
                                f"({', '.join(changed[:5])}); start a new run")
        restored = checkpoint.restore_latest(runlog.RunDir(out.absolute()).checkpoint_dir, trainer.state_template())
        _rejects(restored is None, f"--resume: no checkpoint in {out} to continue from; start it again with "
                                   "--overwrite")
        _rejects(restored.step > options.iterations,
                 f"--resume: the run has done {restored.step} iterations, more than --iterations {options.iterations}")
        start, states = restored.step, restored.state
    if saved_options is None and args.preset is None and backend != "gpu":
        print(f"no GPU (JAX backend: {backend}): using the {options.preset} preset (--preset paper for the "
              "paper's sizes)", flush=True)
    estimate = (options.sweep_chunk is None and saved_json is None and len(trainer.config.members) > 1
                and devices == 1)  # several devices: no memory planning (README)
    trainer, step = compile_step(trainer, estimate_chunk=estimate, mesh=mesh)
    if states is None:
        states = trainer.initial_state()
    if single_run_split:
        states = jax.device_put(states, parallel.replicated_sharding(mesh))
    elif mesh is not None:
        states = tuple(parallel.shard_members(state, mesh) for state in states)
    states = jax.block_until_ready(states)  # the BC warm start belongs to the setup time
    return Prepared(trainer, step, states, start, out, resume=saved_json is not None, overwrite=args.overwrite,
                    setup_seconds=time.perf_counter() - started)


def execute(prepared: Prepared, *, sleep_per_iteration: float = 0.0) -> runlog.RunDir:
    """Creates (or reopens) the run directory and trains to the end: metrics, progress, checkpoints, plots.

    Raises:
      cli.TrainingDiverged: at the first NaN/Inf (exit 3); the last good checkpoint stays.
      KeyboardInterrupt: on Ctrl-C or SIGTERM (exit 130), after the iteration in progress, once it is
        checkpointed and the plots are drawn; its message says how to resume. A second signal stops at once.
    """
    trainer, config = prepared.trainer, prepared.trainer.config
    options = config.options
    run_dir = runlog.prepare_run_dir(prepared.out, resume=prepared.resume, overwrite=prepared.overwrite)
    if run_dir.moved_aside is not None:
        print(f"moved the previous contents of {run_dir.path} to {run_dir.moved_aside}", flush=True)
    runlog.write_config(run_dir, config)
    if prepared.start:
        print(f"resuming {run_dir.path} from iteration {prepared.start}", flush=True)
    labels = [member.labels() for member in config.members]
    # The sampled episodes only: the --eval-episodes ones are simulated too, but train nothing.
    env_steps = len(config.members) * options.num_envs * trainer.env.episode_length
    timing = runlog.TimingRecord(run_dir, setup_seconds=prepared.setup_seconds, first_iteration=prepared.start,
                                 env_steps_per_iteration=env_steps)
    with runlog.MetricsWriter(run_dir, completed_iterations=prepared.start) as writer, runlog.Progress(
        options.iterations, initial_iteration=prepared.start, env_steps_per_iteration=env_steps,
        display_keys=PROGRESS_KEYS if config.train.is_irl else RL_PROGRESS_KEYS,
    ) as progress:
        def record(iteration: int, metrics: dict[str, np.ndarray]) -> None:
            if config.is_sweep:
                writer.write_batch(iteration, metrics, labels)
            else:
                writer.write(iteration, {name: values[0] for name, values in metrics.items()})
            progress.update(iteration + 1, metrics)
            timing.iteration_done()

        def save(completed: int, chunk_states: tuple[Any, ...]) -> None:
            checkpoint.save_checkpoint(run_dir.checkpoint_dir, completed, chunk_states, config=config)

        try:
            run_iterations(prepared.step, prepared.states, config.members, start=prepared.start,
                           total=options.iterations, checkpoint_every=options.checkpoint_every, record=record,
                           save=save, sleep_per_iteration=sleep_per_iteration)
        except RunInterrupted as interrupted:
            stopped = interrupted
        else:
            return run_dir
    # Outside the writer, so that the plots see every row written; the checkpoint is already saved.
    write_plots(run_dir, config)
    raise KeyboardInterrupt(
        f"{stopped}, all saved (checkpoint, metrics, plots) in {run_dir.path}; continue with: "
        f"python -m mjx_irl.run --resume --out {run_dir.path}")


def _train(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    cli.enable_compilation_cache()
    parallel.maybe_initialize_distributed()  # a no-op unless launched as one of several processes
    prepared = prepare(args)
    run_dir = execute(prepared, sleep_per_iteration=args.sleep_per_iteration)
    config = prepared.trainer.config
    print(report(run_dir, config, write_plots(run_dir, config)), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; exit status 0, or 2 / 3 / 130 with one line ``error: ...`` (see ``mjx_irl.cli``)."""
    guarded = cli.main_guard(_train, usage_errors=cli.USAGE_ERRORS + (DemoError, ExportError))
    return guarded(argv)


if __name__ == "__main__":
    sys.exit(main())
