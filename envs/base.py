"""The environment protocol every jerl task follows.

An environment is a pair of pure functions over an explicit state, the same shape as Brax and gymnax:
``reset(key) -> EnvState`` and ``step(state, action) -> EnvState``.  Both are jit- and vmap-safe.  There is no
auto-reset: jerl's rollout engine plays whole episodes (or H-step windows) from ``reset`` and masks what comes
after an episode ends, which is what ERL's evaluation needs.

Termination and truncation are kept apart: ``terminated`` means the MDP ended (a TD target must not bootstrap),
``truncated`` means the time limit cut the episode (a TD target must bootstrap as usual).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvState:
    inner: Any                # whatever the task needs between steps (physics state, rng, ...)
    obs: jax.Array            # observation after the last reset/step
    reward: jax.Array         # float32 scalar: reward of the last transition (0 after reset)
    terminated: jax.Array     # bool scalar: the episode ended in a terminal state
    truncated: jax.Array      # bool scalar: the episode was cut by the time limit (and did not terminate)
    t: jax.Array              # int32 scalar: steps taken in this episode
    info: dict = struct.field(default_factory=dict)  # per-step scalars for logging (positions, success, ...)

    @property
    def done(self) -> jax.Array:
        return jnp.logical_or(self.terminated, self.truncated)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Static facts about a task: shapes, bounds and the time limit."""
    name: str
    observation_shape: tuple[int, ...]
    action_size: int              # number of action dimensions (continuous) or of actions (discrete)
    episode_length: int
    discrete: bool = False
    action_low: float = -1.0      # continuous actions are boxes [low, high] in every dimension
    action_high: float = 1.0
    # A narrower dtype that holds every observation exactly (MinAtar's 0/1 planes: "uint8"), which a replay
    # buffer (and the rollout's per-step rows) may store them in; None: store them as they come.
    observation_storage: str | None = None

    @property
    def observation_size(self) -> int:
        size = 1
        for d in self.observation_shape:
            size *= d
        return size


class Env:
    """Base class: subclasses implement ``_reset`` and ``_step``; the time limit lives here, once.

    ``_reset(key) -> (inner, obs, info)``
    ``_step(inner, action) -> (inner, obs, reward, terminated, info)``
    """

    spec: EnvSpec

    def _reset(self, key: jax.Array):
        raise NotImplementedError

    def _step(self, inner: Any, action: jax.Array):
        raise NotImplementedError

    def reset(self, key: jax.Array) -> EnvState:
        inner, obs, info = self._reset(key)
        return EnvState(
            inner=inner,
            obs=jnp.asarray(obs, jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            t=jnp.zeros((), jnp.int32),
            info=info,
        )

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        if not self.spec.discrete:
            action = jnp.clip(action, self.spec.action_low, self.spec.action_high)
        inner, obs, reward, terminated, info = self._step(state.inner, action)
        t = state.t + 1
        terminated = jnp.asarray(terminated, bool)
        truncated = jnp.logical_and(t >= self.spec.episode_length, jnp.logical_not(terminated))
        return EnvState(
            inner=inner,
            obs=jnp.asarray(obs, jnp.float32),
            reward=jnp.asarray(reward, jnp.float32),
            terminated=terminated,
            truncated=truncated,
            t=t,
            info=info,
        )

    # Convenience mirrors of the spec, so ``env.action_size`` reads like Brax.
    @property
    def observation_size(self) -> int:
        return self.spec.observation_size

    @property
    def action_size(self) -> int:
        return self.spec.action_size

    @property
    def episode_length(self) -> int:
        return self.spec.episode_length
