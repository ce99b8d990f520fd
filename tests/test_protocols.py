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
    assert algo.config.ea == ea
    assert algo.ea.params_group in HParams.groups()
    assert algo.ea.uses_context == (ea == "pdga")
    fitness = jnp.array([3.0, -1.0, 2.0] + [5.0] * (algo.n_pop - 3))
    slot = int(algo.ea.rl_slot(fitness, jnp.bool_(True)))
    # CEM samples afresh: the worst sample's slot; a GA's next population puts elites first: its last slot.
    assert slot == (1 if ea == "cem" else algo.n_pop - 1)
    assert int(algo.ea.rl_slot(fitness, jnp.bool_(False))) == -1
