"""Value-function baseline: mjrl's ``MLPBaseline`` (``mjrl/baselines/mlp_baseline.py``).

We use mjrl's baseline rather than the paper's generic "small MLP" because it is what the released DAPG
code trains with (``hand_dapg/dapg/examples/job_script.py``): a 2 x 128 ReLU MLP on the features

  phi(o, t) = [clip(o, -10, 10) / 10,  t/1000, (t/1000)^2, (t/1000)^3, (t/1000)^4]

where t is the step index within the episode (``Trajectory.step``). It is regressed onto the return targets
with Adam (PyTorch-style coupled L2: g <- g + weight_decay * theta before the Adam moments), for
``epochs`` passes of shuffled minibatches per iteration.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn
from flax import struct

from mjx_irl.rl.networks import MLP


@dataclasses.dataclass(frozen=True)
class ValueConfig:
    hidden_sizes: tuple[int, ...] = (128, 128)  # mjrl MLPBaseline (used by hand_dapg job_script.py)
    learning_rate: float = 1e-3  # DAPG paper (Rajeswaran et al. 2018); hand_dapg dapg.txt vf_learn_rate
    batch_size: int = 64  # DAPG paper; hand_dapg dapg.txt vf_batch_size
    epochs: int = 2  # DAPG paper; hand_dapg dapg.txt vf_epochs
    weight_decay: float = 1e-3  # hand_dapg job_script.py: MLPBaseline(reg_coef=1e-3), torch Adam weight_decay
    obs_clip: float = 10.0  # mjrl MLPBaseline._features: clip(o, -10, 10) / 10
    time_scale: float = 1000.0  # mjrl MLPBaseline._features: arange(T) / 1000
    num_time_features: int = 4  # mjrl MLPBaseline._features: powers 1..4 of the scaled time


@struct.dataclass
class ValueState:
    """Attributes: params (flax params of the value MLP); opt_state (Adam state, persists across iterations
    like mjrl's baseline optimiser)."""

    params: Any
    opt_state: Any


def _network(config: ValueConfig) -> MLP:
    return MLP(hidden_sizes=config.hidden_sizes, output_size=1, activation=nn.relu)


def value_optimizer(config: ValueConfig) -> optax.GradientTransformation:
    """Adam with PyTorch-style (coupled) weight decay, as torch.optim.Adam(weight_decay=...)."""
    return optax.chain(optax.add_decayed_weights(config.weight_decay), optax.adam(config.learning_rate))


def value_features(config: ValueConfig, obs: jax.Array, step: jax.Array) -> jax.Array:
    """obs (..., obs_dim), step (...) int -> features (..., obs_dim + num_time_features) float32."""
    clipped = jnp.clip(jnp.asarray(obs, jnp.float32), -config.obs_clip, config.obs_clip) / config.obs_clip
    time = jnp.asarray(step, jnp.float32)[..., None] / config.time_scale
    powers = jnp.arange(1, config.num_time_features + 1, dtype=jnp.float32)
    return jnp.concatenate([clipped, time**powers], axis=-1)


def init_value(config: ValueConfig, key: jax.Array, observation_size: int) -> ValueState:
    features = jnp.zeros((observation_size + config.num_time_features,), jnp.float32)
    params = _network(config).init(key, features)["params"]
    return ValueState(params=params, opt_state=value_optimizer(config).init(params))


def predict_value(config: ValueConfig, params: Any, obs: jax.Array, step: jax.Array) -> jax.Array:
    """V(obs, step): obs (..., obs_dim), step (...) -> (...)."""
    return _network(config).apply({"params": params}, value_features(config, obs, step))[..., 0]


def fit_value(
    config: ValueConfig,
    state: ValueState,
    obs: jax.Array,
    step: jax.Array,
    targets: jax.Array,
    key: jax.Array,
) -> tuple[ValueState, dict[str, jax.Array]]:
    """Regress V onto ``targets`` by minibatch Adam on the mean squared error.

    Args:
      obs: (B, obs_dim); step: (B,) step indices; targets: (B,) return targets.
    Each epoch visits floor(B / batch_size) disjoint minibatches of a fresh permutation (the remainder of a
    permutation is skipped; mjrl skips one more minibatch per epoch, an off-by-one we don't copy).

    Returns:
      the new state and {"value_mse_before", "value_mse_after"}: mean squared error on all B samples.
    """
    features = value_features(config, obs, step)
    targets = jnp.asarray(targets, jnp.float32)
    num_samples = features.shape[0]
    num_batches = num_samples // config.batch_size
    if num_batches < 1:
        raise ValueError(f"need at least batch_size={config.batch_size} samples, got {num_samples}")
    optimizer = value_optimizer(config)
    network = _network(config)

    def mse(params, x, y):
        return jnp.mean((network.apply({"params": params}, x)[:, 0] - y) ** 2)

    def epoch_batches(epoch_key):
        order = jax.random.permutation(epoch_key, num_samples)[: num_batches * config.batch_size]
        return order.reshape(num_batches, config.batch_size)

    batches = jax.vmap(epoch_batches)(jax.random.split(key, config.epochs)).reshape(-1, config.batch_size)

    def update(carry, batch_index):
        params, opt_state = carry
        grads = jax.grad(mse)(params, features[batch_index], targets[batch_index])
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), None

    mse_before = mse(state.params, features, targets)
    (params, opt_state), _ = jax.lax.scan(update, (state.params, state.opt_state), batches)
    metrics = {"value_mse_before": mse_before, "value_mse_after": mse(params, features, targets)}
    return ValueState(params=params, opt_state=opt_state), metrics
