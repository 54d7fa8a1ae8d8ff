"""The reference env's sim-to-sim probes: ``evaluate.evaluate_reference``'s model options
(``experiments/transfer.py``) and ``reference.use_model`` (``experiments/planner_fidelity.py``); evaluation under
action noise (``--action-noise-std``) on both backends."""

import dataclasses
import sys
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.envs import SimConfig, make, sim_config
from mjx_irl.envs.reference import make_reference, use_model
from mjx_irl.evaluate import evaluate_mjx, evaluate_reference, noisy_policy, nonfinite_episodes
from mjx_irl.rl.policy import PolicyConfig, init_policy, mean_action, sample_action, save_policy_npz

DOOR_EXPERT = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dapg_policies" / "door.npz"
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from planner_fidelity import model_factory  # noqa: E402  (experiments/transfer.py --reference-model)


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


def test_sim_options_set_simconfig_fields_by_their_type_and_refuse_the_rest():
    sim = sim_config(["solver_iterations=1", "hand_self_collisions=false", "cone=elliptic", "solver=cg"], SimConfig())
    assert (sim.solver_iterations, sim.hand_self_collisions, sim.cone, sim.solver) == (1, False, "elliptic", "cg")
    assert sim.ls_iterations == SimConfig().ls_iterations
    assert sim_config([], SimConfig()) == SimConfig()
    hammer = SimConfig(solver_iterations=3)  # on top of a task's defaults, hammer's here
    assert sim_config(["ls_iterations=6"], hammer) == SimConfig(solver_iterations=3, ls_iterations=6)
    for item, message in [("solvers=1", "unknown field 'solvers'"), ("solver_iterations=1.5", "takes an integer"),
                          ("hand_self_collisions=maybe", "takes true or false"), ("cone=round", "cone must be"),
                          ("solver=lu", "solver must be")]:
        with pytest.raises(ValueError, match=message):
            sim_config([item], SimConfig())


def _random_steps(env, seed=0, steps=10):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs]
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        trace += [obs, np.array([reward])]
    return np.concatenate(trace)


def test_use_model_runs_the_reference_code_on_the_given_model():
    shipped = _random_steps(make_reference("pen"))
    same = make_reference("pen")
    use_model(same, make_reference("pen").model)  # another copy of the shipped model: the same episode
    np.testing.assert_array_equal(_random_steps(same), shipped)
    ours = make_reference("pen")
    use_model(ours, make("pen").mj_model)  # our edits (no noslip, 4/6 solver iterations): other physics
    swapped = _random_steps(ours)
    assert swapped.shape == shipped.shape and not np.array_equal(swapped, shipped)
    np.testing.assert_allclose(swapped[:45], shipped[:45], atol=1e-6)  # the same reset (seeded), before any step


def test_make_env_picks_the_simulated_model_and_the_options_act_on_it():
    # Two routes to the reference without noslip must give the same episodes, bit for bit.
    by_option = evaluate_reference("door", DOOR_EXPERT, episodes=1, model_options={"noslip_iterations": 0})
    by_model = evaluate_reference("door", DOOR_EXPERT, episodes=1,
                                  make_env=model_factory("reference-no-noslip", "door"))
    assert by_model["return_mean"] == by_option["return_mean"]
    # Our edited model with the reference's 20 solver iterations, then with MJX's 4 (an option on the swapped
    # model): both other physics than the shipped model's without noslip.
    ours = evaluate_reference("door", DOOR_EXPERT, episodes=1, make_env=model_factory("ours", "door"))
    ours_4 = evaluate_reference("door", DOOR_EXPERT, episodes=1, model_options={"iterations": 4},
                                make_env=model_factory("ours", "door"))
    assert len({by_option["return_mean"], ours["return_mean"], ours_4["return_mean"]}) == 3


class _Recorder:
    """The reference env, recording each step's observation before the step and the action it was given."""

    def __init__(self, env):
        self.env, self.obs, self.actions = env, [], []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last = obs
        return obs, info

    def step(self, action):
        self.obs.append(self._last.astype(np.float32))
        self.actions.append(np.array(action))
        result = self.env.step(action)
        self._last = result[0]
        return result


def _deviations(policy, action_noise_std, episodes=2):
    """Executed action minus the policy's mean action at each step of ``episodes`` pen reference episodes."""
    recorder = _Recorder(make_reference("pen"))
    evaluate_reference("pen", policy, episodes=episodes, make_env=lambda task: recorder,
                       action_noise_std=action_noise_std)
    means = np.asarray(mean_action(policy, np.stack(recorder.obs)))
    return np.stack(recorder.actions) - means


def test_the_reference_backend_adds_the_requested_action_noise():
    policy = init_policy(PolicyConfig(), jax.random.PRNGKey(0), 45, 24)  # pen's sizes
    scale = np.linspace(0.05, 0.3, 24).astype(np.float32)
    policy = policy.replace(trainable={**policy.trainable, "log_std": jnp.log(scale)})
    np.testing.assert_allclose(_deviations(policy, 0.0), 0.0, atol=1e-6)  # mean actions, as before
    fixed = _deviations(policy, 0.1)  # 2 episodes x 100 steps x 24 dims
    assert fixed.shape == (200, 24)
    assert abs(fixed.mean()) < 0.005 and fixed.std() == pytest.approx(0.1, rel=0.05)
    own = _deviations(policy, "policy")  # the policy's per-dim std: 0.05 ... 0.3
    assert (own / scale).std() == pytest.approx(1.0, rel=0.05)
    assert np.corrcoef(own.std(axis=0), scale)[0, 1] > 0.9
    with pytest.raises(ValueError, match="finite number >= 0 or 'policy'"):
        evaluate_reference("pen", policy, episodes=1, action_noise_std=-0.1)


def test_noisy_policy_samples_with_the_requested_std():
    policy = init_policy(PolicyConfig(), jax.random.PRNGKey(0), 45, 24)
    policy = policy.replace(trainable={**policy.trainable, "log_std": jnp.full((24,), -1.0)})
    obs = jax.random.normal(jax.random.PRNGKey(1), (500, 45))
    same, deterministic = noisy_policy(policy, 0.0)
    assert deterministic and same is policy
    own, deterministic = noisy_policy(policy, "policy")
    assert not deterministic and own is policy  # its own log_std, untouched
    noisy, deterministic = noisy_policy(policy, 0.02)
    assert not deterministic
    deviation = sample_action(noisy, obs, jax.random.PRNGKey(2)) - mean_action(policy, obs)  # 500 x 24 draws
    assert float(deviation.std()) == pytest.approx(0.02, rel=0.05)
    for bad in (-1.0, float("inf"), float("nan"), "sampled", True):
        with pytest.raises(ValueError, match="finite number >= 0"):
            noisy_policy(policy, bad)


def test_nonfinite_episodes_counts_episodes_with_a_nan_or_inf_observation_or_reward():
    observations, rewards = np.zeros((5, 4, 3)), np.zeros((5, 4))
    assert not nonfinite_episodes(observations, rewards).any()
    observations[2, 1, 0] = np.nan  # episode 1: an observation
    rewards[4, 3] = np.inf  # episode 3: a reward
    rewards[0, 1] = np.nan  # episode 1 again
    np.testing.assert_array_equal(nonfinite_episodes(observations, rewards), [False, True, False, True])


class _FakeTrajectory(NamedTuple):
    obs: jax.Array
    rewards: jax.Array
    goal_achieved: jax.Array
    contact_cap_reached: jax.Array


def test_evaluate_mjx_passes_the_noise_on_and_fails_diverged_episodes(tmp_path, monkeypatch):
    import mjx_irl.envs
    import mjx_irl.rl.rollout

    policy_path = tmp_path / "pen_policy.npz"
    save_policy_npz(init_policy(PolicyConfig(), jax.random.PRNGKey(0), 45, 24), policy_path)
    calls, log_stds = [], []

    def fake_rollout(env, params, keys, noise_key, deterministic=False):
        calls.append((deterministic, np.asarray(noise_key)))  # static flag, concrete key (closed over)
        jax.debug.callback(lambda log_std: log_stds.append(np.asarray(log_std)), params.trainable["log_std"])
        horizon, episodes = 100, keys.shape[0]
        rewards = jnp.ones((horizon, episodes)).at[50, 1].set(jnp.nan)  # episode 1 diverges after its goal held
        return _FakeTrajectory(jnp.zeros((horizon, episodes, 45)), rewards, jnp.ones((horizon, episodes), bool),
                               jnp.zeros((horizon, episodes), bool))

    sims = []
    monkeypatch.setattr(mjx_irl.envs, "make", lambda task, sim: sims.append(sim) or object())  # rollout faked
    monkeypatch.setattr(mjx_irl.rl.rollout, "rollout", fake_rollout)
    mean = evaluate_mjx("pen", policy_path, episodes=4, seed=3)
    noisy = evaluate_mjx("pen", policy_path, episodes=4, seed=3, action_noise_std=0.02)
    (mean_deterministic, noise_key), (noisy_deterministic, noisy_key) = calls
    assert mean_deterministic and not noisy_deterministic
    for key in (noise_key, noisy_key):
        np.testing.assert_array_equal(key, np.asarray(jax.random.fold_in(jax.random.PRNGKey(3), 1)))
    np.testing.assert_array_equal(log_stds[0], 0.0)  # the mean-action run: the policy's own (init) log_std
    np.testing.assert_allclose(np.exp(log_stds[1]), 0.02, rtol=1e-6)
    for result in (mean, noisy):  # every goal held, but episode 1 diverged: a failure, counted and flagged
        assert result["success_rate"] == 0.75 and result["nonfinite_episodes"] == 1 and not result["finite"]
    assert noisy["action_noise_std"] == 0.02 and mean["action_noise_std"] == 0.0
    # A policy npz records no MJX settings: the env is built with the defaults, and the result says which.
    assert sims == [SimConfig(), SimConfig()] and mean["sim"] == dataclasses.asdict(SimConfig())
