import sys, numpy as np, jax, jax.numpy as jnp
sys.path.insert(0, "tests")
from test_env_fidelity import _states, _ours, _one_step_with
from mjx_irl.envs import SimConfig
task = "relocate"
states, actions = _states(task)
res = {}
for cap in (-1, 16, 32):
    env, one_step = _one_step_with(task, SimConfig(max_contact_points=cap))
    res[cap] = []
    for s, a in zip(states, actions):
        q, v, p = _ours(env, s)
        out = one_step(q, v, p, jnp.asarray(a))
        res[cap].append((np.asarray(out.data.qpos), bool(out.metrics["contact_cap_reached"])))
        if cap == -1:
            # round-off-sized perturbations of the state: 1 float32 ulp-scale relative change of qvel / qpos
            pert = []
            for scale in (1e-6,):
                o2 = one_step(q * (1 + scale), v, p, jnp.asarray(a))
                o3 = one_step(q, v * (1 + scale) + scale, p, jnp.asarray(a))
                pert.append(float(np.max(np.abs(np.asarray(o2.data.qpos) - np.asarray(out.data.qpos)))))
                pert.append(float(np.max(np.abs(np.asarray(o3.data.qpos) - np.asarray(out.data.qpos)))))
            res.setdefault("pert", []).append(pert)
for i in range(len(states)):
    u = res[-1][i][0]
    print(i, "cap16 %.2e %s" % (np.max(np.abs(res[16][i][0] - u)), res[16][i][1]), "cap32 %.2e %s" % (np.max(np.abs(res[32][i][0] - u)), res[32][i][1]),
          "pert qpos/qvel %.2e %.2e" % tuple(res["pert"][i]))
