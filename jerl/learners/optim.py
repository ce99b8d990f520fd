"""The learners' optimiser: Adam with global-norm clipping on one flattened vector, learning rate applied outside.

The learning rate is applied outside optax (``params - lr * update``) so that it can be a traced hyperparameter;
the clipping norm likewise is rebuilt per call (``clip_by_global_norm`` keeps no state, so the optimiser state does
not depend on it). ``optax.flatten`` runs Adam on one concatenated vector: a few kernels per step instead of a few
per leaf, which is what a small-network update on a GPU is limited by.
"""
from __future__ import annotations

import jax
import optax


def adam(max_norm=1.0) -> optax.GradientTransformation:
    """Global-norm clipping then Adam's scaling (no learning rate), on one flattened vector."""
    return optax.flatten(optax.chain(optax.clip_by_global_norm(max_norm), optax.scale_by_adam(eps=1e-8)))


@jax.named_scope("adam")
def adam_step(params, grads, opt_state, lr, max_norm):
    """One step of ``adam(max_norm)`` with the (traced) learning rate ``lr``: (params, optimiser state)."""
    updates, opt_state = adam(max_norm).update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state
