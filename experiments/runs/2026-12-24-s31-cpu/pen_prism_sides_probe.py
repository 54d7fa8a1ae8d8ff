"""Probe: the pen prism with more sides (argv[1]), CPU MuJoCo of our model and MJX, the iteration-300 policy."""
import json, sys
import mjx_irl.envs.pen as pen_module
pen_module.prism_vertices.__defaults__ = (int(sys.argv[1]),)
sys.path.insert(0, "experiments")
from mjx_irl.cli import avoid_cpu_cholesky_deadlock
avoid_cpu_cholesky_deadlock()
from mjx_irl.envs import make
from mjx_irl.evaluate import evaluate_mjx, evaluate_reference
from planner_fidelity import model_factory
P = "runs/2026-12-24-cpu-pen/pen-dapg-std0.1-s0/policies/policy_0300.npz"
print("mesh vertices", make("pen").mj_model.mesh_vertnum)
cpu = evaluate_reference("pen", P, 100, 0, {}, make_env=model_factory("ours", "pen"))
print(sys.argv[1], "cpu ours", json.dumps({k: cpu[k] for k in ("success_rate", "return_mean")}), flush=True)
mjx = evaluate_mjx("pen", P, 100, 0)
print(sys.argv[1], "mjx", json.dumps({k: mjx[k] for k in ("success_rate", "return_mean")}))
