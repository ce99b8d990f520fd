"""Genomes as flat vectors. Every EA works on a flat matrix [N, D] (one row per individual, the order of
``jax.flatten_util.ravel_pytree``); the step turns a row back into the network's parameters with the
``unravel`` function that ``flatten`` returns for the architecture's template genome."""

from __future__ import annotations

from typing import Any, Callable

import jax
from jax.flatten_util import ravel_pytree


def flatten(tree: Any) -> tuple[jax.Array, Callable[[jax.Array], Any]]:
    """One individual -> (flat vector, the function mapping such a vector back)."""
    return ravel_pytree(tree)


@jax.named_scope("blend")
def blend(a: Any, b: Any, tau) -> Any:
    """tau * a + (1 - tau) * b leafwise (soft target update when tau is small; the genetic soft update)."""
    return jax.tree.map(lambda x, y: tau * x + (1 - tau) * y, a, b)
