"""Demonstrations from a scripted controller: relocate by reach, grasp and carry, in the reference env.

MPPI's relocate plans (``mjx_irl/mppi.py``) succeed, but they are re-planned from noisy samples at every step,
and a 2 x 32 policy cloned from 25 of them never lifted the ball (``experiments/RESULTS.md``: the DAPG section
of 2026-12-16 and the DAgger pilot). This controller is a smooth, deterministic feedback law of the simulator's
state, which is what behaviour cloning can follow. At every env step, with p the palm (site ``S_grasp``), o the
ball (body ``Object``) and g the target (site ``target``):

    grasp point   c = o + grasp_offset
    closure       k = clip((close_radius - |p - c|) / (close_radius - full_close_radius), 0, 1)
    palm goal     p* = g + (p - o)             carrying: mean finger flexion > carry_flexion and |p - c| < close_radius
                       c + approach_height z   |p - c| in the table's plane > approach_radius: come from above
                       c                       otherwise: descend onto the ball
    palm error    e = p* - p, its norm clipped to max_palm_step
    arm joints    dq = W J' (J W J' + ik_damping I)^-1 e, J the palm's positional Jacobian (3, 8) over the arm's
                  8 joints and W = diag(ik_weights)^2; joints at a limit that dq would push further drop out
    arm targets   q* = q + position_gain dq - posture_gain q_rot - slide_damping v_slide
    controls      arm: the control whose servo force is -b1 (q* - q) plus gravity compensation, for the actuator
                  force g0 ctrl + b1 q: ctrl = (-b1 q* + qfrc_bias) / g0
                  fingers: k * finger_flexion on the flexion joints, k * thumb_posture on the thumb

Why each part is there (each found on reset seeds 0-19 or 0-29 on 2026-12-17, ``experiments/RESULTS.md``): the arm servos are ``500 ctrl - 200 q``, so without gravity compensation the 48 N on the vertical
slide sags the hand by 0.24 m; the arm is lightly damped (20 N s/m on 4.6 kg), so a pure position law
oscillates about the ball (6 of 30 episodes succeed with ``slide_damping`` 0, 30 of 30 with 0.3), which is why the
slides' velocities, not in the policy's observation, enter; the hand rests on its vertical slide's lower limit,
so the least-squares step must drop joints at a limit, or it keeps asking that slide to lower the palm; holding
the palm 2 cm behind the ball's centre (``grasp_offset``) lets the fingers wrap it (18 of 20 at 0).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

NUM_ARM_JOINTS = 8  # ARTx, ARTy, ARTz (slides), ARRx, ARRy, ARRz (hinges), WRJ1, WRJ0 (wrist)
NUM_ARM_SLIDES = 3
# relocate's finger flexion joints (FF, MF, RF joints 2-0; LF joints 2-0) and the thumb's five (THJ4 .. THJ0),
# as indices of its actuators, which drive joints 0-29 in order
FLEXION_ACTUATORS = (9, 10, 11, 13, 14, 15, 17, 18, 19, 22, 23, 24)
THUMB_ACTUATORS = (25, 26, 27, 28, 29)


@dataclasses.dataclass(frozen=True)
class RelocateScriptConfig:
    """The controller's settings (module docstring). "swept": chosen from the values listed on reset seeds 0-19 or
    0-29 (RESULTS.md, 2026-12-17); "hand-set": set by hand in the first trials and not swept."""

    grasp_offset: tuple[float, float, float] = (0.0, -0.02, 0.0)  # swept (0 / -0.02 m in y): RESULTS.md 2026-12-17
    approach_height: float = 0.06  # hand-set: clears the ball (radius 0.035) as the palm arrives over it
    approach_radius: float = 0.03  # hand-set: the palm descends once within it of the grasp point, horizontally
    close_radius: float = 0.045  # hand-set: the fingers start closing here (m from the grasp point) ...
    full_close_radius: float = 0.02  # ... and are fully closed here, as the palm settles on the ball
    finger_flexion: float = 1.3  # hand-set: flexion joints' closed target (rad; their range is 0-1.571)
    thumb_posture: tuple[float, ...] = (0.4, 1.2, 0.0, 0.3, -0.6)  # hand-set: THJ4..THJ0 opposed to the fingers (rad)
    carry_flexion: float = 0.6  # hand-set: share of finger_flexion the fingers' mean must reach before carrying
    max_palm_step: float = 0.03  # swept (0.03 / 0.045 / 0.06 m): palm error norm clip, the reach and carry speed
    position_gain: float = 10.0  # swept (6 / 10 / 14): joint target = q + gain * dq
    slide_damping: float = 0.3  # swept (0 / 0.3): joint-target units per (m/s) of the arm slides' velocity
    posture_gain: float = 0.02  # hand-set: pulls the arm's rotations and wrist gently towards 0
    ik_damping: float = 1e-3  # hand-set: damped least squares (m^2), small against J W J' (~0.1-1)
    ik_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.2, 0.2)  # hand-set: slides, rotations, wrist
    limit_margin: float = 0.05  # hand-set: within max(0.02, margin * range) of a limit counts as at it

class RelocateController:
    """The scripted relocate controller (module docstring) on the reference env's current state.

    Same interface as the MPPI planners (``mppi.Planner``): ``RelocateController(env, config, rng).act()``
    returns the action (30,) in [-1, 1] for the env's current state. It draws no random numbers (``rng`` is
    accepted and unused), so an episode is a function of its reset seed alone.
    """

    default_config = RelocateScriptConfig()

    def __init__(self, env, config: RelocateScriptConfig | None = None, rng: np.random.Generator | None = None):
        del rng
        self.env = env
        self.config = self.default_config if config is None else config
        model = env.model
        self.model = model
        self.palm_site = model.site("S_grasp").id
        self.object_body = model.body("Object").id
        self.target_site = model.site("target").id
        arm = slice(0, NUM_ARM_JOINTS)
        self.arm_gain = model.actuator_gainprm[arm, 0].copy()
        self.arm_bias = model.actuator_biasprm[arm, 1].copy()  # force = gain * ctrl + bias * q (bias < 0)
        low, high = model.jnt_range[arm, 0], model.jnt_range[arm, 1]
        margin = np.maximum(0.02, self.config.limit_margin * (high - low))
        self.near_low, self.near_high = low + margin, high - margin
        self.jacobian = np.zeros((3, model.nv))

    def _arm_step(self, palm_error: np.ndarray) -> np.ndarray:
        """dq (8,): damped least-squares joint step for ``palm_error`` (3,), joints at a limit dropped."""
        config, data = self.config, self.env.data
        mujoco.mj_jacSite(self.model, data, self.jacobian, None, self.palm_site)
        jacobian = self.jacobian[:, :NUM_ARM_JOINTS]
        q = data.qpos[:NUM_ARM_JOINTS]
        weights = np.asarray(config.ik_weights, np.float64)
        for _ in range(NUM_ARM_JOINTS):  # each pass drops at least one joint, or ends
            jw = jacobian * weights
            step = weights * (jw.T @ np.linalg.solve(jw @ jw.T + config.ik_damping * np.eye(3), palm_error))
            blocked = (((q <= self.near_low) & (step < 0)) | ((q >= self.near_high) & (step > 0))) & (weights > 0)
            if not blocked.any():
                break
            weights = np.where(blocked, 0.0, weights)
        return step

    def act(self) -> np.ndarray:
        config, env = self.config, self.env
        data = env.data
        palm = data.site_xpos[self.palm_site].copy()
        ball = data.xpos[self.object_body].copy()
        target = data.site_xpos[self.target_site].copy()
        grasp_point = ball + np.asarray(config.grasp_offset)
        grasp_distance = float(np.linalg.norm(palm - grasp_point))
        closure = np.clip((config.close_radius - grasp_distance) / (config.close_radius - config.full_close_radius),
                          0.0, 1.0)
        flexion = data.qpos[list(FLEXION_ACTUATORS)].mean() / config.finger_flexion
        if flexion > config.carry_flexion and grasp_distance < config.close_radius:
            palm_goal = target + (palm - ball)
        elif np.linalg.norm((palm - grasp_point)[:2]) > config.approach_radius:
            palm_goal = grasp_point + np.array([0.0, 0.0, config.approach_height])
        else:
            palm_goal = grasp_point
        error = palm_goal - palm
        norm = float(np.linalg.norm(error))
        if norm > config.max_palm_step:
            error *= config.max_palm_step / norm
        q = data.qpos[:NUM_ARM_JOINTS]
        rotations = np.r_[np.zeros(NUM_ARM_SLIDES), q[NUM_ARM_SLIDES:]]
        slide_velocity = np.r_[data.qvel[:NUM_ARM_SLIDES], np.zeros(NUM_ARM_JOINTS - NUM_ARM_SLIDES)]
        arm_target = (q + config.position_gain * self._arm_step(error) - config.posture_gain * rotations
                      - config.slide_damping * slide_velocity)
        ctrl = np.zeros(env.model.nu)
        ctrl[:NUM_ARM_JOINTS] = (-self.arm_bias * arm_target + data.qfrc_bias[:NUM_ARM_JOINTS]) / self.arm_gain
        ctrl[list(FLEXION_ACTUATORS)] = closure * config.finger_flexion
        ctrl[list(THUMB_ACTUATORS)] = closure * np.asarray(config.thumb_posture)
        return np.clip((ctrl - env.act_mean) / env.act_rng, -1.0, 1.0)


CONTROLLERS: dict[str, type[RelocateController]] = {"relocate": RelocateController}
