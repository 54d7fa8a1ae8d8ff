"""One jittable training iteration for every method, built from pure stages.

``train_step`` = collect_stage -> reward stage -> advantage_stage -> value_stage -> policy_stage (all after the
collect is ``learn_stage``), with metrics from rollout_metrics (and, with ``evaluation_episodes``,
evaluation_metrics of mean-action episodes collected in the same batch and used by no stage, as hand_dapg's
per-iteration evaluation). As in mjrl
(``batch_reinforce``), advantages use the value function of before this iteration's fit. The reward stage
decides what the policy optimises:
  * NPG / DAPG: the env's engineered reward (``engineered_reward_stage``), or a swapped-in stage
    (``make_train(..., reward_stage=...)``, which may keep its own state in ``TrainState.irl``);
  * NPG / DAPG with ``fixed_reward``: a frozen learned reward (``fixed_reward_stage``; [Orbik] Table 1,
    "learn from scratch on the fixed learned reward");
  * the IRL methods ("ours", "ours-no-noise", "airl", "gail"): ``irl_reward_stage``, the reward learnt
    alongside. The env reward is never seen by the policy there; it is only logged (``return_original``).

The IRL iteration ([Orbik], following the authors' code where the paper is silent; sources are cited
in ``mjx_irl/irl/config.py``): the policy starts from BC on the demos (``init_fn``); iteration k

  1. collects ``num_trajectories`` episodes with sampled actions;
  2. rewards them with the learned reward of the PREVIOUS discriminator fit, normalised,
     r_k(s, a) = (g_{k-1}(s) - mu_{k-1}) / sigma_{k-1}   (AIRL state-only; f(s, a) / softplus(c(s, a)) for
     the other discriminators) -- the authors' loop (their fork of mjrl ``train_agent``) runs the
     policy updates of a main-loop step on the reward of the fit before it and fits afterwards (so
     iteration 0 uses the freshly initialised discriminator, as theirs does);
  3. if a fit is due, fits the discriminator on this rollout (+ noise samples for "ours") vs the expert
     transitions and then steps the normaliser (``irl.state.update_irl``), with log pi(a|s) of the
     policy that sampled the rollout (AIRL's D = exp(f) / (exp(f) + pi); the authors evaluate it after
     the NPG step of the same iteration, one KL-bounded step later);
  4. GAE -> value fit -> one plain NPG step. The IRL methods do not use the demos after BC (the authors
     run their DAPG class with ``demo_paths=None`` unless ``use_DAPG``), except after
     ``freeze_reward_at`` ("IRL into DAPG"): from that iteration on no fit happens and the step is DAPG,
     its demo weight lambda0 lambda1^(k - freeze_reward_at) (mjrl's DAPG counts its own steps).

Which iterations fit: ``n(j) = irl.fit.policy_updates_per_fit(j)`` policy updates (1 ramping to 4) per
fit, j = fits done so far (the authors' main-loop index, over which they ramp: 4 per fit is reached
after 150 fits, about 300 policy iterations). A counter in the state
(``IRLTrainState.updates_since_fit``) makes the last of every n(j) iterations a fit iteration; a
``lax.cond`` keeps shapes fixed. Under a plain ``vmap`` that cond would run the fit on every iteration and
select; ``vmap_members`` names the member axis, so the fit runs only on iterations where some member is due
(``cond_per_member``; members of one run share their schedule).
Deviation, for fixed shapes and a small state: a fit sees only its own iteration's rollout, where the
authors pool the paths of all n(j) policy updates since the previous fit (a fit subsamples
``minibatches_per_fit`` x 256 of them either way).

Hyperparameters a sweep may trace (beta, omega: ``IRLHyperparams``) are stored in ``TrainState``:
``jax.vmap(init_fn)(keys, hyperparams_batch)`` then ``vmap_members(train_step)(states)``.

Sources: [Orbik] Orbik, Agostini, Lee, "Inverse reinforcement learning for dexterous hand manipulation"
(ICDL 2021) and their code github.com/Jendker/inverse_rl_dexterous_hand (+ their mjrl fork);
[DAPG] Rajeswaran et al. 2018 and hand_dapg.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_irl.envs.types import Env
from mjx_irl.irl.config import METHODS as IRL_METHODS
from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.irl.discriminator import (
    DiscriminatorSpec,
    Transitions,
    demo_steps,
    make_discriminator,
    make_transitions,
    unnormalized_reward,
)
from mjx_irl.irl.fit import policy_updates_per_fit
from mjx_irl.irl.normalization import RewardNormState, normalize_reward, reward_std
from mjx_irl.irl.state import IRLState, init_irl_state, update_irl
from mjx_irl.rl.bc import BCConfig, behavior_cloning
from mjx_irl.rl.gae import GAEConfig, generalized_advantage_estimation
from mjx_irl.rl.npg import DAPGConfig, NPGConfig, dapg_demo_weight, npg_step
from mjx_irl.rl.policy import PolicyConfig, PolicyParams, clip_log_std, init_policy, log_prob
from mjx_irl.rl.rollout import Trajectory, rollout, success_min_steps, success_rate
from mjx_irl.rl.value import ValueConfig, ValueState, fit_value, init_value, predict_value

FORWARD_METHODS = ("dapg", "npg")
METHODS = (*IRL_METHODS, *FORWARD_METHODS)
# The vmap axis over the members (seeds, sweep points) of one run: ``vmap_members``.
MEMBER_AXIS = "members"


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static configuration of a run. ``irl`` None is replaced by ``IRLConfig.for_method(method)`` (the
    paper's values) for an IRL method and by ``IRLConfig()`` (unused) for NPG/DAPG; an explicit ``irl``
    of an IRL method must name the same method."""

    task: str = "door"  # one of hammer, door, pen, relocate (or a test env's name)
    # one of METHODS: the IRL methods ("ours", "ours-no-noise", "airl", "gail": see irl/config.py),
    # "dapg" (BC + demo-augmented NPG) or "npg" (BC warm start only if demos are given)
    method: str = "dapg"
    num_trajectories: int = 200  # DAPG paper (Rajeswaran et al. 2018); hand_dapg dapg.txt rl_num_traj
    # Mean-action episodes per iteration, run beside the sampled ones and used by no update: the
    # eval_* metrics. 0 = none (hand_dapg dapg.txt eval_rollouts: 25, run.py's paper and gpu presets).
    evaluation_episodes: int = 0
    iterations: int = 100  # hand_dapg dapg/examples/dapg.txt rl_num_iter
    seed: int = 123  # hand_dapg dapg/examples/dapg.txt seed
    policy: PolicyConfig = PolicyConfig()  # defaults cited in rl/policy.py
    value: ValueConfig = ValueConfig()  # defaults cited in rl/value.py
    gae: GAEConfig = GAEConfig()  # defaults cited in rl/gae.py
    npg: NPGConfig = NPGConfig()  # defaults cited in rl/npg.py
    bc: BCConfig = BCConfig()  # defaults cited in rl/bc.py
    dapg: DAPGConfig = DAPGConfig()  # defaults cited in rl/npg.py
    irl: IRLConfig | None = None  # defaults cited in irl/config.py; beta = reward_norm_step, omega = noise_sample_ratio
    # IRL methods only: from this iteration on, no discriminator fits and DAPG on the frozen reward.
    # None = fit throughout ([Orbik] Table 1 runs); [Orbik code] IRL_into_DAPG.yaml uses the step-90 reward.
    freeze_reward_at: int | None = None

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.irl is None:
            irl = IRLConfig.for_method(self.method) if self.method in IRL_METHODS else IRLConfig()
            object.__setattr__(self, "irl", irl)
        elif self.method in IRL_METHODS and self.irl.method != self.method:
            raise ValueError(f"irl.method {self.irl.method!r} does not match method {self.method!r}; "
                             "pass irl=IRLConfig.for_method(method, ...) or irl=None")
        if self.evaluation_episodes < 0:
            raise ValueError(f"evaluation_episodes must be >= 0, got {self.evaluation_episodes}")
        if self.freeze_reward_at is not None:
            if self.method not in IRL_METHODS:
                raise ValueError(f"freeze_reward_at needs an IRL method, got method {self.method!r}")
            if self.freeze_reward_at < 1:
                raise ValueError(f"freeze_reward_at must be >= 1 (or None), got {self.freeze_reward_at}")

    @property
    def is_irl(self) -> bool:
        """Whether the reward is learnt alongside the policy."""
        return self.method in IRL_METHODS


@struct.dataclass
class TrainState:
    """Attributes:
    policy: policy params; value: value params + Adam state; iteration: () int32 iterations done;
    key: PRNG key of the next iteration; irl: ``IRLTrainState`` of an IRL method (None for NPG/DAPG, or
    a swapped-in reward stage's own state); hyperparams: the traced IRL hyperparameters (beta, omega)
    of this run (set for every method; only the IRL methods use them).
    """

    policy: PolicyParams
    value: ValueState
    iteration: jax.Array
    key: jax.Array
    irl: Any = None
    hyperparams: IRLHyperparams | None = None


# The FitMetrics of the most recent fit, carried in the state and reported on every iteration.
FIT_METRIC_NAMES = {
    "discriminator_loss": "loss",
    "discriminator_final_loss": "final_loss",
    "discriminator_updates": "num_updates",
    "discriminator_accuracy_expert": "expert_accuracy",
    "discriminator_accuracy_policy": "policy_accuracy",
    "discriminator_accuracy_noise": "noise_accuracy",
    "num_noise_samples": "num_noise_samples",
}


@struct.dataclass
class IRLTrainState:
    """What an IRL method carries besides the policy and value function.

    Attributes:
      reward: the discriminator, its Adam state, the reward normaliser and the noise buffer.
      spec: the discriminator's static description (a pytree without leaves: it only fixes the treedef).
      fits_done: () int32 discriminator fits so far (the index of the policy-update ramp).
      updates_since_fit: () int32 policy iterations since the last fit.
      last_fit: {name in FIT_METRIC_NAMES: () float32} of the most recent fit (zeros before the first).
    """

    reward: IRLState
    spec: DiscriminatorSpec
    fits_done: jax.Array
    updates_since_fit: jax.Array
    last_fit: dict[str, jax.Array]


@struct.dataclass
class FixedReward:
    """A frozen learned reward: r(s, a) = (R(s, a) - mu) / sigma with R the discriminator's reward for the
    policy (``discriminator.unnormalized_reward``) and mu, sigma of the normaliser.

    Attributes:
      spec: the discriminator's static description; ``spec.reward_feature_indices`` are the obs dims it sees.
      discriminator_params: ``{"reward": ..., "shaping": ...}`` (the shaping h is not used by the reward).
      reward_normalizer: mu, nu of the EMA normaliser (mu = 0, nu = 1: no normalisation).
      reward_norm_min_variance: the floor of sigma^2 (``IRLConfig.reward_norm_min_variance``).
    """

    spec: DiscriminatorSpec
    discriminator_params: Any
    reward_normalizer: RewardNormState
    reward_norm_min_variance: float = struct.field(pytree_node=False, default=1e-8)

    @property
    def reward_feature_indices(self) -> tuple[int, ...]:
        return self.spec.reward_feature_indices


def fixed_reward_value(fixed: FixedReward, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The reward the policy optimises: obs (..., obs_size), action (..., act_size) -> (...,)."""
    raw = unnormalized_reward(fixed.spec, fixed.discriminator_params, obs, action)
    return normalize_reward(fixed.reward_normalizer, raw, fixed.reward_norm_min_variance)


def fixed_reward_from_irl_state(config: TrainConfig, state: TrainState | IRLTrainState) -> FixedReward:
    """The current learned reward of an IRL run (a ``TrainState`` or its ``irl`` field), frozen."""
    irl = state.irl if isinstance(state, TrainState) else state
    if not isinstance(irl, IRLTrainState):
        raise ValueError(f"not the state of an IRL run (method {config.method!r})")
    return FixedReward(
        spec=irl.spec,
        discriminator_params=irl.reward.discriminator_params,
        reward_normalizer=irl.reward.reward_normalizer,
        reward_norm_min_variance=config.irl.reward_norm_min_variance,
    )


# (state, trajectory, key) -> (state, rewards (T, N), metrics): the reward the policy is optimised for.
RewardStage = Callable[[TrainState, Trajectory, jax.Array], tuple[TrainState, jax.Array, dict[str, jax.Array]]]


def _flatten_time_batch(x: jax.Array) -> jax.Array:
    """(T, N, ...) -> (T * N, ...)."""
    return x.reshape((-1,) + x.shape[2:])


def demos_for_training(demoset: Any, horizon: int) -> dict[str, np.ndarray]:
    """The ``demos`` dict of ``make_train`` from a ``demos.DemoSet``: all steps flat (BC / DAPG) plus the
    trajectories padded to ``horizon`` (the discriminator's expert transitions)."""
    flat = demoset.flat()
    padded = demoset.padded(horizon)
    return {
        "observations": flat["observations"],
        "actions": flat["actions"],
        "padded_observations": np.asarray(padded.observations),
        "padded_actions": np.asarray(padded.actions),
        "padded_mask": np.asarray(padded.mask),
    }


def expert_transitions(demos: Mapping[str, jax.Array]) -> Transitions:
    """Flat expert (s, a, s') of the padded demos, weight 0 on padding and on each demo's last step."""
    obs, action, next_obs, valid = demo_steps(
        demos["padded_observations"], demos["padded_actions"], demos["padded_mask"]
    )
    return make_transitions(obs, action, next_obs, weight=valid)


def warm_start_stage(
    config: TrainConfig, policy: PolicyParams, demos: Mapping[str, jax.Array], key: jax.Array
) -> tuple[PolicyParams, dict[str, jax.Array]]:
    """Behaviour cloning on the demos, then the log-std floor."""
    policy, metrics = behavior_cloning(config.bc, policy, demos["observations"], demos["actions"], key)
    return clip_log_std(policy, config.policy.min_log_std), metrics


class StepKeys(NamedTuple):
    """The PRNG keys of one ``train_step``, split from ``TrainState.key`` (:func:`step_keys`)."""

    next: jax.Array  # the next iteration's TrainState.key
    collect: jax.Array  # collect_stage: the resets and the action noise
    reward: jax.Array  # the reward stage (noise samples, discriminator minibatches)
    value: jax.Array  # value_stage's minibatches


def step_keys(state_key: jax.Array) -> StepKeys:
    """``train_step``'s keys from ``TrainState.key`` (one ``random.split`` into 4, in ``StepKeys``' order: every
    run since 2026-12-14 drew these, so the order stays)."""
    return StepKeys(*jax.random.split(state_key, 4))


def collect_stage(config: TrainConfig, env: Env, policy: PolicyParams, key: jax.Array,
                  env_sharding: jax.sharding.Sharding | None = None) -> Trajectory:
    """num_trajectories fresh episodes with sampled actions, then evaluation_episodes with mean actions, in one
    batch of N + E envs (split over devices by ``env_sharding``; ``split_evaluation`` separates them). The
    sampled episodes' resets and noise do not depend on E."""
    reset_key, action_key = jax.random.split(key)
    reset_keys = jax.random.split(reset_key, config.num_trajectories)
    if config.evaluation_episodes:
        evaluation_keys = jax.random.split(jax.random.fold_in(reset_key, 1), config.evaluation_episodes)
        reset_keys = jnp.concatenate([reset_keys, evaluation_keys])
    return rollout(env, policy, reset_keys, action_key, batch_sharding=env_sharding,
                   mean_action_envs=config.evaluation_episodes)


def split_evaluation(config: TrainConfig, batch: Trajectory) -> tuple[Trajectory, Trajectory | None]:
    """``collect_stage``'s batch (T, N + E, ...) -> (the N sampled episodes, the E mean-action ones or None)."""
    if not config.evaluation_episodes:
        return batch, None
    n = config.num_trajectories
    return jax.tree.map(lambda x: x[:, :n], batch), jax.tree.map(lambda x: x[:, n:], batch)


def default_reward_metrics() -> dict[str, jax.Array]:
    """The reward-learning metrics of a method without reward learning: zeros, normaliser mu 0, sigma 1."""
    metrics = {name: jnp.zeros((), jnp.float32) for name in FIT_METRIC_NAMES}
    metrics.update(
        discriminator_fitted=jnp.zeros((), jnp.float32),
        discriminator_fits=jnp.zeros((), jnp.float32),
        reward_norm_mean=jnp.zeros((), jnp.float32),
        reward_norm_std=jnp.ones((), jnp.float32),
    )
    return metrics


def engineered_reward_stage(
    state: TrainState, trajectory: Trajectory, key: jax.Array
) -> tuple[TrainState, jax.Array, dict[str, jax.Array]]:
    """The env's own dense reward (NPG / DAPG); state and key are unused."""
    del key
    return state, trajectory.rewards, {}


def fixed_reward_stage(
    fixed: FixedReward, state: TrainState, trajectory: Trajectory, key: jax.Array
) -> tuple[TrainState, jax.Array, dict[str, jax.Array]]:
    """A frozen learned reward of (s_t, a_t); state and key are unused."""
    del key
    rewards = fixed_reward_value(fixed, trajectory.obs, trajectory.actions)
    metrics = {
        "reward_norm_mean": fixed.reward_normalizer.mean,
        "reward_norm_std": reward_std(fixed.reward_normalizer, fixed.reward_norm_min_variance),
    }
    return state, rewards, metrics


def cond_per_member(
    member_axis: str | None, pred: jax.Array, true_fn: Callable, false_fn: Callable, operand: Any
) -> Any:
    """``lax.cond(pred, true_fn, false_fn, operand)`` for each member of a ``vmap`` over ``member_axis``.

    Under a plain vmap a cond with a batched ``pred`` runs both branches on every call and selects. Here
    ``any = max over members of pred`` is unbatched, so the cond stays a branch: when no member's ``pred``
    holds only ``false_fn`` runs; otherwise both run and each member keeps its own branch's result
    (``where(pred, true, false)``), the same values as the plain vmap. ``member_axis`` None: a plain cond.
    """
    if member_axis is None:
        return jax.lax.cond(pred, true_fn, false_fn, operand)
    any_member = jax.lax.pmax(pred.astype(jnp.int32), member_axis) > 0

    def some(op):
        return jax.tree.map(lambda t, f: jnp.where(pred, t, f), true_fn(op), false_fn(op))

    return jax.lax.cond(any_member, some, false_fn, operand)


def vmap_members(train_step: Callable[..., tuple[TrainState, dict[str, jax.Array]]]) -> Callable:
    """``train_step`` of ``make_train`` over a leading member axis (stacked states of one run's seeds or
    sweep points, which share their iteration count): ``jax.vmap`` with the member axis named, so that the
    discriminator fit runs only on iterations where it is due (``cond_per_member``)."""
    return jax.vmap(functools.partial(train_step, member_axis=MEMBER_AXIS), axis_name=MEMBER_AXIS)


def over_members(fn: Callable, members: int, vmap: Callable[[Callable], Callable] = jax.vmap) -> Callable:
    """``fn`` over a leading member axis of size ``members``: ``vmap(fn)`` (``vmap_members`` for ``train_step``),
    or for one member the unbatched ``fn`` between a squeeze and an expand. XLA compiles a batch of one differently
    from the unbatched program, and the NPG direction of a small batch is sensitive to rounding: a plain run then
    computes exactly what an unbatched ``train`` would. (On the CPU a vmapped collect_stage of one member also ran
    29 % slower: RESULTS.md, "profile_stages.py times what a run runs".)"""
    if members > 1:
        return vmap(fn)

    def one(*args):
        outputs = fn(*jax.tree.map(lambda x: x[0], args))
        return jax.tree.map(lambda x: jnp.expand_dims(x, 0), outputs)

    return one


def discriminator_stage(
    config: TrainConfig,
    irl: IRLTrainState,
    hyperparams: IRLHyperparams,
    policy: PolicyParams,
    trajectory: Trajectory,
    expert: Transitions,
    iteration: jax.Array,
    key: jax.Array,
    member_axis: str | None = None,
) -> IRLTrainState:
    """One discriminator fit (``update_irl``) on this rollout if one is due, else nothing.

    Due when  updates_since_fit + 1 >= policy_updates_per_fit(fits_done)  and iteration < freeze_reward_at.
    log pi(a|s) is that of ``policy``, the policy that sampled the rollout. ``member_axis``: see
    ``cond_per_member``. The authors' loop fits once after its n policy updates on all n batches, with the
    experts' log pi under the updated policy; this fits on the latest batch, before its step.
    """
    due = irl.updates_since_fit + 1 >= policy_updates_per_fit(config.irl, irl.fits_done)
    if config.freeze_reward_at is not None:
        due = due & (iteration < config.freeze_reward_at)

    def fit(_):
        reward, metrics = update_irl(
            config.irl, irl.spec, hyperparams, irl.reward, key, expert,
            trajectory.obs, trajectory.actions, trajectory.next_obs,
            lambda obs, action: log_prob(policy, obs, action),
        )
        return reward, {name: jnp.asarray(metrics[field], jnp.float32) for name, field in FIT_METRIC_NAMES.items()}

    reward, last_fit = cond_per_member(member_axis, due, fit, lambda _: (irl.reward, irl.last_fit), None)
    return irl.replace(
        reward=reward,
        fits_done=irl.fits_done + due.astype(jnp.int32),
        updates_since_fit=jnp.where(due, 0, irl.updates_since_fit + 1).astype(jnp.int32),
        last_fit=last_fit,
    )


def irl_reward_stage(
    config: TrainConfig, expert: Transitions, state: TrainState, trajectory: Trajectory, key: jax.Array,
    member_axis: str | None = None,
) -> tuple[TrainState, jax.Array, dict[str, jax.Array]]:
    """The learned reward of the previous fit for this rollout, then this iteration's fit (module docstring)."""
    irl = state.irl
    rewards = fixed_reward_value(fixed_reward_from_irl_state(config, irl), trajectory.obs, trajectory.actions)
    fits_before = irl.fits_done
    irl = discriminator_stage(config, irl, state.hyperparams, state.policy, trajectory, expert, state.iteration, key,
                              member_axis)
    normalizer = irl.reward.reward_normalizer
    metrics = {
        **irl.last_fit,
        "discriminator_fitted": (irl.fits_done > fits_before).astype(jnp.float32),
        "discriminator_fits": irl.fits_done.astype(jnp.float32),
        "reward_norm_mean": normalizer.mean,
        "reward_norm_std": reward_std(normalizer, config.irl.reward_norm_min_variance),
    }
    return state.replace(irl=irl), rewards, metrics


def resolve_reward_stage(
    config: TrainConfig,
    env: Env,
    demos: Mapping[str, jax.Array] | None,
    fixed_reward: FixedReward | None = None,
    reward_stage: RewardStage = engineered_reward_stage,
) -> RewardStage:
    """The reward stage a run's policy optimises: ``irl_reward_stage`` against the demos' expert transitions for
    the IRL methods, ``fixed_reward_stage`` for a frozen learned reward, else ``reward_stage`` (default the env's
    engineered reward). ``make_train`` and ``learn_stage``'s other callers (``experiments/reference_dapg.py``)
    take it from here.

    Args:
      demos: ``check_demos``' dict (its ``padded_*`` arrays for the IRL methods).
      fixed_reward, reward_stage: as ``make_train``'s (NPG/DAPG only, one of them at most).

    Raises:
      ValueError: an IRL method with a fixed reward or reward stage, both given, or a fixed reward whose
        feature indices are not all observation dims of ``env``.
    """
    if config.is_irl:
        if fixed_reward is not None or reward_stage is not engineered_reward_stage:
            raise ValueError(f"method {config.method!r} learns its reward: fixed_reward / reward_stage are for "
                             "npg/dapg")
        return functools.partial(irl_reward_stage, config, expert_transitions(demos))
    if fixed_reward is None:
        return reward_stage
    if reward_stage is not engineered_reward_stage:
        raise ValueError("give either fixed_reward or reward_stage, not both")
    indices = fixed_reward.reward_feature_indices
    if not indices or max(indices) >= env.observation_size:
        raise ValueError(f"fixed reward sees obs dims {indices}, not all in a {env.observation_size}-dim obs")
    return functools.partial(fixed_reward_stage, fixed_reward)


def advantage_stage(
    config: TrainConfig, value: ValueState, trajectory: Trajectory, rewards: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """GAE advantages (T, N) and the value targets (T, N) (lambda = value_target_lambda returns)."""
    values = predict_value(config.value, value.params, trajectory.obs, trajectory.step)
    next_values = predict_value(config.value, value.params, trajectory.next_obs, trajectory.step + 1)
    def gae(gae_lambda):
        return generalized_advantage_estimation(
            rewards, values, next_values, trajectory.done, trajectory.truncation, config.gae.gamma, gae_lambda
        )

    advantages, _ = gae(config.gae.gae_lambda)
    _, targets = gae(config.gae.value_target_lambda)
    return advantages, targets


def value_stage(
    config: TrainConfig, value: ValueState, trajectory: Trajectory, targets: jax.Array, key: jax.Array
) -> tuple[ValueState, dict[str, jax.Array]]:
    """Fit the value function to this iteration's targets."""
    obs, step, targets = map(_flatten_time_batch, (trajectory.obs, trajectory.step, targets))
    return fit_value(config.value, value, obs, step, targets, key)


def dapg_start(config: TrainConfig) -> int | None:
    """The first iteration whose policy step is demo-augmented (DAPG), None if none is: 0 for "dapg",
    ``freeze_reward_at`` for an IRL run frozen into DAPG; plain NPG for "npg" and the IRL methods."""
    if config.method == "dapg":
        return 0
    return config.freeze_reward_at if config.is_irl else None


def policy_stage(
    config: TrainConfig,
    policy: PolicyParams,
    trajectory: Trajectory,
    advantages: jax.Array,
    demos: Mapping[str, jax.Array] | None,
    iteration: jax.Array,
    member_axis: str | None = None,
) -> tuple[PolicyParams, dict[str, jax.Array]]:
    """One NPG step, demo-augmented (DAPG, demo weight lambda0 lambda1^(k - dapg_start)) from iteration
    ``dapg_start(config)`` on, then the log-std floor. ``demo_weight`` is 0 on plain NPG steps.
    ``member_axis``: see ``cond_per_member``."""
    obs, actions, advantages = map(_flatten_time_batch, (trajectory.obs, trajectory.actions, advantages))
    start = dapg_start(config)

    def npg(_):
        new_policy, metrics = npg_step(config.npg, policy, obs, actions, advantages)
        return new_policy, {**metrics, "demo_weight": jnp.zeros((), jnp.float32)}

    def dapg(_):
        demo_weight = dapg_demo_weight(config.dapg, iteration - start)
        new_policy, metrics = npg_step(
            config.npg, policy, obs, actions, advantages, demos["observations"], demos["actions"], demo_weight
        )
        return new_policy, {**metrics, "demo_weight": demo_weight}

    if start is None:
        policy, metrics = npg(None)
    elif start == 0:
        policy, metrics = dapg(None)
    else:
        policy, metrics = cond_per_member(member_axis, iteration >= start, dapg, npg, None)
    policy = clip_log_std(policy, config.policy.min_log_std)
    return policy, {**metrics, "policy_log_std_mean": jnp.mean(policy.trainable["log_std"])}


def return_correlation(returns_a: jax.Array, returns_b: jax.Array) -> jax.Array:
    """Pearson correlation over a batch of episodes, cov(a, b) / (std(a) std(b)); 0 where either is constant.

    returns_a, returns_b: (N,) -> ().
    """
    centred_a, centred_b = returns_a - jnp.mean(returns_a), returns_b - jnp.mean(returns_b)
    norm = jnp.sqrt(jnp.sum(centred_a**2) * jnp.sum(centred_b**2))
    return jnp.where(norm > 0.0, jnp.sum(centred_a * centred_b) / jnp.where(norm > 0.0, norm, 1.0), 0.0)


def rollout_metrics(config: TrainConfig, trajectory: Trajectory, rewards: jax.Array) -> dict[str, jax.Array]:
    """Success rate (mj_envs criterion) and mean episode returns of the env reward (``return_original``,
    the paper's table quantity) and of the reward optimised (``return_learned``; the env reward for
    NPG/DAPG). ``return_env_*`` / ``return_optimised_mean`` are the older names of the same numbers.
    ``return_learned_original_correlation``: how well the reward optimised ranks this batch's episodes as the
    task's own reward does (1 for NPG/DAPG); a learned reward that the policy follows away from the task shows
    here before the success rate falls."""
    env_returns = jnp.sum(trajectory.rewards, axis=0)
    optimised_returns = jnp.sum(rewards, axis=0)
    optimised_return = jnp.mean(optimised_returns)
    return {
        "success_rate": success_rate(trajectory.goal_achieved, success_min_steps(config.task)),
        "return_original": jnp.mean(env_returns),
        "return_original_std": jnp.std(env_returns),
        "return_learned": optimised_return,
        "return_learned_original_correlation": return_correlation(optimised_returns, env_returns),
        "return_env_mean": jnp.mean(env_returns),
        "return_env_std": jnp.std(env_returns),
        "return_optimised_mean": optimised_return,
        # Fraction of env steps whose physics may have dropped a contact (the env's contact cap was full).
        "contact_cap_reached_fraction": jnp.mean(trajectory.contact_cap_reached.astype(jnp.float32)),
    }


def evaluation_metrics(config: TrainConfig, evaluation: Trajectory | None) -> dict[str, jax.Array]:
    """``rollout_metrics``' success rate and mean env return, of the mean-action episodes (``eval_success_rate``,
    ``eval_return_original``: the policy as exported and evaluated, without exploration noise; hand_dapg's
    ``eval_score``); no keys without evaluation episodes."""
    if evaluation is None:
        return {}
    metrics = rollout_metrics(config, evaluation, evaluation.rewards)
    return {f"eval_{name}": metrics[name] for name in ("success_rate", "return_original")}


def nonfinite_indicator(*trees: Any) -> jax.Array:
    """() float32: 1.0 if any floating-point leaf of ``trees`` holds a NaN or Inf, else 0.0."""
    leaves = [leaf for leaf in jax.tree.leaves(trees) if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact)]
    finite = jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]).all() if leaves else jnp.bool_(True)
    return 1.0 - finite.astype(jnp.float32)


def check_demos(config: TrainConfig, env: Env, demos: Mapping[str, Any] | None) -> dict[str, jax.Array] | None:
    """``make_train``'s ``demos`` as float32 / bool arrays, checked against the env's sizes and the method's needs
    (ValueError otherwise)."""
    if demos is None:
        if config.method == "dapg" or config.is_irl:
            raise ValueError(f"method {config.method!r} needs demos")
        return None
    obs = jnp.asarray(demos["observations"], jnp.float32)
    actions = jnp.asarray(demos["actions"], jnp.float32)
    if obs.ndim != 2 or obs.shape[1] != env.observation_size:
        raise ValueError(f"demo observations must be (M, {env.observation_size}), got {obs.shape}")
    if actions.shape != (obs.shape[0], env.action_size):
        raise ValueError(f"demo actions must be ({obs.shape[0]}, {env.action_size}), got {actions.shape}")
    checked = {"observations": obs, "actions": actions}
    if not config.is_irl:
        return checked
    missing = [k for k in ("padded_observations", "padded_actions", "padded_mask") if k not in demos]
    if missing:
        raise ValueError(f"method {config.method!r} needs the padded demo trajectories ({', '.join(missing)} "
                         "missing); build the dict with train.demos_for_training")
    padded_obs = jnp.asarray(demos["padded_observations"], jnp.float32)
    padded_actions = jnp.asarray(demos["padded_actions"], jnp.float32)
    mask = jnp.asarray(demos["padded_mask"], bool)
    if padded_obs.ndim != 3 or padded_obs.shape[2] != env.observation_size or padded_obs.shape[1] < 2:
        raise ValueError(f"padded demo observations must be (N, H >= 2, {env.observation_size}), "
                         f"got {padded_obs.shape}")
    if padded_actions.shape != padded_obs.shape[:2] + (env.action_size,) or mask.shape != padded_obs.shape[:2]:
        raise ValueError(f"padded demo actions {padded_actions.shape} / mask {mask.shape} do not match the "
                         f"padded observations {padded_obs.shape}")
    if not bool(jnp.any(mask[:, 1:])):
        raise ValueError("the padded demos hold no transition (every trajectory has fewer than 2 steps)")
    return {**checked, "padded_observations": padded_obs, "padded_actions": padded_actions, "padded_mask": mask}


def make_train(
    config: TrainConfig,
    env: Env,
    demos: Mapping[str, Any] | None = None,
    fixed_reward: FixedReward | None = None,
    reward_stage: RewardStage = engineered_reward_stage,
    env_sharding: jax.sharding.Sharding | None = None,
) -> tuple[
    Callable[..., TrainState], Callable[[TrainState], tuple[TrainState, dict[str, jax.Array]]]
]:
    """Build ``init_fn(key, hyperparams=None) -> TrainState`` and ``train_step(state) -> (state, metrics)``.

    Both are pure and jit-/vmap-able: vmap ``init_fn`` over keys (and ``IRLHyperparams`` with batched
    leaves) and ``train_step`` over the states for independent seeds / a hyperparameter sweep, best with
    ``vmap_members(train_step)`` (``train_step``'s ``member_axis`` names the vmap axis: ``cond_per_member``).
    ``train_step`` is one policy iteration (module docstring); its metrics are a flat dict of () arrays
    with the same keys for every method (zeros for what a method lacks, e.g. discriminator metrics of
    NPG/DAPG), among them ``success_rate``, ``return_original``, ``return_learned``, the last fit's
    ``discriminator_loss`` / ``discriminator_accuracy_{expert,policy,noise}`` (with
    ``discriminator_fitted`` 1.0 on iterations that fitted), ``reward_norm_mean`` / ``reward_norm_std``,
    ``policy_kl``, ``value_loss`` (MSE of the fitted value function on this iteration's targets),
    ``nonfinite`` (1.0 if a NaN/Inf appeared in the rollout, rewards, losses or the new params) and
    ``iteration`` (int32 index of this iteration).

    Args:
      demos: None, or a dict of float32 arrays (``demos_for_training`` builds it from a ``DemoSet``):
        ``observations`` (M, obs_dim), ``actions`` (M, act_dim): all demo steps flat, for the BC warm
        start of ``init_fn`` (whenever demos are given) and the DAPG term; and, needed by the IRL
        methods, ``padded_observations`` (N, H, obs_dim), ``padded_actions`` (N, H, act_dim),
        ``padded_mask`` (N, H) bool (``DemoSet.padded(H)``): the discriminator's expert transitions.
        Required by "dapg" and the IRL methods.
      fixed_reward: NPG/DAPG only: optimise this frozen learned reward instead of the env's.
      reward_stage: NPG/DAPG only: the reward the policy optimises (default: the env's engineered reward).
      env_sharding: None (one device), or ``parallel.env_batch_sharding(mesh)``: each iteration's env batch
        is split over the mesh's devices; jit ``train_step`` with the state replicated over the same mesh
        (``parallel.jit_env_parallel_step``). Results change only by floating-point reduction order.

    ``init_fn``'s ``hyperparams`` None means ``IRLHyperparams.from_config(config.irl)``.
    """
    demos = check_demos(config, env, demos)
    reward_stage = resolve_reward_stage(config, env, demos, fixed_reward, reward_stage)
    spec = expert_steps = None
    if config.is_irl:
        spec = make_discriminator(config.irl, env.observation_size, env.task_feature_indices)
        expert_steps = demo_steps(demos["padded_observations"], demos["padded_actions"], demos["padded_mask"])

    def init_fn(key: jax.Array, hyperparams: IRLHyperparams | None = None) -> TrainState:
        policy_key, value_key, bc_key, irl_key, state_key = jax.random.split(key, 5)
        policy = init_policy(config.policy, policy_key, env.observation_size, env.action_size)
        if demos is not None:
            policy, _ = warm_start_stage(config, policy, demos, bc_key)
        value = init_value(config.value, value_key, env.observation_size)
        if hyperparams is None:
            hyperparams = IRLHyperparams.from_config(config.irl)
        hyperparams = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hyperparams)
        irl = None
        if config.is_irl:
            reward = init_irl_state(config.irl, spec, irl_key, env.observation_size, env.action_size,
                                    env.episode_length, expert_steps)
            irl = IRLTrainState(
                reward=reward,
                spec=spec,
                fits_done=jnp.zeros((), jnp.int32),
                updates_since_fit=jnp.zeros((), jnp.int32),
                last_fit={name: jnp.zeros((), jnp.float32) for name in FIT_METRIC_NAMES},
            )
        return TrainState(policy=policy, value=value, iteration=jnp.zeros((), jnp.int32), key=state_key,
                          irl=irl, hyperparams=hyperparams)

    def train_step(state: TrainState, member_axis: str | None = None) -> tuple[TrainState, dict[str, jax.Array]]:
        keys = step_keys(state.key)
        trajectory, evaluation = split_evaluation(config, collect_stage(config, env, state.policy, keys.collect,
                                                                        env_sharding))
        return learn_stage(config, reward_stage, demos, state, trajectory, evaluation,
                           (keys.reward, keys.value, keys.next), member_axis)

    return init_fn, train_step


def learn_stage(
    config: TrainConfig,
    reward_stage: RewardStage,
    demos: Mapping[str, jax.Array] | None,
    state: TrainState,
    trajectory: Trajectory,
    evaluation: Trajectory | None,
    keys: tuple[jax.Array, jax.Array, jax.Array],
    member_axis: str | None = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """The iteration after its rollout: reward stage -> advantage_stage -> value_stage -> policy_stage, and
    the metrics ``make_train``'s ``train_step`` returns. Pure; ``train_step`` is ``collect_stage`` then this.

    Args:
      reward_stage: as ``make_train`` resolves it (``engineered_reward_stage`` for NPG/DAPG on the env reward).
      demos: ``check_demos``' dict, None for NPG without demos.
      trajectory, evaluation: the sampled episodes (T, N, ...) and the mean-action ones (T, E, ...) or None,
        from MJX (``collect_stage``) or from elsewhere (``experiments/reference_dapg.py``: the CPU reference env).
      keys: (reward stage key, value fit key, the next iteration's ``TrainState.key``).
    """
    reward_key, value_key, next_key = keys
    member_kwargs = {"member_axis": member_axis} if config.is_irl else {}  # the learned reward's fit schedule
    state, rewards, reward_metrics = reward_stage(state, trajectory, reward_key, **member_kwargs)
    advantages, targets = advantage_stage(config, state.value, trajectory, rewards)
    value, value_metrics = value_stage(config, state.value, trajectory, targets, value_key)
    policy, policy_metrics = policy_stage(config, state.policy, trajectory, advantages, demos, state.iteration,
                                          member_axis)
    new_state = state.replace(policy=policy, value=value, iteration=state.iteration + 1, key=next_key)
    metrics = {
        **rollout_metrics(config, trajectory, rewards),
        **evaluation_metrics(config, evaluation),
        **default_reward_metrics(),
        **reward_metrics,
        **value_metrics,
        **policy_metrics,
        "policy_kl": policy_metrics["mean_kl"],
        "value_loss": value_metrics["value_mse_after"],
    }
    metrics["nonfinite"] = nonfinite_indicator(
        trajectory, evaluation, rewards, new_state.policy, new_state.value, new_state.irl, metrics
    )
    metrics["iteration"] = state.iteration
    return new_state, metrics


def train(
    config: TrainConfig,
    env: Env,
    demos: Mapping[str, Any] | None = None,
    log_fn: Callable[[int, dict[str, float]], None] | None = None,
    initial_state: TrainState | None = None,
    fixed_reward: FixedReward | None = None,
) -> tuple[TrainState, dict[str, np.ndarray]]:
    """Host loop: ``config.iterations`` jitted steps from ``initial_state`` (default: init from ``config.seed``).

    Returns the final state and the metrics stacked over iterations ({name: (iterations,)}).
    """
    init_fn, train_step = make_train(config, env, demos, fixed_reward=fixed_reward)
    state = jax.jit(init_fn)(jax.random.PRNGKey(config.seed)) if initial_state is None else initial_state
    step_fn = jax.jit(train_step)
    history: list[dict[str, float]] = []
    for iteration in range(config.iterations):
        state, metrics = step_fn(state)
        metrics = {name: float(value) for name, value in jax.device_get(metrics).items()}
        history.append(metrics)
        if log_fn is not None:
            log_fn(iteration, metrics)
    stacked = {name: np.asarray([m[name] for m in history]) for name in history[0]} if history else {}
    return state, stacked
