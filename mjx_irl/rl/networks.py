"""Plain MLP network description shared by the policy and the value function.

Initialisation follows PyTorch's ``nn.Linear`` default (what mjrl's networks use): weights and biases
both drawn from U(-1/sqrt(fan_in), 1/sqrt(fan_in)). mjrl then scales the policy's last layer by 1e-2
(``mjrl/policies/gaussian_mlp.py``) so that the initial mean action is close to zero; ``last_layer_scale``
reproduces that.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn


def torch_linear_init(fan_in: int, scale: float = 1.0) -> Callable[..., jax.Array]:
    """Initializer drawing from U(-scale / sqrt(fan_in), scale / sqrt(fan_in)) (PyTorch ``nn.Linear``)."""
    bound = scale / jnp.sqrt(float(fan_in))

    def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, minval=-bound, maxval=bound)

    return init


class MLP(nn.Module):
    """Fully connected network; layers are named ``fc0, fc1, ...`` (matching the npz export).

    Attributes:
      hidden_sizes: widths of the hidden layers.
      output_size: width of the linear output layer.
      activation: non-linearity after every hidden layer.
      last_layer_scale: factor applied to the output layer's initial weights and bias.
    """

    hidden_sizes: Sequence[int]
    output_size: int
    activation: Callable[[jax.Array], jax.Array] = nn.tanh
    last_layer_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """x: (..., in_size) -> (..., output_size)."""
        sizes = (*self.hidden_sizes, self.output_size)
        for index, size in enumerate(sizes):
            is_last = index == len(sizes) - 1
            init = torch_linear_init(x.shape[-1], self.last_layer_scale if is_last else 1.0)
            x = nn.Dense(size, kernel_init=init, bias_init=init, name=f"fc{index}")(x)
            if not is_last:
                x = self.activation(x)
        return x
