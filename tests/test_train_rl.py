import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.envs.point_mass import PointMass
from mjx_irl.rl.npg import DAPGConfig
from mjx_irl.rl.policy import PolicyConfig, init_policy
from mjx_irl.rl.rollout import rollout
from mjx_irl.train import TrainConfig, make_train, return_correlation, step_keys, train

ENV = PointMass()
NUM_TRAJECTORIES = 32


def pd_expert(obs):
    """A hand-tuned PD controller towards the target (return about -9 against about -60 for the fresh policy)."""
    return jnp.clip(2.0 * (obs[..., 4:] - obs[..., :2]) - obs[..., 2:4], -1.0, 1.0)


@pytest.fixture(scope="module")
def demos():
    @jax.jit
    def episode(key):
        def one_step(state, _):
            action = pd_expert(state.obs)
            return ENV.step(state, action), (state.obs, action)

        _, (obs, actions) = jax.lax.scan(one_step, ENV.reset(key), None, length=ENV.episode_length)
        return obs, actions

    obs, actions = jax.vmap(episode)(jax.random.split(jax.random.PRNGKey(100), 40))
    return {"observations": np.asarray(obs.reshape(-1, 6)), "actions": np.asarray(actions.reshape(-1, 2))}


@jax.jit
def mean_deterministic_return(policy):
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    traj = rollout(ENV, policy, keys, jax.random.PRNGKey(0), deterministic=True)
    return jnp.mean(jnp.sum(traj.rewards, axis=0))


def doubled_reward_stage(state, trajectory, key):
    """A stand-in for a learned reward that keeps its own state in ``TrainState.irl``."""
    del key
    irl = {"calls": state.irl["calls"] + 1}
    return state.replace(irl=irl), 2.0 * trajectory.rewards, {"reward_scale": jnp.float32(2.0)}


def test_npg_learns_point_mass_vmapped_over_seeds_with_swapped_reward_stage():
    # NPG is invariant to the reward's scale (normalised advantages, KL-normalised step), so the doubled
    # reward must still learn the task, while exercising the plug-in reward stage and its ``irl`` state.
    config = TrainConfig(task="point_mass", method="npg", num_trajectories=NUM_TRAJECTORIES)
    init_fn, train_step = make_train(config, ENV, reward_stage=doubled_reward_stage)

    def init_with_irl(key):
        return init_fn(key).replace(irl={"calls": jnp.int32(0)})

    init = jax.jit(jax.vmap(init_with_irl))
    step = jax.jit(jax.vmap(train_step))
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    states = init(keys)
    history = []
    for _ in range(12):
        states, metrics = step(states)
        history.append(jax.device_get(metrics))
    returns = np.stack([m["return_env_mean"] for m in history])  # (iterations, seeds)
    assert not np.allclose(returns[:, 0], returns[:, 1])  # the seeds really are different runs
    # Fresh policies score about -60; 12 NPG iterations reach about -25 (measured on both seeds).
    improvement = returns[-3:].mean(0) - returns[0]
    assert np.all(improvement > 20.0), returns
    for metrics in history:
        assert all(np.all(np.isfinite(value)) and np.shape(value) == (2,) for value in metrics.values())
        np.testing.assert_allclose(metrics["return_optimised_mean"], 2.0 * metrics["return_env_mean"], rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(states.iteration), [12, 12])
    np.testing.assert_array_equal(np.asarray(states.irl["calls"]), [12, 12])

    # Batch members do not interact: the seeds in swapped batch positions give the same (swapped) numbers.
    _, swapped = step(init(keys[::-1]))
    for name in ("return_env_mean", "mean_kl", "step_size", "value_mse_after"):
        np.testing.assert_allclose(swapped[name][::-1], history[0][name], rtol=1e-4, err_msg=name)


def test_dapg_train_loop_warm_starts_and_decays_the_demo_weight(demos):
    config = TrainConfig(
        task="point_mass",
        method="dapg",
        num_trajectories=NUM_TRAJECTORIES,
        iterations=3,
        seed=0,
        dapg=DAPGConfig(lambda0=0.1, lambda1=0.9),
    )
    init_fn, _ = make_train(config, ENV, demos)
    warm = jax.jit(init_fn)(jax.random.PRNGKey(config.seed))
    # The BC warm start: transforms from the demo statistics and a far better policy than a fresh one.
    np.testing.assert_allclose(np.asarray(warm.policy.transform.in_shift), demos["observations"].mean(0), atol=1e-5)
    np.testing.assert_allclose(np.asarray(warm.policy.transform.out_scale), demos["actions"].std(0), rtol=1e-4)
    fresh = init_policy(PolicyConfig(), jax.random.PRNGKey(0), ENV.observation_size, ENV.action_size)
    assert float(mean_deterministic_return(warm.policy)) > float(mean_deterministic_return(fresh)) + 15.0

    final, history = train(config, ENV, demos, initial_state=warm)
    np.testing.assert_allclose(history["demo_weight"], 0.1 * 0.9 ** np.arange(3), rtol=1e-6)
    # DAPG optimises the env reward itself: its returns rank the episodes exactly as the original returns do.
    np.testing.assert_allclose(history["return_learned_original_correlation"], 1.0, atol=1e-5)
    assert all(values.shape == (3,) and np.all(np.isfinite(values)) for values in history.values())
    assert int(final.iteration) == 3
    # Training continued from that warm start (NPG steps leave the transforms alone).
    np.testing.assert_array_equal(np.asarray(final.policy.transform.in_scale),
                                  np.asarray(warm.policy.transform.in_scale))


def test_evaluation_episodes_report_the_mean_action_policy_and_change_no_update(demos):
    config = TrainConfig(task="point_mass", method="dapg", num_trajectories=NUM_TRAJECTORIES, seed=0)
    evaluated_config = dataclasses.replace(config, evaluation_episodes=16)
    init_fn, step = make_train(config, ENV, demos)
    _, evaluated_step = make_train(evaluated_config, ENV, demos)
    state = jax.jit(init_fn)(jax.random.PRNGKey(0))
    plain, plain_metrics = jax.jit(step)(state)
    new, metrics = jax.jit(evaluated_step)(state)
    assert "eval_success_rate" not in plain_metrics and "eval_return_original" not in plain_metrics
    # The evaluation episodes feed no stage: the update and the sampled episodes' metrics are those without them.
    for a, b in zip(jax.tree.leaves(plain.policy), jax.tree.leaves(new.policy)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    for name in ("return_original", "success_rate", "value_loss", "policy_kl"):
        np.testing.assert_allclose(float(metrics[name]), float(plain_metrics[name]), rtol=1e-5, err_msg=name)
    # They are mean-action episodes of the policy that collected this iteration's rollout, from their own resets.
    reset_key, _ = jax.random.split(step_keys(state.key).collect)
    eval_keys = jax.random.split(jax.random.fold_in(reset_key, 1), 16)
    reference = jax.jit(lambda p: rollout(ENV, p, eval_keys, jax.random.PRNGKey(0), deterministic=True))(state.policy)
    np.testing.assert_allclose(float(metrics["eval_return_original"]),
                               float(jnp.mean(jnp.sum(reference.rewards, axis=0))), rtol=1e-5)
    # BC's exploration noise costs return: the mean-action policy does better than its sampled episodes.
    assert float(metrics["eval_return_original"]) > float(metrics["return_original"])
    with pytest.raises(ValueError, match="evaluation_episodes"):
        TrainConfig(evaluation_episodes=-1)


def test_make_train_rejects_bad_inputs(demos):
    with pytest.raises(ValueError, match="needs demos"):
        make_train(TrainConfig(method="dapg"), ENV)
    with pytest.raises(ValueError, match="method"):
        make_train(TrainConfig(method="gail"), ENV)
    bad = {"observations": demos["observations"][:, :5], "actions": demos["actions"]}
    with pytest.raises(ValueError, match="observations"):
        make_train(dataclasses.replace(TrainConfig(), method="npg"), ENV, bad)


def test_return_correlation_is_pearsons_r_and_zero_for_a_constant_batch():
    rng = np.random.default_rng(0)
    a = rng.normal(size=50)
    b = 0.3 * a + rng.normal(size=50)
    np.testing.assert_allclose(return_correlation(jnp.asarray(a), jnp.asarray(b)), np.corrcoef(a, b)[0, 1], rtol=1e-5)
    np.testing.assert_allclose(return_correlation(jnp.asarray(a), jnp.asarray(-2.0 * a + 7.0)), -1.0, rtol=1e-6)
    assert float(return_correlation(jnp.asarray(a), jnp.full(50, 3.0))) == 0.0
