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
