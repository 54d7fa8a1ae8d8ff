"""Pen: reorient the pen in the hand to match the target orientation (DAPG ``pen-v0``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_irl.envs import hand
from mjx_irl.envs.hand import mjx
from mjx_irl.envs.rotations import euler2quat

TARGET_EULER_RANGE = (-1.0, 1.0)  # reference reset_model: target Euler x, y ~ U(-1, 1), z = 0
PRISM_SIDES = 16


def prism_vertices(radius: float, half_length: float, sides: int = PRISM_SIDES) -> np.ndarray:
    """(2 * sides, 3) vertices of a regular prism with the cross-section area of a cylinder of ``radius``."""
    circumradius = radius * np.sqrt(2 * np.pi / (sides * np.sin(2 * np.pi / sides)))
    angles = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([circumradius * np.cos(angles), circumradius * np.sin(angles)], axis=1)
    return np.concatenate(
        [np.c_[ring, np.full(sides, -half_length)], np.c_[ring, np.full(sides, half_length)]]
    )


class PenEnv(hand.AdroitHandEnv):
    task = "pen"
    episode_length = 100  # DAPG pen-v0 horizon (gymnasium-robotics v1 uses 200)
    observation_size = 45
    # Reward-model features (paper: object and target dims): pen position (24-26), velocity (27-32),
    # orientation (33-35), target orientation (36-38), position error (39-41), orientation error (42-44): the authors'
    # code's slice(-21, None).
    task_feature_indices = tuple(range(24, 45))

    def _edit_spec(self, spec: mujoco.MjSpec, ref: mujoco.MjModel) -> None:
        # Pen: cylinder -> 16-sided prism mesh of equal cross-section and length. MJX has no cylinder-box collision
        # (the palm boxes); the prism keeps the flat ends a capsule would lose (findings: capsule pen -> expert
        # 25 % vs 75 %). Checked by planning (experiments/planner_fidelity.py, RESULTS.md "pen"): MPPI reaches the
        # goal on 32.2 of 100 steps on average here against the reference's 30.5, seed by seed within 7 steps;
        # keeping the cylinder against the fingers and the table (MJX: signed-distance collisions), with the prism
        # only against the palm, gave 44.3 and missed seed 4 by 59 steps.
        pen = spec.geom("pen")
        mesh = spec.add_mesh(name="pen_prism", uservert=prism_vertices(pen.size[0], pen.size[1]).ravel().tolist())
        # The shipped assets default every mesh to scale 0.001 (their STL files are in mm); these vertices are in
        # metres. Until 2026-12-16 the prism inherited that scale: 1000x too small, it touched nothing, and the pen
        # fell through the hand (RESULTS.md, "pen").
        mesh.scale = [1.0, 1.0, 1.0]
        pen.type = mujoco.mjtGeom.mjGEOM_MESH
        pen.meshname = "pen_prism"
        hand.keep_reference_inertia(spec, ref, "Object")
        # The target is a goal marker; as shipped it is collidable (nothing in the task touches it). It gets no
        # contact pairs.

    def _contact_pairs(self, sim: hand.SimConfig) -> list[tuple[str, str]]:
        return hand.pairs(hand.HAND, ("pen",)) + [("pen", hand.TABLE)] + hand.WORLD_PAIRS

    def sample_params(self, key: jax.Array) -> dict[str, jax.Array]:
        lo, hi = TARGET_EULER_RANGE
        xy = jax.random.uniform(key, (2,), jnp.float32, lo, hi)
        return {"desired_orien": euler2quat(jnp.concatenate([xy, jnp.zeros(1)]))}

    def task_model(self, params: dict[str, jax.Array]) -> mjx.Model:
        m = self.mjx_model
        return m.replace(body_quat=m.body_quat.at[self.mj_model.body("target").id].set(params["desired_orien"]))

    def observe(self, data: mjx.Data, params: dict[str, jax.Array]):
        m = self.mj_model
        site = lambda name: data.site_xpos[m.site(name).id]  # noqa: E731
        # The reference divides by the top-bottom site distances measured at reset: constants of the rigid bodies.
        pen_length = float(np.linalg.norm(m.site("object_top").pos - m.site("object_bottom").pos))
        tar_length = float(np.linalg.norm(m.site("target_top").pos - m.site("target_bottom").pos))
        obj_pos = data.xpos[m.body("Object").id]
        desired_pos = site("eps_ball")
        obj_orien = (site("object_top") - site("object_bottom")) / pen_length
        desired_orien = (site("target_top") - site("target_bottom")) / tar_length
        obs = jnp.concatenate(
            [
                data.qpos[:-6],
                obj_pos,
                data.qvel[-6:],
                obj_orien,
                desired_orien,
                obj_pos - desired_pos,
                obj_orien - desired_orien,
            ]
        )
        goal_distance = jnp.linalg.norm(obj_pos - desired_pos)
        similarity = jnp.dot(obj_orien, desired_orien)
        near = goal_distance < 0.075
        reward = (
            -goal_distance
            + similarity
            + 10.0 * (near & (similarity > 0.9))
            + 50.0 * (near & (similarity > 0.95))
            - 5.0 * (obj_pos[2] < 0.075)
        )
        return obs.astype(jnp.float32), reward, near & (similarity > 0.95)

    def from_reference_state(self, state):
        return (np.asarray(state["qpos"]), np.asarray(state["qvel"]),
                {"desired_orien": np.asarray(state["desired_orien"], np.float32)})

    def to_reference_state(self, qpos, qvel, params):
        return {"qpos": np.asarray(qpos, np.float64), "qvel": np.asarray(qvel, np.float64),
                "desired_orien": np.asarray(params["desired_orien"], np.float64)}
