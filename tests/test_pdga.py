"""PD-GA (PDERL's operators): the proximal mutation's scaling on a policy whose sensitivities are known in
closed form, the Q filter's choice of target actions, and that distillation lowers the imitation loss."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jerl import population as jpop
from jerl.ea.ga import GAParams, layout_from_tree
from jerl.ea.pdga import PDContext, PDGA, _sample

# A linear policy a = obs @ W + b: d(sum_batch a_k)/dW_ik = sum_batch obs_i (for every k), d/db_k = batch size.
TEMPLATE = {"W": jnp.zeros((3, 2)), "b": jnp.zeros((2,))}
FLAT, UNRAVEL = jpop.flatten(TEMPLATE)


def linear_act(flat, obs):
    g = UNRAVEL(flat)
    return obs @ g["W"] + g["b"]


def pdga(**kw):
    return PDGA(FLAT.shape[0], 4, layout=layout_from_tree(TEMPLATE), **kw)


def test_proximal_mutation_divides_the_noise_by_the_sensitivity_on_weight_matrices_only():
    ga = pdga(mutation_batch=16)
    obs = jnp.array([0.5, -0.002, 3.0])
    states = jnp.tile(obs, (10, 1))                 # every sampled batch sums to 16 * obs
    valid = jnp.ones((10,), bool)
    x = jax.random.normal(jax.random.PRNGKey(0), FLAT.shape)
    params = GAParams(proximal_mag=0.05)
    key = jax.random.PRNGKey(3)
    y = ga.proximal_mutation(key, x, states, valid, linear_act, params)
    eps = np.asarray(jax.random.normal(jax.random.split(key)[1], x.shape))
    sens_w = np.maximum(np.abs(16 * np.asarray(obs)), 0.01)          # row i of W: |sum_b obs_i|, floored
    got, x_t = UNRAVEL(y), UNRAVEL(x)
    noise = UNRAVEL(jnp.asarray(eps))
    np.testing.assert_allclose(got["W"], x_t["W"] + 0.05 * noise["W"] / sens_w[:, None], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(got["b"], x_t["b"])             # biases are not mutated
    # the floor: row 1's sensitivity 0.032 is above it, a zero row counts as 1
    zero = states.at[:, 0].set(0.0)
    y0 = UNRAVEL(ga.proximal_mutation(key, x, zero, valid, linear_act, params))
    np.testing.assert_allclose(y0["W"][0], x_t["W"][0] + 0.05 * noise["W"][0], rtol=1e-5)


def test_q_filter_takes_the_action_the_critic_prefers_and_distillation_lowers_the_loss():
    ga = pdga(distill_steps=1500, distill_batch=32)
    rng = np.random.default_rng(0)
    states = jnp.asarray(rng.normal(size=(4, 40, 3)), jnp.float32)
    valid = jnp.ones((4, 40), bool)
    pop = jnp.asarray(rng.normal(size=(4, FLAT.shape[0])), jnp.float32)
    # The critic likes actions close to 0 on states whose first coordinate is positive, far from 0 otherwise.
    q = lambda obs, a: jnp.where(obs[:, 0] > 0, -1.0, 1.0) * jnp.sum(a ** 2, axis=-1)
    ctx = PDContext(act=linear_act, q=q, states=states, valid=valid)
    fitness = jnp.array([1.0, 5.0, 0.0, 0.0])
    child = ga.distill(jax.random.PRNGKey(1), 0, 1, pop, fitness, ctx, GAParams(distill_lr=3e-2))

    S = np.concatenate([np.asarray(states[0]), np.asarray(states[1])])
    a0, a1 = np.asarray(linear_act(pop[0], jnp.asarray(S))), np.asarray(linear_act(pop[1], jnp.asarray(S)))
    n0, n1 = (a0 ** 2).sum(-1), (a1 ** 2).sum(-1)
    prefer0 = np.where(S[:, 0] > 0, n0 < n1, n0 > n1)
    target = np.where(prefer0[:, None], a0, a1)

    def imitation(flat):
        pi = np.asarray(linear_act(flat, jnp.asarray(S)))
        return np.mean(np.sum((pi - target) ** 2, axis=-1))
    # A linear policy cannot follow the filter's switch exactly: compare with the least-squares optimum.
    X = np.concatenate([S, np.ones((S.shape[0], 1))], axis=1)
    coef = np.linalg.lstsq(X, target, rcond=None)[0]
    best = np.mean(np.sum((X @ coef - target) ** 2, axis=-1))
    assert imitation(child) < 1.1 * best + 1e-3
    assert imitation(child) < 0.8 * min(imitation(pop[0]), imitation(pop[1]))
    # ...and the filter matters: against the opposite choice of parent the child is far from that optimum
    flipped = np.where(prefer0[:, None], a1, a0)
    coef_f = np.linalg.lstsq(X, flipped, rcond=None)[0]
    pi = np.asarray(linear_act(child, jnp.asarray(S)))
    assert np.mean(np.sum((pi - flipped) ** 2, -1)) > 1.5 * np.mean(np.sum((X @ coef_f - flipped) ** 2, -1))
    # no states at all: the less fit parent comes back unchanged
    empty = PDContext(act=linear_act, q=q, states=states, valid=jnp.zeros((4, 40), bool))
    np.testing.assert_array_equal(ga.distill(jax.random.PRNGKey(1), 0, 1, pop, fitness, empty, GAParams()), pop[0])


def test_sample_draws_only_valid_entries():
    valid = jnp.zeros((50,), bool).at[jnp.array([3, 17, 40])].set(True)
    idx = np.asarray(_sample(jax.random.PRNGKey(0), valid, 500))
    assert set(idx.tolist()) == {3, 17, 40}


def test_tell_keeps_the_elites_and_needs_a_context():
    ga = pdga(distill_steps=5, distill_batch=8, mutation_batch=8)
    rng = np.random.default_rng(1)
    pop = jnp.asarray(rng.normal(size=(4, FLAT.shape[0])), jnp.float32)
    state = ga.init(jax.random.PRNGKey(0), pop, GAParams())
    fitness = jnp.array([0.0, 3.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="PDContext"):
        ga.tell(None, pop, fitness, state, GAParams())
    ctx = PDContext(act=linear_act, q=lambda o, a: -jnp.sum(a ** 2, -1),
                    states=jnp.asarray(rng.normal(size=(4, 20, 3)), jnp.float32), valid=jnp.ones((4, 20), bool))
    new = jax.jit(lambda p, f, s: ga.tell(None, p, f, s, GAParams(mutation_prob=1.0), ctx))(pop, fitness, state)
    assert ga.num_elites == 1
    np.testing.assert_array_equal(new.population[0], pop[1])       # the elite, untouched
    assert not np.allclose(new.population[1:], pop[1:])
