"""``SimConfig`` options that change the physics (``mjx_irl/envs/hand.py``)."""

import mujoco
import pytest

from mjx_irl.envs import SimConfig, make


def test_elliptic_cones_reach_the_model_and_need_the_condim_1_pairs_gone():
    elliptic = make("door", SimConfig(cone="elliptic", hand_self_collisions=False))
    assert elliptic.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert (elliptic.mj_model.pair_dim > 1).all()  # MJX has no condim-1 contacts under elliptic cones
    assert make("door").mj_model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    with pytest.raises(ValueError, match="hand_self_collisions=False"):
        SimConfig(cone="elliptic")
    with pytest.raises(ValueError, match="cone must be"):
        SimConfig(cone="round")
