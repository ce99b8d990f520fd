"""How the population acts on the RL agent directly."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def genetic_soft_update(rl, rl_target, elite, tau, apply):
    """theta_RL <- tau * theta_elite + (1 - tau) * theta_RL, on the actor and its target, when ``apply``."""
    def blend(x, e):
        return jnp.where(apply, tau * e + (1.0 - tau) * x, x)
    return jax.tree.map(blend, rl, elite), jax.tree.map(blend, rl_target, elite)
