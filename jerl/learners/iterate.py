"""The learners' inner loop: a traced number of gradient iterations, each on a fresh uniform batch."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jerl.replay import ReplayState, replay_sample


def mean_over_updates(update, state, buffer: ReplayState, key, num_updates, batch_size: int, zero: dict):
    """Run ``update(state, batch, key) -> (state, metrics)`` ``num_updates`` times (a traced count: a
    ``fori_loop`` bound, so a vmap over runs with different counts compiles once). Iteration i draws
    ``k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))``. Returns the state and the mean of each
    metric over the iterations (``zero``'s values when there were none)."""
    def body(i, carry):
        state, sums = carry
        k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))
        state, m = update(state, replay_sample(buffer, k_batch, batch_size), k_update)
        return state, jax.tree.map(jnp.add, sums, m)

    with jax.named_scope("learner_updates"):      # names the update loop in profiles and HLO
        state, sums = jax.lax.fori_loop(0, num_updates, body, (state, zero))
    n = jnp.maximum(num_updates, 1).astype(jnp.float32)
    return state, {k: v / n for k, v in sums.items()}
