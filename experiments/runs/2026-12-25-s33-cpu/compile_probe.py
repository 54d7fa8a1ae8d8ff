"""How much of the env program's compile is reset's mjx.forward? CPU probe (run on tree 6bacb10, before reset
skipped the dynamics itself; "light" swaps make_data for positions alone, as reset now does)."""
import sys, time
import jax, jax.numpy as jnp
from mujoco import mjx
from mjx_irl import envs

task = sys.argv[1] if len(sys.argv) > 1 else "hammer"
light = len(sys.argv) > 2 and sys.argv[2] == "light"
env = envs.make(task)
n = 4
if light:
    def make_data(qpos, qvel, params):
        data = mjx.make_data(env.mjx_model)
        data = data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype), qvel=jnp.asarray(qvel, data.qvel.dtype))
        m = env.task_model(params)
        data = mjx.kinematics(m, data)
        return data
    env.make_data = make_data

def prog(keys):
    states = jax.vmap(env.reset)(keys)
    def body(s, _):
        s = jax.vmap(env.step)(s, jnp.zeros((n, env.action_size)))
        return s, s.obs
    s, obs = jax.lax.scan(body, states, None, length=3)
    return states.obs, obs

keys = jax.random.split(jax.random.PRNGKey(0), n)
for name, f in [("reset only", lambda k: jax.vmap(env.reset)(k).obs), ("reset+scan step", prog)]:
    t = time.time(); lowered = jax.jit(f).lower(keys); t1 = time.time()
    compiled = lowered.compile(); t2 = time.time()
    out = compiled(keys); jax.block_until_ready(out)
    print(f"{task} light={light} {name}: trace+lower {t1-t:.1f}s compile {t2-t1:.1f}s", flush=True)
