"""Demonstrations by planning: MPPI in the reference env, for the tasks that have no expert policy here.

Relocate (and pen) have no released DAPG expert in ``../shared/reference`` and no human demonstrations, so their
demonstrations come from a sampling-based planner run in the Gymnasium-Robotics reference env (CPU MuJoCo). The
planner is MPPI (Williams et al., "Information theoretic MPC for model-based reinforcement learning", ICRA 2017)
in its usual normalised-cost form. At every env step, from the env's current physics state:

    U_n = clip(plan + eps_n, -1, 1),   n = 1..N,   eps_1 = 0 (the current plan is always a candidate)
    c_n = planning cost of rolling out U_n for H env steps (``mujoco.rollout``, frame_skip substeps each)
    w_n = exp(-temperature * (c_n - min c) / (max c - min c)) / Z
    plan <- sum_n w_n U_n;   execute plan[0];   plan <- plan shifted by one step (its last step repeated)

The noise eps is drawn at knots every ``knot_spacing`` steps and interpolated linearly in between, which keeps
the sampled plans smooth. The planning cost is shaped (``RelocateCost``); the recorded rewards are the task's
v0 reward, computed by the reference env (``envs.reference.v0_reward``). What did not work while the relocate
settings were tuned on 2026-12-15 (seeds 0-2): the v0 reward alone (its +10/+20 bonuses make tossing the ball
towards the target the cheapest plan over a 0.2 s horizon), a penalty for open fingers near the ball (the hand
stalled short of it: a reward for closing them works), and bonuses at 0.3x (the ball was dropped and re-caught).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_irl.envs.reference import make_reference, v0_reward

FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    """Planner settings (the defaults: relocate's, tuned on its seeds 0-2 on 2026-12-15; see the module docstring)."""

    num_samples: int = 48  # candidate plans per env step
    horizon: int = 20  # env steps planned ahead (0.2 s)
    knot_spacing: int = 4  # env steps between noise knots
    temperature: float = 10.0  # on costs normalised to [0, 1]
    noise_std_arm: float = 0.4  # the first ``num_arm_actions`` actions (relocate: arm slides, rotations, wrist)
    noise_std_fingers: float = 0.25  # the others: fingers and thumb
    num_arm_actions: int = 8


@dataclasses.dataclass(frozen=True)
class RelocateCost:
    """Relocate's planning cost per planned step (summed over the horizon), with the v0 reward r0:

        -r0' + palm_object * |palm - obj| + fingertips * tip + object_target * |obj - target|
             - lift * clip(obj_z - 0.035, 0, 0.3) + object_speed * |v_obj| - close * near * flexion

    r0' is r0 with its +10/+20 target bonuses scaled by ``bonus_scale``; tip the mean of the four fingers' mean
    tip-ball distance and the thumb's; near = (|palm - obj| < ``near_distance``); flexion in [0, 1] the mean of
    the finger-flexion actions mapped from [-1, 1].
    """

    palm_object: float = 10.0
    fingertips: float = 3.0
    object_target: float = 5.0
    lift: float = 5.0
    object_speed: float = 1.0
    bonus_scale: float = 0.1
    close: float = 3.0
    near_distance: float = 0.06
    # the flexion actuators of the fingers (FF, MF, RF joints 2-0; LF joints 2-0) in relocate's action vector
    flexion_actions: tuple[int, ...] = (9, 10, 11, 13, 14, 15, 17, 18, 19, 22, 23, 24)
    fingertip_sites: tuple[str, ...] = ("S_fftip", "S_mftip", "S_rftip", "S_lftip", "S_thtip")


@dataclasses.dataclass(frozen=True)
class PenCost:
    """Pen's planning cost per planned step, with sim = o . g (pen and target directions), yaw = o . g_h
    (g_h: g flattened to the horizontal and normalised), dist = |pen - goal position|, z the pen's height:

        -orientation * sim - heading * yaw + distance * dist + distance_outside * max(0, dist - dead_zone)
        + drop * [z < 0.075] + low * max(0, goal_z - 0.05 - z) + speed * |v| + spin * |w| - bonus_scale * b

    b the v0 bonuses (10 and 50 near the goal), and the horizon's last step weighted ``final_step_weight``. The
    heading term and the dead zone came from tuning on seeds 0-2 (2026-12-15): without the heading the pen was
    turned the long way round; a plain distance term kept the pen upright short of the target (tipping it moves
    its centre ~3 cm); weak distance and speed terms dropped it. Seed 2 failed with every setting tried.
    """

    orientation: float = 5.0
    heading: float = 3.0
    distance: float = 5.0
    distance_outside: float = 200.0
    dead_zone: float = 0.04
    drop: float = 50.0
    low: float = 20.0
    speed: float = 3.0
    spin: float = 0.02
    bonus_scale: float = 0.02
    final_step_weight: float = 3.0


def mppi_weights(costs: np.ndarray, temperature: float) -> np.ndarray:
    """w_n = exp(-temperature * (c_n - min c) / (max c - min c)) / Z for costs (N,); uniform if all are equal."""
    costs = np.asarray(costs, np.float64)
    spread = costs.max() - costs.min()
    normalised = (costs - costs.min()) / spread if spread > 0 else np.zeros_like(costs)
    weights = np.exp(-temperature * normalised)
    return weights / weights.sum()


def knot_noise(rng: np.random.Generator, num_samples: int, horizon: int, knot_spacing: int,
               std: np.ndarray) -> np.ndarray:
    """(num_samples, horizon, A) Gaussian noise drawn at every ``knot_spacing``-th step and linearly interpolated
    in between; sample 0 is zero (the current plan itself)."""
    num_knots = horizon // knot_spacing + 2
    knots = rng.standard_normal((num_samples, num_knots, std.shape[0])) * std
    position = np.arange(horizon) / knot_spacing
    left = np.floor(position).astype(int)
    fraction = (position - left)[None, :, None]
    noise = (1.0 - fraction) * knots[:, left] + fraction * knots[:, left + 1]
    noise[0] = 0.0
    return noise


class Planner:
    """MPPI on the reference env's own model, so that what the reset placed (``body_pos``, ``site_pos``,
    ``body_quat``) is the planner's too. A task names the sites and bodies its cost needs (``SITES``,
    ``BODIES``) and computes the cost from their positions after each planned step (``step_costs``)."""

    SITES: tuple[str, ...] = ()
    BODIES: tuple[str, ...] = ()
    default_config = MPPIConfig()
    default_cost: Any = None

    def __init__(self, env, config: MPPIConfig | None = None, cost: Any = None,
                 rng: np.random.Generator | None = None):
        self.env = env
        self.config = self.default_config if config is None else config
        self.cost = self.default_cost if cost is None else cost
        self.model = env.model
        self.rollout_data = mujoco.MjData(self.model)
        self.kinematics_data = mujoco.MjData(self.model)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        num_actions = env.action_space.shape[0]
        self.std = np.full(num_actions, self.config.noise_std_fingers)
        self.std[: self.config.num_arm_actions] = self.config.noise_std_arm
        self.plan = np.zeros((self.config.horizon, num_actions))
        self.state = np.zeros(mujoco.mj_stateSize(self.model, FULL_STATE))
        self.site_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, n) for n in self.SITES]
        self.body_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.BODIES]

    def rollout_costs(self, actions: np.ndarray) -> np.ndarray:
        """Planning cost (N,) of action sequences (N, H, A) from the env's current state."""
        env, model = self.env, self.model
        mujoco.mj_getState(model, env.data, self.state, FULL_STATE)
        ctrl = np.repeat(env.act_mean + actions * env.act_rng, env.frame_skip, axis=1)
        states, _ = mj_rollout.rollout(model, [self.rollout_data], self.state[None], ctrl,
                                       initial_warmstart=env.data.qacc_warmstart[None].copy())
        ends = states[:, env.frame_skip - 1::env.frame_skip]  # (N, H, state) after each env step
        num, horizon = actions.shape[:2]
        positions = np.empty((num, horizon, len(self.SITES) + len(self.BODIES), 3))
        data = self.kinematics_data
        for n in range(num):
            for h in range(horizon):
                mujoco.mj_setState(model, data, ends[n, h], FULL_STATE)
                mujoco.mj_kinematics(model, data)
                positions[n, h, : len(self.SITES)] = data.site_xpos[self.site_ids]
                positions[n, h, len(self.SITES):] = data.xpos[self.body_ids]
        named = dict(zip(self.SITES + self.BODIES, np.moveaxis(positions, 2, 0)))
        qvel_start = 1 + model.nq  # the full-physics state is [time, qpos, qvel, act, ...]
        # the object's joints are the last 6 dofs in every Adroit object task (3 slides, then 3 hinges)
        object_velocity = ends[..., qvel_start + model.nv - 6: qvel_start + model.nv]
        return self.step_costs(named, object_velocity, actions).sum(axis=1)

    def step_costs(self, positions: dict[str, np.ndarray], object_velocity: np.ndarray,
                   actions: np.ndarray) -> np.ndarray:
        """(N, H) cost of each planned step; positions {name: (N, H, 3)}, object_velocity (N, H, 6)."""
        raise NotImplementedError

    def act(self) -> np.ndarray:
        """One MPPI update from the env's current state; returns the action to execute (A,) in [-1, 1]."""
        config = self.config
        noise = knot_noise(self.rng, config.num_samples, config.horizon, config.knot_spacing, self.std)
        candidates = np.clip(self.plan[None] + noise, -1.0, 1.0)
        weights = mppi_weights(self.rollout_costs(candidates), config.temperature)
        self.plan = np.einsum("n,nha->ha", weights, candidates)
        action = self.plan[0].copy()
        self.plan[:-1] = self.plan[1:]
        return action


class RelocatePlanner(Planner):
    """MPPI on relocate (``RelocateCost``)."""

    SITES = ("S_grasp", "target", *RelocateCost.fingertip_sites)
    BODIES = ("Object",)
    default_cost = RelocateCost()

    def step_costs(self, positions, object_velocity, actions):
        cost = self.cost
        palm, obj, target = positions["S_grasp"], positions["Object"], positions["target"]
        tips = np.stack([positions[name] for name in cost.fingertip_sites], axis=2)
        palm_object = np.linalg.norm(palm - obj, axis=-1)
        object_target = np.linalg.norm(obj - target, axis=-1)
        palm_target = np.linalg.norm(palm - target, axis=-1)
        tip_ball = np.linalg.norm(tips - obj[:, :, None], axis=-1)
        tip = 0.5 * (tip_ball[..., :-1].mean(-1) + tip_ball[..., -1])
        lifted = obj[..., 2] > 0.04
        reward = (-0.1 * palm_object + lifted * (1.0 - 0.5 * palm_target - 0.5 * object_target)
                  + cost.bonus_scale * (10.0 * (object_target < 0.1) + 20.0 * (object_target < 0.05)))
        flexion = 0.5 * (1.0 + actions[..., list(cost.flexion_actions)].mean(-1))
        return (-reward + cost.palm_object * palm_object + cost.fingertips * tip
                + cost.object_target * object_target - cost.lift * np.clip(obj[..., 2] - 0.035, 0.0, 0.3)
                + cost.object_speed * np.linalg.norm(object_velocity[..., :3], axis=-1)
                - cost.close * (palm_object < cost.near_distance) * flexion)


class PenPlanner(Planner):
    """MPPI on pen (``PenCost``): all 24 actions get the same noise."""

    SITES = ("object_top", "object_bottom", "target_top", "target_bottom", "eps_ball")
    BODIES = ("Object",)
    default_config = MPPIConfig(knot_spacing=3, noise_std_arm=0.3, noise_std_fingers=0.3, num_arm_actions=0)
    default_cost = PenCost()

    def step_costs(self, positions, object_velocity, actions):
        cost = self.cost
        unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
        pen_direction = unit(positions["object_top"] - positions["object_bottom"])
        goal_direction = unit(positions["target_top"] - positions["target_bottom"])
        heading = goal_direction * np.array([1.0, 1.0, 0.0])
        heading = heading / (np.linalg.norm(heading, axis=-1, keepdims=True) + 1e-9)
        similarity = np.sum(pen_direction * goal_direction, axis=-1)
        yaw = np.sum(pen_direction * heading, axis=-1)
        pen, goal = positions["Object"], positions["eps_ball"]
        distance = np.linalg.norm(pen - goal, axis=-1)
        height = pen[..., 2]
        near = distance < 0.075
        bonus = 10.0 * (near & (similarity > 0.9)) + 50.0 * (near & (similarity > 0.95))
        per_step = (-cost.orientation * similarity - cost.heading * yaw + cost.distance * distance
                    + cost.distance_outside * np.clip(distance - cost.dead_zone, 0.0, None)
                    + cost.drop * (height < 0.075) + cost.low * np.clip(goal[..., 2] - 0.05 - height, 0.0, None)
                    + cost.speed * np.linalg.norm(object_velocity[..., :3], axis=-1)
                    + cost.spin * np.linalg.norm(object_velocity[..., 3:], axis=-1) - cost.bonus_scale * bonus)
        per_step[:, -1] *= cost.final_step_weight
        return per_step


PLANNERS: dict[str, type[Planner]] = {"relocate": RelocatePlanner, "pen": PenPlanner}


def plan_episode(task: str, seed: int, horizon: int, config: Any = None,
                 log: Callable[[str], None] | None = None,
                 make_env: Callable[[str], Any] = make_reference, controller: Callable[..., Any] | None = None
                 ) -> dict[str, Any]:
    """One episode of ``horizon`` steps in the reference env from ``reset(seed=seed)``, actions from MPPI (its
    noise seeded by ``1000 + seed``) or from ``controller(env, config, rng=...)``, any object with MPPI's
    ``act()`` (``mjx_irl.scripted``). Returns observations (T, obs) before each action, actions (T, A) as
    executed, v0 rewards (T,), goal flags (T,) after each step, the reference's ``get_env_state()`` after the
    reset (our env's ``from_reference_state`` reads the reset parameters from it) and the wall seconds.
    ``config`` None: the planner's ``default_config``. ``make_env(task)`` makes the env (default: the
    reference; ``experiments/planner_fidelity.py`` passes the reference env simulating other models)."""
    if controller is None:
        if task not in PLANNERS:
            raise ValueError(f"no MPPI planner for task {task!r}; planned tasks: {', '.join(PLANNERS)}")
        controller = PLANNERS[task]
    env = make_env(task)
    obs, _ = env.reset(seed=seed)
    reset_state = env.get_env_state()
    planner = controller(env, config, rng=np.random.default_rng(1000 + seed))
    observations, actions, rewards, goals = [], [], [], []
    start = time.perf_counter()
    for t in range(horizon):
        action = np.clip(planner.act(), -1.0, 1.0).astype(np.float32)
        observations.append(obs)
        obs, reward, _, _, info = env.step(action)
        actions.append(action)
        rewards.append(v0_reward(task, env, reward))
        goals.append(bool(info["success"]))
        if log is not None and (t % 50 == 49 or t == horizon - 1):
            log(f"seed {seed}: step {t + 1}/{horizon}, goal on {sum(goals)} steps, "
                f"{time.perf_counter() - start:.0f} s")
    env.close()
    return {"observations": np.asarray(observations, np.float32), "actions": np.asarray(actions, np.float32),
            "rewards": np.asarray(rewards, np.float32), "goal_achieved": np.asarray(goals, np.bool_),
            "reset_state": reset_state, "seconds": time.perf_counter() - start}
