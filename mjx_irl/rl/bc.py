"""Behaviour-cloning warm start (mjrl ``algos/behavior_cloning.py`` with ``loss_type='MSE'``, as called by
``hand_dapg/dapg/examples/job_script.py``).

First the policy's transforms are set from the demonstrations (mjrl ``BC.compute_transformations``):
in_shift, in_scale = mean, std of the demo observations; with ``set_action_transform`` also
out_shift, out_scale = mean, std of the demo actions and log_std = log(out_scale + 1e-12)
(``set_variance_with_data``). The released DAPG door expert's transforms equal these statistics of the
25 human door demos to ~1e-5, so this is what produced it. Then, per epoch, floor(M / batch_size) Adam
steps on

  L(theta) = mean_{j in batch} || mu_theta(s*_j) - a*_j ||^2 / act_dim

over minibatches drawn with replacement (mjrl ``np.random.choice``). Only the network weights move; the
MSE does not depend on log_std.

``exploration_std`` replaces that data log_std by log(exploration_std) in every dim, for a clone whose
behaviour does not survive the demo actions' spread as per-step noise (relocate: no sampled episode
succeeds at a std of 0.02 or more, a quarter at 0.01; experiments/RESULTS.md, 2026-12-18). A std below
exp(``PolicyConfig.min_log_std``) needs that floor lowered too, or the warm start's floor raises it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import optax

from mjx_irl.rl.policy import PolicyParams, PolicyTransform, mean_action, with_log_std


@dataclasses.dataclass(frozen=True)
class BCConfig:
    epochs: int = 5  # DAPG paper (Rajeswaran et al. 2018); hand_dapg dapg.txt bc_epochs (pen: 1, caller's choice)
    batch_size: int = 32  # hand_dapg dapg.txt bc_batch_size
    learning_rate: float = 1e-3  # hand_dapg dapg.txt bc_learn_rate
    set_action_transform: bool = True  # hand_dapg job_script.py: out_shift/out_scale and log_std from demo actions
    # None: keep the log_std above (hand_dapg); a number: the clone's std in every action dim (module docstring)
    exploration_std: float | None = None

    def __post_init__(self):
        if self.exploration_std is not None and not (math.isfinite(self.exploration_std) and self.exploration_std > 0):
            raise ValueError(f"exploration_std must be finite and > 0 (or None), got {self.exploration_std}")


def demo_transform(
    observations: jax.Array, actions: jax.Array, base: PolicyTransform, set_action_transform: bool
) -> PolicyTransform:
    """Transforms from demo statistics; observations (M, obs_dim), actions (M, act_dim)."""
    transform = base.replace(in_shift=jnp.mean(observations, axis=0), in_scale=jnp.std(observations, axis=0))
    if set_action_transform:
        transform = transform.replace(out_shift=jnp.mean(actions, axis=0), out_scale=jnp.std(actions, axis=0))
    return transform


def bc_loss(params: PolicyParams, observations: jax.Array, actions: jax.Array) -> jax.Array:
    """Mean squared error of the mean action (torch MSELoss: mean over samples and action dims)."""
    return jnp.mean((mean_action(params, observations) - actions) ** 2)


def behavior_cloning(
    config: BCConfig,
    params: PolicyParams,
    observations: jax.Array,
    actions: jax.Array,
    key: jax.Array,
) -> tuple[PolicyParams, dict[str, jax.Array]]:
    """Set the transforms from the demos and fit the mean action by minibatch Adam (module docstring).

    Args:
      observations: (M, obs_dim) float32 demo observations; actions: (M, act_dim) demo actions.

    Returns:
      the cloned params (log_std not floored; see ``policy.clip_log_std``) and
      {"bc_loss_before", "bc_loss_after"} (MSE on all M pairs, after the transforms are set).
    """
    observations = jnp.asarray(observations, jnp.float32)
    actions = jnp.asarray(actions, jnp.float32)
    num_samples = observations.shape[0]
    num_batches = num_samples // config.batch_size
    if num_batches < 1:
        raise ValueError(f"need at least batch_size={config.batch_size} demo pairs, got {num_samples}")

    transform = demo_transform(observations, actions, params.transform, config.set_action_transform)
    trainable = dict(params.trainable)
    if config.set_action_transform:
        trainable["log_std"] = jnp.log(transform.out_scale + 1e-12)
    params = params.replace(trainable=trainable, transform=transform)
    if config.exploration_std is not None:
        params = with_log_std(params, config.exploration_std)

    optimizer = optax.adam(config.learning_rate)

    def network_loss(network, batch_index):
        candidate = params.replace(trainable={**params.trainable, "network": network})
        return bc_loss(candidate, observations[batch_index], actions[batch_index])

    def update(carry, batch_key):
        network, opt_state = carry
        batch_index = jax.random.randint(batch_key, (config.batch_size,), 0, num_samples)
        grads = jax.grad(network_loss)(network, batch_index)
        updates, opt_state = optimizer.update(grads, opt_state, network)
        return (optax.apply_updates(network, updates), opt_state), None

    network = params.trainable["network"]
    batch_keys = jax.random.split(key, config.epochs * num_batches)
    (network, _), _ = jax.lax.scan(update, (network, optimizer.init(network)), batch_keys)
    cloned = params.replace(trainable={**params.trainable, "network": network})
    metrics = {
        "bc_loss_before": bc_loss(params, observations, actions),
        "bc_loss_after": bc_loss(cloned, observations, actions),
    }
    return cloned, metrics
