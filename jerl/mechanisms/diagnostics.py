"""How good a fitness surrogate is (the paper's Figure 8): its rank agreement with the true fitness and its error.

Pure jnp, so the step can log them every generation under jit and vmap."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def average_ranks(x: jax.Array) -> jax.Array:
    """Ranks 1..n of the entries of ``x`` [n], ties sharing the mean of their ranks (as scipy.stats.rankdata)."""
    less = jnp.sum(x[None, :] < x[:, None], axis=1)
    equal = jnp.sum(x[None, :] == x[:, None], axis=1)
    return less + (equal + 1) / 2.0


def spearman(x: jax.Array, y: jax.Array) -> jax.Array:
    """Spearman's rank correlation: Pearson's correlation of the average ranks. NaN when either side is constant
    (no ranking to agree with), as scipy."""
    rx, ry = average_ranks(x), average_ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denom = jnp.sqrt(jnp.sum(rx * rx) * jnp.sum(ry * ry))
    return jnp.where(denom > 0, jnp.sum(rx * ry) / jnp.where(denom > 0, denom, 1.0), jnp.nan)


def surrogate_quality(true_fitness: jax.Array, surrogate: jax.Array) -> dict:
    """Spearman's rho between the two, and the mean absolute and mean signed error of the surrogate."""
    err = surrogate - true_fitness
    return {"spearman": spearman(true_fitness, surrogate), "abs_error": jnp.mean(jnp.abs(err)),
            "bias": jnp.mean(err)}
