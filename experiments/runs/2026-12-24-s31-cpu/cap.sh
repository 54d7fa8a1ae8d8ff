#!/usr/bin/env bash
# Pen, the 90 % policy, 200 MJX episodes at contact caps 32 and 16 (50 episodes gave 88 % and 84 %).
set -u
source /work/venv/bin/activate
cd /work/main/experiments
P=../assets/policies/pen_reference_dapg_bc.npz
D=../runs/2026-12-24-s31-penprobe
for C in 32 16; do
  python transfer.py --task pen --policy $P --episodes 200 --seed 0 --backends mjx --sim max_contact_points=$C --json $D/pen90-cap$C-200ep.json
done
