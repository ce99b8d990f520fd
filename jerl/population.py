"""Populations as stacked pytrees: leading axis of every leaf = individual."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree


def stack(trees: Sequence[Any]) -> Any:
    if len(trees) == 0:
        raise ValueError("stack needs at least one tree")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def size(tree: Any) -> int:
    sizes = {jnp.shape(x)[0] if jnp.ndim(x) else None for x in jax.tree.leaves(tree)}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"population leaves disagree on (or lack) a leading axis: {sizes}")
    return sizes.pop()


def take(tree: Any, i) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def put(tree: Any, i, value: Any) -> Any:
    """Functional `tree[i] = value`; `i` may be traced."""
    return jax.tree.map(lambda x, v: x.at[i].set(v), tree, value)


def unstack(tree: Any) -> list:
    return [take(tree, i) for i in range(size(tree))]


def flatten(tree: Any) -> tuple[jax.Array, Callable[[jax.Array], Any]]:
    """One individual -> (flat vector, function mapping such a vector back)."""
    return ravel_pytree(tree)


def flatten_population(tree: Any) -> jax.Array:
    """[P, D] matrix; get the matching unravel_fn from `flatten(take(tree, 0))`."""
    return jax.vmap(lambda t: ravel_pytree(t)[0])(tree)


def unflatten_population(mat: jax.Array, unravel_fn: Callable[[jax.Array], Any]) -> Any:
    return jax.vmap(unravel_fn)(mat)


def blend(a: Any, b: Any, tau) -> Any:
    """tau * a + (1 - tau) * b leafwise (soft target update when tau is small)."""
    return jax.tree.map(lambda x, y: tau * x + (1 - tau) * y, a, b)
