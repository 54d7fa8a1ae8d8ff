"""Pen: which contacts CPU MuJoCo and MJX report at the same configurations (states of an MJX episode of the
90 % pen policy): per geom pair, the number of contact points with dist < 0 (penetrating) and < the pair's margin."""
import collections, sys
import jax, jax.numpy as jnp, mujoco, numpy as np
from mjx_irl.envs import make
from mjx_irl.evaluate import episode_qpos
from mjx_irl.rl.policy import load_policy_npz

env = make("pen")
m = env.mj_model
policy = load_policy_npz("assets/policies/pen_reference_dapg_bc.npz")
qpos_t, params = jax.jit(lambda p, k: episode_qpos(env, p, k))(policy, jax.random.split(jax.random.PRNGKey(int(sys.argv[1]) if len(sys.argv) > 1 else 0), 1)[0])
qpos_t = np.asarray(qpos_t)
name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"g{g}"
fwd = jax.jit(lambda q: env.make_data(q, jnp.zeros(m.nv), params))
d = mujoco.MjData(m)
tot = collections.Counter()
for t in range(0, qpos_t.shape[0], 10):
    d.qpos[:] = qpos_t[t]; d.qvel[:] = 0
    mujoco.mj_forward(m, d)
    cpu = collections.Counter()
    for i in range(d.ncon):
        c = d.contact[i]
        if c.dist < 0:
            cpu[tuple(sorted((name(c.geom1), name(c.geom2))))] += 1
    md = fwd(jnp.asarray(qpos_t[t]))
    con = md._impl.contact
    dist = np.asarray(con.dist); g = np.asarray(con.geom)
    mjx_c = collections.Counter()
    for i in np.flatnonzero(dist < 0):
        mjx_c[tuple(sorted((name(g[i, 0]), name(g[i, 1]))))] += 1
    keys = sorted(set(cpu) | set(mjx_c))
    diff = {k: (cpu[k], mjx_c[k]) for k in keys if cpu[k] != mjx_c[k]}
    print(f"t={t:3d} cpu {sum(cpu.values()):2d} mjx {sum(mjx_c.values()):2d} differing pairs (cpu, mjx): {diff}")
