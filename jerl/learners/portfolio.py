"""CERL's portfolio (Khadka et al. 2019): several TD3 learners with different discount factors share the replay
buffer, and a UCB resource manager decides how many of the generation's exploration episodes each one plays.

What CERL's code does (``intel/cerl``, summarised in ``docs/baselines-reference.md``): 4 TD3 learners with gamma
0.9, 0.99, 0.997, 0.9995; each makes one update per frame of the generation; 10 learner rollouts per generation,
each with one learner's actor plus Gaussian noise; each learner's value is a running average of its rollout
returns (weight 0.2 on the newest) and its count the episodes it played; the score
``U_i = v'_i + c sqrt(ln sum_j n_j / n_i)`` with ``v'`` the values shifted to a minimum of 0 and divided by their
sum plus 0.1, c = 0.9; the next generation's rollouts are drawn in proportion to U (the first allocation round
robin). Here that is a learner with jerl's protocol: ``explore`` plays explorer row j with learner
``alloc[j]``'s actor, ``train`` trains all learners (vmapped) on the shared buffer, ``observe`` updates the
statistics and draws the next allocation. The ERL step sees the portfolio's best learner (highest value) as "the
RL actor": it is the policy tested and the one injected into the population (CERL copies every learner's actor
into the population every 5 generations; jerl's injection moves one actor, the best).
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from jerl.learners.td3 import TD3, TD3Params


@struct.dataclass
class PortfolioState:
    learners: Any           # TD3State stacked over the K learners
    value: jax.Array        # [K] running average of each learner's exploration returns
    count: jax.Array        # [K] exploration episodes each learner has played
    alloc: jax.Array        # [E] int32: the learner each explorer row plays this generation
    key: jax.Array

    @property
    def best(self) -> jax.Array:
        return jnp.argmax(jnp.where(self.count > 0, self.value, -jnp.inf)).astype(jnp.int32)

    def _of_best(self, tree):
        return jax.tree.map(lambda x: x[self.best], tree)

    @property
    def actor(self):
        return self._of_best(self.learners.actor)

    @property
    def shared(self):
        return self._of_best(self.learners.shared)


@dataclasses.dataclass(frozen=True)
class Portfolio:
    # Declared capabilities (jerl.learners.Learner): told the explorers' returns after each rollout; its actor is
    # the best learner's, read-only, so nothing can be soft-updated (a Config with a portfolio refuses
    # interaction.soft_update).
    observes: ClassVar[bool] = True
    soft_updated: ClassVar[tuple] = ()
    td3: TD3
    gammas: tuple
    n_explorers: int
    ucb_c: float = 0.9
    value_weight: float = 0.2      # weight of the newest return in a learner's running value

    def __post_init__(self):
        if len(self.gammas) < 2:
            raise ValueError(f"a portfolio needs at least 2 discount factors, got {self.gammas!r}")
        if self.n_explorers < 1:
            raise ValueError(f"a portfolio needs explorers to allocate (num_envs >= 1), got {self.n_explorers}")

    @property
    def k(self) -> int:
        return len(self.gammas)

    @property
    def arch(self):
        return self.td3.arch

    def _hps(self, hp: TD3Params) -> TD3Params:
        return jax.tree.map(lambda *x: jnp.stack(x), *[hp.replace(gamma=jnp.float32(g)) for g in self.gammas])

    def init(self, key, hp: TD3Params | None = None) -> PortfolioState:
        k_learners, k_run = jax.random.split(key)
        learners = jax.vmap(lambda k: self.td3.init(k, hp))(jax.random.split(k_learners, self.k))
        round_robin = jnp.arange(self.n_explorers, dtype=jnp.int32) % self.k
        zero = jnp.zeros((self.k,), jnp.float32)
        return PortfolioState(learners, zero, zero, round_robin, k_run)

    def explore(self, state: PortfolioState, obs, key, hp: TD3Params, frames=None):
        """Explorer row j: learner alloc[j]'s actor plus its Gaussian noise."""
        every = jax.vmap(lambda learner: self.td3.act(learner, obs))(state.learners)     # [K, E, A]
        a = every[state.alloc, jnp.arange(obs.shape[0])]
        return a + hp.expl_noise * jax.random.normal(key, a.shape)

    def q_value(self, state: PortfolioState, obs, action):
        return self.td3.q_value(state._of_best(state.learners), obs, action)

    def train(self, state: PortfolioState, buffer, key, num_updates, hp: TD3Params, population=None):
        """Every learner ``num_updates`` TD3 iterations (with its own discount) on the shared buffer. CERL's
        learners are private-architecture TD3 without a PeVFA or guide, so ``population`` is ignored."""
        keys = jax.random.split(key, self.k)
        learners, losses = jax.vmap(lambda learner, k, h: self.td3.train(learner, buffer, k, num_updates, h))(
            state.learners, keys, self._hps(hp))
        return state.replace(learners=learners), {name: v.mean() for name, v in losses.items()}

    def observe(self, state: PortfolioState, returns) -> PortfolioState:
        """Fold this generation's exploration returns [E] (row j played learner alloc[j]) into the values and
        counts, then draw the next allocation from the UCB scores."""
        onehot = jax.nn.one_hot(state.alloc, self.k)                        # [E, K]
        w = self.value_weight

        def fold(carry, xs):                      # running average, one episode at a time in row order
            value, count = carry
            r, oh = xs
            new = jnp.where(count == 0, r, (1 - w) * value + w * r)
            return (jnp.where(oh > 0, new, value), count + oh), None

        (value, count), _ = jax.lax.scan(fold, (state.value, state.count), (returns, onehot))
        shifted = value - jnp.min(value)
        v_norm = shifted / (jnp.sum(shifted) + 0.1)
        ucb = v_norm + self.ucb_c * jnp.sqrt(jnp.log(jnp.maximum(count.sum(), 1.0)) / jnp.maximum(count, 1.0))
        key, k_alloc = jax.random.split(state.key)
        alloc = jax.random.categorical(k_alloc, jnp.log(jnp.maximum(ucb, 1e-12)), shape=(self.n_explorers,))
        return state.replace(value=value, count=count, alloc=alloc.astype(jnp.int32), key=key)
