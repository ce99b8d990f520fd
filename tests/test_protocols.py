"""Every learner meets the ``Learner`` protocol the generation step is written against, and its declared
capabilities are true of it: the step reads the declarations instead of probing learners and their states."""
from __future__ import annotations

import jax
import pytest

from jerl import presets
from jerl.algorithm import ERL
from jerl.learners import Learner

CASES = {"td3": ("td3", "point", {}), "sac": ("sac", "point", {}), "dqn": ("dqn", "breakout", {}),
         "portfolio": ("cerl", "point", {})}


@pytest.mark.parametrize("name", sorted(CASES))
def test_learner_meets_the_protocol_and_its_declarations_hold(name):
    algo, env, overrides = CASES[name]
    learner = ERL(presets.make(algo, env, **overrides)[0]).learner
    assert isinstance(learner, Learner)
    assert learner.observes == callable(getattr(learner, "observe", None))
    state = learner.init(jax.random.PRNGKey(0))
    for field in learner.soft_updated:      # each is a genome-shaped part of the state, like the actor
        assert jax.tree.structure(getattr(state, field)) == jax.tree.structure(state.actor), field
    assert ("actor" in learner.soft_updated) == (name != "portfolio")


def test_a_learner_without_a_declaration_is_not_a_learner():
    class Incomplete:
        def init(self, key, hp=None): ...
        def train(self, *a, **k): ...
        def explore(self, *a, **k): ...
        def q_value(self, *a, **k): ...
    assert not isinstance(Incomplete(), Learner)


EA_CASES = {"cem": "evorainbow", "ga": "erl", "pdga": "pderl", "bga": "erl-re2"}


@pytest.mark.parametrize("ea", sorted(EA_CASES))
def test_every_ea_names_its_params_and_its_injection_rule(ea):
    import jax.numpy as jnp

    from jerl.config import HParams

    algo = ERL(presets.make(EA_CASES[ea], "point")[0])
    assert algo.config.ea.name == ea
    assert algo.ea.params_group in HParams.groups()
    assert algo.ea.uses_context == (ea == "pdga")
    fitness = jnp.array([3.0, -1.0, 2.0] + [5.0] * (algo.n_pop - 3))
    slot = int(algo.ea.rl_slot(fitness, jnp.bool_(True)))
    # CEM samples afresh: the worst sample's slot; a GA's next population puts elites first: its last slot.
    assert slot == (1 if ea == "cem" else algo.n_pop - 1)
    assert int(algo.ea.rl_slot(fitness, jnp.bool_(False))) == -1


@pytest.mark.parametrize("ea", sorted(EA_CASES))
def test_every_ea_has_the_one_init_ask_tell_signature(ea):
    import jax.numpy as jnp

    from jerl.ea import EA

    algo = ERL(presets.make(EA_CASES[ea], "point")[0])
    assert isinstance(algo.ea, EA)
    params = getattr(algo.default_hparams(), algo.ea.params_group)
    key = jax.random.PRNGKey(0)
    n, size = algo.n_pop, algo.genome_size
    # CEM starts from one genome (its mean), a GA from a whole population: the same call either way.
    start = jnp.zeros((size,)) if ea == "cem" else jax.random.normal(key, (n, size)) * 0.1
    state = algo.ea.init(key, start, params)
    samples = algo.ea.ask(key, state, params)
    assert samples.shape == (n, size)
    context = None
    if algo.ea.uses_context:                 # PD-GA's operators read a critic, a policy and the states played
        from jerl.ea.pdga import PDContext
        obs = algo.env.spec.observation_size
        context = PDContext(act=lambda flat, o: jnp.tanh(o[:, :algo.env.spec.action_size] + flat[0]),
                            q=lambda o, a: -jnp.sum(a ** 2, -1), states=jnp.ones((n, 4, obs)),
                            valid=jnp.ones((n, 4), bool))
    fitness = -jnp.sum(samples ** 2, axis=1)
    told = algo.ea.tell(key, samples, fitness, state, params, context)
    assert jax.tree.structure(told) == jax.tree.structure(state)
    assert algo.ea.ask(key, told, params).shape == (n, size)


@pytest.mark.parametrize("algo_name, mode", [("evorainbow", "parallel"), ("cem-rl", "ea_master"),
                                             ("supe-rl", "rl_master")])
def test_the_interaction_mode_supplies_the_steps_hooks(algo_name, mode):
    import jax.numpy as jnp

    algo = ERL(presets.make(algo_name, "point")[0])
    assert algo.mode.name == mode
    assert algo.mode.learns_after_play == (mode != "ea_master")   # CEM-RL's critic learns in its gradient phase
    fitness = jnp.arange(algo.n_pop, dtype=jnp.float32)[::-1]
    slot = int(algo.mode.rl_slot(algo.ea, fitness, jnp.bool_(True)))
    assert slot == {"parallel": algo.n_pop - 1, "rl_master": 0, "ea_master": algo.n_pop - 1}[mode]
    s = algo.init(jax.random.PRNGKey(0), algo.default_hparams())
    rl_flat = jnp.full((algo.genome_size,), 0.5)
    centred = algo.mode.centre(algo.ea, s.ea, rl_flat)
    if mode == "rl_master":       # the GA's first (elite) slot holds the RL actor
        assert bool(jnp.all(centred.population[0] == rl_flat))
    else:
        assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), centred, s.ea))
    own = algo.mode.own_policy(s.ea, rl_flat)
    assert bool(jnp.all(own == (s.ea.mean if mode == "ea_master" else rl_flat)))


def test_a_new_algorithm_is_a_preset_of_a_few_lines(monkeypatch):
    """PGPS's Individual Control ranking CEM's 2N candidates by ERL-Re2's PeVFA (a Buffer surrogate over linear
    heads on a shared representation): a combination no preset has, built from fields alone."""
    import jax.numpy as jnp
    import numpy as np

    monkeypatch.setitem(presets.PRESETS, "pevfa-control", lambda env: (
        dict(learner=dict(architecture="shared", use_pevfa=True), ea=dict(name="cem", pop_size=4),
             surrogate=dict(source="pevfa", form="buffer", usage="individual", states=16),
             interaction=dict(soft_update=True, inject_every=1)),
        {"tau_ea": 0.1}))
    config, hp = presets.make("pevfa-control", "point", learner=dict(hidden=(16,), critic_hidden=(16, 16)),
                              num_test_episodes=1, warmup_frames=100, learning_starts=100)
    algo = ERL(config)
    step = jax.jit(algo.step)
    s = algo.init(jax.random.PRNGKey(1), hp)
    for _ in range(6):
        s, m = step(s)
    assert int(s.learner.updates) > 0 and bool(m["params_finite"])
    assert np.isfinite(np.asarray(m["fitness"])).all() and not bool(m["used_surrogate"])
