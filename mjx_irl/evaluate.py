"""Evaluate a policy on a task, in our MJX env or in the reference Gymnasium-Robotics env (sim-to-sim check).

    python -m mjx_irl.evaluate POLICY --task hammer --episodes 100 [--backend mjx|mujoco] [--seed 0] [--json OUT]
                               [--video OUT.mp4] [--action-noise-std STD|policy] [--sim NAME=VALUE ...]

POLICY is a policy npz in the DAPG-expert layout (``mjx_irl.rl.policy.save_policy_npz``; the released DAPG experts
load directly) or an export directory holding ``policy.npz`` (``python -m mjx_irl.export``), whose ``spec.json`` must
name ``--task`` and its observation/action sizes (else exit status 2). Both backends act with the mean action, run
the DAPG v0 horizon, and count an episode as a success when the goal holds on more than 25 steps (pen: 20), as
mj_envs' ``evaluate_success``. Returns are sums of the DAPG v0 dense reward.

The MJX backend simulates with the settings an export records (its ``spec.json`` "sim": those the run trained
under), else with the task's defaults (``envs.default_sim``: a policy npz, an export from before 2026-12-24);
``--sim NAME=VALUE`` (repeatable) changes a field on top of them. The printed line names every setting that
differs from the task's defaults, and the JSON's ``sim`` holds them all.

``--action-noise-std STD`` adds independent N(0, STD^2) noise (normalised action units, the range [-1, 1]) to every
action, before the env clips it; ``policy`` uses the policy's own per-dim std (``exp(log_std)``: its sampled
actions, those a training iteration's ``success_rate`` counts). How much exploration noise a policy tolerates
decides what DAPG can learn from its sampled episodes (RESULTS, relocate warm start). The noise comes from key
``fold_in(PRNGKey(seed), 1)`` (mjx) or ``numpy.random.default_rng(seed)`` (mujoco), so both backends draw other
noise: compare them on success rates over many episodes, not episode by episode.

An MJX episode whose simulation diverges (a NaN or Inf observation or reward) counts as a failure and makes the
mean return NaN; the program then prints a warning, and the JSON's ``nonfinite_episodes`` counts such episodes.

``--video OUT`` also renders one MJX episode (reset key ``split(PRNGKey(seed), 1)[0]``, mean actions) with MuJoCo's
offscreen renderer (``mujoco.Renderer``; headless it needs EGL or OSMesa: ``MUJOCO_GL=egl`` is set when neither
``MUJOCO_GL`` nor ``DISPLAY`` is), one frame per env step at real time. The frames go to OUT through imageio
(.mp4 needs its ffmpeg or pyav plugin, .gif works with pillow); where imageio cannot write OUT, to a PNG sequence
``<OUT without suffix>_frames/frame_00000.png, ...`` instead, and the program says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

# Nothing here imports mujoco at module level (mjx_irl.envs, mjx_irl.demos do): main must be able to choose the
# offscreen GL backend (MUJOCO_GL) before mujoco's first import.
VIDEO_SIZE = (640, 480)  # width, height: MuJoCo's default offscreen buffer (visual/global offwidth, offheight)
VIDEO_CAMERA = "fixed"  # the camera all four shipped Adroit models define, facing the hand and the object


def _policy_path(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / "policy.npz"
    if not path.is_file():
        raise FileNotFoundError(f"no policy at {path}")
    return path


POLICY_STD = "policy"  # --action-noise-std's word for the policy's own exp(log_std)


def parse_action_noise_std(value: float | str) -> float | str:
    """A number >= 0 (0: mean actions) or ``POLICY_STD``; ValueError (one line) for anything else (bool too)."""
    if isinstance(value, str) and value == POLICY_STD:
        return POLICY_STD
    try:
        std = float("nan") if isinstance(value, bool) else float(value)
    except (TypeError, ValueError):
        std = float("nan")
    if not (np.isfinite(std) and std >= 0.0):
        raise ValueError(f"the action noise std must be a finite number >= 0 or {POLICY_STD!r}, got {value!r}")
    return std


def action_noise_scale(policy, action_noise_std: float | str) -> np.ndarray | None:
    """The per-dim std of the noise added to the mean action, shape (act_dim,) float32; None for mean actions.

    ``action_noise_std``: as :func:`parse_action_noise_std`; ``POLICY_STD`` gives the policy's ``exp(log_std)``.
    """
    std = parse_action_noise_std(action_noise_std)
    log_std = np.asarray(policy.trainable["log_std"], np.float32)
    if std == POLICY_STD:
        return np.exp(log_std)
    return None if std == 0.0 else np.full(log_std.shape, std, np.float32)


def noisy_policy(policy, action_noise_std: float | str):
    """(policy whose sampled actions carry the requested noise, deterministic): the policy and the ``deterministic``
    flag for ``rl.rollout.rollout`` (its sampled action is mean + exp(log_std) * eps)."""
    from mjx_irl.rl.policy import with_log_std

    std = parse_action_noise_std(action_noise_std)
    if std == POLICY_STD:
        return policy, False  # its own log_std, bit for bit (not log(exp(log_std)))
    scale = action_noise_scale(policy, std)
    return (policy, True) if scale is None else (with_log_std(policy, scale), False)


def nonfinite_episodes(observations: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """(N,) bool: the episodes holding a NaN or Inf observation or reward; observations (T, N, obs_dim), rewards
    (T, N)."""
    return ~np.isfinite(observations).all(axis=(0, 2)) | ~np.isfinite(rewards).all(axis=0)


def mjx_sim_config(task: str, policy_path, items=()):
    """The ``envs.SimConfig`` to evaluate ``policy_path`` under on ``task``: an export's recorded one, else the
    task's defaults (``envs.default_sim``), with the ``NAME=VALUE`` ``items`` set on top (``envs.sim_changes``;
    ValueError for a bad one, ``export.ExportError`` for a recorded entry this version cannot read)."""
    from mjx_irl import export
    from mjx_irl.envs import default_sim, sim_config

    path, defaults = Path(policy_path), default_sim(task)
    recorded = None
    if path.is_dir() and (path / export.SPEC_FILE).exists():
        recorded = export.recorded_sim(export.read_spec(path), defaults, where=path)
    return sim_config(items, recorded or defaults)


def sim_label(task: str, sim) -> str:
    """``NAME=VALUE`` of each field of ``sim`` that differs from the task's defaults, comma-separated ("" if
    none)."""
    from mjx_irl.envs import default_sim, sim_differences

    return ",".join(f"{name}={value}" for name, value in sim_differences(sim, default_sim(task)))


def evaluate_mjx(task: str, policy_path, episodes: int, seed: int = 0, sim=None,
                 action_noise_std: float | str = 0.0) -> dict:
    """Success rate and v0 return of the policy over ``episodes`` MJX episodes (one batch), with the mean action
    or with ``action_noise_std`` (see :func:`action_noise_scale`); ``sim``: the env's ``SimConfig`` (None:
    :func:`mjx_sim_config`'s, the export's recorded one or the task's defaults), recorded in the result's
    ``sim``."""
    import jax
    import jax.numpy as jnp

    from mjx_irl.envs import make
    from mjx_irl.rl.policy import load_policy_npz
    from mjx_irl.rl.rollout import episode_success, success_min_steps
    from mjx_irl.rl.rollout import rollout

    std = parse_action_noise_std(action_noise_std)
    sim = mjx_sim_config(task, policy_path) if sim is None else sim
    env = make(task, sim)
    policy, deterministic = noisy_policy(load_policy_npz(_policy_path(policy_path)), std)
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    noise_key = jax.random.fold_in(jax.random.PRNGKey(seed), 1)
    run = jax.jit(lambda p, k: rollout(env, p, k, noise_key, deterministic=deterministic))
    start = time.perf_counter()
    traj = jax.block_until_ready(run(policy, keys))
    seconds = time.perf_counter() - start
    nonfinite = nonfinite_episodes(np.asarray(traj.obs), np.asarray(traj.rewards))
    # A diverged episode fails even if its goal held long enough before it diverged.
    success = np.asarray(episode_success(traj.goal_achieved, success_min_steps(task))) & ~nonfinite
    returns = np.asarray(jnp.sum(traj.rewards, axis=0))
    result = _summary("mjx", task, success, returns, seconds, finite=not nonfinite.any(), action_noise_std=std)
    result["nonfinite_episodes"] = int(nonfinite.sum())
    result["contact_cap_reached_fraction"] = float(np.mean(np.asarray(traj.contact_cap_reached)))
    result["sim"] = dataclasses.asdict(sim)
    return result


def evaluate_reference(task: str, policy_path, episodes: int, seed: int = 0,
                       model_options: Mapping[str, float] | None = None, make_env=None,
                       action_noise_std: float | str = 0.0) -> dict:
    """The same on the reference CPU env, ``env.reset(seed=seed + i)`` for episode i. ``policy_path`` may also be
    the ``PolicyParams`` themselves (DAgger evaluates its rounds' policies so). ``action_noise_std``: as
    :func:`evaluate_mjx`, the noise drawn by ``numpy.random.default_rng(seed)``.

    ``model_options``: fields of the simulated model's ``opt`` to set first, for sim-to-sim probes (e.g.
    ``{"noslip_iterations": 0}``: the reference without the noslip solver, which MJX lacks). An unknown name
    raises ValueError. ``make_env``: task -> the reference env to run (default ``make_reference``), e.g. one
    simulating our edited model (``experiments/planner_fidelity.model_factory``).
    """
    import jax

    from mjx_irl.envs import env_class
    from mjx_irl.envs.reference import make_reference, v0_reward
    from mjx_irl.rl.policy import PolicyParams, load_policy_npz, mean_action
    from mjx_irl.rl.rollout import success_min_steps

    std = parse_action_noise_std(action_noise_std)  # a bad value fails before the reference env is built
    horizon = env_class(task).episode_length  # no MJX model built: DAgger calls this every round
    ref = (make_env or make_reference)(task)
    for name, value in (model_options or {}).items():
        current = getattr(ref.model.opt, name, None) if not name.startswith("_") else None
        if not isinstance(current, (int, float)):
            raise ValueError(f"the reference model has no scalar option {name!r} (see mujoco.MjOption)")
        setattr(ref.model.opt, name, int(value) if isinstance(current, int) else float(value))
    policy = policy_path if isinstance(policy_path, PolicyParams) else load_policy_npz(_policy_path(policy_path))
    scale = action_noise_scale(policy, std)
    noise = np.random.default_rng(seed)
    act = jax.jit(lambda o: mean_action(policy, o))
    success, returns = [], []
    start = time.perf_counter()
    for episode in range(episodes):
        obs, _ = ref.reset(seed=seed + episode)
        goal_steps, total = 0, 0.0
        for _ in range(horizon):
            action = np.asarray(act(obs.astype(np.float32)), np.float64)
            if scale is not None:
                action = action + scale * noise.standard_normal(action.shape)
            obs, reward, _, _, info = ref.step(action)
            total += v0_reward(task, ref, reward)
            goal_steps += bool(info["success"])
        success.append(goal_steps > success_min_steps(task))
        returns.append(total)
    seconds = time.perf_counter() - start
    return _summary("mujoco", task, np.array(success), np.array(returns), seconds, finite=True,
                    action_noise_std=std)


def _summary(backend, task, success, returns, seconds, finite, action_noise_std: float | str) -> dict:
    """``action_noise_std``: already parsed by :func:`parse_action_noise_std`."""
    return {
        "backend": backend,
        "task": task,
        "action_noise_std": action_noise_std,
        "episodes": int(success.size),
        "success_rate": float(success.mean()),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "seconds": round(seconds, 2),
        "finite": finite,
    }


class RenderingUnavailable(RuntimeError):
    """MuJoCo cannot render offscreen on this machine (no EGL/OSMesa context)."""


def make_renderer(mj_model, width: int = VIDEO_SIZE[0], height: int = VIDEO_SIZE[1]):
    """A ``mujoco.Renderer``; raises ``RenderingUnavailable`` (one-line reason) where no GL context can be made."""
    import mujoco

    try:
        return mujoco.Renderer(mj_model, height, width)
    except Exception as error:  # mujoco raises FatalError / RuntimeError / AttributeError depending on the backend
        backend = os.environ.get("MUJOCO_GL", "glfw (default)")
        reason = " ".join(str(error).split()) or type(error).__name__
        raise RenderingUnavailable(f"offscreen rendering is unavailable here (MUJOCO_GL={backend}: {reason}); "
                                   "try MUJOCO_GL=egl or MUJOCO_GL=osmesa") from None


def episode_qpos(env, policy, key):
    """One episode with the mean action: qpos (T + 1, nq) from the reset on, and the episode's task parameters."""
    import jax
    import jax.numpy as jnp

    from mjx_irl.rl.policy import mean_action

    first = env.reset(key)

    def step(state, _):
        next_state = env.step(state, mean_action(policy, state.obs))
        return next_state, next_state.data.qpos

    _, qpos = jax.lax.scan(step, first, None, length=env.episode_length)
    params = env.task_params(first.info)
    return jnp.concatenate([first.data.qpos[None], qpos]), params


def render_frames(env, renderer, qpos: np.ndarray, params: dict) -> np.ndarray:
    """Frames (T, height, width, 3) uint8 of the states ``qpos`` (T, nq) of one episode of ``env``.

    The episode's task parameters (board height, door frame position, ...) live in model fields
    (``env.task_model``); they are copied into a copy of the renderer's model before rendering.
    """
    import copy

    import mujoco

    model = copy.deepcopy(env.mj_model)
    task_model = env.task_model(params)
    for name in ("body_pos", "body_quat", "site_pos"):
        getattr(model, name)[:] = np.asarray(getattr(task_model, name))
    data = mujoco.MjData(model)
    frames = []
    for q in np.asarray(qpos):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=VIDEO_CAMERA)
        frames.append(renderer.render().copy())
    return np.stack(frames)


def write_frames(frames: np.ndarray, out: str | Path, fps: float) -> tuple[Path, str | None]:
    """Writes ``frames`` (T, H, W, 3) uint8 to ``out`` with imageio, else as a PNG sequence beside it.

    Returns:
      (what was written, None) or (the PNG folder, a one-line note why ``out`` itself was not written).
    """
    out = Path(out)
    try:
        import imageio

        if out.suffix == ".gif":  # pillow's GIF writer takes a frame duration in ms, not fps
            imageio.mimwrite(out, list(frames), duration=1000.0 / fps, loop=0)
        else:
            imageio.mimwrite(out, list(frames), fps=fps)
        return out, None
    except ImportError:
        note = "imageio is not installed"
    except (ValueError, OSError, RuntimeError) as error:  # no plugin for the format (e.g. .mp4 without ffmpeg)
        note = f"imageio cannot write {out.suffix or out.name} here ({str(error).splitlines()[0]})"
    from matplotlib.image import imsave

    folder = out.with_name(f"{out.stem}_frames")
    folder.mkdir(parents=True, exist_ok=True)
    for index, frame in enumerate(frames):
        imsave(folder / f"frame_{index:05d}.png", frame)
    return folder, note


def render_video(task: str, policy_path, out: str | Path, seed: int = 0, sim=None) -> tuple[Path, str | None]:
    """Renders one mean-action MJX episode of the policy (module docstring), simulated with ``sim`` (None:
    :func:`mjx_sim_config`'s); returns ``write_frames``' result.

    Raises:
      RenderingUnavailable: before any simulation, when no offscreen GL context can be made.
    """
    import jax

    from mjx_irl.envs import make
    from mjx_irl.envs.hand import FRAME_SKIP
    from mjx_irl.rl.policy import load_policy_npz

    env = make(task, mjx_sim_config(task, policy_path) if sim is None else sim)
    renderer = make_renderer(env.mj_model)
    policy = load_policy_npz(_policy_path(policy_path))
    key = jax.random.split(jax.random.PRNGKey(seed), 1)[0]
    qpos, params = jax.jit(lambda p, k: episode_qpos(env, p, k))(policy, key)
    frames = render_frames(env, renderer, np.asarray(qpos), jax.device_get(params))
    renderer.close()
    return write_frames(frames, out, fps=1.0 / (env.mj_model.opt.timestep * FRAME_SKIP))


def check_export_task(policy_path, task: str) -> None:
    """For an export directory: raises ``export.ExportError`` unless its spec is for ``task`` and its sizes."""
    from mjx_irl import export
    from mjx_irl.demos import TASK_SIZES

    path = Path(policy_path)
    if path.is_dir() and (path / export.SPEC_FILE).exists():
        export.check_spec(export.read_spec(path), task, *TASK_SIZES[task], where=path)


def _error(message: str) -> int:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def _choose_headless_gl(argv: list[str]) -> None:
    """With ``--video`` and neither MUJOCO_GL nor a display: EGL (effective only before mujoco's first import)."""
    wants_video = any(arg == "--video" or arg.startswith("--video=") for arg in argv)
    if wants_video and "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(arg) for arg in argv]
    _choose_headless_gl(argv)
    from mjx_irl.envs import TASKS

    parser = argparse.ArgumentParser(prog="python -m mjx_irl.evaluate", description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="policy npz (DAPG layout) or an export directory holding policy.npz")
    parser.add_argument("--task", required=True, choices=TASKS, help="Adroit task")
    parser.add_argument("--episodes", type=int, default=100, help="episodes to run (default: 100)")
    parser.add_argument("--backend", choices=("mjx", "mujoco"), default="mjx",
                        help="mjx: our MJX env (default); mujoco: the reference Gymnasium-Robotics env on the CPU")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episode resets (default: 0)")
    parser.add_argument("--json", help="also write the result as JSON to this file")
    parser.add_argument("--video", help="also render one MJX episode to this file (.mp4, .gif; see above)")
    parser.add_argument("--action-noise-std", default="0", metavar="STD|policy",
                        help="Gaussian noise added to every action, normalised units (0: the mean action, the "
                             "default, as mj_envs' evaluation); 'policy': the policy's own std (its sampled actions)")
    parser.add_argument("--sim", action="append", default=[], metavar="NAME=VALUE",
                        help="set a field of the MJX env's SimConfig (repeatable), on top of the settings an export "
                             "records (else the task's defaults); e.g. ls_iterations=6")
    args = parser.parse_args(argv)
    from mjx_irl.cli import avoid_cpu_cholesky_deadlock, enable_compilation_cache
    from mjx_irl.export import ExportError

    enable_compilation_cache()  # before the first compilation
    if args.backend == "mjx":
        avoid_cpu_cholesky_deadlock()

    try:
        _policy_path(args.policy)
        check_export_task(args.policy, args.task)
    except (FileNotFoundError, ExportError) as e:
        return _error(e)
    if args.sim and args.backend != "mjx":
        return _error("--sim sets the MJX env's settings; the mujoco backend simulates the shipped model")
    try:
        sim = mjx_sim_config(args.task, args.policy, args.sim)
    except (ValueError, ExportError) as e:
        return _error(e)
    if args.episodes < 1:
        return _error("--episodes must be at least 1")
    try:
        noise_std = parse_action_noise_std(args.action_noise_std)
    except ValueError as e:
        return _error(f"--action-noise-std: {e}")
    if args.video:
        try:
            written, note = render_video(args.task, args.policy, args.video, args.seed, sim)
        except RenderingUnavailable as e:
            return _error(e)
        print(f"video: {written}" + (f" (PNG frames: {note})" if note else ""))
    if args.backend == "mjx":
        result = evaluate_mjx(args.task, args.policy, args.episodes, args.seed, sim=sim, action_noise_std=noise_std)
    else:
        result = evaluate_reference(args.task, args.policy, args.episodes, args.seed, action_noise_std=noise_std)
    actions = ("mean actions" if noise_std == 0.0 else "the policy's own action noise" if noise_std == POLICY_STD
               else f"action noise std {noise_std:g}")
    label = sim_label(args.task, sim) if args.backend == "mjx" else ""
    settings = f", {label}" if label else ""
    print(
        f"{result['task']} [{result['backend']}{settings}] {result['episodes']} episodes, {actions}: "
        f"success {result['success_rate']:.0%}, return {result['return_mean']:.1f} ± {result['return_std']:.1f}"
    )
    if result.get("nonfinite_episodes"):
        print(f"warning: {result['nonfinite_episodes']} of {result['episodes']} episodes had a non-finite observation "
              "or reward (the simulation diverged): the return is NaN and those episodes count as failures")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
