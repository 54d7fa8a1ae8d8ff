"""Discriminators of AIRL [Fu et al. 2018] and GAIL [Ho & Ermon 2016], as pure functions of explicit params.

AIRL's discriminator is D(s, a, s') = exp(f) / (exp(f) + pi(a|s)), so its logit is

    logit = log D - log(1 - D) = f(s, a, s') - log pi(a|s),

with one of two forms of f (selected by ``IRLConfig.reward_form``):
  * ``state_only`` (the authors' released code): f = g(s) + gamma_d * h(s') - h(s), with the reward g
    (2 x 64 ReLU) and the shaping potential h (2 x 48 ReLU), gamma_d = 1. The policy's reward is g(s).
  * ``state_action`` (as the paper writes): f = f(s, a) (2 x 63 ReLU). The policy's reward is f(s, a).
GAIL's discriminator is a plain classifier, logit = c(s, a), D = sigmoid(logit); the policy's reward is
-log(1 - D) = softplus(logit).

The reward network (g, f or c) sees the masked observation ``obs[..., reward_feature_indices]`` (see
``masks.py``). The shaping potential h sees ``obs[..., shaping_feature_indices]``: the whole observation by
default, as in the authors' code (airl_state.py ``Discriminator``: ``fitted_value_fn`` is built on ``dO`` inputs
and called on the raw ``obs_t``, ``nobs_t``; only the reward's input goes through ``visible_indices``), or the
reward's features with ``IRLConfig.mask_shaping`` (this project's form before 2026-12-21). The policy term
log pi(a|s) is computed by the caller on the full observation and stored in ``Transitions``.
Adroit episodes never terminate (they end by truncation), so s' is always a real next observation and the
shaping term needs no absorbing-state handling.

Networks are the shared ``rl.networks.MLP`` with ReLU and one output unit (PyTorch-style uniform init;
the authors' TensorFlow code used Keras' Glorot-uniform default).

Loss (both discriminators): weighted binary cross-entropy with expert label 1 and generator (policy and
noise) label 0,

    L = sum_i w_i [y_i softplus(-z_i) + (1 - y_i) softplus(z_i)] / sum_i w_i,

where z_i are logits and w_i per-sample weights (0 drops a padding slot).
"""

from __future__ import annotations

from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.masks import reward_feature_indices, select_reward_features
from mjx_irl.rl.networks import MLP

Params = Any
LogProbFn = Callable[[jax.Array, jax.Array], jax.Array]  # (obs (N, obs_size), action (N, act_size)) -> (N,)

DISCRIMINATOR_KINDS = ("airl_state_only", "airl_state_action", "gail")


@struct.dataclass
class Transitions:
    """A flat batch of transitions, as the discriminator consumes them.

    Attributes:
      obs: (N, observation_size) full observation s.
      action: (N, action_size) action a taken at s.
      next_obs: (N, observation_size) full next observation s'.
      log_prob: (N,) log pi(a|s) under the current policy (fill with ``with_log_prob``; GAIL ignores it).
      weight: (N,) float32 per-sample weight; 0 marks a padding or unused slot.
    """

    obs: jax.Array
    action: jax.Array
    next_obs: jax.Array
    log_prob: jax.Array
    weight: jax.Array


def make_transitions(obs: jax.Array, action: jax.Array, next_obs: jax.Array, weight: jax.Array | None = None) -> Transitions:
    """Flattens (..., dim) arrays (e.g. (T, num_envs, dim) rollouts) to a ``Transitions`` batch, log_prob 0."""
    obs_size, action_size = obs.shape[-1], action.shape[-1]
    obs = obs.reshape(-1, obs_size)
    n = obs.shape[0]
    weight = jnp.ones((n,), jnp.float32) if weight is None else jnp.asarray(weight, jnp.float32).reshape(n)
    return Transitions(
        obs=obs,
        action=action.reshape(n, action_size),
        next_obs=next_obs.reshape(n, obs_size),
        log_prob=jnp.zeros((n,), jnp.float32),
        weight=weight,
    )


def demo_steps(
    observations: jax.Array, actions: jax.Array, mask: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Padded demonstrations to time-major transitions, for ``make_transitions`` and the noise buffer.

    Args:
      observations: (N, H, obs_size); actions: (N, H, action_size); mask: (N, H) bool, True on real steps
        (``demos.DemoSet.padded``).
    Returns:
      obs, action, next_obs of shape (H - 1, N, dim) with s'_t = s_{t+1}, and valid (H - 1, N): step t is
      valid when step t + 1 is real, so each demo's last real step, whose s' is unknown, is dropped (the
      authors' code zero-pads that s' instead).
    """
    time_major = lambda x: jnp.swapaxes(jnp.asarray(x), 0, 1)
    observations, actions, mask = time_major(observations), time_major(actions), time_major(mask)
    return observations[:-1], actions[:-1], observations[1:], mask[1:]


def with_log_prob(batch: Transitions, log_prob_fn: LogProbFn) -> Transitions:
    """Fills ``batch.log_prob`` with log pi(a|s) of the current policy, evaluated on the full observation."""
    return batch.replace(log_prob=log_prob_fn(batch.obs, batch.action))


def concatenate_transitions(*batches: Transitions) -> Transitions:
    """Stacks batches along the sample axis."""
    return jax.tree.map(lambda *leaves: jnp.concatenate(leaves, axis=0), *batches)


@struct.dataclass
class DiscriminatorSpec:
    """The static description of a discriminator (a pytree with no leaves, so it can be a jit argument).

    Attributes:
      kind: one of ``DISCRIMINATOR_KINDS``.
      reward_feature_indices: the obs dims the reward network sees (all dims when masking is off).
      reward_network: g (state_only), f (state_action) or the classifier c (gail).
      shaping_feature_indices: the obs dims the shaping network h sees (state_only AIRL; ``()`` otherwise).
      shaping_network: h for state_only AIRL, else None.
      discount: gamma_d of the shaping term.
    """

    kind: str = struct.field(pytree_node=False)
    reward_feature_indices: tuple[int, ...] = struct.field(pytree_node=False)
    reward_network: MLP = struct.field(pytree_node=False)
    shaping_network: MLP | None = struct.field(pytree_node=False)
    discount: float = struct.field(pytree_node=False)
    shaping_feature_indices: tuple[int, ...] = struct.field(pytree_node=False, default=())


def _scalar_relu_mlp(hidden_sizes: tuple[int, ...]) -> MLP:
    """A ReLU MLP with one linear output unit (the shared ``rl.networks.MLP``)."""
    return MLP(hidden_sizes=tuple(hidden_sizes), output_size=1, activation=nn.relu)


def _apply_scalar(network: MLP, params: Params, x: jax.Array) -> jax.Array:
    """(..., in_dim) -> (...,)."""
    return network.apply(params, x)[..., 0]


def make_discriminator(
    config: IRLConfig, observation_size: int, task_feature_indices: tuple[int, ...]
) -> DiscriminatorSpec:
    """The discriminator that ``config`` selects; its reward network masked to the env's task features if the
    mask is on, its shaping network too if ``config.mask_shaping``."""
    kind = config.discriminator_kind
    hidden = {
        "airl_state_only": config.reward_hidden_sizes,
        "airl_state_action": config.state_action_hidden_sizes,
        "gail": config.gail_hidden_sizes,
    }[kind]
    reward_indices = reward_feature_indices(config.use_feature_mask, task_feature_indices, observation_size)
    shaped = kind == "airl_state_only"
    shaping_indices = reward_indices if config.mask_shaping else tuple(range(observation_size))
    return DiscriminatorSpec(
        kind=kind,
        reward_feature_indices=reward_indices,
        reward_network=_scalar_relu_mlp(hidden),
        shaping_network=_scalar_relu_mlp(config.shaping_hidden_sizes) if shaped else None,
        discount=float(config.discriminator_discount),
        shaping_feature_indices=shaping_indices if shaped else (),
    )


def _network_input(spec: DiscriminatorSpec, obs: jax.Array, action: jax.Array) -> jax.Array:
    features = select_reward_features(obs, spec.reward_feature_indices)
    if spec.kind == "airl_state_only":
        return features
    return jnp.concatenate([features, action], axis=-1)


def init_discriminator_params(spec: DiscriminatorSpec, key: jax.Array, action_size: int) -> Params:
    """Fresh params ``{"reward": ..., "shaping": ...}`` (``"shaping"`` only for state_only AIRL)."""
    reward_key, shaping_key = jax.random.split(key)
    num_features = len(spec.reward_feature_indices)
    in_dim = num_features if spec.kind == "airl_state_only" else num_features + action_size
    params = {"reward": spec.reward_network.init(reward_key, jnp.zeros((1, in_dim), jnp.float32))}
    if spec.shaping_network is not None:
        shaping_in = jnp.zeros((1, len(spec.shaping_feature_indices)), jnp.float32)
        params["shaping"] = spec.shaping_network.init(shaping_key, shaping_in)
    return params


def airl_f(spec: DiscriminatorSpec, params: Params, obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
    """AIRL's f(s, a, s'): (N,). State-only: g(s) + gamma_d h(s') - h(s); state-action: f(s, a)."""
    if spec.kind == "gail":
        raise ValueError("GAIL has no f; use discriminator_logits")
    f = _apply_scalar(spec.reward_network, params["reward"], _network_input(spec, obs, action))
    if spec.kind == "airl_state_only":
        h = lambda o: _apply_scalar(spec.shaping_network, params["shaping"],
                                    select_reward_features(o, spec.shaping_feature_indices))
        f = f + spec.discount * h(next_obs) - h(obs)
    return f


def discriminator_logits(spec: DiscriminatorSpec, params: Params, batch: Transitions) -> jax.Array:
    """log D - log(1 - D): (N,). AIRL: f(s, a, s') - log pi(a|s); GAIL: c(s, a)."""
    if spec.kind == "gail":
        return _apply_scalar(spec.reward_network, params["reward"], _network_input(spec, batch.obs, batch.action))
    return airl_f(spec, params, batch.obs, batch.action, batch.next_obs) - batch.log_prob


def binary_cross_entropy(logits: jax.Array, labels: jax.Array, weights: jax.Array) -> jax.Array:
    """Weighted mean BCE from logits: sum w [y softplus(-z) + (1-y) softplus(z)] / sum w; 0 if sum w = 0."""
    per_sample = labels * jax.nn.softplus(-logits) + (1.0 - labels) * jax.nn.softplus(logits)
    total_weight = jnp.sum(weights)
    return jnp.sum(weights * per_sample) / jnp.maximum(total_weight, jnp.finfo(jnp.float32).tiny)


def discriminator_loss(spec: DiscriminatorSpec, params: Params, expert: Transitions, generator: Transitions) -> jax.Array:
    """BCE over the union of an expert batch (label 1) and a generator batch (policy + noise, label 0): ()."""
    logits = jnp.concatenate([discriminator_logits(spec, params, expert), discriminator_logits(spec, params, generator)])
    labels = jnp.concatenate([jnp.ones_like(expert.weight), jnp.zeros_like(generator.weight)])
    weights = jnp.concatenate([expert.weight, generator.weight])
    return binary_cross_entropy(logits, labels, weights)


def weighted_accuracy(logits: jax.Array, is_expert: bool, weights: jax.Array) -> jax.Array:
    """Fraction (by weight) classified correctly: logit > 0 means "expert"; 0 if the weights sum to 0."""
    correct = (logits > 0.0) if is_expert else (logits < 0.0)
    return jnp.sum(weights * correct) / jnp.maximum(jnp.sum(weights), jnp.finfo(jnp.float32).tiny)


def unnormalized_reward(spec: DiscriminatorSpec, params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The learned reward for the policy before normalisation: (...,) for obs (..., obs_size).

    State-only AIRL: g(s) (the shaping h is dropped, as in the authors' code); state-action AIRL: f(s, a);
    GAIL: -log(1 - D(s, a)) = softplus(c(s, a)).
    """
    output = _apply_scalar(spec.reward_network, params["reward"], _network_input(spec, obs, action))
    return jax.nn.softplus(output) if spec.kind == "gail" else output
