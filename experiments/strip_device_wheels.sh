#!/usr/bin/env bash
# Shrink the wheels that `../shared/tools/device-wheels.sh` puts in .whl/, so that they fit beside the tracked tree
# under the GPU machine's 64 MiB cap on what travels with a call (tracked tree 49 MiB on 2026-12-22; the wheels
# 43 MB as fetched, 12 MiB after this).
#
#   bash ../shared/tools/device-wheels.sh && bash experiments/strip_device_wheels.sh
#
# Only files no device run reads are removed:
# - gymnasium-robotics: the assets of other robots than the Adroit hand, and the Adroit meshes and textures that none
#   of the four task models names (listed from `mujoco.MjSpec.from_file(...).meshes/.textures` with mujoco 4.0.1 and
#   gymnasium-robotics 1.4.2);
# - mujoco-core: the viewer and renderer bindings (`mujoco/__init__.py` imports `_render` inside try/except and never
#   `_simulate`), the bundled plugins (loaded only if their folder exists; no Adroit model uses a plugin), the
#   `mujoco.rollout` and `mujoco.batch` bindings (only `mjx_irl.mppi`, a CPU tool, imports `rollout`), C headers,
#   documentation, test models and tests, sysid and usd;
# - mujoco-mjx: its test models and tests.
# A wheel's RECORD still lists the removed files; `pip install --no-deps --target` does not check it.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)/.whl"

drop() {  # drop WHEEL_GLOB PATTERN...: delete archive members; a pattern matching nothing is not an error
    local wheel
    wheel=$(ls $1)
    shift
    for pattern in "$@"; do zip -q -d "$wheel" "$pattern" > /dev/null 2>&1 || true; done
}

adroit='gymnasium_robotics/envs/assets/adroit_hand/resources'
unused_meshes=(arm_base arm_trunk arm_trunk_asmbly distal_ellipsoid elbow_flex elbow_rotate_motor elbow_rotate_muscle
    'forearm_Cy_PlateAsmbly(muscle_cone)' forearm_Cy_PlateAsmbly forearm_PlateAsmbly forearm_electric
    forearm_electric_cvx forearm_muscle forearm_simple_cvx forearm_weight upper_arm upper_arm_asmbl_shoulder
    upper_arm_ass)
unused_textures=(darkwood dice foil skin)
drop 'gymnasium_robotics-*.whl' 'gymnasium_robotics/envs/assets/kitchen_franka/*' \
    'gymnasium_robotics/envs/assets/stls/*'
for stem in "${unused_meshes[@]}"; do drop 'gymnasium_robotics-*.whl' "$adroit/meshes/$stem.stl"; done
for stem in "${unused_textures[@]}"; do drop 'gymnasium_robotics-*.whl' "$adroit/textures/$stem.png"; done

drop 'mujoco_core-*.whl' 'mujoco/_simulate*' 'mujoco/_render*' 'mujoco/_rollout*' 'mujoco/_batch*' \
    'mujoco/plugin/*' 'mujoco/include/*' 'mujoco/doc/*' 'mujoco/testdata/*' 'mujoco/*_test.py' \
    'mujoco/sysid/*' 'mujoco/usd/*'
drop 'mujoco_mjx-*.whl' 'mujoco/mjx/test_data/*' 'mujoco/mjx/*_test.py' 'mujoco/mjx/_src/*_test.py'
du -sh .
