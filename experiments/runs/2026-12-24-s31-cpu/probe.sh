#!/usr/bin/env bash
# Where pen's MJX gap (74 % MJX / 87 % reference, seed 0 iteration 300) comes from: our model in CPU MuJoCo at the
# reference's solver settings, the same with MJX's truncated solver, and MJX with the reference's solver settings.
set -u
source /work/venv/bin/activate
cd /work/main/experiments
P=../runs/2026-12-24-cpu-pen/pen-dapg-std0.1-s0/policies/policy_0300.npz
D=../runs/2026-12-24-s31-penprobe
python transfer.py --task pen --policy $P --episodes 100 --seed 0 --backends mujoco --reference-model ours --json $D/ours-cpu.json
python transfer.py --task pen --policy $P --episodes 100 --seed 0 --backends mujoco --reference-model ours --reference-option iterations=4 --reference-option ls_iterations=4 --json $D/ours-cpu-it4-ls4.json
python transfer.py --task pen --policy $P --episodes 100 --seed 0 --backends mjx --sim solver_iterations=20 --sim ls_iterations=50 --json $D/mjx-it20-ls50.json
