#!/usr/bin/env bash
# Pen's MJX gap under elliptic cones (rotation-invariant friction): our model in CPU MuJoCo and MJX, the same policy.
set -u
source /work/venv/bin/activate
cd /work/main/experiments
P=../runs/2026-12-24-cpu-pen/pen-dapg-std0.1-s0/policies/policy_0300.npz
D=../runs/2026-12-24-s31-penprobe
python transfer.py --task pen --policy $P --episodes 100 --seed 0 --backends mujoco --reference-model ours --reference-option cone=1 --json $D/ours-cpu-elliptic.json
python transfer.py --task pen --policy $P --episodes 100 --seed 0 --backends mjx --sim cone=elliptic --json $D/mjx-elliptic.json
