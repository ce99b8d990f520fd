import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jerl.ea import CEMParams, SepCEM


class NumpySepCEM:
    """Independent float64 transcription of CEM-RL's sepCEM.tell."""

    def __init__(self, mean, parents, sigma_init, damp_init, damp_limit, tau):
        self.mu = np.array(mean, np.float64)
        self.cov = sigma_init * np.ones_like(self.mu)
        self.damp, self.damp_limit, self.tau, self.parents = damp_init, damp_limit, tau, parents
        self.weights = np.array([np.log((parents + 1) / i) for i in range(1, parents + 1)])
        self.weights /= self.weights.sum()

    def tell(self, solutions, scores):
        idx = np.argsort(-np.asarray(scores), kind="stable")[: self.parents]
        old_mu = self.mu
        self.damp = self.damp * self.tau + (1 - self.tau) * self.damp_limit
        self.mu = self.weights @ solutions[idx]
        z = solutions[idx] - old_mu
        self.cov = 1 / self.parents * self.weights @ (z * z) + self.damp * np.ones_like(self.mu)


@pytest.mark.parametrize("pop_size,parents", [(5, None), (7, None), (10, None), (10, 3)])
def test_tell_matches_numpy_reference_over_generations(pop_size, parents):
    n = 50
    rng = np.random.default_rng(pop_size)
    cem = SepCEM(n, pop_size, parents)
    params = CEMParams(sigma_init=0.05, damp_init=0.02, damp_limit=1e-4, damp_decay=0.8)
    mean0 = rng.normal(size=n).astype(np.float32)
    ref = NumpySepCEM(mean0, cem.parents, 0.05, 0.02, 1e-4, 0.8)
    state = cem.init(None, jnp.asarray(mean0), params)
    tell = jax.jit(cem.tell)
    for gen in range(1, 6):
        samples = (ref.mu + rng.normal(size=(pop_size, n)) * np.sqrt(ref.cov)).astype(np.float32)
        fitness = rng.normal(size=pop_size).astype(np.float32)
        state = tell(None, jnp.asarray(samples), jnp.asarray(fitness), state, params)
        ref.tell(samples.astype(np.float64), fitness)
        np.testing.assert_allclose(state.mean, ref.mu, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(state.var, ref.cov, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(state.damp, ref.damp, rtol=1e-6)
        # Closed form of the damp recursion, independent of both implementations.
        np.testing.assert_allclose(state.damp, 1e-4 + (0.02 - 1e-4) * 0.8**gen, rtol=1e-6)
        assert int(state.generation) == gen


def test_init_and_defaults():
    cem = SepCEM(4, 6)
    assert cem.parents == 3
    p = cem.default_params()
    assert (p.sigma_init, p.damp_init, p.damp_limit, p.damp_decay) == (1e-3, 1e-3, 1e-5, 0.95)
    s = cem.init(None, jnp.arange(4.0), p)
    np.testing.assert_allclose(s.var, np.full(4, 1e-3))
    np.testing.assert_allclose(s.damp, 1e-3)
    assert s.generation.dtype == jnp.int32 and int(s.generation) == 0
    with pytest.raises(ValueError, match="mean"):
        cem.init(None, jnp.zeros(5), p)


def test_weights_for_two_parents():
    w = SepCEM(10, 5).weights
    np.testing.assert_array_almost_equal(w, [0.7304, 0.2696], decimal=4)
    w = SepCEM(10, 20).weights
    assert np.isclose(w.sum(), 1) and np.all(np.diff(w) < 0)


@pytest.mark.parametrize("kwargs,field", [
    (dict(pop_size=1), "pop_size"), (dict(pop_size=4, parents=0), "parents"),
    (dict(pop_size=4, parents=5), "parents"), (dict(pop_size=5, antithetic=True), "pop_size"),
])
def test_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SepCEM(3, **kwargs)


def test_ask_statistics():
    n, pop = 6, 40_000
    cem = SepCEM(n, pop)
    rng = np.random.default_rng(0)
    mean = rng.normal(size=n).astype(np.float32)
    var = rng.uniform(0.1, 2.0, size=n).astype(np.float32)
    state = cem.init(None, jnp.asarray(mean), cem.default_params()).replace(var=jnp.asarray(var))
    x = np.asarray(cem.ask(jax.random.key(0), state))
    assert x.shape == (pop, n)
    np.testing.assert_allclose(x.mean(0), mean, atol=4 * np.sqrt(var / pop).max())
    np.testing.assert_allclose(x.var(0), var, rtol=0.05)


def test_antithetic_ask_mirrors_pairs_with_the_right_spread():
    """CEM-RL's sampling: the second half is the first half reflected through the mean; each half alone still has
    the distribution's variance."""
    n, pop = 4, 20_000
    cem = SepCEM(n, pop, antithetic=True)
    mean = np.array([1.0, -2.0, 0.5, 0.0], np.float32)
    var = np.array([0.5, 1.0, 2.0, 0.1], np.float32)
    state = cem.init(None, jnp.asarray(mean), cem.default_params()).replace(var=jnp.asarray(var))
    x = np.asarray(cem.ask(jax.random.key(1), state))
    np.testing.assert_allclose(x[: pop // 2] - mean, -(x[pop // 2:] - mean), atol=1e-5)
    np.testing.assert_allclose(x[: pop // 2].var(0), var, rtol=0.05)
    np.testing.assert_allclose(x.mean(0), mean, atol=1e-5)       # mirrored: the sample mean is exact


def test_ties_keep_index_order():
    cem = SepCEM(2, 5, parents=2)
    samples = jnp.arange(10.0).reshape(5, 2)
    p = cem.default_params()
    s = cem.tell(None, samples, jnp.array([1.0, 3.0, 3.0, 0.0, 3.0]), cem.init(None, jnp.zeros(2), p), p)
    w = cem.weights
    np.testing.assert_allclose(s.mean, w[0] * samples[1] + w[1] * samples[2], rtol=1e-6)
    # The tie straddles the parent cut: index 1 wins over index 3.
    s = cem.tell(None, samples, jnp.array([5.0, 2.0, 0.0, 2.0, 1.0]), cem.init(None, jnp.zeros(2), p), p)
    np.testing.assert_allclose(s.mean, w[0] * samples[0] + w[1] * samples[1], rtol=1e-6)


def test_vmap_over_params_matches_per_item_and_compiles_once():
    n, pop = 8, 6
    cem = SepCEM(n, pop)
    damp_inits = [1e-3, 1e-2, 1e-1]
    batch = jax.tree.map(lambda *x: jnp.array(x),
                         *[CEMParams(damp_init=d, damp_decay=0.9) for d in damp_inits])
    traces = []

    def run(key, params):
        traces.append(1)
        state = cem.init(None, jnp.ones(n), params)
        for k in jax.random.split(key, 3):
            x = cem.ask(k, state)
            state = cem.tell(None, x, -jnp.sum(x**2, axis=1), state, params)
        return state

    keys = jax.random.split(jax.random.key(1), 3)
    batched = jax.jit(jax.vmap(run))(keys, batch)
    single = jax.jit(run)
    for i, d in enumerate(damp_inits):
        one = single(keys[i], CEMParams(damp_init=d, damp_decay=0.9))
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(batched)):
            np.testing.assert_allclose(a, b[i], rtol=1e-5, atol=1e-7)
    # One trace for the vmapped sweep, one for the per-item jit (reused across items).
    assert len(traces) == 2
