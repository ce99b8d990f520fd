"""Presets carry the paper's per-task settings (Tables 8 and 9) and choose the learner by task family."""
from __future__ import annotations

import pytest

import envs
from jerl import presets


@pytest.mark.parametrize("env,theta,damp,tau", [("trap-maze", 1.0, 1e-5, 0.6), ("wall-task", 1.0, 1e-3, 1.0),
                                                 ("large-maze", 1.0, 1e-1, 0.6), ("ant-maze", 0.6, 1e-1, 0.6),
                                                 ("ant", 0.2, 1e-4, 0.1)])
def test_evorainbow_table_8(env, theta, damp, tau):
    config, hp = presets.make("evorainbow", env)
    assert float(hp.theta) == theta and float(hp.cem.damp_init) == pytest.approx(damp)
    assert float(hp.tau_ea) == tau and config.learner.architecture == "shared"


@pytest.mark.parametrize("env,damp,tau", [("trap-maze", 1e-1, 0.0), ("wall-task", 1e-2, 0.1),
                                          ("large-maze", 1e-1, 0.3), ("ant-maze", 1e-1, 0.0), ("ant", 1e-3, 0.1)])
def test_evorainbow_exp_table_9(env, damp, tau):
    config, hp = presets.make("evorainbow-exp", env)
    assert float(hp.theta) == 1.0 and float(hp.cem.damp_init) == pytest.approx(damp) and float(hp.tau_ea) == tau
    assert config.learner.architecture == "private"


@pytest.mark.parametrize("algo", ["evorainbow", "evorainbow-exp", "sac"])
def test_mazes_use_sac_and_inject_every_10(algo):
    config, _ = presets.make(algo, "trap-maze")
    # the shared architecture (EvoRainbow) trains its representation with ERL-Re2's PeVFA term, as with TD3
    assert config.learner.name == "sac" and config.learner.use_pevfa == (algo == "evorainbow")
    assert config.interaction.inject_every == (10 if algo != "sac" else 0)


def test_locomotion_uses_td3_and_injects_every_generation():
    config, _ = presets.make("evorainbow", "ant")
    assert config.learner.name == "td3" and config.learner.use_pevfa and config.interaction.inject_every == 1
    assert presets.make("td3", "trap-maze")[0].learner.name == "td3"


def test_unknown_algo_names_the_choices():
    with pytest.raises(ValueError, match="algo must be one of .*evorainbow"):
        presets.make("rainbow", "ant")


@pytest.mark.parametrize("env,theta,damp,tau", [("freeway", 0.2, 1e-2, 0.1), ("space-invaders", 0.4, 1e-2, 0.1),
                                                 ("breakout", 0.4, 1e-3, 0.1), ("asterix", 0.8, 1e-2, 0.3)])
def test_minatar_evorainbow_table_8_with_dqn(env, theta, damp, tau):
    config, hp = presets.make("evorainbow", env)
    assert (float(hp.theta), float(hp.tau_ea)) == (theta, tau) and float(hp.cem.damp_init) == pytest.approx(damp)
    assert config.learner.name == "dqn" and config.learner.architecture == "shared"
    assert config.interaction.inject_every == 10
    assert config.learner.hidden == (128,) and config.learner.batch_size == 32 and not config.learner.use_pevfa
    dqn, _ = presets.make("dqn", env)
    assert dqn.learner.name == "dqn" and dqn.ea.pop_size == 0


@pytest.mark.parametrize("env,damp,tau", [("freeway", 1e-4, 0.0), ("space-invaders", 1e-2, 0.3),
                                          ("breakout", 1e-3, 0.3), ("asterix", 1e-3, 0.1)])
def test_minatar_evorainbow_exp_table_9_with_whole_q_networks(env, damp, tau):
    config, hp = presets.make("evorainbow-exp", env)
    assert float(hp.theta) == 1.0 and float(hp.tau_ea) == tau and float(hp.cem.damp_init) == pytest.approx(damp)
    assert config.learner.name == "dqn" and config.learner.architecture == "private"
    assert config.interaction.inject_every == 10


# Every preset's first generations run, train and stay finite: tests/test_golden.py (it pins their numbers too);
# vmapped seeds in one compiled chunk: tests/test_algorithm.py.


# Meta-World rows of Tables 8 and 9, typed in from the paper (task, noise, tau, p | noise, tau of EvoRainbow-Exp).
METAWORLD_TABLES = [("plate-slide", 1e-2, 0.1, 0.2, 1e-1, 0.1), ("peg-unplug-side", 1e-2, 0.3, 0.8, 1e-4, 1.0),
                    ("coffee-push", 1e-4, 0.3, 0.2, 1e-5, 1.0), ("push-back", 1e-4, 1.0, 0.2, 1e-5, 0.3),
                    ("soccer", 1e-2, 0.3, 0.2, 1e-3, 1.0), ("peg-insert-side", 1e-1, 0.1, 0.8, 1e-3, 0.1),
                    ("sweep-into", 1e-1, 0.1, 0.8, 1e-2, 1.0), ("button-press-topdown", 1e-3, 0.1, 0.8, 1e-2, 0.1)]


@pytest.mark.parametrize("task,damp,tau,p,exp_damp,exp_tau", METAWORLD_TABLES)
def test_metaworld_tables_8_and_9_with_sac(task, damp, tau, p, exp_damp, exp_tau):
    env = f"metaworld-{task}"
    assert env in envs.names()                       # the preset names a registered task
    config, hp = presets.make("evorainbow", env)
    assert (float(hp.theta), float(hp.tau_ea)) == (p, tau) and float(hp.cem.damp_init) == pytest.approx(damp)
    assert config.learner.name == "sac" and config.learner.architecture == "shared" and config.learner.use_pevfa
    assert config.interaction.inject_every == 10 and config.surrogate.horizon == 100
    assert (config.surrogate.source, config.surrogate.form) == ("critic", "hstep")
    config, hp = presets.make("evorainbow-exp", env)
    assert float(hp.theta) == 1.0 and float(hp.tau_ea) == exp_tau
    assert float(hp.cem.damp_init) == pytest.approx(exp_damp)
    assert config.learner.name == "sac" and config.learner.architecture == "private"
    assert config.interaction.inject_every == 10
    assert presets.make("sac", env)[0].learner.name == "sac"
