"""Pen: contact frames of CPU MuJoCo and MJX at the same configurations (states of an MJX episode of the 90 % pen
policy, every 5th step): for each penetrating pair, the angle between the normals and between the first tangents
(CPU's single contact against MJX's deepest of that pair)."""
import collections, sys
import jax, jax.numpy as jnp, mujoco, numpy as np
from mjx_irl.envs import make
from mjx_irl.evaluate import episode_qpos
from mjx_irl.rl.policy import load_policy_npz

env = make("pen")
m = env.mj_model
policy = load_policy_npz("assets/policies/pen_reference_dapg_bc.npz")
qpos_t, params = jax.jit(lambda p, k: episode_qpos(env, p, k))(policy, jax.random.split(jax.random.PRNGKey(0), 1)[0])
qpos_t = np.asarray(qpos_t)
name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"g{g}"
fwd = jax.jit(lambda q: env.make_data(q, jnp.zeros(m.nv), params))
d = mujoco.MjData(m)
angle = lambda a, b: float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))
rows = []
for t in range(0, qpos_t.shape[0], 5):
    d.qpos[:] = qpos_t[t]; d.qvel[:] = 0
    mujoco.mj_forward(m, d)
    cpu = collections.defaultdict(list)
    for i in range(d.ncon):
        c = d.contact[i]
        if c.dist < 0:
            cpu[tuple(sorted((c.geom1, c.geom2)))].append((c.dist, np.array(c.frame).reshape(3, 3)))
    md = fwd(jnp.asarray(qpos_t[t]))
    con = md._impl.contact
    dist, g, frame = np.asarray(con.dist), np.asarray(con.geom), np.asarray(con.frame)
    for pair, cs in cpu.items():
        if len(cs) != 1:
            continue
        idx = [i for i in np.flatnonzero(dist < 0) if tuple(sorted(g[i])) == pair]
        if not idx:
            continue
        j = min(idx, key=lambda i: dist[i])
        f_cpu, f_mjx = cs[0][1], frame[j]
        rows.append((t, name(pair[0]) + "-" + name(pair[1]), angle(f_cpu[0], f_mjx[0]), angle(f_cpu[1], f_mjx[1]),
                     cs[0][0], dist[j]))
for r in rows:
    print("t=%3d %-28s normal %5.1f deg  tangent %5.1f deg  dist cpu %.2e mjx %.2e" % r)
tang = np.array([r[3] for r in rows]); nor = np.array([r[2] for r in rows])
print(f"{len(rows)} contacts: normal angle median {np.median(nor):.1f} max {nor.max():.1f}; tangent angle median {np.median(tang):.1f} max {tang.max():.1f}")
