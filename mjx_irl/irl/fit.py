"""Discriminator training (one "fit") and the schedule of policy updates per fit.

A fit runs ``minibatches_per_fit`` Adam steps (lr 1e-3) on the BCE of ``discriminator.py``. Minibatch k
draws ``expert_minibatch_size`` (256) expert samples and ``policy_minibatch_size`` (256) generator samples
(from the pool of policy and valid noise samples, so noise makes up about omega of them), each without
replacement among the weight > 0 samples (the authors draw with replacement). Early stop, as in the authors'
code: minibatch k's loss L_k is computed first; once some L_k < ``loss_threshold`` (0.01, the issue's value;
the authors' code uses 3.5) no further update is applied:

    done_k = done_{k-1} or L_k < threshold;   theta_k = theta_{k-1} - Adam(grad L_k)  if not done_k
                                              theta_k = theta_{k-1}                    otherwise.

Under ``jit`` this is a fixed-length ``lax.scan`` whose ``done`` flag masks the updates (the remaining
steps still compute their gradients). Minibatch k's key is ``fold_in(key, k)``, so a fit's first k
minibatches do not depend on ``minibatches_per_fit``. Not reproduced: the authors' ``GeneralizingCheckpoint``,
which reloads an older saved discriminator when a fit stops within its first 10 minibatches.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_irl.irl.config import IRLConfig
from mjx_irl.irl.discriminator import (
    DiscriminatorSpec,
    Params,
    Transitions,
    concatenate_transitions,
    discriminator_logits,
    discriminator_loss,
    weighted_accuracy,
)


@struct.dataclass
class FitMetrics:
    """Attributes (all ()):
    loss: mean minibatch loss over the minibatches evaluated before the stop (the stopping one included).
    final_loss: the last evaluated minibatch loss.
    num_updates: int32, Adam steps applied.
    expert_accuracy, policy_accuracy, noise_accuracy: weighted fraction classified correctly (logit > 0
      = expert) over the whole expert / policy / noise sets after the fit; noise_accuracy is 0 when there
      are no valid noise samples.
    """

    loss: jax.Array
    final_loss: jax.Array
    num_updates: jax.Array
    expert_accuracy: jax.Array
    policy_accuracy: jax.Array
    noise_accuracy: jax.Array


def make_discriminator_optimizer(config: IRLConfig) -> optax.GradientTransformation:
    """Adam with the configured learning rate (the optimiser state lives in ``IRLState``)."""
    return optax.adam(config.discriminator_lr)


def sample_minibatch(key: jax.Array, batch: Transitions, size: int) -> Transitions:
    """``min(size, N)`` samples of ``batch`` (N,) drawn uniformly without replacement among weight > 0 ones
    (Gumbel top-k); if fewer are valid, the surplus picks keep their weight 0 and so drop out of the loss."""
    num = batch.weight.shape[0]
    scores = jnp.where(batch.weight > 0.0, jax.random.gumbel(key, (num,)), -jnp.inf)
    _, index = jax.lax.top_k(scores, min(size, num))
    return jax.tree.map(lambda x: x[index], batch)


def fit_discriminator(
    config: IRLConfig,
    spec: DiscriminatorSpec,
    params: Params,
    optimizer_state: optax.OptState,
    key: jax.Array,
    expert: Transitions,
    policy: Transitions,
    noise: Transitions | None = None,
) -> tuple[Params, optax.OptState, FitMetrics]:
    """One discriminator fit (see the module docstring). ``expert``, ``policy`` and ``noise`` must carry
    log pi(a|s) of the current policy (``with_log_prob``); ``noise`` None means no noise samples."""
    optimizer = make_discriminator_optimizer(config)
    generator = policy if noise is None else concatenate_transitions(policy, noise)

    def minibatch_step(carry, index):
        params, optimizer_state, done, loss_sum, num_evaluated, final_loss, num_updates = carry
        expert_key, generator_key = jax.random.split(jax.random.fold_in(key, index))
        expert_batch = sample_minibatch(expert_key, expert, config.expert_minibatch_size)
        generator_batch = sample_minibatch(generator_key, generator, config.policy_minibatch_size)
        loss, grads = jax.value_and_grad(lambda p: discriminator_loss(spec, p, expert_batch, generator_batch))(params)
        evaluated = ~done
        done = done | (loss < config.loss_threshold)
        apply = ~done
        updates, new_optimizer_state = optimizer.update(grads, optimizer_state, params)
        keep_if_done = lambda new, old: jax.tree.map(lambda n, o: jnp.where(apply, n, o), new, old)
        params = keep_if_done(optax.apply_updates(params, updates), params)
        optimizer_state = keep_if_done(new_optimizer_state, optimizer_state)
        carry = (
            params,
            optimizer_state,
            done,
            loss_sum + jnp.where(evaluated, loss, 0.0),
            num_evaluated + evaluated.astype(jnp.int32),
            jnp.where(evaluated, loss, final_loss),
            num_updates + apply.astype(jnp.int32),
        )
        return carry, None

    zero_i, zero_f = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
    init = (params, optimizer_state, jnp.zeros((), bool), zero_f, zero_i, zero_f, zero_i)
    (params, optimizer_state, _, loss_sum, num_evaluated, final_loss, num_updates), _ = jax.lax.scan(
        minibatch_step, init, jnp.arange(config.minibatches_per_fit)
    )

    accuracy = lambda batch, is_expert: weighted_accuracy(discriminator_logits(spec, params, batch), is_expert, batch.weight)
    metrics = FitMetrics(
        loss=loss_sum / jnp.maximum(num_evaluated, 1),
        final_loss=final_loss,
        num_updates=num_updates,
        expert_accuracy=accuracy(expert, True),
        policy_accuracy=accuracy(policy, False),
        noise_accuracy=zero_f if noise is None else accuracy(noise, False),
    )
    return params, optimizer_state, metrics


def policy_updates_per_fit(config: IRLConfig, iteration: jax.Array | int) -> jax.Array:
    """Policy updates per discriminator fit, ramping linearly from ``min_policy_updates`` (1) to
    ``max_policy_updates`` (4) over the first ``policy_update_ramp_iterations`` (150) iterations:

        n(i) = n_min + floor((n_max - n_min) * min(max(i, 0), I) / I)

    (the authors' ``int((1 - i/I) n_min + (i/I) n_max)``, in exact integer arithmetic). () int32.
    """
    ramp = config.policy_update_ramp_iterations
    step = jnp.clip(jnp.asarray(iteration, jnp.int32), 0, ramp)
    return config.min_policy_updates + ((config.max_policy_updates - config.min_policy_updates) * step) // ramp
