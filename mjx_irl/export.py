"""Self-contained export of a trained run: ``python -m mjx_irl.export RUN_DIR [--member I | --all-members]``.

An export directory holds three files, none of them pickled:

``policy.npz``
    the policy in the DAPG-expert layout (``rl.policy.save_policy_npz``; forward pass in
    ``../shared/reference/dapg_policies/README.md``).
``reward.npz`` (absent when the run had no learned reward: dapg, npg on the env reward)
    the discriminator weights under flat keys ``<network>/<flax path>``, e.g. ``reward/params/fc0/kernel``
    (in, out) float32 and ``reward/params/fc0/bias`` (out,), ``shaping/...`` for the AIRL shaping
    potential h (not part of the reward; it sees ``s[shaping_feature_indices]``), and the normaliser state
    ``normalizer/mean`` (mu) and ``normalizer/second_moment`` (nu), () float32.
``spec.json``
    what is needed to use them: task, observation/action sizes, method, the architecture of the policy
    and of the reward model, the reward's feature indices (the mask) and normaliser mu / sigma, the
    package version, the source run and iteration, the sha256 of both npz files, and ``sim``: the MJX
    settings the run simulated (``envs.SimConfig`` as a dict; null for a test task; absent in exports
    written before 2026-12-24, whose runs mostly simulated 6 line-search iterations), which
    ``python -m mjx_irl.evaluate`` uses unless ``--sim`` changes them.

The reward the policy optimised is

    r(s, a) = (R(s, a) - mu) / sigma,   sigma = sqrt(max(nu - mu^2, min_variance)),

with x = s[feature_indices] and R = g(x) (AIRL state-only), f(x, a) (AIRL state-action) or
softplus(c(x, a)) (GAIL), each a ReLU MLP with one linear output: h_{i+1} = relu(h_i W_i + b_i), last
layer linear. ``load_export(dir) -> (policy_params, FixedReward | None, spec)`` reads it back into the
trainer's structures (``train.FixedReward``), e.g. for ``python -m mjx_irl.run --method npg
--fixed-reward DIR``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import mjx_irl
from mjx_irl import cli
from mjx_irl.cli import UsageError
from mjx_irl.rl.policy import PolicyParams, policy_sizes, save_policy_npz

FORMAT = "mjx_irl-export"
FORMAT_VERSION = 1
POLICY_FILE = "policy.npz"
REWARD_FILE = "reward.npz"
SPEC_FILE = "spec.json"
_NORMALIZER_PREFIX = "normalizer/"


class ExportError(UsageError):
    """An export (or the run to export) is missing, malformed or does not fit; one line, exit status 2."""


# --------------------------------------------------------------------------------------------------
# Writing


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
    """Nested dicts of arrays -> ``{"a/b/c": array}``."""
    flat = {}
    for name, value in tree.items():
        key = f"{prefix}{name}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{key}/"))
        else:
            flat[key] = np.asarray(value, np.float32)
    return flat


def _unflatten(flat: Mapping[str, np.ndarray]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        *parents, leaf = key.split("/")
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = jnp.asarray(value)
    return tree


def _hidden_sizes(network_params: Mapping[str, Any]) -> list[int]:
    """Widths of the hidden layers of an ``rl.networks.MLP``'s params ``{"params": {"fc0": ...}}``."""
    layers = network_params["params"]
    return [int(np.shape(layers[f"fc{i}"]["kernel"])[1]) for i in range(len(layers) - 1)]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _policy_spec(policy: PolicyParams) -> dict[str, Any]:
    layers = policy.trainable["network"]
    sizes = [int(np.shape(layers["fc0"]["kernel"])[0])] + [
        int(np.shape(layers[f"fc{i}"]["kernel"])[1]) for i in range(len(layers))]
    return {
        "file": POLICY_FILE,
        "layout": "DAPG expert npz (mjrl MLP): fc{i}/W, fc{i}/b, in/out shift/scale, log_std",
        "layer_sizes": sizes,
        "hidden_sizes": sizes[1:-1],
        "activation": "tanh",
        "distribution": "diagonal Gaussian N(mu(s), exp(log_std)^2), log_std state-independent",
    }


def _reward_spec(fixed_reward) -> dict[str, Any]:
    from mjx_irl.irl.normalization import reward_std

    spec = fixed_reward.spec
    params = fixed_reward.discriminator_params
    normalizer = fixed_reward.reward_normalizer
    return {
        "file": REWARD_FILE,
        "kind": spec.kind,
        "reward": {"airl_state_only": "g(x)", "airl_state_action": "f(x, a)", "gail": "softplus(c(x, a))"}[spec.kind],
        "reward_hidden_sizes": _hidden_sizes(params["reward"]),
        "shaping_hidden_sizes": _hidden_sizes(params["shaping"]) if "shaping" in params else None,
        "activation": "relu",
        "discount": spec.discount,
        "feature_indices": list(spec.reward_feature_indices),
        "shaping_feature_indices": list(spec.shaping_feature_indices),
        "normalizer": {
            "mu": float(normalizer.mean),
            "sigma": float(reward_std(normalizer, fixed_reward.reward_norm_min_variance)),
            "min_variance": float(fixed_reward.reward_norm_min_variance),
        },
    }


def write_export(
    directory: str | os.PathLike,
    policy: PolicyParams,
    fixed_reward=None,
    *,
    task: str,
    method: str,
    episode_length: int,
    source: Mapping[str, Any] | None = None,
    sim=None,
    overwrite: bool = False,
) -> Path:
    """Writes an export (module docstring) atomically: into a temporary folder, then renamed into place.

    Args:
      directory: the export directory; must not exist unless ``overwrite`` (then it is replaced).
      policy: unbatched policy params.
      fixed_reward: the learned reward (``train.FixedReward``), or None for a policy-only export.
      task, method, episode_length: recorded in ``spec.json``.
      source: where it came from (run directory, iteration, member), recorded as is.
      sim: the ``envs.SimConfig`` the policy was trained under (None: a task without one).

    Returns:
      the export directory.
    """
    directory = Path(directory).expanduser().absolute()
    if directory.exists() and not overwrite:
        raise ExportError(f"{directory} exists; pass --overwrite to replace it")
    sizes = policy_sizes(policy)
    if fixed_reward is not None and max(fixed_reward.spec.reward_feature_indices) >= sizes[0]:
        raise ExportError(f"the reward's feature indices exceed the policy's {sizes[0]} observation dims")
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(f".{directory.name}.tmp-{uuid.uuid4().hex}")
    tmp.mkdir()
    try:
        save_policy_npz(policy, tmp / POLICY_FILE)
        spec: dict[str, Any] = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "task": task,
            "observation_size": sizes[0],
            "action_size": sizes[1],
            "episode_length": int(episode_length),
            "method": method,
            "policy": _policy_spec(policy),
            "reward": None,
            "package_version": mjx_irl.__version__,
            "source": dict(source or {}),
            "sim": None if sim is None else dataclasses.asdict(sim),
        }
        if fixed_reward is not None:
            arrays = _flatten(fixed_reward.discriminator_params)
            arrays[f"{_NORMALIZER_PREFIX}mean"] = np.asarray(fixed_reward.reward_normalizer.mean, np.float32)
            arrays[f"{_NORMALIZER_PREFIX}second_moment"] = np.asarray(
                fixed_reward.reward_normalizer.second_moment, np.float32)
            np.savez(tmp / REWARD_FILE, **arrays)
            spec["reward"] = _reward_spec(fixed_reward)
        spec["sha256"] = {p.name: _sha256(p) for p in sorted(tmp.glob("*.npz"))}
        (tmp / SPEC_FILE).write_text(json.dumps(spec, indent=2) + "\n", encoding="utf-8")
        if directory.exists():
            shutil.rmtree(directory)
        tmp.rename(directory)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return directory


# --------------------------------------------------------------------------------------------------
# Reading


def read_spec(directory: str | os.PathLike) -> dict[str, Any]:
    """``spec.json`` of an export, checked to be one (``ExportError`` otherwise)."""
    path = Path(directory) / SPEC_FILE
    if not path.is_file():
        raise ExportError(f"{directory} is not an export (no {SPEC_FILE})")
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ExportError(f"{path} is unreadable ({error})") from None
    if not isinstance(spec, dict) or spec.get("format") != FORMAT:
        raise ExportError(f"{path} is not an mjx_irl export spec")
    if spec.get("format_version") != FORMAT_VERSION:
        raise ExportError(f"{path} has format_version {spec.get('format_version')}; this reader knows {FORMAT_VERSION}")
    for key in ("task", "observation_size", "action_size", "method", "policy", "reward"):
        if key not in spec:
            raise ExportError(f"{path} lacks {key!r}")
    return spec


def recorded_sim(spec: Mapping[str, Any], base, where: Any = ""):
    """The ``envs.SimConfig`` an export's spec records, a field it lacks (added since) taken from ``base`` (the
    task's defaults, ``envs.default_sim``); None where it records none (an export from before 2026-12-24 or of a
    test task). Raises ``ExportError`` for an entry this version cannot read."""
    if spec.get("sim") is None:
        return None
    from mjx_irl.envs import sim_config_from_json

    try:
        return sim_config_from_json(spec["sim"], base)
    except (TypeError, ValueError) as error:
        raise ExportError(f"export {where}: its sim entry is not this version's SimConfig ({error})") from None


def check_spec(spec: Mapping[str, Any], task: str, observation_size: int, action_size: int, where: Any = "") -> None:
    """Raises ``ExportError`` unless the export is for ``task`` with these observation and action sizes."""
    theirs = (spec["task"], spec["observation_size"], spec["action_size"])
    if theirs != (task, observation_size, action_size):
        raise ExportError(f"export {where} is for task {theirs[0]} ({theirs[1]} obs, {theirs[2]} actions), "
                          f"not {task} ({observation_size} obs, {action_size} actions)")


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ExportError(f"{path} is missing")
    try:
        with np.load(path, allow_pickle=False) as archive:
            return {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise ExportError(f"{path} is not a plain npz ({cli.one_line(error)})") from None


def _discriminator_spec(reward: Mapping[str, Any], observation_size: int):
    """The trainer's ``DiscriminatorSpec`` for the architecture in ``spec.json`` (via ``make_discriminator``)."""
    from mjx_irl.irl.config import IRLConfig
    from mjx_irl.irl.discriminator import make_discriminator

    kind, hidden = reward["kind"], tuple(reward["reward_hidden_sizes"])
    common = {"use_feature_mask": True, "discriminator_discount": float(reward["discount"])}
    if kind == "gail":
        config = IRLConfig.for_method("gail", gail_hidden_sizes=hidden, **common)
    elif kind == "airl_state_action":
        config = IRLConfig.for_method("ours-no-noise", reward_form="state_action", state_action_hidden_sizes=hidden,
                                      **common)
    elif kind == "airl_state_only":
        config = IRLConfig.for_method("ours-no-noise", reward_form="state_only", reward_hidden_sizes=hidden,
                                      shaping_hidden_sizes=tuple(reward["shaping_hidden_sizes"]), **common)
    else:
        raise ExportError(f"unknown reward kind {kind!r}")
    spec = make_discriminator(config, observation_size, tuple(int(i) for i in reward["feature_indices"]))
    if kind != "airl_state_only":
        return spec
    # Exports from before 2026-12-21 have no entry: their h saw the reward's features (IRLConfig.mask_shaping).
    shaping = reward.get("shaping_feature_indices", reward["feature_indices"])
    return spec.replace(shaping_feature_indices=tuple(int(i) for i in shaping))


def load_export(directory: str | os.PathLike):
    """Reads an export written by ``write_export`` (no pickle, no training state needed).

    Returns:
      ``(policy_params, fixed_reward, spec)``: ``rl.policy.PolicyParams``, a ``train.FixedReward`` (None
      for a policy-only export) and the ``spec.json`` dict.

    Raises:
      ExportError: a missing or malformed file, a checksum that does not match, or arrays whose shapes
        disagree with the spec.
    """
    from mjx_irl.irl.discriminator import init_discriminator_params
    from mjx_irl.irl.normalization import RewardNormState
    from mjx_irl.train import FixedReward

    directory = Path(directory)
    spec = read_spec(directory)
    for name, digest in spec.get("sha256", {}).items():
        if (directory / name).is_file() and _sha256(directory / name) != digest:
            raise ExportError(f"{directory / name} does not match the checksum in {SPEC_FILE}")
    arrays = _load_npz(directory / POLICY_FILE)
    try:
        from mjx_irl.rl.policy import policy_from_numpy

        policy = policy_from_numpy(arrays)
    except (KeyError, ValueError) as error:
        raise ExportError(f"{directory / POLICY_FILE} is not a DAPG-layout policy ({error})") from None
    sizes = policy_sizes(policy)
    if sizes != (spec["observation_size"], spec["action_size"]):
        raise ExportError(f"{directory / POLICY_FILE} has sizes {sizes}, the spec says "
                          f"{(spec['observation_size'], spec['action_size'])}")
    if spec["reward"] is None:
        return policy, None, spec
    try:
        discriminator = _discriminator_spec(spec["reward"], spec["observation_size"])
    except (KeyError, TypeError, ValueError) as error:
        raise ExportError(f"{directory / SPEC_FILE}: bad reward description ({error})") from None
    flat = _load_npz(directory / REWARD_FILE)
    normalizer = {key[len(_NORMALIZER_PREFIX):]: flat.pop(key) for key in list(flat) if key.startswith(_NORMALIZER_PREFIX)}
    params = _unflatten(flat)
    expected = jax.eval_shape(lambda: init_discriminator_params(discriminator, jax.random.PRNGKey(0),
                                                                spec["action_size"]))
    shapes = lambda tree: jax.tree.map(lambda x: (tuple(np.shape(x)), str(jnp.dtype(x.dtype))), tree)
    if shapes(params) != shapes(expected) or set(normalizer) != {"mean", "second_moment"}:
        raise ExportError(f"{directory / REWARD_FILE} does not hold the weights the spec describes")
    fixed_reward = FixedReward(
        spec=discriminator,
        discriminator_params=params,
        reward_normalizer=RewardNormState(mean=jnp.asarray(normalizer["mean"], jnp.float32),
                                          second_moment=jnp.asarray(normalizer["second_moment"], jnp.float32)),
        reward_norm_min_variance=float(spec["reward"]["normalizer"]["min_variance"]),
    )
    return policy, fixed_reward, spec


# --------------------------------------------------------------------------------------------------
# Exporting a run


def _load_members(run_dir: str | os.PathLike) -> list:
    """``config.json``'s ``members`` of a run directory (refuses a directory that holds no run)."""
    from mjx_irl import run

    return run.load_run_config(Path(run_dir).expanduser().absolute())[1]["members"]


def export_run(run_dir: str | os.PathLike, out: str | os.PathLike | None = None, *, member: int | None = None,
               overwrite: bool = False) -> Path:
    """Exports one member of a run from its newest complete checkpoint.

    Args:
      run_dir: a directory written by ``python -m mjx_irl.run``.
      out: the export directory (default ``RUN_DIR/export``, ``RUN_DIR/export-member<I>`` for a sweep).
      member: which member of a sweep (index into ``config.json``'s ``members``); may be left out for a
        single run.

    Returns:
      the export directory.
    """
    count = len(_load_members(run_dir))
    if member is None and count > 1:
        raise ExportError(f"the run has {count} members; pass --member I (0..{count - 1}, in the "
                          "order of config.json's members) or --all-members")
    member = 0 if member is None else member
    return export_members(run_dir, [member], None if out is None else [out], overwrite=overwrite)[0]


def export_members(run_dir: str | os.PathLike, members: Sequence[int] | None = None,
                   outs: Sequence[str | os.PathLike] | None = None, *, overwrite: bool = False) -> list[Path]:
    """Exports several members of a run from one restore of its newest complete checkpoint (the trainer is
    built once, so a 10-member sweep costs about what one member does).

    Args:
      run_dir: a directory written by ``python -m mjx_irl.run``.
      members: indices into ``config.json``'s ``members`` (default: all).
      outs: one export directory per member (default ``RUN_DIR/export`` for a single run,
        ``RUN_DIR/export-member<I>`` for a sweep).

    Returns:
      the export directories, in the order of ``members``.
    """
    from mjx_irl import checkpoint, run, train

    run_dir = Path(run_dir).expanduser().absolute()
    options, saved = run.load_run_config(run_dir)
    count = len(saved["members"])
    members = list(range(count)) if members is None else list(members)
    for member in members:
        if not 0 <= member < count:
            raise ExportError(f"--member {member} is not in 0..{count - 1}")
    if outs is None:
        outs = [run_dir / ("export" if count == 1 else f"export-member{member}") for member in members]
    frozen_reward = run.load_fixed_reward(options)  # the reward a --fixed-reward run trained on, else None
    trainer = run.build_trainer(options, run.load_demo_set(options), frozen_reward, saved["chunk_size"])
    restored = checkpoint.restore_latest(run_dir / "checkpoints", trainer.state_template())
    if restored is None:
        raise ExportError(f"{run_dir} has no checkpoint to export")
    config = trainer.config.train
    written = []
    for member, out in zip(members, outs, strict=True):
        chunk, index = divmod(member, trainer.config.chunk_size)
        state = jax.tree.map(lambda x: x[index], restored.state[chunk])
        fixed_reward = train.fixed_reward_from_irl_state(config, state) if config.is_irl else frozen_reward
        chosen = trainer.config.members[member]
        source = {"run_dir": str(run_dir), "iteration": restored.step, "member": member,
                  "configuration": chosen.configuration, "seed": chosen.seed}
        written.append(write_export(out, state.policy, fixed_reward, task=options.task, method=options.method,
                                    episode_length=trainer.env.episode_length, source=source,
                                    sim=getattr(trainer.env, "sim", None), overwrite=overwrite))
    return written


def _main(argv: Sequence[str] | None) -> int:
    parser = cli.ArgumentParser(prog="python -m mjx_irl.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path, help="a run directory of python -m mjx_irl.run")
    parser.add_argument("--out", type=Path, help="export directory (default RUN_DIR/export, RUN_DIR/export-member<I> "
                        "for a sweep member; with --all-members, the parent of one member<I> directory each)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--member", type=int, help="member of a sweep to export (index into config.json members)")
    which.add_argument("--all-members", action="store_true", help="export every member of a sweep")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing export directory")
    args = parser.parse_args(argv)
    if args.all_members:
        count = len(_load_members(args.run_dir))
        outs = None if args.out is None else [args.out / f"member{member}" for member in range(count)]
        written = export_members(args.run_dir, None, outs, overwrite=args.overwrite)
    else:
        written = [export_run(args.run_dir, args.out, member=args.member, overwrite=args.overwrite)]
    for out in written:
        spec = read_spec(out)
        what = "policy and reward" if spec["reward"] is not None else "policy (the run learnt no reward)"
        member = "" if len(written) == 1 else f" member {spec['source']['member']}"
        print(f"exported the {what} of {spec['task']}/{spec['method']}{member} at iteration "
              f"{spec['source']['iteration']} to {out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; exit status 0, or 2 with one line ``error: ...``."""
    from mjx_irl.demos import DemoError

    return cli.main_guard(_main, usage_errors=cli.USAGE_ERRORS + (DemoError,))(argv)


if __name__ == "__main__":
    sys.exit(main())
