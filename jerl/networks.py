"""The networks of the paper's MuJoCo setting (ERL-Re2 / EvoRainbow release), as Flax modules.

Sizes are arguments; the defaults are the release's. Layers use PyTorch's default initialisation
(uniform +-1/sqrt(fan_in) for weights and biases) so that the release's "output layer scaled by 0.1"
means the same thing here.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import flax.linen as nn


def torch_uniform(scale: float = 1.0):
    """PyTorch nn.Linear's default init, times ``scale``; the same law serves weights and (fan-in) biases."""
    def init(key, shape, dtype=jnp.float32, fan_in=None):
        fan_in = shape[0] if fan_in is None else fan_in
        bound = scale / jnp.sqrt(fan_in)
        return jax.random.uniform(key, shape, dtype, -bound, bound)
    return init


class Linear(nn.Module):
    features: int
    scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        fan_in = x.shape[-1]
        w = self.param("kernel", torch_uniform(self.scale), (fan_in, self.features))
        b = self.param("bias", lambda k, s: torch_uniform(self.scale)(k, s, fan_in=fan_in), (self.features,))
        return x @ w + b


class Torso(nn.Module):
    """Linear -> LayerNorm -> activation, per hidden layer."""
    hidden: Sequence[int]
    activation: Callable = jnp.tanh
    layer_norm: bool = True

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = Linear(width)(x)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=1e-6)(x)
            x = self.activation(x)
        return x


# ---- MinAtar's convolutional torso (Young & Tian 2019) ---------------------------------------------------------

class Conv(nn.Module):
    """``nn.Conv2d(in, features, kernel, stride=1, padding=0)`` on NHWC input, PyTorch's initialisation."""
    features: int
    kernel: int = 3

    @nn.compact
    def __call__(self, x):
        fan_in = self.kernel * self.kernel * x.shape[-1]
        init = torch_uniform()
        w = self.param("kernel", lambda k, s: init(k, s, fan_in=fan_in),
                       (self.kernel, self.kernel, x.shape[-1], self.features))
        b = self.param("bias", lambda k, s: init(k, s, fan_in=fan_in), (self.features,))
        batch = x.shape[:-3]
        x = x.reshape((-1,) + x.shape[-3:])
        y = jax.lax.conv_general_dilated(x, w, window_strides=(1, 1), padding="VALID",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return (y + b).reshape(batch + y.shape[1:])


class ConvTorso(nn.Module):
    """obs [..., H, W, C] -> features [..., hidden]: conv -> ReLU -> flatten -> linear -> ReLU.

    MinAtar's reference Q-network (Young & Tian 2019, ``examples/dqn.py``) is conv(16 filters, 3x3, stride 1, no
    padding) -> ReLU -> linear(128) -> ReLU -> linear(A): this torso is everything up to the 128 ReLU units (the
    shared representation of the discrete EvoRainbow), and the last linear layer is a head ``[F + 1, A]``
    (``init_head`` / ``apply_head``), the genome it evolves. Layers use PyTorch's default initialisation, as the
    reference does."""
    channels: int = 16
    hidden: int = 128

    @nn.compact
    def __call__(self, obs):
        x = nn.relu(Conv(self.channels)(obs))
        x = x.reshape(x.shape[:-3] + (-1,))
        return nn.relu(Linear(self.hidden)(x))


# ---- linear policy heads -------------------------------------------------------------------------------------
# A head is one matrix W of shape [features + 1, actions]: the last row is the bias. Keeping a head as a single
# array makes it the "genome" that CEM, GA operators and the PeVFA read, with no pytree bookkeeping.

def init_head(key, features: int, actions: int, scale: float = 1.0) -> jax.Array:
    kw, kb = jax.random.split(key)
    bound = scale / jnp.sqrt(features)
    w = jax.random.uniform(kw, (features, actions), jnp.float32, -bound, bound)
    b = jax.random.uniform(kb, (1, actions), jnp.float32, -bound, bound)
    return jnp.concatenate([w, b], axis=0)


def apply_head(head: jax.Array, features: jax.Array) -> jax.Array:
    """Pre-activation action values (logits for discrete tasks)."""
    return features @ head[:-1] + head[-1]


def twin(module_cls):
    """Two independent copies of ``module_cls`` evaluated as one batched network (parameters stacked on a
    leading axis of 2): one batched matrix product per layer instead of two, which halves the kernel launches
    that bound a small network's update on a GPU."""
    return nn.vmap(module_cls, variable_axes={"params": 0}, split_rngs={"params": True},
                   in_axes=None, out_axes=0, axis_size=2)


class _Q(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        return Linear(1, scale=0.1)(Torso(self.hidden, nn.leaky_relu)(x))[..., 0]


class TwinQ(nn.Module):
    """TD3's two critics on [s, a]: 400-300 with LayerNorm and leaky_relu, output layers scaled by 0.1."""
    hidden: Sequence[int] = (400, 300)

    @nn.compact
    def __call__(self, obs, action):
        q = twin(_Q)(tuple(self.hidden), name="twin")(jnp.concatenate([obs, action], axis=-1))
        return q[0], q[1]


class _PolicyQ(nn.Module):
    hidden: Sequence[int]
    embed: int

    @nn.compact
    def __call__(self, obs, action, head):
        rows = head.T                          # [actions, features + 1]
        z = nn.leaky_relu(Linear(self.embed)(rows))
        z = nn.leaky_relu(Linear(self.embed)(z))
        z = Linear(self.embed)(z).mean(axis=-2)            # [embed]
        z = jnp.broadcast_to(z, obs.shape[:-1] + z.shape)
        x = jnp.concatenate([obs, action, z], axis=-1)
        return Linear(1, scale=0.1)(Torso(self.hidden, nn.leaky_relu)(x))[..., 0]


class PeVFA(nn.Module):
    """Policy-extended value function (ERL-Re2): Q(s, a, W) for a linear head W.

    Each action row [w_a; b_a] of the head passes through a small MLP; the row embeddings are averaged, so the
    embedding does not depend on the order of actions, and concatenated to [s, a]. Two such Q functions (each with
    its own head encoder) form the twin.  The release reshapes the head's flat PyTorch vector into rows, which mixes
    weight and bias entries across rows; here each row is exactly one action's weights and bias.
    """
    hidden: Sequence[int] = (400, 300)
    embed: int = 64

    @nn.compact
    def __call__(self, obs, action, head):
        q = twin(_PolicyQ)(tuple(self.hidden), self.embed, name="twin")(obs, action, head)
        return q[0], q[1]
