"""Relocate: pick up the ball and move it to the target position (DAPG ``relocate-v0``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_irl.envs import hand
from mjx_irl.envs.hand import mjx

# reference reset_model: object body x ~ U(-0.15, 0.15), y ~ U(-0.15, 0.3); target site x, y ~ U(-0.2, 0.2),
# z ~ U(0.15, 0.35)
OBJECT_XY_LOW, OBJECT_XY_HIGH = (-0.15, -0.15), (0.15, 0.3)
TARGET_LOW, TARGET_HIGH = (-0.2, -0.2, 0.15), (0.2, 0.2, 0.35)


class RelocateEnv(hand.AdroitHandEnv):
    task = "relocate"
    episode_length = 200  # DAPG relocate-v0 horizon
    observation_size = 39
    # Reward-model features (paper: the palm-object, palm-target and object-target vectors): the authors' code's
    # slice(-9, None).
    task_feature_indices = tuple(range(30, 39))

    def _edit_spec(self, spec: mujoco.MjSpec, ref: mujoco.MjModel) -> None:
        """Relocate's sphere collides with everything in MJX; only the common edits apply."""

    def _contact_pairs(self, sim: hand.SimConfig) -> list[tuple[str, str]]:
        return (
            hand.pairs(hand.HAND, ("sphere",))
            + [("sphere", hand.TABLE)]
            + hand.WORLD_PAIRS
        )

    def sample_params(self, key: jax.Array) -> dict[str, jax.Array]:
        k_obj, k_tgt = jax.random.split(key)
        xy = jax.random.uniform(k_obj, (2,), jnp.float32, jnp.array(OBJECT_XY_LOW), jnp.array(OBJECT_XY_HIGH))
        target = jax.random.uniform(k_tgt, (3,), jnp.float32, jnp.array(TARGET_LOW), jnp.array(TARGET_HIGH))
        obj_pos = jnp.asarray(self.mj_model.body("Object").pos, jnp.float32).at[:2].set(xy)
        return {"obj_pos": obj_pos, "target_pos": target}

    def task_model(self, params: dict[str, jax.Array]) -> mjx.Model:
        m, ids = self.mjx_model, self.mj_model
        return m.replace(
            body_pos=m.body_pos.at[ids.body("Object").id].set(params["obj_pos"]),
            site_pos=m.site_pos.at[ids.site("target").id].set(params["target_pos"]),
        )

    def observe(self, data: mjx.Data, params: dict[str, jax.Array]):
        m = self.mj_model
        obj_pos = data.xpos[m.body("Object").id]
        palm_pos = data.site_xpos[m.site("S_grasp").id]
        target_pos = data.site_xpos[m.site("target").id]
        obs = jnp.concatenate([data.qpos[:-6], palm_pos - obj_pos, palm_pos - target_pos, obj_pos - target_pos])
        goal_distance = jnp.linalg.norm(obj_pos - target_pos)
        lifted = obj_pos[2] > 0.04
        reward = (
            -0.1 * jnp.linalg.norm(palm_pos - obj_pos)  # v0 sign (gymnasium-robotics >= 1.2.1 flipped it)
            + lifted * (1.0 - 0.5 * jnp.linalg.norm(palm_pos - target_pos) - 0.5 * goal_distance)
            + 10.0 * (goal_distance < 0.1)
            + 20.0 * (goal_distance < 0.05)
        )
        return obs.astype(jnp.float32), reward, goal_distance < 0.1

    def from_reference_state(self, state):
        # set_env_state puts the Object body at obj_pos (note: get_env_state reports the object's world position
        # there, which includes its slide joints; both sims receive the same dict, so the parity holds).
        return (np.asarray(state["qpos"]), np.asarray(state["qvel"]),
                {"obj_pos": np.asarray(state["obj_pos"], np.float32),
                 "target_pos": np.asarray(state["target_pos"], np.float32)})

    def to_reference_state(self, qpos, qvel, params):
        return {"qpos": np.asarray(qpos, np.float64), "qvel": np.asarray(qvel, np.float64),
                "obj_pos": np.asarray(params["obj_pos"], np.float64),
                "target_pos": np.asarray(params["target_pos"], np.float64)}
