from mjx_irl.cli import avoid_cpu_cholesky_deadlock
avoid_cpu_cholesky_deadlock()
import jax, jax.numpy as jnp, numpy as np
from mjx_irl.envs import make
from mjx_irl.rl.policy import load_policy_npz
from mjx_irl.rl.rollout import rollout
env = make("relocate"); policy = load_policy_npz("clone_dart.npz")
keys = jax.random.split(jax.random.PRNGKey(0), 100)
traj = jax.jit(lambda p, k: rollout(env, p, k, jax.random.PRNGKey(0), deterministic=True))(policy, keys)
r = np.asarray(traj.rewards); o = np.asarray(traj.obs); a = np.asarray(traj.actions)
bad = np.flatnonzero(~np.isfinite(r).all(0)); print("episodes with non-finite reward:", bad)
for b in bad:
    t = np.flatnonzero(~np.isfinite(r[:, b]))[0]
    print("episode", b, "first non-finite reward at step", t, "obs finite before:", np.isfinite(o[:t+1, b]).all(),
          "obs finite after:", np.isfinite(o[t+1:, b]).all() if t + 1 < len(o) else None,
          "action range", a[max(t-2,0):t+1, b].min(), a[max(t-2,0):t+1, b].max(), "nan actions", np.isnan(a[:, b]).any())
    print("obs at t:", o[t, b].round(3)); print("reward around:", r[max(t-3,0):t+3, b])
    print("contact cap:", np.asarray(traj.contact_cap_reached)[max(t-3,0):t+2, b])
np.save("nan_keys.npy", np.asarray(jax.random.key_data(keys[bad])) if hasattr(jax.random,'key_data') and keys.dtype!=jnp.uint32 else np.asarray(keys[bad]))
