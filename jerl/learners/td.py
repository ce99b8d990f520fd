"""The TD target that every critic here regresses onto (TD3's and SAC's twin critics, the PeVFA)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def td_target(reward, terminated, gamma, next_q):
    # Time-limit truncation is not terminal: only `terminated` stops the bootstrap.
    return jax.lax.stop_gradient(reward + gamma * (1.0 - terminated.astype(jnp.float32)) * next_q)
