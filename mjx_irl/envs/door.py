"""Door: undo the latch and swing the door open (DAPG ``door-v0``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_irl.envs import hand
from mjx_irl.envs.hand import mjx

# reference reset_model: frame body position x ~ U(-0.3, -0.2), y ~ U(0.25, 0.35), z ~ U(0.252, 0.35)
FRAME_POS_LOW = (-0.3, 0.25, 0.252)
FRAME_POS_HIGH = (-0.2, 0.35, 0.35)
LATCH_GEOMS = ("latch_hub", "handle_bar", "handle_grip")


class DoorEnv(hand.AdroitHandEnv):
    task = "door"
    episode_length = 200  # DAPG door-v0 horizon
    observation_size = 39
    # Reward-model features (paper: latch, hinge, palm, handle): latch (27), hinge (28), palm (29-31),
    # handle (32-34), palm - handle (35-37), door-open flag (38): the authors' code's slice(-12, None).
    task_feature_indices = tuple(range(27, 39))

    def _edit_spec(self, spec: mujoco.MjSpec, ref: mujoco.MjModel) -> None:
        # Collidable cylinders (frame posts, door edges, latch hub) -> capsules of the same radius and end-to-end
        # length: MJX has no cylinder-box collision (palm boxes). Only the rounded ends differ.
        names = {("frame", 0): "frame_post_0", ("frame", 1): "frame_post_1", ("door", 0): "door_panel",
                 ("door", 1): "door_edge_0", ("door", 2): "door_edge_1", ("latch", 0): "latch_hub",
                 ("latch", 1): "handle_bar", ("latch", 2): "handle_grip"}
        for (body, i), name in names.items():
            g = hand.name_geom(spec, body, i, name)
            if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                g.size = [g.size[0], max(g.size[1] - g.size[0], 1e-3), 0]
        for body in ("door", "latch"):
            hand.keep_reference_inertia(spec, ref, body)

    def _contact_pairs(self, sim: hand.SimConfig) -> list[tuple[str, str]]:
        reach = hand.FINGERTIPS + hand.MIDDLES + hand.PALM
        return (
            hand.pairs(hand.HAND, ("handle_bar", "handle_grip"))
            + hand.pairs(reach, ("latch_hub", "door_panel"))
            + hand.pairs(hand.FINGERTIPS + hand.PALM, ("door_edge_0", "door_edge_1", "frame_post_0", "frame_post_1"))
            # The lock: the closed latch's grip rests against the frame post (1-3 mm away), which holds the door
            # shut until the latch is turned (latch and frame are not parent and child, so the reference collides
            # them). Left out on purpose, as they never touch: the door's panel and edges keep a constant gap
            # (6-10 mm) to the table and to the posts while the door swings about the post at its hinge.
            + hand.pairs(LATCH_GEOMS, ("frame_post_1",))
            + hand.WORLD_PAIRS
        )

    def sample_params(self, key: jax.Array) -> dict[str, jax.Array]:
        pos = jax.random.uniform(key, (3,), jnp.float32, jnp.array(FRAME_POS_LOW), jnp.array(FRAME_POS_HIGH))
        return {"door_body_pos": pos}

    def task_model(self, params: dict[str, jax.Array]) -> mjx.Model:
        m = self.mjx_model
        return m.replace(body_pos=m.body_pos.at[self.mj_model.body("frame").id].set(params["door_body_pos"]))

    def observe(self, data: mjx.Data, params: dict[str, jax.Array]):
        m = self.mj_model
        hinge = data.qpos[m.jnt_qposadr[m.joint("door_hinge").id]]
        handle_pos = data.site_xpos[m.site("S_handle").id]
        palm_pos = data.site_xpos[m.site("S_grasp").id]
        obs = jnp.concatenate(
            [
                data.qpos[1:-2],
                data.qpos[-1:],  # latch
                hinge[None],
                palm_pos,
                handle_pos,
                palm_pos - handle_pos,
                jnp.where(hinge > 1.0, 1.0, -1.0)[None],
            ]
        )
        reward = (
            -0.1 * jnp.linalg.norm(palm_pos - handle_pos)  # v0 sign (gymnasium-robotics >= 1.2.1 flipped it)
            - 0.1 * (hinge - 1.57) ** 2
            - 1e-5 * jnp.sum(data.qvel**2)
            + 2.0 * (hinge > 0.2)
            + 8.0 * (hinge > 1.0)
            + 10.0 * (hinge > 1.35)
        )
        return obs.astype(jnp.float32), reward, hinge >= 1.35

    def from_reference_state(self, state):
        return (np.asarray(state["qpos"]), np.asarray(state["qvel"]),
                {"door_body_pos": np.asarray(state["door_body_pos"], np.float32)})

    def to_reference_state(self, qpos, qvel, params):
        return {"qpos": np.asarray(qpos, np.float64), "qvel": np.asarray(qvel, np.float64),
                "door_body_pos": np.asarray(params["door_body_pos"], np.float64)}
