"""``SimConfig`` options that change the physics (``mjx_irl/envs/hand.py``)."""

import mujoco
import numpy as np
import pytest

from mjx_irl.envs import TASKS, SimConfig, default_sim, env_class, make
from mjx_irl.envs.hand import SELF_COLLISION_FRICTION


def test_elliptic_cones_reach_the_model_with_the_self_collisions_as_near_frictionless_condim_3():
    pyramidal = make("door")
    elliptic = make("door", SimConfig(cone="elliptic"))
    assert pyramidal.mj_model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert elliptic.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert (elliptic.mj_model.pair_dim > 1).all()  # MJX has no condim-1 contacts under elliptic cones
    # the same pairs; those that were condim 1 (the self-collisions, frictionless) now have the least friction
    np.testing.assert_array_equal(elliptic.mj_model.pair_geom1, pyramidal.mj_model.pair_geom1)
    np.testing.assert_array_equal(elliptic.mj_model.pair_geom2, pyramidal.mj_model.pair_geom2)
    was_frictionless = pyramidal.mj_model.pair_dim == 1
    assert was_frictionless.sum() == 19
    assert (elliptic.mj_model.pair_dim[was_frictionless] == 3).all()
    np.testing.assert_allclose(elliptic.mj_model.pair_friction[was_frictionless, :2], SELF_COLLISION_FRICTION)
    np.testing.assert_array_equal(elliptic.mj_model.pair_friction[~was_frictionless],
                                  pyramidal.mj_model.pair_friction[~was_frictionless])
    assert make("door", SimConfig(cone="elliptic", hand_self_collisions=False)).mj_model.npair == \
        pyramidal.mj_model.npair - 19
    with pytest.raises(ValueError, match="cone must be"):
        SimConfig(cone="round")


def test_each_task_simulates_its_own_defaults_and_an_explicit_config_overrides_them():
    """Hammer's Newton solves converge in 3 iterations (RESULTS.md, "Newton 3 for hammer"); door's parity needs 4,
    so the other tasks keep SimConfig's. ``make(task)`` builds the task's defaults into the model MJX is given;
    ``make(task, sim)`` builds ``sim``."""
    assert default_sim("hammer") == SimConfig(solver_iterations=3) != SimConfig()
    for task in TASKS:
        if task != "hammer":
            assert default_sim(task) == SimConfig() == env_class(task).default_sim()
    hammer = make("hammer")
    assert hammer.sim == default_sim("hammer") and hammer.mj_model.opt.iterations == 3
    assert make("hammer", SimConfig()).mj_model.opt.iterations == SimConfig().solver_iterations == 4
    with pytest.raises(ValueError, match="hammer, door, pen, relocate"):
        default_sim("hamer")


def test_pen_is_a_prism_of_the_cylinder_s_size_against_the_hand_and_the_table():
    from mjx_irl.envs import hand

    m = make("pen").mj_model
    ref = hand.reference_model("pen")
    pen, shipped_pen = m.geom("pen").id, ref.geom("pen").id
    assert m.geom_type[pen] == mujoco.mjtGeom.mjGEOM_MESH and ref.geom_type[shipped_pen] == mujoco.mjtGeom.mjGEOM_CYLINDER
    # radius and half-length within the prism's 1.3 % circumradius excess (it had inherited the assets' mesh scale
    # of 0.001 until 2026-12-16, and touched nothing)
    radius, half_length = ref.geom_size[shipped_pen][:2]
    np.testing.assert_allclose(m.geom_aabb[pen][3:], [radius, radius, half_length], rtol=0.02)
    partners = set()
    for i in np.flatnonzero((m.pair_geom1 == pen) | (m.pair_geom2 == pen)):
        other = int(m.pair_geom2[i] if m.pair_geom1[i] == pen else m.pair_geom1[i])
        partners.add(m.geom(other).name)
        # the shipped pen's contact parameters; MuJoCo's rule for equal priority: the larger friction of each kind
        assert m.pair_dim[i] == ref.geom_condim[shipped_pen] == 4
        shipped_other = ref.geom(m.geom(other).name).id if m.geom(other).name != hand.TABLE else None
        if shipped_other is not None:
            slide, spin, roll = np.maximum(ref.geom_friction[shipped_pen], ref.geom_friction[shipped_other])
            np.testing.assert_allclose(m.pair_friction[i], [slide, slide, spin, roll, roll])
        assert m.pair_margin[i] == 0.0  # a mesh pair goes through MJX's convex path, which ignores margins
    assert partners == set(hand.HAND) | {hand.TABLE}
    # the pen body keeps the shipped mass and inertia
    np.testing.assert_allclose(m.body("Object").mass, ref.body("Object").mass)
    np.testing.assert_allclose(m.body("Object").inertia, ref.body("Object").inertia)
