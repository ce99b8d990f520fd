"""Surrogate diagnostics against scipy."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jerl.mechanisms.diagnostics import average_ranks, spearman, surrogate_quality


@pytest.mark.parametrize("seed", range(5))
def test_spearman_matches_scipy_with_and_without_ties(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=12)
    y = x + rng.normal(scale=0.8, size=12)
    np.testing.assert_allclose(spearman(jnp.asarray(x), jnp.asarray(y)), stats.spearmanr(x, y)[0], rtol=1e-5)
    xt, yt = np.round(x), np.round(y)                                      # many ties
    np.testing.assert_allclose(average_ranks(jnp.asarray(xt)), stats.rankdata(xt), rtol=1e-6)
    np.testing.assert_allclose(spearman(jnp.asarray(xt), jnp.asarray(yt)), stats.spearmanr(xt, yt)[0], rtol=1e-5)


def test_spearman_extremes_and_constant_input():
    x = jnp.arange(6.0)
    assert float(spearman(x, 3 * x + 1)) == pytest.approx(1.0)
    assert float(spearman(x, -x ** 3)) == pytest.approx(-1.0)
    assert np.isnan(float(spearman(x, jnp.ones(6))))


def test_surrogate_quality_under_vmap():
    true = jnp.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    sur = jnp.array([[2.0, 3.0, 4.0], [1.0, 0.0, 0.0]])
    q = jax.jit(jax.vmap(surrogate_quality))(true, sur)
    np.testing.assert_allclose(q["abs_error"], [1.0, 2.0 / 3.0], rtol=1e-6)
    np.testing.assert_allclose(q["bias"], [1.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(q["spearman"][0], 1.0, rtol=1e-6)
    np.testing.assert_allclose(q["spearman"][1], stats.spearmanr([0, 0, 1], [1, 0, 0])[0], rtol=1e-5)
