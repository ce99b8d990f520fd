"""How the population acts on the RL agent directly."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jerl.population import blend


def genetic_soft_update(rl, elite, tau, apply):
    """theta_RL <- tau * theta_elite + (1 - tau) * theta_RL when ``apply`` (the caller applies it to the actor and
    to its target network, where the learner keeps one)."""
    return jax.tree.map(lambda new, old: jnp.where(apply, new, old), blend(elite, rl, tau), rl)
