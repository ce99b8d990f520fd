"""RL -> population: the RL actor takes the worst slot, and its copy is what evolution sees there next time."""
from __future__ import annotations

import jax.numpy as jnp


def place_rl(samples, rl_flat, slot):
    """Overwrite the EA's sample in ``slot`` (-1 = none) with the RL genome, so the EA update sees the RL copy."""
    here = (jnp.arange(samples.shape[0]) == slot)[:, None]
    return jnp.where(here, rl_flat[None, :], samples)


def worst_slot(fitness, inject_now):
    """The slot the RL actor is injected into next generation, or -1."""
    return jnp.where(inject_now, jnp.argmin(fitness), -1).astype(jnp.int32)
