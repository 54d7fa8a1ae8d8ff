"""experiments/reward_landscape.py (paper Fig. 3): its binning against a loop, its samples against the reward
computed one state at a time (CPU, on the point mass with an untrained reward)."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np

from mjx_irl import train
from test_run_cli import untrained_point_mass_policy_and_reward

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import reward_landscape  # noqa: E402


def test_binned_mean_equals_a_loop_over_bins():
    rng = np.random.default_rng(0)
    distance = np.concatenate([rng.uniform(0.0, 1.0, 200), rng.uniform(2.0, 3.0, 50)])  # a gap: empty bins
    values = rng.normal(size=distance.size)
    bins = 12
    centres, mean, std, count = reward_landscape.binned_mean(distance, values, bins)
    edges = np.linspace(distance.min(), distance.max(), bins + 1)
    for b in range(bins):
        last = b == bins - 1
        inside = (distance >= edges[b]) & ((distance <= edges[b + 1]) if last else (distance < edges[b + 1]))
        assert count[b] == inside.sum()
        np.testing.assert_allclose(centres[b], (edges[b] + edges[b + 1]) / 2)
        if inside.any():
            np.testing.assert_allclose([mean[b], std[b]], [values[inside].mean(), values[inside].std()], atol=1e-12)
        else:
            assert np.isnan(mean[b]) and np.isnan(std[b])
    assert count.sum() == distance.size and (count == 0).any()


def test_samples_pair_each_state_with_its_own_reward_and_distance(tmp_path):
    env, policy, reward = untrained_point_mass_policy_and_reward()
    samples = reward_landscape.landscape_samples(env, policy, reward, episodes=3, distance_dims=(0, 2))["policy"]
    assert samples["distance"].shape == samples["learned"].shape == samples["engineered"].shape == (
        3 * env.episode_length,)
    # The same episodes, one state at a time: the flattening must keep state, action, reward and distance together.
    from mjx_irl.rl.rollout import rollout

    trajectory = rollout(env, policy, jax.random.split(jax.random.PRNGKey(0), 3), jax.random.PRNGKey(0),
                         deterministic=True)
    horizon, episodes = np.asarray(trajectory.rewards).shape
    for flat in (0, 7, 3 * env.episode_length - 1):
        t, n = np.unravel_index(flat, (horizon, episodes))
        obs, action = trajectory.obs[t, n], trajectory.actions[t, n]
        np.testing.assert_allclose(samples["distance"][flat], np.linalg.norm(np.asarray(obs)[0:2]), rtol=1e-6)
        np.testing.assert_allclose(samples["learned"][flat], float(train.fixed_reward_value(reward, obs, action)),
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(samples["engineered"][flat], float(trajectory.rewards[t, n]), rtol=1e-6)

    rows = reward_landscape.plot({"policy": samples}, 5, tmp_path / "landscape.png", "point mass")
    assert len(rows) == 2 * 5 and {row[1] for row in rows} == {"learned", "engineered"}
    assert sum(row[5] for row in rows if row[1] == "learned") == samples["distance"].size
    assert (tmp_path / "landscape.png").stat().st_size > 0
