"""The CLI's override parsers: typed Config fields and traced hyperparameters, with errors that name the field."""
from __future__ import annotations

import pytest

from jerl.cli import _parse_config, _parse_overrides


def test_config_overrides_are_read_as_their_fields_types():
    got = _parse_config(["surrogate=critic_buffer", "policy_guide=true", "hidden=64,64", "pop_size=7",
                         "soft_update=0"])
    assert got == {"surrogate": "critic_buffer", "policy_guide": True, "hidden": (64, 64), "pop_size": 7,
                   "soft_update": False}


@pytest.mark.parametrize("item,msg", [("bogus=1", "fields: learner"), ("pop_size=many", "pop_size"),
                                      ("policy_guide=maybe", "policy_guide"), ("env=ant", "own flags")])
def test_bad_config_overrides_name_the_problem(item, msg):
    with pytest.raises(SystemExit, match=msg):
        _parse_config([item])


def test_hparam_overrides_are_numbers():
    assert _parse_overrides(["theta=0.2", "td3.guide_weight=3"]) == {"theta": 0.2, "td3.guide_weight": 3.0}
    with pytest.raises(SystemExit, match="theta"):
        _parse_overrides(["theta=high"])
