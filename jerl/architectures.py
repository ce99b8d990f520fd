"""Individual architectures: how a policy is split into what the population shares and what each member owns.

Every policy is ``act(shared, genome, obs)``. The *genome* is what evolution searches and what the RL actor
injects or receives by soft update; ``shared`` is trained by gradient only.

* ``Shared`` (ERL-Re2, EvoRainbow): one state representation for everybody; a genome is a linear head.
* ``Private`` (ERL, CEM-RL, EvoRainbow-Exp): no shared part; a genome is a whole actor network.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp

from jerl.networks import ConvTorso, Torso, apply_head, init_head


@dataclasses.dataclass(frozen=True)
class _Architecture:
    obs_size: int
    action_size: int                     # action dimensions, or the number of actions when ``discrete``
    hidden: Sequence[int] = (400, 300)   # the state representation (shared or per actor)
    obs_shape: tuple = ()                # (H, W, C) image observations get MinAtar's conv torso; () a vector
    discrete: bool = False               # the policy is argmax over the head's outputs (its Q-values), else tanh
    channels: int = 16                   # conv filters (image observations)

    @property
    def _torso(self):
        if len(self.obs_shape) == 3:
            return ConvTorso(self.channels, self.hidden[-1])
        return Torso(tuple(self.hidden))

    def _init_torso(self, key):
        return self._torso.init(key, jnp.zeros(self.obs_shape if self.obs_shape else (self.obs_size,)))

    def _output(self, logits):
        if self.discrete:
            return jnp.argmax(logits, axis=-1).astype(jnp.int32)
        return jnp.tanh(logits)

    def outputs(self, shared, genome, obs):
        """The head's outputs before the policy reads them: Q-values (one per action) for a discrete policy,
        pre-tanh actions for a continuous one."""
        return apply_head(self.head(genome), self.genome_features(shared, genome, obs))

    def act(self, shared, genome, obs):
        return self._output(self.outputs(shared, genome, obs))


@dataclasses.dataclass(frozen=True)
class Shared(_Architecture):
    name = "shared"
    has_shared = True

    def init_shared(self, key) -> Any:
        return self._init_torso(key)

    def init_genome(self, key, scale: float = 1.0) -> jax.Array:
        return init_head(key, self.hidden[-1], self.action_size, scale)

    def features(self, shared, obs):
        return self._torso.apply(shared, obs)

    def genome_features(self, shared, genome, obs):
        """The features the genome's head reads: here the shared representation's."""
        return self.features(shared, obs)

    def head(self, genome) -> jax.Array:
        """The linear head a PeVFA reads."""
        return genome


@dataclasses.dataclass(frozen=True)
class Private(_Architecture):
    name = "private"
    has_shared = False

    def init_shared(self, key) -> Any:
        return {}

    def init_genome(self, key, scale: float = 1.0) -> Any:
        kt, kh = jax.random.split(key)
        return {"torso": self._init_torso(kt),
                "head": init_head(kh, self.hidden[-1], self.action_size, scale)}

    def features(self, shared, obs):
        raise TypeError("the private architecture has no shared features")

    def genome_features(self, shared, genome, obs):
        """The features the genome's head reads: here the genome's own torso's."""
        return self._torso.apply(genome["torso"], obs)

    def head(self, genome) -> jax.Array:
        return genome["head"]


ARCHITECTURES = {"shared": Shared, "private": Private}


def make_architecture(name: str, obs_size: int, action_size: int, hidden: Sequence[int], obs_shape: tuple = (),
                      discrete: bool = False, channels: int = 16):
    if name not in ARCHITECTURES:
        raise ValueError(f"architecture must be one of {sorted(ARCHITECTURES)}, got {name!r}")
    image = tuple(obs_shape) if len(obs_shape) == 3 else ()
    return ARCHITECTURES[name](obs_size, action_size, tuple(hidden), image, discrete, channels)
