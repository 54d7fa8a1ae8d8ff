"""The IRL methods in one jitted training step, end to end on the point mass (tiny sizes).

Expert demos come from a scripted PD controller. Every IRL run here uses one schedule: the policy-update
ramp 1 -> 2 per fit over 2 fits (fits at iterations 0, 1, 3, 5, ... by the authors' loop) and
``freeze_reward_at=5`` (IRL into DAPG), so 7 iterations cover fits, skipped fits, the freeze and DAPG.
They run in a point mass whose engineered reward is NaN: a NaN spreads through any arithmetic (even
0 * NaN), so finite policy / value / discriminator params show that none of them ever read the env reward.

Test-size choices: BC with 0 epochs (the transforms are still set from the demos) so that the policy is
far from the expert and the discriminator has something to separate within 3 fits (a BC clone of a PD
controller is nearly indistinguishable from it); a discriminator lr of 1e-2 instead of 1e-3, minibatches
of 64 and 50 per fit for test-size data; 16-unit networks; CG damping 0.1 instead of 1e-4: with 320
samples for ~420 policy params the Fisher is nearly singular, and the float32 CG solve then amplifies
round-off by ~1e4 (policy params of batched and unbatched programs differed by up to 0.07 after one
step from the same state), which would hide what the vmap test compares.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.demos import DemoSet
from mjx_irl.envs.point_mass import PointMass
from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.irl.discriminator import discriminator_logits, make_transitions, with_log_prob
from mjx_irl.irl.state import learned_reward
from mjx_irl.rl.bc import BCConfig
from mjx_irl.rl.npg import NPGConfig
from mjx_irl.rl.policy import PolicyConfig, log_prob
from mjx_irl.rl.value import ValueConfig
from mjx_irl.train import (
    IRLTrainState,
    TrainConfig,
    collect_stage,
    demos_for_training,
    expert_transitions,
    fixed_reward_from_irl_state,
    fixed_reward_value,
    irl_reward_stage,
    make_train,
    vmap_members,
)

HORIZON, NUM_TRAJECTORIES, NUM_DEMOS, ITERATIONS = 20, 16, 16, 7
ENV = PointMass(episode_length=HORIZON)
IRL_METHODS = ("ours", "ours-no-noise", "airl", "gail")
RAMP = dict(min_policy_updates=1, max_policy_updates=2, policy_update_ramp_iterations=2)
FREEZE_AT = 5
NPG_DIAGNOSTICS = ("step_size", "npg_g_finv_g", "mean_kl", "policy_kl", "surrogate_improvement",
                   "policy_log_std_mean")
ENV_RETURN_METRICS = ("return_original", "return_original_std", "return_env_mean", "return_env_std",
                      "return_learned_original_correlation")


@dataclasses.dataclass(frozen=True)
class NaNRewardPointMass(PointMass):
    """The point mass with its engineered reward replaced by NaN."""

    def step(self, state, action):
        next_state = super().step(state, action)
        return next_state.replace(reward=jnp.full_like(next_state.reward, jnp.nan))


NAN_ENV = NaNRewardPointMass(episode_length=HORIZON)


def pd_expert(obs):
    return jnp.clip(2.0 * (obs[..., 4:] - obs[..., :2]) - obs[..., 2:4], -1.0, 1.0)


@pytest.fixture(scope="module")
def demoset():
    @jax.jit
    @jax.vmap
    def episode(key):
        def one_step(state, _):
            action = pd_expert(state.obs)
            return ENV.step(state, action), (state.obs, action)

        _, (obs, actions) = jax.lax.scan(one_step, ENV.reset(key), None, length=HORIZON)
        return obs, actions

    obs, actions = map(np.asarray, episode(jax.random.split(jax.random.PRNGKey(100), NUM_DEMOS)))
    lengths = [HORIZON - (i % 4) for i in range(NUM_DEMOS)]  # some shorter demos exercise the padding mask
    return DemoSet(observations=[o[:n] for o, n in zip(obs, lengths)],
                   actions=[a[:n] for a, n in zip(actions, lengths)])


@pytest.fixture(scope="module")
def demos(demoset):
    return demos_for_training(demoset, HORIZON)


def small_config(method, freeze_reward_at=None, **irl_overrides):
    irl = dict(reward_hidden_sizes=(16, 16), shaping_hidden_sizes=(16, 16), gail_hidden_sizes=(16, 16),
               discriminator_lr=1e-2, expert_minibatch_size=64, policy_minibatch_size=64, minibatches_per_fit=50)
    return TrainConfig(
        task="point_mass", method=method, num_trajectories=NUM_TRAJECTORIES,
        policy=PolicyConfig(hidden_sizes=(16, 16)), value=ValueConfig(hidden_sizes=(16, 16)), bc=BCConfig(epochs=0),
        npg=NPGConfig(cg_damping=0.1),
        irl=IRLConfig.for_method(method, **{**irl, **irl_overrides}) if method in IRL_METHODS else None,
        freeze_reward_at=freeze_reward_at,
    )


def irl_config(method):
    return small_config(method, freeze_reward_at=FREEZE_AT, **RAMP)


def run(step, state, iterations):
    """Returns the states after each iteration and the metrics stacked over iterations."""
    states, history = [], []
    for _ in range(iterations):
        state, metrics = step(state)
        states.append(state)
        history.append(jax.device_get(metrics))
    return states, {name: np.stack([m[name] for m in history]) for name in history[0]}


@pytest.fixture(scope="module")
def irl_runs(demos):
    """method -> (config, jitted init_fn, jitted train_step, initial state, states, history) of a 7-iteration
    run in the NaN-reward env; each method compiles once per module. init_fn always gets explicit
    hyperparams so that the vmap test can reuse its compiled program."""
    cache = {}

    def get(method):
        if method not in cache:
            config = irl_config(method)
            init_fn, train_step = make_train(config, NAN_ENV, demos)
            init, step = jax.jit(init_fn), jax.jit(train_step, static_argnames="member_axis")
            initial = init(jax.random.PRNGKey(0), IRLHyperparams.from_config(config.irl))
            cache[method] = (config, init, step, initial, *run(step, initial, ITERATIONS))
        return cache[method]

    return get


@jax.jit
def random_transitions(key, num=1000):
    """Transitions from uniformly random point-mass states (reset) under uniformly random actions."""
    reset_key, action_key = jax.random.split(key)
    states = jax.vmap(ENV.reset)(jax.random.split(reset_key, num))
    actions = jax.random.uniform(action_key, (num, ENV.action_size), minval=-1.0, maxval=1.0)
    return make_transitions(states.obs, actions, jax.vmap(ENV.step)(states, actions).obs)


@jax.jit
def balanced_accuracy(state, expert, noise):
    """Mean of the fractions of expert (logit > 0) and noise (logit < 0) transitions classified correctly."""
    spec, params = state.irl.spec, state.irl.reward.discriminator_params
    logits = lambda batch: discriminator_logits(  # noqa: E731
        spec, params, with_log_prob(batch, lambda obs, action: log_prob(state.policy, obs, action)))
    expert_correct = jnp.sum(expert.weight * (logits(expert) > 0)) / jnp.sum(expert.weight)
    return 0.5 * (expert_correct + jnp.mean(logits(noise) < 0))


def authors_fit_schedule(num_iterations, min_updates, max_updates, ramp):
    """Which policy iterations end with a discriminator fit, by the authors' main loop (their mjrl fork's
    train_agent: main-loop step i does int((1 - r) min + r max) policy updates, r = i / ramp, clamped to
    [1, max], then one fit)."""
    flags, step = [], 0
    while len(flags) < num_iterations:
        ratio = step / ramp
        updates = int(min(max((1 - ratio) * min_updates + ratio * max_updates, 1), max_updates))
        flags += [0] * (updates - 1) + [1]
        step += 1
    return np.array(flags[:num_iterations], np.float32)


def test_demos_for_training_and_expert_transitions(demoset, demos):
    lengths = np.array([len(o) for o in demoset.observations])
    np.testing.assert_array_equal(demos["observations"], np.concatenate(demoset.observations))
    np.testing.assert_array_equal(demos["actions"], np.concatenate(demoset.actions))
    assert demos["padded_observations"].shape == (NUM_DEMOS, HORIZON, 6)
    np.testing.assert_array_equal(demos["padded_mask"].sum(1), lengths)
    expert = expert_transitions({k: jnp.asarray(v) for k, v in demos.items()})
    # A demo of T steps gives T - 1 transitions (the last step's s' is unknown).
    assert float(jnp.sum(expert.weight)) == np.sum(lengths - 1)
    # Each valid transition (s, a, s') is a consecutive pair of one demo's steps.
    valid = np.asarray(expert.weight) > 0
    pairs = {(tuple(o[t]), tuple(a[t]), tuple(o[t + 1]))
             for o, a in zip(demoset.observations, demoset.actions) for t in range(len(o) - 1)}
    got = {(tuple(o), tuple(a), tuple(n)) for o, a, n in
           zip(*(np.asarray(x)[valid] for x in (expert.obs, expert.action, expert.next_obs)))}
    assert got == pairs


@pytest.mark.parametrize("method", IRL_METHODS)
def test_irl_method_end_to_end_under_jit(method, irl_runs, demos):
    config, _, _, initial, states, history = irl_runs(method)
    final = states[-1]
    # Finite everywhere except the logged NaN env reward, which the nonfinite flag reports.
    for name, values in history.items():
        assert values.shape == (ITERATIONS,), name
        assert name in (*ENV_RETURN_METRICS, "nonfinite") or np.all(np.isfinite(values)), name
    assert np.all(np.isnan(history["return_original"])) and np.all(history["nonfinite"] == 1.0)
    for state in states:
        assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves((state.policy, state.value, state.irl)))
    np.testing.assert_array_equal(history["iteration"], np.arange(ITERATIONS))
    assert int(final.iteration) == ITERATIONS

    # Fits where the authors' loop fits (ramp), none from the freeze on.
    unfrozen = authors_fit_schedule(ITERATIONS, 1, 2, 2)
    np.testing.assert_array_equal(unfrozen, [1, 1, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(history["discriminator_fitted"], unfrozen * (np.arange(ITERATIONS) < FREEZE_AT))
    np.testing.assert_array_equal(history["discriminator_fits"], [1, 2, 2, 3, 3, 3, 3])
    assert int(final.irl.fits_done) == 3
    same_reward = lambda a, b: jax.tree.map(np.testing.assert_array_equal, a.irl.reward, b.irl.reward)  # noqa: E731
    same_reward(states[2], states[1])  # no fit at iteration 2: discriminator, normaliser, buffer untouched
    for later in states[4:]:  # none at 4 (ramp) nor from 5 on (frozen)
        same_reward(later, states[3])
    assert history["discriminator_loss"][2] == history["discriminator_loss"][1]  # the last fit's, carried
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))),
                         states[3].irl.reward.discriminator_params, initial.irl.reward.discriminator_params)
    assert max(jax.tree.leaves(moved)) > 0.0
    # Plain NPG before the freeze (the IRL methods use the demos only for BC), then DAPG with
    # lambda0 lambda1^(k - 5) (DAPGConfig defaults 0.1, 0.95); a policy step on every iteration.
    np.testing.assert_allclose(history["demo_weight"], [0, 0, 0, 0, 0, 0.1, 0.1 * 0.95], rtol=1e-6)
    assert np.all(history["policy_kl"] > 0.0)
    # Noise samples only for "ours": omega / (1 - omega) * 320 policy samples = 80 on every fit.
    np.testing.assert_array_equal(history["num_noise_samples"], 80.0 if method == "ours" else 0.0)

    # Better than chance on transitions the fits never saw: the expert's vs uniformly random ones.
    # Measured 0.70-0.94 at the end over the four methods and seeds 0-2; the standard error of the
    # balanced accuracy here (270 expert, 1000 random transitions) is about 0.02.
    expert = expert_transitions({k: jnp.asarray(v) for k, v in demos.items()})
    noise = random_transitions(jax.random.PRNGKey(5))
    before, after = (float(balanced_accuracy(s, expert, noise)) for s in (initial, final))
    assert after > 0.65 and after > before + 0.1, (method, before, after)
    if method == "ours":  # and the last fit told its own noise samples apart from the expert's
        assert history["discriminator_accuracy_noise"][3] > 0.6
        assert history["discriminator_accuracy_expert"][3] > 0.6


def test_policy_rewards_come_from_the_previous_fit(irl_runs, demos):
    config, _, _, initial, _, _ = irl_runs("ours")
    trajectory = jax.jit(collect_stage, static_argnums=(0, 1))(config, NAN_ENV, initial.policy, jax.random.PRNGKey(6))
    expert = expert_transitions({k: jnp.asarray(v) for k, v in demos.items()})
    stage = jax.jit(functools.partial(irl_reward_stage, config, expert))
    new_state, rewards, metrics = stage(initial, trajectory, jax.random.PRNGKey(7))
    assert float(metrics["discriminator_fitted"]) == 1.0 and int(new_state.irl.fits_done) == 1
    reward_of = jax.jit(learned_reward, static_argnums=0)
    before = reward_of(config.irl, initial.irl.spec, initial.irl.reward, trajectory.obs, trajectory.actions)
    after = reward_of(config.irl, new_state.irl.spec, new_state.irl.reward, trajectory.obs, trajectory.actions)
    assert rewards.shape == (HORIZON, NUM_TRAJECTORIES) and np.all(np.isfinite(rewards))  # env rewards are NaN
    np.testing.assert_allclose(rewards, before, rtol=1e-6, atol=1e-7)
    assert float(jnp.max(jnp.abs(after - before))) > 0.1


def test_metric_keys_are_the_same_for_every_method(demos, irl_runs):
    config, *_, states, _ = irl_runs("ours")
    fixed = fixed_reward_from_irl_state(config, states[-1])
    keys = {}
    cases = [*((m, irl_config(m), {}) for m in IRL_METHODS), ("ours-plain", small_config("ours"), {}),
             ("dapg", small_config("dapg"), {}), ("npg", small_config("npg"), {}),
             ("npg-fixed-reward", small_config("npg"), {"fixed_reward": fixed})]
    for name, config, kwargs in cases:
        init_fn, train_step = make_train(config, ENV, demos, **kwargs)
        state = jax.eval_shape(init_fn, jax.random.PRNGKey(0))
        _, metrics = jax.eval_shape(train_step, state)
        assert all(m.shape == () for m in metrics.values()), name
        keys[name] = set(metrics)
    required = {"success_rate", "return_original", "return_learned", "discriminator_loss",
                "discriminator_accuracy_expert", "discriminator_accuracy_policy", "discriminator_accuracy_noise",
                "reward_norm_mean", "reward_norm_std", "policy_kl", "value_loss", "nonfinite", "iteration"}
    assert required <= keys["ours"]
    for name, names in keys.items():
        assert names == keys["ours"], name


def test_members_keep_their_own_fit_schedule_under_the_named_member_axis(irl_runs):
    """``vmap_members`` branches on "some member is due" instead of selecting on every iteration; each member
    must still fit exactly when its own counter says so, with the values of the plain (select) vmap."""
    config, init, step, *_ = irl_runs("ours")
    hyperparams = IRLHyperparams.from_config(config.irl)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    states = jax.jit(jax.vmap(init, in_axes=(0, None)))(keys, hyperparams)
    # After 50 fits the ramp asks for 2 policy updates per fit (1 + floor(3 * 50 / 150)): a member at 50 fits
    # with no update since its last fit is not due; one at 0 fits is.
    def with_fits_done(fits_done):
        irl = states.irl.replace(fits_done=jnp.asarray(fits_done, jnp.int32),
                                 updates_since_fit=jnp.zeros(2, jnp.int32))
        return states.replace(irl=irl)

    plain, named = jax.jit(jax.vmap(step)), jax.jit(vmap_members(step))
    for fits_done, fitted in (([0, 50], [1.0, 0.0]), ([50, 50], [0.0, 0.0]), ([0, 0], [1.0, 1.0])):
        batch = with_fits_done(fits_done)
        plain_state, plain_metrics = plain(batch)
        named_state, named_metrics = named(batch)
        np.testing.assert_array_equal(named_metrics["discriminator_fitted"], fitted, err_msg=str(fits_done))
        np.testing.assert_array_equal(named_state.irl.fits_done, np.asarray(fits_done) + np.asarray(fitted))
        # Same computations in two programs: equal up to XLA's float32 round-off.
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), named_metrics,
                     plain_metrics)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
                     named_state.irl.reward.discriminator_params, plain_state.irl.reward.discriminator_params)


def test_vmap_over_beta_and_omega_matches_separate_runs(irl_runs):
    _, init, step, *_ = irl_runs("ours")
    betas, omegas = np.array([0.0, 0.5, 0.05], np.float32), np.array([0.2, 0.0, 0.4], np.float32)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    batched_init = jax.jit(jax.vmap(init))(
        keys, IRLHyperparams(reward_norm_step=jnp.asarray(betas), noise_sample_ratio=jnp.asarray(omegas)))
    batched_states, batched = run(jax.jit(vmap_members(step)), batched_init, 3)  # fits at 0 and 1, none at 2
    member_of = lambda tree, member: jax.tree.map(lambda x: x[member], tree)  # noqa: E731
    for member in range(3):
        hyperparams = IRLHyperparams(reward_norm_step=jnp.float32(betas[member]),
                                     noise_sample_ratio=jnp.float32(omegas[member]))
        jax.tree.map(np.testing.assert_array_equal, init(keys[member], hyperparams), member_of(batched_init, member))
        # Each iteration from the same input state: over several iterations the round-off of batched vs
        # unbatched programs grows through the rollouts and CG solves.
        inputs = [member_of(batched_init, member)] + [member_of(s, member) for s in batched_states[:-1]]
        for iteration, state in enumerate(inputs):
            alone_state, alone = step(state)
            for name, value in alone.items():  # (NaN env returns compare equal to NaN)
                if name == "cg_residual":  # float32 CG's final residual is round-off (differs by ~10 %)
                    continue
                # The NPG step's diagnostics carry the CG solve's round-off (measured <= 3e-4 relative);
                # everything else agrees to float32 round-off (<= 2e-7 measured).
                rtol = 2e-3 if name in NPG_DIAGNOSTICS else 1e-5
                np.testing.assert_allclose(batched[name][iteration, member], value, rtol=rtol, atol=1e-6,
                                           err_msg=f"{name} at iteration {iteration}")
            # Policy params after one NPG step: measured <= 5e-5 apart; the rest of the state <= 6e-6.
            jax.tree.map(lambda b, a: np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4),
                         member_of(batched_states[iteration], member), alone_state)
    # The members really ran with their own (beta, omega): noise counts round(omega / (1 - omega) * 320),
    # and beta = 0 keeps the normaliser at mu = 0, sigma = 1 exactly.
    np.testing.assert_array_equal(batched["num_noise_samples"][1], [80, 0, 213])
    np.testing.assert_array_equal(batched["reward_norm_mean"][:, 0], 0.0)
    np.testing.assert_array_equal(batched["reward_norm_std"][:, 0], 1.0)
    assert np.all(np.abs(batched["reward_norm_mean"][:, 1:]) > 0.0)


def test_training_on_a_fixed_learned_reward(irl_runs):
    config, *_, states, _ = irl_runs("ours")
    final = states[-1]
    fixed = fixed_reward_from_irl_state(config, final)
    assert fixed.reward_feature_indices == ENV.task_feature_indices  # "ours" masks the reward input
    assert jax.tree.structure(fixed_reward_from_irl_state(config, final.irl)) == jax.tree.structure(fixed)
    # The frozen reward is the IRL state's learned reward (irl.state.learned_reward, another code path).
    obs = jax.random.normal(jax.random.PRNGKey(2), (50, ENV.observation_size))
    action = jax.random.normal(jax.random.PRNGKey(3), (50, ENV.action_size))
    np.testing.assert_allclose(
        jax.jit(fixed_reward_value)(fixed, obs, action),
        jax.jit(learned_reward, static_argnums=0)(config.irl, final.irl.spec, final.irl.reward, obs, action),
        rtol=1e-6)

    # NPG from scratch (no demos, no BC) on that reward, in the ordinary env.
    init_fn, train_step = make_train(small_config("npg"), ENV, fixed_reward=fixed)
    initial = jax.jit(init_fn)(jax.random.PRNGKey(4))
    assert initial.irl is None
    states, history = run(jax.jit(train_step), initial, 2)
    for name, values in history.items():
        assert np.all(np.isfinite(values)), name
    assert np.all(history["nonfinite"] == 0.0) and np.all(history["policy_kl"] > 0.0)
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), states[-1].policy.trainable,
                         initial.policy.trainable)
    assert max(jax.tree.leaves(moved)) > 0.0
    # The learned reward is optimised (return_learned), the engineered one only logged; the fixed
    # reward's normaliser is reported and there are no discriminator fits.
    assert np.all(history["return_learned"] != history["return_original"])
    np.testing.assert_array_equal(history["reward_norm_mean"], float(fixed.reward_normalizer.mean))
    np.testing.assert_array_equal(history["discriminator_loss"], 0.0)
    np.testing.assert_array_equal(history["discriminator_fitted"], 0.0)


def test_make_train_validates_irl_inputs(demos):
    flat = {"observations": demos["observations"], "actions": demos["actions"]}
    with pytest.raises(ValueError, match="needs demos"):
        make_train(small_config("ours"), ENV)
    with pytest.raises(ValueError, match="padded"):
        make_train(small_config("airl"), ENV, flat)
    with pytest.raises(ValueError, match="does not match method"):
        TrainConfig(method="airl", irl=IRLConfig())
    with pytest.raises(ValueError, match="freeze_reward_at"):
        TrainConfig(method="npg", freeze_reward_at=3)
    with pytest.raises(ValueError, match="method"):
        TrainConfig(method="sac")
    assert TrainConfig(method="gail").irl == IRLConfig.for_method("gail")
    assert TrainConfig(method="ours").irl.noise_sample_ratio == 0.2 and TrainConfig().irl.reward_norm_step == 0.0
    init_fn, _ = make_train(small_config("ours"), ENV, demos)
    state = jax.eval_shape(init_fn, jax.random.PRNGKey(0))
    assert isinstance(state.irl, IRLTrainState) and state.hyperparams.noise_sample_ratio.shape == ()
    with pytest.raises(ValueError, match="learns its reward"):
        make_train(small_config("ours"), ENV, demos,
                   fixed_reward=fixed_reward_from_irl_state(small_config("ours"), state))
