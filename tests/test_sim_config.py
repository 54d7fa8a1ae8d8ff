"""``SimConfig`` options that change the physics (``mjx_irl/envs/hand.py``)."""

import mujoco
import numpy as np
import pytest

from mjx_irl.envs import SimConfig, make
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


def test_pen_cylinder_meets_the_phalanges_and_table_and_its_prism_twin_the_palm_boxes():
    from mjx_irl.envs import hand
    from mjx_irl.envs.pen import PEN_PRISM

    m = make("pen").mj_model
    ref = hand.reference_model("pen")
    partner = {}
    for i in range(m.npair):
        names = {m.geom(m.pair_geom1[i]).name, m.geom(m.pair_geom2[i]).name}
        for mine in ({"pen", PEN_PRISM} & names):
            partner.setdefault(mine, set()).update(names - {mine})
        if PEN_PRISM in names:  # the twin's pairs carry the shipped pen geom's contact parameters
            assert m.pair_dim[i] == ref.geom_condim[ref.geom("pen").id] == 4
            # MuJoCo's rule for two geoms of equal priority: the larger friction of each kind
            palm = ref.geom((names - {PEN_PRISM}).pop()).id
            slide, spin, roll = np.maximum(ref.geom_friction[ref.geom("pen").id], ref.geom_friction[palm])
            np.testing.assert_allclose(m.pair_friction[i], [slide, slide, spin, roll, roll])
            assert m.pair_margin[i] == 0.0  # a mesh pair goes through MJX's convex path, which ignores margins
        elif "pen" in names:
            assert m.pair_margin[i] == pytest.approx(0.001)  # cylinders keep the shipped margins (0.5 mm each)
    assert partner["pen"] == set(hand.PHALANGES) | {hand.TABLE}
    assert partner[PEN_PRISM] == set(hand.PALM)
    assert m.geom(PEN_PRISM).type == mujoco.mjtGeom.mjGEOM_MESH and m.geom("pen").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    # the twin fills the cylinder's place: radius and half-length within the prism's 1.3 % circumradius excess
    # (it had inherited the assets' mesh scale of 0.001 until 2026-12-16, and touched nothing)
    radius, half_length = m.geom("pen").size[:2]
    np.testing.assert_allclose(m.geom_aabb[m.geom(PEN_PRISM).id][3:], [radius, radius, half_length], rtol=0.02)
    # the twin adds no mass: the pen body keeps the shipped mass and inertia
    np.testing.assert_allclose(m.body("Object").mass, ref.body("Object").mass)
    np.testing.assert_allclose(m.body("Object").inertia, ref.body("Object").inertia)
