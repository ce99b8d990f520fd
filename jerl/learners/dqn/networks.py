"""MinAtar's Q-network (Young & Tian 2019, ``examples/dqn.py``), split for jerl's shared architecture.

The reference network is conv(16 filters, 3x3, stride 1, no padding) -> ReLU -> linear(128) -> ReLU -> linear(A).
Here everything up to the 128 ReLU units is the *shared representation* (``ConvTorso``) and the last linear layer
is a head ``[F + 1, A]`` (``jerl.networks.init_head`` / ``apply_head``), the genome the discrete EvoRainbow
evolves. Layers use PyTorch's default initialisation (uniform +-1/sqrt(fan_in) for weights and biases, which is
what ``nn.Conv2d`` and ``nn.Linear`` draw), as the reference does.
"""
from __future__ import annotations

# The torso lives with the other networks (the architectures build it for image observations too).
from jerl.networks import Conv, ConvTorso  # noqa: F401
