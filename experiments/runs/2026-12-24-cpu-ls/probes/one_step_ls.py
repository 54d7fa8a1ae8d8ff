"""One-step parity against the reference at ls_iterations 6 and 4 (the fidelity test's states): python one_step_ls.py TASK."""
import sys, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4]))  # the repository root
from tests.test_env_fidelity import _one_step_with, _one_step_diffs
from mjx_irl.envs import SimConfig
task = sys.argv[1]
for ls in (6, 4):
    env, one_step = _one_step_with(task, SimConfig(ls_iterations=ls))
    d = _one_step_diffs(task, env, one_step)
    print(task, "ls", ls, "median %.3e worst %.3e" % (np.median(d), max(d)), "n>1e-2", sum(x > 1e-2 for x in d), flush=True)
