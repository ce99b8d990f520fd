"""Fitness surrogates and how they are used (the paper's Section 3.5).

A surrogate is a value source (the RL ``critic`` Q(s, a), or the ``pevfa`` Q(s, a, W) that reads the
individual's head) applied in one of two forms: ``hstep`` (H real steps, then the value at s_H) or ``buffer``
(the mean value of the individual's actions on states drawn from the replay buffer, no steps at all)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def generation_control(key, theta) -> jax.Array:
    """One coin per generation: True = use the surrogate. ``theta`` is the probability of the REAL evaluation
    (the release's convention), so the surrogate is used with probability 1 - theta."""
    return jax.random.uniform(key) >= theta


def hstep_bootstrap(discounted, bootstrap_q, ended, gamma, horizon) -> jax.Array:
    """Critic (H-step bootstrap): sum_{t<H} gamma^t r_t + gamma^H Q(s_H, pi(s_H)), with no bootstrap term for an
    episode that ended inside the window."""
    return discounted + jnp.where(ended, 0.0, gamma ** horizon * bootstrap_q)


def buffer_fitness(value, genomes, states) -> jax.Array:
    """Critic/PeVFA (Buffer): per individual, mean_j value(genome_i, s_j) over buffer states ``states`` [k, ...].
    ``value(genome, obs [k, ...]) -> [k]`` (vmapped here over the stacked ``genomes``)."""
    return jax.vmap(lambda g: jnp.mean(value(g, states)))(genomes)


def top_k_mask(fitness, fraction) -> jax.Array:
    """Experience Filter: True for the individuals ranked in the top ``ceil(fraction * N)`` by fitness (ties by
    index). ``fraction`` may be traced; 1 keeps everybody."""
    n = fitness.shape[0]
    order = jnp.argsort(-fitness, stable=True)
    rank = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    return rank < jnp.ceil(fraction * n - 1e-6)
