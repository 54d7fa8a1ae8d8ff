"""Hammer: pick up the hammer and drive the nail into the board (DAPG ``hammer-v0``)."""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_irl.envs import hand
from mjx_irl.envs.hand import mjx
from mjx_irl.envs.rotations import quat2euler

BOARD_HEIGHT_RANGE = (0.1, 0.25)  # reference reset_model: nail_board body z ~ U(0.1, 0.25)
HAMMER_GEOMS = ("handle", "neck", "head")


class HammerEnv(hand.AdroitHandEnv):
    task = "hammer"
    episode_length = 200  # DAPG hammer-v0 horizon
    observation_size = 46
    # Reward-model features (paper: palm, nail and tool dims): hammer velocity (27-32), palm (33-35), hammer position
    # and Euler angles (36-41), nail head (42-44), nail touch (45); the authors' code (training/helper_functions.py
    # parse_task: visible_indices slice(-19, None)) leaves out the nail joint's position (26), as here.
    task_feature_indices = tuple(range(27, 46))
    keep_sensors = ("S_nail",)
    # RESULTS.md, "Three Newton iterations" and "Newton 3 for hammer": hammer's Newton solves converge in 3 (the
    # one-step parity figures and the released expert's MJX success unchanged), and on an H100 the 200-iteration
    # IRL run's iteration takes 10 % less; door fails its parity test at 3, so the shared default stays 4. Not 2:
    # 17-18 % more env steps/s at 16384-32768 envs (RESULTS.md, "The 200-iteration hammer IRL run whole"), but the
    # released expert's MJX success falls to 77 % in 100 episodes while the one-step parity states still pass.
    sim_defaults = MappingProxyType({"solver_iterations": 3})

    def _edit_spec(self, spec: mujoco.MjSpec, ref: mujoco.MjModel) -> None:
        # Hammer head: collidable cylinder (r 2 cm, half length 4 cm) -> the box that circumscribes it. MJX has no
        # cylinder-box collision (the palm boxes, the board); a box keeps the flat striking face that a capsule
        # stand-in loses (findings: capsule head -> expert 80 %), and the circumscribing one keeps the head's height
        # when the hammer lies on the table (an equal-area box sat 2.3 mm lower: measured 1.5e-3 one-step drift).
        # Mass and inertia stay as shipped (keep_reference_inertia below), so only the collision shape changes.
        head = spec.geom("head")
        r, hl = head.size[0], head.size[1]
        head.type = mujoco.mjtGeom.mjGEOM_BOX
        head.size = [r, r, hl]
        # Nail head: flat cylinder (r 3.5 cm, half height 5 mm) -> the square plate that circumscribes it.
        nail_head = hand.name_geom(spec, "nail", 0, "nail_head")
        r, hh = nail_head.size[0], nail_head.size[1]
        nail_head.type = mujoco.mjtGeom.mjGEOM_BOX
        nail_head.size = [r, r, hh]
        # Nail shaft: cylinder -> capsule of the same radius and end-to-end length.
        shaft = hand.name_geom(spec, "nail", 1, "nail_shaft")
        r, hl = shaft.size[0], shaft.size[1]
        shaft.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        shaft.size = [r, hl - r, 0]
        hand.name_geom(spec, "nail_board", 0, "board")
        for body in ("Object", "nail"):
            hand.keep_reference_inertia(spec, ref, body)
        # The nail touch sensor's site is a cylinder, which MJX cannot test contacts against: use the box that
        # circumscribes it (every contact on the nail-head plate lies inside both).
        site = spec.site("S_target")
        site.type = mujoco.mjtGeom.mjGEOM_BOX
        site.size = [site.size[0], site.size[0], site.size[1]]
        # Without noslip the nail overshoots its joint limit after strikes and is pushed back out (findings: expert
        # 0 %); an over-damped limit (damping ratio 3) restores the reference behaviour (expert 100 %).
        spec.joint("nail_dir").solref_limit = [0.02, 3.0]

    def _contact_pairs(self, sim: hand.SimConfig) -> list[tuple[str, str]]:
        grasp = hand.FINGERTIPS + hand.MIDDLES + hand.PROXIMALS + hand.PALM
        return (
            hand.pairs(grasp, ("handle", "neck"))
            + hand.pairs(hand.FINGERTIPS + hand.PALM[:2], ("head",))
            + hand.pairs(HAMMER_GEOMS, (hand.TABLE,))
            + hand.pairs(("head", "neck"), ("nail_head", "nail_shaft", "board"))
            + hand.pairs(hand.FINGERTIPS + hand.PALM, ("board",))
            + hand.WORLD_PAIRS
        )

    def sample_params(self, key: jax.Array) -> dict[str, jax.Array]:
        lo, hi = BOARD_HEIGHT_RANGE
        return {"board_height": jax.random.uniform(key, (), jnp.float32, lo, hi)}

    def task_model(self, params: dict[str, jax.Array]) -> mjx.Model:
        m = self.mjx_model
        return m.replace(body_pos=m.body_pos.at[self.mj_model.body("nail_board").id, 2].set(params["board_height"]))

    def observe(self, data: mjx.Data, params: dict[str, jax.Array]):
        m = self.mj_model
        obj = m.body("Object").id
        palm_pos = data.site_xpos[m.site("S_grasp").id]
        obj_pos = data.xpos[obj]
        head_pos = data.site_xpos[m.site("tool").id]
        nail_pos = data.site_xpos[m.site("S_target").id]
        goal_pos = data.site_xpos[m.site("nail_goal").id]
        nail_impact = jnp.clip(data.sensordata[m.sensor_adr[m.sensor("S_nail").id]], -1.0, 1.0)
        obs = jnp.concatenate(
            [
                data.qpos[:-6],
                jnp.clip(data.qvel[-6:], -1.0, 1.0),
                palm_pos,
                obj_pos,
                quat2euler(data.xquat[obj]),
                nail_pos,
                nail_impact[None],
            ]
        )
        goal_distance = jnp.linalg.norm(nail_pos - goal_pos)
        reward = (
            -0.1 * jnp.linalg.norm(palm_pos - obj_pos)  # v0 sign (gymnasium-robotics >= 1.2.1 flipped it)
            - jnp.linalg.norm(head_pos - nail_pos)
            - 10.0 * goal_distance
            - 1e-2 * jnp.linalg.norm(data.qvel)
            + 2.0 * ((obj_pos[2] > 0.04) & (head_pos[2] > 0.04))
            + 25.0 * (goal_distance < 0.020)
            + 75.0 * (goal_distance < 0.010)
        )
        return obs.astype(jnp.float32), reward, goal_distance < 0.010

    def from_reference_state(self, state):
        return (np.asarray(state["qpos"]), np.asarray(state["qvel"]),
                {"board_height": np.float32(state["board_pos"][2])})

    def to_reference_state(self, qpos, qvel, params):
        board_pos = self.mj_model.body("nail_board").pos.copy()
        board_pos[2] = float(params["board_height"])
        return {"qpos": np.asarray(qpos, np.float64), "qvel": np.asarray(qvel, np.float64), "board_pos": board_pos}
