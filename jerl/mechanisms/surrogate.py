"""Fitness surrogates and how they are used."""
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
