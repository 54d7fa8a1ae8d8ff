"""ls_iterations 4 vs 6: max |dqpos| after 30 random-action steps of 4 envs (RESULTS, "Line search 4"): python ls_parity.py TASK."""
import sys, jax, jax.numpy as jp, numpy as np
from mjx_irl.envs import make, SimConfig
task = sys.argv[1]
out = {}
for ls in (6, 4, 3):
    env = make(task, SimConfig(ls_iterations=ls))
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (30, 4, env.action_size), minval=-1, maxval=1)
    def run(keys, acts):
        s = jax.vmap(env.reset)(keys)
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, None
        s, _ = jax.lax.scan(body, s, acts)
        return s.data.qpos
    out[ls] = np.asarray(jax.jit(run)(keys, acts))
print(task, "ls4 vs ls6", float(np.abs(out[4]-out[6]).max()), "ls3 vs ls6", float(np.abs(out[3]-out[6]).max()))
