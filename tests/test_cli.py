"""The CLI's override parsers: typed Config fields and traced hyperparameters, with errors that name the field."""
from __future__ import annotations

import pytest

from jerl.cli import _parse_config, _parse_overrides


def test_config_overrides_are_read_as_their_fields_types():
    got = _parse_config(["surrogate.form=buffer", "interaction.policy_guide=true", "learner.hidden=64,64",
                         "ea.pop_size=7", "interaction.soft_update=0", "frames=500"])
    assert got == {"surrogate.form": "buffer", "interaction.policy_guide": True, "learner.hidden": (64, 64),
                   "ea.pop_size": 7, "interaction.soft_update": False, "frames": 500}


@pytest.mark.parametrize("item,msg", [("bogus=1", "fields: learner.name"), ("ea.pop_size=many", "ea.pop_size"),
                                      ("interaction.policy_guide=maybe", "interaction.policy_guide"),
                                      ("env=ant", "own flags"), ("pop_size=7", "now ea.pop_size"),
                                      ("surrogate=critic_buffer", "now surrogate.source and surrogate.form")])
def test_bad_config_overrides_name_the_problem(item, msg):
    with pytest.raises(SystemExit, match=msg):
        _parse_config([item])


def test_hparam_overrides_are_numbers():
    assert _parse_overrides(["theta=0.2", "td3.guide_weight=3"]) == {"theta": 0.2, "td3.guide_weight": 3.0}
    with pytest.raises(SystemExit, match="theta"):
        _parse_overrides(["theta=high"])


def test_list_names_tasks_presets_and_every_settable_field(capsys):
    from jerl.cli import list_
    list_()
    out = capsys.readouterr().out
    assert "evorainbow-exp" in out and "trap-maze" in out
    fields = out.split("own flags): ")[1]
    assert "ea.pop_size" in fields and "surrogate.form" in fields and "frames" in fields
    assert "env_options" not in fields and "algo" not in fields.split(", ")
