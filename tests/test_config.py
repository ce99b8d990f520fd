"""Configs that own their fields: each component checks its own when it is made, the Config the rules between
them, dotted paths reach every field, and runs saved in the flat layout before the components still load and
resume."""
from __future__ import annotations

import json
import os

import pytest

from jerl import presets
from jerl.config import FLAT_FIELDS, Config, field_names
from jerl.ea import EAConfig
from jerl.learners import LearnerConfig
from jerl.algorithm import ERL
from jerl.mechanisms.interaction import InteractionConfig
from jerl.mechanisms.surrogate import SurrogateConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("make,field", [
    (lambda: EAConfig(pop_size=1), "ea.pop_size"),
    (lambda: EAConfig(name="none"), "ea.pop_size"),                  # no EA, yet a population of 5
    (lambda: EAConfig(name="cem", pop_size=5, antithetic=True), "ea.antithetic"),   # mirrored pairs need even N
    (lambda: EAConfig(name="es"), "ea.name"),
    (lambda: LearnerConfig(architecture="private"), "learner.use_pevfa"),   # the default PeVFA reads heads
    (lambda: LearnerConfig(name="dqn"), "learner.use_pevfa"),      # an argmax head: the PeVFA's term has no gradient
    (lambda: LearnerConfig(hidden=()), "learner.hidden"),
    (lambda: LearnerConfig(use_pevfa=False, architecture="private", portfolio_gammas=(0.9,)),
     "learner.portfolio_gammas"),
    (lambda: SurrogateConfig(usage="individual"), "surrogate.usage"),     # H-step cannot rank before playing
    (lambda: SurrogateConfig(horizon=0), "surrogate.horizon"),
    (lambda: InteractionConfig(mode="ea_master"), "interaction.inject_every"),   # no RL actor to inject
    (lambda: InteractionConfig(soft_update="yes"), "interaction.soft_update"),
])
def test_a_component_refuses_a_bad_field_when_made_and_names_it(make, field):
    with pytest.raises(ValueError, match=f"config\\.{field.replace('.', '[.]')} = "):
        make()


@pytest.mark.parametrize("fields,field", [
    (dict(ea=dict(name="none", pop_size=0)), "surrogate.source"),          # a surrogate with nobody to score
    (dict(surrogate=dict(source="pevfa"), learner=dict(use_pevfa=False)), "surrogate.source"),
    (dict(ea=dict(name="ga"), surrogate=dict(form="buffer", usage="individual")), "surrogate.usage"),
    (dict(ea=dict(name="bga"), learner=dict(architecture="private", use_pevfa=False)), "ea.name"),
    (dict(learner=dict(batch_size=64), buffer_size=32, learning_starts=32), "learner.batch_size"),
    (dict(interaction=dict(mode="ea_master", inject_every=0, soft_update=False)), "learner.name|learner.arch"),
    (dict(num_envs=0), "num_envs"),
    (dict(explore_window=50), "explore_window"),                    # a window needs restarting explorers
    (dict(explore_window=-1, restart_explorers=True), "explore_window"),
    (dict(test_every=0), "test_every"),
])
def test_a_config_cannot_hold_an_invalid_combination(fields, field):
    with pytest.raises(ValueError, match=f"config\\.({field})"):
        Config(**fields)


def test_an_explore_window_longer_than_the_episode_is_refused_by_the_task():
    config = presets.make("td3", "pendulum", num_envs=2, restart_explorers=True, explore_window=201)[0]
    with pytest.raises(ValueError, match=r"config\.explore_window = 201 is not allowed: explore_window must be "
                                         r"<= the episode length \(200\)"):
        ERL(config)
    assert ERL(config.replace(explore_window=200)).config.explore_window == 200


def test_persistent_tests_need_explore_windows_and_no_population():
    # a test played window by window needs windows, and a population's whole episodes make tests free anyway
    windowed = dict(num_envs=2, restart_explorers=True, explore_window=10)
    assert presets.make("td3", "pendulum", persistent_tests=True, **windowed)[0].persistent_tests
    for preset, kw in (("td3", {}), ("evorainbow", windowed)):
        with pytest.raises(ValueError, match=r"config\.persistent_tests = True is not allowed: persistent_tests must "
                                             r"be False unless explore_window > 0, ea\.pop_size = 0 and "
                                             r"num_test_episodes > 0"):
            presets.make(preset, "pendulum", persistent_tests=True, **kw)
    with pytest.raises(ValueError, match=r"config\.persistent_tests = True"):
        presets.make("td3", "pendulum", persistent_tests=True, num_test_episodes=0, **windowed)


def test_replace_merges_a_component_dict_and_override_applies_dotted_paths_at_once():
    c = Config(ea=dict(pop_size=8))
    assert c.ea == EAConfig(name="cem", pop_size=8) and c.learner == LearnerConfig()
    d = c.replace(ea=dict(antithetic=True), frames=500)
    assert (d.ea.pop_size, d.ea.antithetic, d.frames) == (8, True, 500) and c.ea.antithetic is False
    # Each of these alone makes an invalid config; together they are plain TD3.
    td3 = c.override({"ea.name": "none", "ea.pop_size": 0, "surrogate.source": "none"})
    assert not td3.has_population and td3.surrogate.source == "none"
    with pytest.raises(ValueError, match="config.ea.pop_size"):
        c.override({"ea.name": "none"})
    with pytest.raises(ValueError, match="'pop_size' is now 'ea.pop_size'"):
        c.override({"pop_size": 3})
    with pytest.raises(ValueError, match="unknown config field.* ea.size: ea has antithetic, name, pop_size"):
        c.override({"ea.size": 3})
    with pytest.raises(ValueError, match="unknown config field .bogus.size.: fields are env"):
        c.override({"bogus.size": 3})
    assert {"ea.pop_size", "surrogate.form", "interaction.mode", "learner.hidden", "frames"} <= set(field_names())


def test_to_dict_round_trips_every_preset():
    for algo in presets.names():
        for env in ("point", "trap-maze", "breakout", "ant"):
            try:
                config, _ = presets.make(algo, env)
            except ValueError:           # a preset that does not exist for this task (CERL's TD3 on MinAtar)
                continue
            saved = json.loads(json.dumps(config.to_dict()))
            assert Config.from_dict(saved) == config, (algo, env)


def test_a_config_saved_in_the_flat_layout_loads_with_every_field_in_its_component():
    # A config.json written before the components (a committed run), read field by field.
    with open(os.path.join(ROOT, "experiments", "results", "ant-1m", "td3-ant", "config.json")) as f:
        flat = json.load(f)["config"]
    assert flat["pop_size"] == 0 and flat["surrogate"] == "none"           # it is the old layout
    c = Config.from_dict(flat)
    assert c == presets.make("td3", "ant", num_envs=8, restart_explorers=True)[0]
    assert (c.learner.name, c.learner.architecture, c.ea.name, c.ea.pop_size, c.surrogate.source) == \
        ("td3", "private", "none", 0, "none")
    old = dict(flat, algo="erl-re2", learner="td3", architecture="shared", use_pevfa=True, ea="bga", pop_size=5,
               surrogate="pevfa_buffer", surrogate_states=16, horizon=50, inject_every=1, num_envs=1,
               restart_explorers=False)
    c = Config.from_dict(old)
    assert (c.surrogate.source, c.surrogate.form, c.surrogate.states, c.surrogate.horizon) == ("pevfa", "buffer", 16, 50)
    assert (c.ea.name, c.ea.pop_size, c.interaction.inject_every, c.learner.use_pevfa) == ("bga", 5, 1, True)


def _flat_layout(nested: dict) -> dict:
    """A nested config.json's config in the layout of runs saved before the components."""
    back = {path: old for old, path in FLAT_FIELDS.items() if old != "surrogate"}
    flat = {k: v for k, v in nested.items() if not isinstance(v, dict) or k == "env_options"}
    for comp in ("learner", "ea", "surrogate", "interaction"):
        for name, value in nested[comp].items():
            if f"{comp}.{name}" in back:
                flat[back[f"{comp}.{name}"]] = value
    s = nested["surrogate"]
    flat["surrogate"] = "none" if s["source"] == "none" else f"{s['source']}_{s['form']}"
    return flat


def test_a_run_saved_in_the_flat_layout_resumes(tmp_path):
    from jerl.train import train
    config, hp = presets.make("td3", "point", frames=1_200, gens_per_chunk=2, num_test_episodes=1)
    out = str(tmp_path / "run")
    _, s1 = train(config, hp, [0], out_dir=out, progress=None, max_wall_s=1e-3)     # paused after one chunk
    assert s1["paused"]
    path = os.path.join(out, "config.json")
    with open(path) as f:
        record = json.load(f)
    record["config"] = _flat_layout(record["config"])
    assert "pop_size" in record["config"] and "ea" in record["config"] and record["config"]["ea"] == "none"
    with open(path, "w") as f:
        json.dump(record, f)
    _, s2 = train(config, hp, [0], out_dir=out, progress=None, resume=True)
    assert "paused" not in s2 and s2["frames"][0] >= config.frames
    with pytest.raises(ValueError, match="config.ea.name was 'none' in the saved run, now 'ga'"):
        other = config.replace(ea=dict(name="ga", pop_size=3), interaction=dict(inject_every=1))
        train(other, hp, [0], out_dir=out, progress=None, resume=True)
