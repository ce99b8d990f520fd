"""How the population acts on the RL agent directly."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jerl.population import blend


def genetic_soft_update(rl, rl_target, elite, tau, apply):
    """theta_RL <- tau * theta_elite + (1 - tau) * theta_RL, on the actor and its target, when ``apply``."""
    def toward_elite(x):
        return jax.tree.map(lambda new, old: jnp.where(apply, new, old), blend(elite, x, tau), x)
    return toward_elite(rl), toward_elite(rl_target)
