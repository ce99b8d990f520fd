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
