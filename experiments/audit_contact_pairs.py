"""Which geom pairs the reference env collides, come close, and have no explicit contact pair in our MJX model.

    python experiments/audit_contact_pairs.py [--tasks hammer,door,pen,relocate] [--distance 0.02] [--episodes 5]

Our MJX models collide only their explicit ``<pair>`` list (``_contact_pairs`` of each task). The reference
collides every pair that passes MuJoCo's filters (contype/conaffinity, no two geoms of one welded body, no
parent-child bodies unless the parent is the world, ``<exclude>``). This rolls the reference env out with uniform
random actions from ``reset(seed=i)``, measures every such pair's distance (``mj_geomDistance``) every 4th step,
and lists the pairs that came within ``--distance`` metres of each other but are not in our list: the candidates
for a contact the MJX model misses (the door's latch lock was one). Runs on the CPU; nothing is written.
"""

from __future__ import annotations

import argparse
import warnings

import mujoco
import numpy as np

from mjx_irl.cli import avoid_cpu_cholesky_deadlock
from mjx_irl.envs import TASKS, make
from mjx_irl.envs.reference import make_reference


def reference_collidable_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """Geom pairs MuJoCo's broad-phase filters let through (the dynamic contacts of the reference)."""
    excluded = {int(signature) for signature in model.exclude_signature}
    filter_parent = not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    pairs = []
    for a in range(model.ngeom):
        for b in range(a + 1, model.ngeom):
            if not (model.geom_contype[a] & model.geom_conaffinity[b] or model.geom_contype[b] & model.geom_conaffinity[a]):
                continue
            body_a, body_b = model.geom_bodyid[a], model.geom_bodyid[b]
            weld_a, weld_b = model.body_weldid[body_a], model.body_weldid[body_b]
            if weld_a == weld_b:
                continue
            parent_a = model.body_weldid[model.body_parentid[weld_a]]
            parent_b = model.body_weldid[model.body_parentid[weld_b]]
            if filter_parent and ((parent_a == weld_b and weld_b != 0) or (parent_b == weld_a and weld_a != 0)):
                continue
            if (min(body_a, body_b) << 16) + max(body_a, body_b) in excluded:
                continue
            pairs.append((a, b))
    return pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--distance", type=float, default=0.02, help="metres (default 0.02)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--steps", type=int, default=40, help="random-action steps per episode (default 40)")
    args = parser.parse_args()
    avoid_cpu_cholesky_deadlock()  # before JAX starts its backend
    warnings.filterwarnings("ignore", message=".*reward functions were updated.*")
    for task in args.tasks.split(","):
        ours = make(task).mj_model
        reference = make_reference(task)
        model = reference.unwrapped.model
        if ours.ngeom != model.ngeom:
            raise SystemExit(f"error: {task}: our model has {ours.ngeom} geoms, the reference {model.ngeom}")
        ours_pairs = {tuple(sorted(pair)) for pair in zip(ours.pair_geom1, ours.pair_geom2)}
        candidates = reference_collidable_pairs(model)
        rng = np.random.default_rng(0)
        closest: dict[tuple[int, int], float] = {}
        from_to = np.zeros(6)
        for episode in range(args.episodes):
            reference.reset(seed=episode)
            for step in range(args.steps):
                if step % 4 == 0:
                    data = reference.unwrapped.data
                    for a, b in candidates:
                        distance = mujoco.mj_geomDistance(model, data, a, b, args.distance, from_to)
                        if distance < args.distance:
                            closest[(a, b)] = min(distance, closest.get((a, b), np.inf))
                reference.step(rng.uniform(-1, 1, reference.action_space.shape).astype(np.float32))

        def name(geom: int) -> str:
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[geom])
            return f"{body}:{mujoco.mj_id2name(ours, mujoco.mjtObj.mjOBJ_GEOM, geom) or geom}"

        missing = sorted((distance, pair) for pair, distance in closest.items() if pair not in ours_pairs)
        print(f"{task}: {len(candidates)} collidable pairs in the reference, {len(closest)} came within "
              f"{args.distance} m, {ours.npair} explicit pairs here; not paired here: {len(missing)}")
        for distance, (a, b) in missing:
            print(f"    {name(a):28s} {name(b):28s} closest {distance * 1000:6.1f} mm")


if __name__ == "__main__":
    main()
