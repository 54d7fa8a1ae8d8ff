"""Gaussian MLP policy with a state-independent log-std, as mjrl's ``MLP`` (``mjrl/policies/gaussian_mlp.py``).

Forward pass (all float32, as in the README of ``shared/reference/dapg_policies``)::

  h0   = (o - in_shift) / (in_scale + 1e-8)
  h_i  = tanh(h_{i-1} W_{i-1} + b_{i-1})          for the hidden layers
  mu(o) = (h_L W_L + b_L) * out_scale + out_shift
  pi(a | o) = N(a; mu(o), diag(exp(log_std))^2)

The in/out transforms are data statistics (set by behaviour cloning), not trained parameters; only
``trainable`` (network weights and ``log_std``) is touched by the policy optimisers.

The npz export (``save_policy_npz`` / ``load_policy_npz``) is exactly the layout of the released DAPG
experts: ``fc{i}/W`` (in, out), ``fc{i}/b``, ``in_shift``, ``in_scale``, ``out_shift``, ``out_scale``,
``log_std`` (all float32), ``activation`` (unicode scalar ``'tanh'``) and ``layer_sizes`` (int64).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn
from flax import struct

from mjx_irl.rl.networks import MLP

# Added to in_scale before dividing, exactly as in the released experts' forward pass (README, mjrl of 2019).
IN_SCALE_EPS = 1e-8


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    hidden_sizes: tuple[int, ...] = (32, 32)  # DAPG paper (Rajeswaran et al. 2018); hand_dapg dapg.txt policy_size
    init_log_std: float = 0.0  # mjrl MLP default (gaussian_mlp.py, init_log_std=0)
    min_log_std: float = -3.0  # mjrl MLP default (gaussian_mlp.py, min_log_std=-3)
    last_layer_scale: float = 1e-2  # mjrl gaussian_mlp.py scales the last layer's init by 1e-2


@struct.dataclass
class PolicyTransform:
    """Fixed affine input/output transforms (mjrl ``set_transformations``).

    Attributes:
      in_shift, in_scale: (obs_dim,) float32.
      out_shift, out_scale: (act_dim,) float32.
    """

    in_shift: jax.Array
    in_scale: jax.Array
    out_shift: jax.Array
    out_scale: jax.Array


@struct.dataclass
class PolicyParams:
    """Attributes:
    trainable: {"network": flax params {"fc0": {"kernel" (in, out), "bias" (out,)}, ...},
                "log_std": (act_dim,) float32}.
    transform: the fixed in/out transforms.
    """

    trainable: dict[str, Any]
    transform: PolicyTransform


def _network_of(params: PolicyParams) -> MLP:
    """The tanh MLP whose layer widths are those of ``params`` (static shapes, so fine under jit/vmap)."""
    layers = params.trainable["network"]
    num_layers = len(layers)
    hidden = tuple(int(layers[f"fc{i}"]["kernel"].shape[-1]) for i in range(num_layers - 1))
    output_size = int(layers[f"fc{num_layers - 1}"]["kernel"].shape[-1])
    return MLP(hidden_sizes=hidden, output_size=output_size, activation=nn.tanh)


def init_policy(config: PolicyConfig, key: jax.Array, observation_size: int, action_size: int) -> PolicyParams:
    """Fresh policy with identity transforms (mjrl's initial ``in_shift = 0, in_scale = 1``, ...)."""
    module = MLP(
        hidden_sizes=config.hidden_sizes,
        output_size=action_size,
        activation=nn.tanh,
        last_layer_scale=config.last_layer_scale,
    )
    network = module.init(key, jnp.zeros((observation_size,), jnp.float32))["params"]
    log_std = jnp.maximum(jnp.full((action_size,), config.init_log_std, jnp.float32), config.min_log_std)
    transform = PolicyTransform(
        in_shift=jnp.zeros((observation_size,), jnp.float32),
        in_scale=jnp.ones((observation_size,), jnp.float32),
        out_shift=jnp.zeros((action_size,), jnp.float32),
        out_scale=jnp.ones((action_size,), jnp.float32),
    )
    return PolicyParams(trainable={"network": network, "log_std": log_std}, transform=transform)


def policy_sizes(params: PolicyParams) -> tuple[int, int]:
    """(observation size, action size) the policy maps between, read from its input and output transforms."""
    return int(params.transform.in_shift.shape[0]), int(params.transform.out_shift.shape[0])


def mean_action(params: PolicyParams, obs: jax.Array) -> jax.Array:
    """obs (..., obs_dim) -> mu(obs) (..., act_dim) float32."""
    t = params.transform
    hidden = (jnp.asarray(obs, jnp.float32) - t.in_shift) / (t.in_scale + jnp.float32(IN_SCALE_EPS))
    out = _network_of(params).apply({"params": params.trainable["network"]}, hidden)
    return out * t.out_scale + t.out_shift


def sample_action(params: PolicyParams, obs: jax.Array, key: jax.Array) -> jax.Array:
    """a = mu(obs) + exp(log_std) * eps, eps ~ N(0, I); obs (..., obs_dim) -> (..., act_dim). Not clipped."""
    mean = mean_action(params, obs)
    noise = jax.random.normal(key, mean.shape, mean.dtype)
    return mean + jnp.exp(params.trainable["log_std"]) * noise


def log_prob(params: PolicyParams, obs: jax.Array, act: jax.Array) -> jax.Array:
    """log pi(act | obs) of the diagonal Gaussian; obs (..., obs_dim), act (..., act_dim) -> (...).

    log pi = -1/2 sum_d ((a_d - mu_d) / sigma_d)^2 - sum_d log sigma_d - d/2 log(2 pi).
    """
    log_std = params.trainable["log_std"]
    z = (act - mean_action(params, obs)) * jnp.exp(-log_std)
    action_size = log_std.shape[-1]
    return -0.5 * jnp.sum(z**2, axis=-1) - jnp.sum(log_std) - 0.5 * action_size * jnp.log(2.0 * jnp.pi)


def mean_kl(params_old: PolicyParams, params_new: PolicyParams, obs: jax.Array) -> jax.Array:
    """Mean over the batch of KL(pi_old(.|o) || pi_new(.|o)) (closed form, as mjrl ``kl_divergence``).

    KL = sum_d [ log sigma_new - log sigma_old + (sigma_old^2 + (mu_old - mu_new)^2) / (2 sigma_new^2) - 1/2 ].
    obs: (B, obs_dim) (any leading dims) -> () float32.
    """
    log_std_old = params_old.trainable["log_std"]
    log_std_new = params_new.trainable["log_std"]
    mean_diff = mean_action(params_old, obs) - mean_action(params_new, obs)
    var_new = jnp.exp(2.0 * log_std_new)
    per_dim = log_std_new - log_std_old + (jnp.exp(2.0 * log_std_old) + mean_diff**2) / (2.0 * var_new) - 0.5
    return jnp.mean(jnp.sum(per_dim, axis=-1))


def with_log_std(params: PolicyParams, std: float | jax.Array) -> PolicyParams:
    """The same policy with log_std = log(std) in every dim (``std``: a scalar or (act_dim,))."""
    log_std = params.trainable["log_std"]
    new = jnp.broadcast_to(jnp.log(jnp.asarray(std, log_std.dtype)), log_std.shape)
    return params.replace(trainable={**params.trainable, "log_std": new})


def clip_log_std(params: PolicyParams, min_log_std: float | jax.Array) -> PolicyParams:
    """Floor log_std at ``min_log_std`` (mjrl clamps it whenever parameters are set)."""
    log_std = jnp.maximum(params.trainable["log_std"], min_log_std)
    return params.replace(trainable={**params.trainable, "log_std": log_std})


def policy_to_numpy(params: PolicyParams) -> dict[str, np.ndarray]:
    """The npz layout of the DAPG experts (see module docstring); params must be unbatched."""
    layers = params.trainable["network"]
    num_layers = len(layers)
    arrays: dict[str, np.ndarray] = {}
    for i in range(num_layers):
        arrays[f"fc{i}/W"] = np.asarray(layers[f"fc{i}"]["kernel"], np.float32)
        arrays[f"fc{i}/b"] = np.asarray(layers[f"fc{i}"]["bias"], np.float32)
    t = params.transform
    for name in ("in_shift", "in_scale", "out_shift", "out_scale"):
        arrays[name] = np.asarray(getattr(t, name), np.float32)
    arrays["log_std"] = np.asarray(params.trainable["log_std"], np.float32)
    arrays["activation"] = np.array("tanh")
    sizes = [arrays["fc0/W"].shape[0]] + [arrays[f"fc{i}/W"].shape[1] for i in range(num_layers)]
    arrays["layer_sizes"] = np.asarray(sizes, np.int64)
    return arrays


def policy_from_numpy(arrays: Mapping[str, np.ndarray]) -> PolicyParams:
    """Inverse of ``policy_to_numpy``; accepts the released DAPG expert files."""
    activation = str(np.asarray(arrays["activation"]))
    if activation != "tanh":
        raise ValueError(f"only tanh policies are supported, got activation={activation!r}")
    num_layers = len(np.asarray(arrays["layer_sizes"])) - 1
    network = {
        f"fc{i}": {
            "kernel": jnp.asarray(arrays[f"fc{i}/W"], jnp.float32),
            "bias": jnp.asarray(arrays[f"fc{i}/b"], jnp.float32),
        }
        for i in range(num_layers)
    }
    transform = PolicyTransform(
        **{name: jnp.asarray(arrays[name], jnp.float32) for name in ("in_shift", "in_scale", "out_shift", "out_scale")}
    )
    log_std = jnp.asarray(arrays["log_std"], jnp.float32)
    return PolicyParams(trainable={"network": network, "log_std": log_std}, transform=transform)


def save_policy_npz(params: PolicyParams, path: str | os.PathLike) -> None:
    """Write the policy in the DAPG-expert npz layout (no pickled objects)."""
    np.savez(path, **policy_to_numpy(params))


def load_policy_npz(path: str | os.PathLike) -> PolicyParams:
    """Read a policy written by ``save_policy_npz`` or a released DAPG expert (``allow_pickle=False``)."""
    with np.load(path, allow_pickle=False) as data:
        return policy_from_numpy({key: data[key] for key in data.files})
