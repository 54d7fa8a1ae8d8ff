"""Probe: MJX pen with one contact point per geom pair (the deepest), as CPU MuJoCo mostly reports, against MJX's
own 2-point (capsule-prism) and 4-point (box-prism) manifolds. argv: policy, episodes, mode (all|pen|off)."""
import json, sys
import jax, jax.numpy as jnp
from mujoco.mjx._src import collision_driver

policy, episodes, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
original = collision_driver.collision

def deepest_per_pair(m, d):
    d = original(m, d)
    c = d._impl.contact
    if c.geom.shape[0] == 0:
        return d
    pair = c.geom[:, 0] * 1000 + c.geom[:, 1]
    n = pair.shape[0]
    same = pair[:, None] == pair[None, :]
    idx = jnp.arange(n)
    # a contact is kept when no contact of its pair is deeper (ties: the lower index)
    deeper = same & ((c.dist[None, :] < c.dist[:, None]) | ((c.dist[None, :] == c.dist[:, None]) & (idx[None, :] < idx[:, None])))
    keep = ~deeper.any(axis=1)
    if mode == "pen":
        pen = PEN_GEOM
        keep = keep | ~((c.geom[:, 0] == pen) | (c.geom[:, 1] == pen))
    dist = jnp.where(keep, c.dist, 1.0)  # far beyond every margin: an inactive row, no force
    return d.tree_replace({"_impl.contact": c.replace(dist=dist)})

from mjx_irl.envs import make
import mujoco
PEN_GEOM = mujoco.mj_name2id(make("pen").mj_model, mujoco.mjtObj.mjOBJ_GEOM, "pen")
if mode != "off":
    collision_driver.collision = deepest_per_pair
from mjx_irl.evaluate import evaluate_mjx
r = evaluate_mjx("pen", policy, episodes, 0)
print(mode, policy, json.dumps({k: r[k] for k in ("success_rate", "return_mean", "episodes")}))
