"""``evaluate.evaluate_reference``'s model options (the sim-to-sim probes of ``experiments/transfer.py``)."""

from pathlib import Path

import pytest

from mjx_irl.evaluate import evaluate_reference

DOOR_EXPERT = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dapg_policies" / "door.npz"


def test_a_reference_option_changes_the_simulation_and_a_wrong_name_is_refused():
    shipped = evaluate_reference("door", DOOR_EXPERT, episodes=2)
    without_noslip = evaluate_reference("door", DOOR_EXPERT, episodes=2, model_options={"noslip_iterations": 0})
    # The released expert opens the door either way (50/50 with and without noslip, RESULTS.md), but the physics
    # differ, so the returns do.
    assert shipped["success_rate"] == without_noslip["success_rate"] == 1.0
    assert shipped["return_mean"] != without_noslip["return_mean"]
    with pytest.raises(ValueError, match="no scalar option 'noslip'"):
        evaluate_reference("door", DOOR_EXPERT, episodes=1, model_options={"noslip": 0})
    with pytest.raises(ValueError, match="no scalar option 'gravity'"):
        evaluate_reference("door", DOOR_EXPERT, episodes=1, model_options={"gravity": 0})
