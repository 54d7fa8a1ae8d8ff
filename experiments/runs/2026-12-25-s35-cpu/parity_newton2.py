"""One-step parity (the test's 20 states) of hammer at Newton 2 and line search 3 against hammer's default 3 / 4."""
import sys
sys.path.insert(0, "/work/main/tests")
import dataclasses
import numpy as np
import test_env_fidelity as t
from mjx_irl.envs import default_sim
base = default_sim("hammer")
for changes in ({}, {"solver_iterations": 2}, {"ls_iterations": 3}, {"solver_iterations": 2, "ls_iterations": 3}):
    env, one_step = t._one_step_with("hammer", dataclasses.replace(base, **changes))
    d = t._one_step_diffs("hammer", env, one_step)
    print(f"hammer {changes or 'default'}: median {np.median(d):.2e} worst {max(d):.2e} >1e-2: "
          f"{sum(x > 1e-2 for x in d)} bound {t.ONE_STEP_WORST_BOUND['hammer']}", flush=True)
