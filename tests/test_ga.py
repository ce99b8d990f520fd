"""GA operators and ERL's SSNE / ERL-Re2's behaviour-level GA against independent references: exact formulas,
known numbers and numpy transcriptions of the releases' loops."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jerl import population as jpop
from jerl.architectures import Private
from jerl.ea.ga import (GA, BehaviourGA, Block, GAParams, head_layout, kpoint_crossover, layout_from_tree,
                        tournament)
from jerl.networks import init_head

NO_NOISE = dict(mutation_prob=1.0, matrix_prob=1.0)


def tournament_probs(n, size):
    """Exact P(winner has rank r), r = 0 best, for ``size`` entrants drawn with replacement."""
    r = np.arange(n)
    return ((n - r) / n) ** size - ((n - r - 1) / n) ** size


def donor_rate(units, max_ops):
    """Exact P(child 1 takes a given unit from parent 2) under ERL's copy loop: n ~ U{0..max_ops-1} copies,
    the first copy touching the unit decides, and its receiver is child 1 with probability 1/2."""
    n = np.arange(max_ops)
    return 0.5 * np.mean(1 - (1 - 1 / units) ** n)


def erl_crossover_loop(rng, w1, w2):
    """numpy transcription of ERL's crossover_inplace on one [units, ...] array (rows = units)."""
    w1, w2 = w1.copy(), w2.copy()
    for _ in range(rng.integers(w1.shape[0] * 2)):
        if rng.random() < 0.5:
            i = rng.integers(w1.shape[0]); w1[i] = w2[i]
        else:
            i = rng.integers(w1.shape[0]); w2[i] = w1[i]
    return w1, w2


@functools.lru_cache(maxsize=None)
def private_genome(seed=0, hidden=(5, 4)):
    arch = Private(3, 2, hidden)
    return arch, arch.init_genome(jax.random.key(seed))


def distinct_parents(n_params, seed=0):
    rng = np.random.default_rng(seed)
    x = -1.0 - rng.uniform(size=n_params)
    y = 1.0 + rng.uniform(size=n_params)
    return jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)


# ---- layout -------------------------------------------------------------------------------------------------

def test_layout_from_tree_follows_flatten_order():
    _, genome = private_genome()
    flat, _ = jpop.flatten(genome)
    layout = layout_from_tree(genome)
    leaves = jax.tree.leaves(genome)
    assert len(layout) == len(leaves) and layout[-1].stop == flat.size and layout[0].offset == 0
    for b, leaf in zip(layout, leaves):
        np.testing.assert_array_equal(flat[b.offset:b.stop].reshape(b.shape), leaf)
        assert b.mutate == (leaf.ndim >= 2)
        assert b.units == (leaf.shape[-1] if leaf.ndim >= 2 else leaf.size)
    # A jerl head flattens in C order, so head_layout's block is the head itself; units are the actions.
    head = init_head(jax.random.key(1), 6, 3)
    np.testing.assert_array_equal(jpop.flatten(head)[0], head.reshape(-1))
    (b,) = head_layout(6, 3)
    assert b.shape == (7, 3) and b.units == 3


# ---- crossover ----------------------------------------------------------------------------------------------

def test_neuron_crossover_takes_whole_units_at_erl_rate():
    _, genome = private_genome()
    layout = layout_from_tree(genome)
    n = layout[-1].stop
    ga = GA(n, 4, layout=layout)
    x, y = distinct_parents(n)
    keys = jax.random.split(jax.random.key(0), 3000)
    child = np.asarray(jax.jit(jax.vmap(ga.crossover, (0, None, None)))(keys, x, y))
    from_y = child == np.asarray(y)
    assert np.all(from_y | (child == np.asarray(x)))          # every gene from a parent, at its own position
    for b in layout:
        m = from_y[:, b.offset:b.stop].reshape((-1,) + b.shape)
        if len(b.shape) >= 2:                                  # whole output neurons (columns of a Flax kernel)
            assert np.all(m == m[:, :1, :])
            per_unit = m[:, 0, :]
        else:
            per_unit = m
        rate = donor_rate(b.units, b.swaps_per_unit * b.units)
        per_key = per_unit.mean(axis=1)                        # units of one child are dependent (same count)
        se = per_key.std() / np.sqrt(len(per_key))
        assert abs(per_key.mean() - rate) < 5 * se + 1e-3, (b.name, per_key.mean(), rate)
    assert from_y.any(axis=1).mean() > 0.5 and (~from_y).all(axis=1).any()


def test_donor_rate_formula_matches_erl_loop():
    """The formula above against a transcription of ERL's sequential copies (checks the reference itself)."""
    rng = np.random.default_rng(0)
    units, trials = 5, 20000
    got1 = got2 = 0
    for _ in range(trials):
        c1, c2 = erl_crossover_loop(rng, np.zeros(units), np.ones(units))
        got1 += c1.sum()
        got2 += (1 - c2).sum()
    rate = donor_rate(units, 2 * units)
    se = np.sqrt(rate * (1 - rate) / (trials * units)) * 3    # units are correlated within a trial
    assert abs(got1 / (trials * units) - rate) < 4 * se
    assert abs(got2 / (trials * units) - rate) < 4 * se


def test_kpoint_crossover_known_numbers():
    x, y = jnp.arange(10.0), 100 + jnp.arange(10.0)
    np.testing.assert_array_equal(kpoint_crossover(x, y, jnp.array([3, 7])),
                                  [0, 1, 2, 103, 104, 105, 106, 7, 8, 9])
    np.testing.assert_array_equal(kpoint_crossover(x, y, jnp.array([7, 3])),
                                  [0, 1, 2, 103, 104, 105, 106, 7, 8, 9])
    np.testing.assert_array_equal(kpoint_crossover(x, y, jnp.array([2])), [0, 1] + list(range(102, 110)))
    np.testing.assert_array_equal(kpoint_crossover(x, y, jnp.array([1, 4, 9])),
                                  [0, 101, 102, 103, 4, 5, 6, 7, 8, 109])
    np.testing.assert_array_equal(kpoint_crossover(x, y, jnp.array([4, 4])), x)


@pytest.mark.parametrize("kind", ["kpoint", "kpoint_layers"])
def test_sampled_kpoint_crossover(kind):
    _, genome = private_genome()
    layout = layout_from_tree(genome)
    n = layout[-1].stop
    ga = GA(n, 4, layout=layout, crossover=kind, k_points=3)
    x, y = distinct_parents(n)
    keys = jax.random.split(jax.random.key(1), 500)
    child = np.asarray(jax.jit(jax.vmap(ga.crossover, (0, None, None)))(keys, x, y))
    from_y = child == np.asarray(y)
    assert np.all(from_y | (child == np.asarray(x)))
    switches = np.diff(from_y.astype(int), axis=1) != 0
    assert np.all(switches.sum(axis=1) == 3)                  # k distinct interior cuts
    assert not from_y[:, 0].any() and from_y.any(axis=1).all()  # both parents contribute
    where = np.nonzero(switches.any(axis=0))[0] + 1
    if kind == "kpoint_layers":
        assert set(where) <= {b.offset for b in layout[1:]}
        assert len(set(where)) == len(layout) - 1             # every boundary gets used over 500 draws
    else:
        assert len(set(where)) > 0.8 * (n - 1)


# ---- mutation -----------------------------------------------------------------------------------------------

def mutate_many(ga, params, x, n_keys, seed=0):
    keys = jax.random.split(jax.random.key(seed), n_keys)
    return np.asarray(jax.jit(jax.vmap(ga.mutate, (0, None, None)))(keys, x, params))


def test_mutation_touches_the_stated_fraction_and_kinds():
    n, keys = 2000, 40
    ga = GA(n, 4, mutation="binomial")
    w = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, n) * np.sign(np.random.default_rng(1).normal(size=n)),
                    jnp.float32)
    wn = np.asarray(w)
    total = n * keys

    def check_count(changed, p):
        assert abs(changed.sum() - total * p) < 5 * np.sqrt(total * p * (1 - p)), (changed.sum(), total * p)

    # All kinds: exactly the selected entries change (normal noise never leaves a nonzero weight unchanged).
    out = mutate_many(ga, GAParams(**NO_NOISE, mut_frac=0.1), w, keys)
    check_count(out != wn, 0.1)
    per_key = (out != wn).sum(axis=1)
    assert abs(per_key - n * 0.1).max() < 5 * np.sqrt(n * 0.1 * 0.9)
    # Normal mutation only: relative noise std = mut_strength.
    out = mutate_many(ga, GAParams(**NO_NOISE, mut_frac=0.3, super_mut_prob=0.0, reset_prob=0.0), w, keys)
    rel = ((out - wn) / np.abs(wn))[out != wn]
    check_count(out != wn, 0.3)
    assert abs(rel.std() - 0.1) < 0.005 and abs(rel.mean()) < 0.003
    # Resets only change anything when the Gaussian strengths are 0: fraction mut_frac * reset_prob.
    p = GAParams(**NO_NOISE, mut_frac=0.5, mut_strength=0.0, super_mut_strength=0.0, reset_prob=0.2,
                 reset_std=2.0)
    out = mutate_many(ga, p, w, keys)
    check_count(out != wn, 0.5 * 0.2)
    assert abs(out[out != wn].std() - 2.0) < 0.1
    # Super mutations only: relative std super_mut_strength; clipped at the weight limit.
    p = GAParams(**NO_NOISE, mut_frac=0.5, mut_strength=0.0, super_mut_prob=0.3, reset_prob=0.0)
    out = mutate_many(ga, p, w, keys)
    check_count(out != wn, 0.5 * 0.3)
    assert abs(((out - wn) / np.abs(wn))[out != wn].std() - 10.0) < 0.5
    out = mutate_many(ga, p.replace(weight_limit=3.0), w, keys)
    assert np.abs(out).max() == 3.0 and np.all(np.abs(out[out != wn]) <= 3.0)
    # Nothing when no matrix is chosen.
    np.testing.assert_array_equal(mutate_many(ga, p.replace(matrix_prob=0.0), w, 4), np.tile(wn, (4, 1)))


def test_erl_mutation_count_and_matrix_choice():
    """ERL's count law: a chosen matrix gets about U(0, 1) * mut_frac of its entries; matrices are chosen with
    probability matrix_prob each; vectors (biases, LayerNorm) are never mutated."""
    _, genome = private_genome(hidden=(40, 30))
    layout = layout_from_tree(genome)
    n = layout[-1].stop
    ga = GA(n, 4, layout=layout)                               # mutation="erl"
    w, _ = distinct_parents(n)
    keys = 600
    out = mutate_many(ga, GAParams(mut_frac=0.2), w, keys, seed=3)
    big = [b for b in layout if b.mutate and b.size >= 1000]
    fracs = np.concatenate([(out[:, b.offset:b.stop] != np.asarray(w)[b.offset:b.stop]).mean(axis=1)
                            for b in big])
    on = fracs > 0
    trials = on.size
    assert abs(on.mean() - 0.75) < 5 * np.sqrt(0.75 * 0.25 / trials)
    f = fracs[on]
    size = min(b.size for b in big)
    assert abs(f.mean() - 0.1) < 0.01 and abs(f.std() - 0.2 / np.sqrt(12)) < 0.01
    assert f.max() < 0.2 + 5 * np.sqrt(0.2 * 0.8 / size)         # never beyond mut_frac (binomial slack)
    for b in layout:
        if not b.mutate:
            np.testing.assert_array_equal(out[:, b.offset:b.stop], np.tile(np.asarray(w)[b.offset:b.stop],
                                                                              (keys, 1)))


# ---- selection and tell -------------------------------------------------------------------------------------

@pytest.mark.parametrize("size", [3, 1])
def test_tournament_matches_exact_formula(size):
    n, draws = 7, 100_000
    fitness = jnp.asarray(np.random.default_rng(0).permutation(n), jnp.float32)
    winners = np.asarray(tournament(jax.random.key(0), fitness, (draws,), size))
    rank = np.argsort(np.argsort(-np.asarray(fitness), kind="stable"), kind="stable")
    freq = np.bincount(rank[winners], minlength=n) / draws
    p = tournament_probs(n, size)
    assert np.all(np.abs(freq - p) < 5 * np.sqrt(p * (1 - p) / draws) + 1e-4), (freq, p)
    if size == 3:
        assert np.all(np.diff(freq) < 0)                       # fitter individuals win more often


@pytest.mark.parametrize("scheme", ["erl", "tournament"])
def test_elites_are_exact_top_k_and_bit_identical(scheme):
    n, pop, frac = 12, 10, 0.3
    ga = GA(n, pop, elite_fraction=frac, scheme=scheme, layout=head_layout(3, 3))
    assert ga.num_elites == 3
    x = jax.random.normal(jax.random.key(0), (pop, n))
    params = GAParams(crossover_prob=1.0, mutation_prob=1.0, matrix_prob=1.0, mut_frac=1.0)
    tell = jax.jit(ga.tell)
    for fit in ([1.0, 3, 3, 0, 3, 2, 5, -1, 3, 0.5],          # a tie straddles the elite cut
                np.random.default_rng(1).normal(size=pop)):
        fit = jnp.asarray(fit, jnp.float32)
        new = np.asarray(tell(None, x, fit, ga.init(jax.random.key(2), x, params), params).population)
        top = np.argsort(-np.asarray(fit), kind="stable")[:3]
        np.testing.assert_array_equal(new[:3], np.asarray(x)[top])
        assert not any(np.array_equal(new[i], np.asarray(x)[j]) for i in range(3, pop) for j in range(pop))


def test_num_elites():
    assert [GA(4, 10, elite_fraction=f).num_elites for f in (0.0, 0.1, 0.2, 0.3, 0.7)] == [1, 1, 2, 3, 7]
    assert GA(4, 5, elite_fraction=0.2).num_elites == 1 and GA(4, 2, elite_fraction=0.9).num_elites == 1


def run_tells(ga, x, fitness, params, n_keys):
    def one(k):
        return ga.tell(None, x, fitness, ga.init(k, x, params), params).population
    return np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(5), n_keys)))


def test_tournament_scheme_children_follow_tournament_law():
    """Without crossover and mutation every non-elite slot copies a tournament winner."""
    pop, draws = 8, 400
    ga = GA(2, pop, scheme="tournament")
    x = jnp.arange(pop, dtype=jnp.float32)[:, None] * jnp.ones((1, 2))
    fitness = jnp.asarray(np.random.default_rng(2).permutation(pop), jnp.float32)
    out = run_tells(ga, x, fitness, GAParams(crossover_prob=0.0, mutation_prob=0.0), draws)
    src = out[:, ga.num_elites:, 0].astype(int).ravel()
    rank = np.argsort(np.argsort(-np.asarray(fitness), kind="stable"), kind="stable")
    freq = np.bincount(rank[src], minlength=pop) / src.size
    p = tournament_probs(pop, 3)
    assert np.all(np.abs(freq - p) < 5 * np.sqrt(p * (1 - p) / src.size) + 1e-3), (freq, p)


def erl_epoch_reference(fitness, e, rng):
    """numpy transcription of ERL's SSNE.epoch bookkeeping (core/mod_neuro_evo.py). Returns, per slot, what it
    holds afterwards: ('elite', i) clean clone, ('kept', i) original individual i (mutated later), ('child',)."""
    n = len(fitness)
    index_rank = list(np.argsort(-np.asarray(fitness), kind="stable"))
    elitist = index_rank[:e]
    offs = list(set(index_rank[np.min(rng.integers(n, size=3))] for _ in range(n - e)))
    if len(offs) % 2:
        offs.append(offs[rng.integers(len(offs))])
    unsel = [i for i in range(n) if i not in offs and i not in elitist]
    rng.shuffle(unsel)
    held = [("kept", i) for i in range(n)]
    for i in elitist:
        r = unsel.pop(0) if unsel else offs.pop(0)
        held[r] = ("elite", i)
    if len(unsel) % 2:
        unsel.append(unsel[rng.integers(len(unsel))])
    for i in unsel:
        held[i] = ("child",)
    return held


@pytest.mark.parametrize("e_frac", [0.1, 0.3])
def test_erl_scheme_matches_reference_epoch(e_frac):
    pop, n_keys = 10, 1500
    ga = GA(4, pop, elite_fraction=e_frac)
    e = ga.num_elites
    fitness = jnp.asarray(np.random.default_rng(3).permutation(pop), jnp.float32)
    rank = np.argsort(np.argsort(-np.asarray(fitness), kind="stable"), kind="stable")
    params = GAParams()
    plans = jax.jit(jax.vmap(lambda k: ga.plan(k, fitness, params)))(jax.random.split(jax.random.key(7), n_keys))
    base, cross = np.asarray(plans.base), np.asarray(plans.cross)
    donor = np.asarray(plans.donor)
    kept_rank = np.zeros(pop)
    for b, c, d in zip(base, cross, donor):
        np.testing.assert_array_equal(rank[b[:e]], np.arange(e))
        kept = b[e:][~c[e:]]
        assert np.all(np.diff(rank[kept]) > 0)                 # distinct, best first
        assert set(range(e)) <= set(rank[kept]) or len(kept) == pop - e
        assert np.all(~c[e:][:len(kept)]) and np.all(c[e + len(kept):])   # kept slots, then children
        for s in range(e + len(kept), pop):                    # an elite crossed with a surviving winner
            pair = sorted([rank[b[s]], rank[d[s]]])
            assert pair[0] < e and b[s] != d[s] or pair[0] == pair[1] < e
            assert d[s] in kept and b[s] in kept
        kept_rank[rank[kept]] += 1
    children = cross[:, e:].sum(axis=1) / (pop - e)
    rng = np.random.default_rng(0)
    ref = [erl_epoch_reference(np.asarray(fitness), e, rng) for _ in range(6000)]
    ref_children = np.array([sum(h[0] == "child" for h in held) for held in ref]) / (pop - e)
    se = np.hypot(children.std() / np.sqrt(n_keys), ref_children.std() / np.sqrt(len(ref)))
    assert abs(children.mean() - ref_children.mean()) < 5 * se, (children.mean(), ref_children.mean())
    ref_kept = np.zeros(pop)
    for held in ref:
        for h in held:
            if h[0] == "kept":
                ref_kept[rank[h[1]]] += 1
    np.testing.assert_allclose(kept_rank / n_keys, ref_kept / len(ref), atol=0.06)
    if e == 1:   # no overflow possible: rank r >= 1 survives iff it wins one of the N - 1 tournaments
        p = 1 - (1 - tournament_probs(pop, 3)) ** (pop - 1)
        np.testing.assert_allclose((kept_rank / n_keys)[1:], p[1:], atol=5 * np.sqrt(0.25 / n_keys))


def test_erl_scheme_tell_structure():
    """Without mutation: elites, exact copies, and children whose every unit comes from one of two parents, one
    of them an elite."""
    f, a, pop = 4, 3, 10
    ga = GA((f + 1) * a, pop, elite_fraction=0.2, layout=head_layout(f, a))
    x = jax.random.normal(jax.random.key(0), (pop, (f + 1) * a))
    fitness = jnp.asarray(np.random.default_rng(4).normal(size=pop), jnp.float32)
    rank = np.argsort(np.argsort(-np.asarray(fitness), kind="stable"), kind="stable")
    out = run_tells(ga, x, fitness, GAParams(mutation_prob=0.0), 100)
    cols = np.asarray(x).reshape(pop, f + 1, a)
    new = out.reshape(-1, pop, f + 1, a)
    # match[t, s, u, j]: behaviour u of slot s after tell t is old individual j's behaviour u
    match = (new[:, :, None] == cols[None, None]).all(axis=3).transpose(0, 1, 3, 2)
    assert np.all(match.sum(axis=3) == 1)                     # every behaviour is some parent's, in place
    source = match.argmax(axis=3)                             # [tells, slots, units]
    top = np.argsort(-np.asarray(fitness), kind="stable")
    np.testing.assert_array_equal(source[:, :ga.num_elites], np.broadcast_to(
        top[:ga.num_elites, None], source[:, :ga.num_elites].shape))
    lo, hi = source.min(axis=2), source.max(axis=2)
    two = lo != hi
    assert np.all((source == lo[..., None]) | (source == hi[..., None]))   # at most two parents per slot
    assert np.all(np.minimum(rank[lo], rank[hi])[two] < ga.num_elites)     # one of them an elite
    assert two.sum() > 25


def test_tell_is_deterministic_for_a_key():
    _, genome = private_genome()
    layout = layout_from_tree(genome)
    n = layout[-1].stop
    ga = GA(n, 6, layout=layout)
    x = jax.random.normal(jax.random.key(0), (6, n))
    fit = jnp.arange(6.0)
    p = ga.default_params()
    tell = jax.jit(ga.tell)
    s = ga.init(jax.random.key(1), x, p)
    a, b = tell(None, x, fit, s, p), tell(None, x, fit, s, p)
    np.testing.assert_array_equal(a.population, b.population)
    np.testing.assert_array_equal(jax.random.key_data(a.key), jax.random.key_data(b.key))
    assert int(a.generation) == 1
    c = tell(None, x, fit, ga.init(jax.random.key(2), x, p), p)
    assert not np.array_equal(a.population, c.population)
    assert not np.array_equal(jax.random.key_data(a.key), jax.random.key_data(s.key))
    np.testing.assert_array_equal(ga.ask(None, a), a.population)


def test_vmap_over_seeds_and_params_compiles_once():
    layout = head_layout(5, 3)
    n, pop = layout[-1].stop, 6
    ga = GA(n, pop, layout=layout)
    settings = [GAParams(mut_frac=0.1), GAParams(mut_frac=0.5, mutation_prob=0.5, crossover_prob=0.5)]
    batch = jax.tree.map(lambda *v: jnp.array(v), *settings)
    traces = []

    def run(key, params):
        traces.append(1)
        k_pop, k_ga = jax.random.split(key)
        state = ga.init(k_ga, jax.random.normal(k_pop, (pop, n)), params)

        def generation(_, state):
            x = ga.ask(None, state)
            return ga.tell(None, x, -jnp.sum(x ** 2, axis=1), state, params)
        return jax.lax.fori_loop(0, 3, generation, state)

    keys = jax.random.split(jax.random.key(3), 3)
    batched = jax.jit(jax.vmap(jax.vmap(run, (0, None)), (None, 0)))(keys, batch)
    assert batched.population.shape == (2, 3, pop, n) and len(traces) == 1
    single = jax.jit(run)
    for i, p in enumerate(settings):
        for j in range(3):
            np.testing.assert_allclose(single(keys[j], p).population, batched.population[i, j], rtol=1e-6)
    assert len(traces) == 2
    assert not np.array_equal(batched.population[0, 0], batched.population[1, 0])


def test_replace():
    ga = GA(3, 4)
    x = jnp.arange(12.0).reshape(4, 3)
    s = ga.init(jax.random.key(0), x, ga.default_params())
    put = jax.jit(ga.replace)
    out = put(s, jnp.int32(2), jnp.array([-1.0, -2.0, -3.0]))
    np.testing.assert_array_equal(out.population, [[0, 1, 2], [3, 4, 5], [-1, -2, -3], [9, 10, 11]])
    np.testing.assert_array_equal(put(s, jnp.int32(-1), jnp.zeros(3)).population, x)
    assert ga.injection_slot == 3 and ga.injection_slot >= ga.num_elites
    with pytest.raises(ValueError, match="genome"):
        ga.replace(s, 0, jnp.zeros(4))


# ---- behaviour-level GA -------------------------------------------------------------------------------------

def test_bga_crossover_swaps_whole_behaviours():
    f, a = 6, 4
    bga = BehaviourGA(f, a, 5)
    x, y = distinct_parents((f + 1) * a, seed=1)
    keys = jax.random.split(jax.random.key(0), 3000)
    child = np.asarray(jax.jit(jax.vmap(bga.crossover, (0, None, None)))(keys, x, y))
    from_y = (child == np.asarray(y)).reshape(-1, f + 1, a)
    assert np.all(from_y | (child == np.asarray(x)).reshape(-1, f + 1, a))
    assert np.all(from_y == from_y[:, :1, :])                 # a behaviour's weights AND bias move together
    per_key = from_y[:, 0, :].mean(axis=1)
    assert abs(per_key.mean() - donor_rate(a, 2 * a)) < 5 * per_key.std() / np.sqrt(len(per_key)) + 1e-3


@pytest.mark.parametrize("mutate_bias", [False, True])
def test_bga_mutation_changes_only_chosen_behaviours(mutate_bias):
    f, a, n_keys = 20, 5, 300
    bga = BehaviourGA(f, a, 5, mutate_bias=mutate_bias)
    x, _ = distinct_parents((f + 1) * a, seed=2)
    xn = np.asarray(x).reshape(f + 1, a)
    rng = np.random.default_rng(0)
    chosen = jnp.asarray(rng.uniform(size=(n_keys, a)) < 0.5)
    params = GAParams(mut_frac=0.3)
    m = int((f + mutate_bias) * 0.3)
    keys = jax.random.split(jax.random.key(1), n_keys)
    out = np.asarray(jax.jit(jax.vmap(bga.mutate_units, (0, None, 0, None)))(keys, x, chosen, params))
    changed = out.reshape(n_keys, f + 1, a) != xn
    ch = np.asarray(chosen)
    assert not changed.transpose(0, 2, 1)[~ch].any()          # other behaviours bit for bit
    per_unit = changed.sum(axis=1)[ch]
    assert np.all(per_unit == m)                               # exactly int(n * frac) distinct entries
    if not mutate_bias:
        assert not changed[:, f, :].any()                      # ERL-Re2 never mutates the bias
    else:
        assert changed[:, f, :].any()
    # One kind per behaviour: with only super mutations moving anything, a chosen behaviour has m or 0 changes.
    p = GAParams(mut_frac=0.3, mut_strength=0.0, super_mut_prob=0.5, reset_prob=0.0)
    out = np.asarray(jax.jit(jax.vmap(bga.mutate_units, (0, None, 0, None)))(keys, x, chosen, p))
    per_unit = (out.reshape(n_keys, f + 1, a) != xn).sum(axis=1)[ch]
    assert set(np.unique(per_unit)) == {0, m}
    k = ch.sum()
    assert abs((per_unit == m).mean() - 0.5) < 5 * np.sqrt(0.25 / k)


def test_bga_entries_per_unit_and_unit_choice():
    assert int(BehaviourGA(300, 6, 5).entries_per_unit(GAParams(mut_frac=0.7))) == 210
    assert int(BehaviourGA(300, 6, 5).entries_per_unit(GAParams(mut_frac=jnp.float32(0.7)))) == 210
    assert int(BehaviourGA(10, 2, 5).entries_per_unit(GAParams(mut_frac=0.2))) == 2
    assert int(BehaviourGA(10, 2, 5).entries_per_unit(GAParams(mut_frac=1.0))) == 10
    assert int(BehaviourGA(10, 2, 5, mutate_bias=True).entries_per_unit(GAParams(mut_frac=1.0))) == 11
    f, a, n_keys = 10, 6, 400
    bga = BehaviourGA(f, a, 5)
    x, _ = distinct_parents((f + 1) * a, seed=3)
    keys = jax.random.split(jax.random.key(2), n_keys)
    out = np.asarray(jax.jit(jax.vmap(bga.mutate, (0, None, None)))(keys, x, GAParams(mut_frac=1.0,
                                                                                      unit_prob=0.6)))
    unit_changed = (out.reshape(n_keys, f + 1, a) != np.asarray(x).reshape(f + 1, a)).any(axis=1)
    p = 0.75 * 0.6
    assert abs(unit_changed.mean() - p) < 5 * np.sqrt(p * (1 - p) / unit_changed.size) * 2
    head_on = unit_changed.any(axis=1)
    assert abs(head_on.mean() - 0.75 * (1 - 0.4 ** a)) < 5 * np.sqrt(0.25 / n_keys)


def test_bga_tell_keeps_elites_and_changes_heads_only_by_behaviour():
    f, a, pop = 8, 3, 5
    bga = BehaviourGA(f, a, pop)
    assert bga.num_elites == 1 and bga.head_shape == (f + 1, a) and bga.num_params == (f + 1) * a
    heads = jax.vmap(lambda k: init_head(k, f, a).reshape(-1))(jax.random.split(jax.random.key(0), pop))
    fit = jnp.array([0.0, 4.0, 1.0, 2.0, 3.0])
    p = bga.default_params().replace(mut_frac=0.5)
    s = jax.jit(bga.tell)(None, heads, fit, bga.init(jax.random.key(1), heads, p), p)
    np.testing.assert_array_equal(s.population[0], heads[1])
    assert s.population.shape == heads.shape


# ---- validation ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs,field", [
    (dict(num_params=4, pop_size=1), "pop_size"),
    (dict(num_params=0, pop_size=4), "num_params"),
    (dict(num_params=4, pop_size=4, elite_fraction=1.0), "elite_fraction"),
    (dict(num_params=4, pop_size=4, elite_fraction=-0.1), "elite_fraction"),
    (dict(num_params=4, pop_size=4, scheme="cem"), "scheme"),
    (dict(num_params=4, pop_size=4, crossover="uniform"), "crossover"),
    (dict(num_params=4, pop_size=4, mutation="gauss"), "mutation"),
    (dict(num_params=4, pop_size=4, crossover="kpoint", k_points=4), "k_points"),
    (dict(num_params=4, pop_size=4, crossover="kpoint", k_points=0), "k_points"),
    (dict(num_params=4, pop_size=4, crossover="kpoint_layers", k_points=1), "k_points"),
    (dict(num_params=4, pop_size=4, tournament_size=0), "tournament_size"),
    (dict(num_params=5, pop_size=4, layout=(Block("w", 0, (2, 2)),)), "layout"),
    (dict(num_params=4, pop_size=4, layout=(Block("w", 1, (2, 2)),)), "layout"),
])
def test_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GA(**kwargs)


def test_validation_of_shapes_and_params():
    with pytest.raises(ValueError, match="pop_size"):
        BehaviourGA(4, 2, 1)
    with pytest.raises(ValueError, match="features"):
        BehaviourGA(0, 2, 4)
    with pytest.raises(ValueError, match="elite_fraction"):
        BehaviourGA(4, 2, 4, elite_fraction=1.5)
    ga = GA(3, 4)
    p = ga.default_params()
    s = ga.init(jax.random.key(0), jnp.zeros((4, 3)), p)
    with pytest.raises(ValueError, match="population"):
        ga.init(jax.random.key(0), jnp.zeros((3, 3)), p)
    with pytest.raises(ValueError, match="population"):
        ga.tell(None, jnp.zeros((4, 2)), jnp.zeros(4), s, p)
    with pytest.raises(ValueError, match="fitness"):
        ga.tell(None, jnp.zeros((4, 3)), jnp.zeros(5), s, p)
    for bad, field in [(dict(mutation_prob=1.5), "mutation_prob"), (dict(mut_frac=-0.1), "mut_frac"),
                       (dict(mut_strength=-1.0), "mut_strength"), (dict(weight_limit=0.0), "weight_limit"),
                       (dict(super_mut_prob=0.6, reset_prob=0.6), "reset_prob")]:
        with pytest.raises(ValueError, match=field):
            GA.check_params(GAParams(**bad))
    assert GA(3, 4, scheme="tournament").default_params().crossover_prob == 1.0
    assert GA.check_params(GAParams()) == GAParams()
