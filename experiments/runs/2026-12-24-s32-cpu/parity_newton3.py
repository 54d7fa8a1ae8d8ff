"""One-step parity (the test's 20 states) at Newton 3 against the default 4, per task given."""
import sys
sys.path.insert(0, "/work/main/tests")
import numpy as np
import test_env_fidelity as t
from mjx_irl.envs import SimConfig
for task in sys.argv[1:]:
    for n in (4, 3):
        env, one_step = t._one_step_with(task, SimConfig(solver_iterations=n))
        d = t._one_step_diffs(task, env, one_step)
        print(f"{task} newton {n}: median {np.median(d):.2e} worst {max(d):.2e} >1e-2: {sum(x > 1e-2 for x in d)} "
              f"bound {t.ONE_STEP_WORST_BOUND[task]}", flush=True)
