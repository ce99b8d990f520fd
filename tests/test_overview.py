"""experiments/overview.py: the paper's Figure 1 (scores normalised to each family's plain-RL baseline)."""
from __future__ import annotations

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"))

import overview  # noqa: E402


def _scores(**algos):
    return {name: {"final": v} for name, v in algos.items()}


def test_overview_averages_ratios_to_the_baseline_over_the_tasks_both_ran():
    tasks = {"ant": _scores(td3=1000.0, evorainbow=2500.0),
             "walker2d": _scores(td3=2000.0, evorainbow=3000.0, erl=2000.0),
             "humanoid": _scores(evorainbow=5000.0),                 # no baseline: left out
             "trap-maze": _scores(sac=0.5, **{"evorainbow-exp": 2.0}),
             "metaworld-push-back": _scores(sac=0.4, evorainbow=0.8)}
    r = overview.overview(tasks)
    loco = r["locomotion"]["algorithms"]
    assert loco["evorainbow"]["score"] == pytest.approx((2.5 + 1.5) / 2) and loco["evorainbow"]["tasks"] == 2
    assert loco["erl"]["score"] == 1.0 and loco["erl"]["tasks"] == 1 and loco["td3"]["score"] == 1.0
    assert loco["evorainbow"]["paper"] == 2.4
    assert r["maze"]["algorithms"]["evorainbow-exp"]["score"] == 4.0 and r["maze"]["baseline"] == "sac"
    # Manipulation shows raw success rates, as the paper's panel does.
    assert r["manipulation"]["baseline"] is None and r["manipulation"]["algorithms"]["evorainbow"]["score"] == 0.8
    assert "minatar" not in r
    assert "| locomotion | td3 | evorainbow | 2 | 2.00 | 2.40 |" in overview.table(r)


def test_overview_takes_another_baseline_and_skips_a_non_positive_one():
    tasks = {"ant": {"td3": {"final": 1000.0}, "td3 (td3-release-ant)": {"final": 500.0},
                     "evorainbow": {"final": 1500.0}},
             "walker2d": _scores(td3=-5.0, evorainbow=100.0)}
    r = overview.overview(tasks, {"locomotion": "td3 (td3-release-ant)"})
    assert r["locomotion"]["algorithms"]["evorainbow"] == {"score": 3.0, "tasks": 1, "paper": 2.4}
    assert r["locomotion"]["algorithms"]["td3 (td3-release-ant)"]["paper"] == 1.0


def test_overview_reads_every_family_folder_and_refuses_a_task_scored_twice(tmp_path):
    for family, task in (("ant-1m", "ant"), ("maze", "trap-maze")):
        (tmp_path / family).mkdir()
        (tmp_path / family / "scores.json").write_text(json.dumps({task: {"x": {"final": 1.0}}}))
    assert set(overview.load_scores(str(tmp_path))) == {"ant", "trap-maze"}
    # a superseded run of a task (kept as a record) is not read, so it neither counts nor collides
    old = tmp_path / "superseded" / "ant-old"
    old.mkdir(parents=True)
    (old / "scores.json").write_text(json.dumps({"ant": {"z": {"final": 3.0}}, "hopper": {"z": {"final": 1.0}}}))
    assert set(overview.load_scores(str(tmp_path))) == {"ant", "trap-maze"}
    (tmp_path / "again").mkdir()
    (tmp_path / "again" / "scores.json").write_text(json.dumps({"ant": {"y": {"final": 2.0}}}))
    with pytest.raises(ValueError, match="task 'ant' is scored in both"):
        overview.load_scores(str(tmp_path))


def test_overview_cli_refuses_an_unknown_family(tmp_path, capsys):
    with pytest.raises(SystemExit):
        overview.main([str(tmp_path), "--baseline", "space=td3"])
    assert "FAMILY one of locomotion, maze, minatar, manipulation" in capsys.readouterr().err


def test_family_scores_reads_success_rates_only_for_the_raw_success_panel(tmp_path):
    returns = {"trap-maze": _scores(sac=100.0), "metaworld-push-back": _scores(sac=300.0)}
    success = {"trap-maze": _scores(sac=0.0), "metaworld-push-back": _scores(sac=0.4)}
    for name, body in (("scores.json", returns), ("scores-success.json", success)):
        for task in body:
            (tmp_path / task).mkdir(exist_ok=True)
            (tmp_path / task / name).write_text(json.dumps({task: body[task]}))
    tasks = overview.family_scores(str(tmp_path))
    assert tasks["trap-maze"]["sac"]["final"] == 100.0               # the maze panel: returns, normalised to SAC
    assert tasks["metaworld-push-back"]["sac"]["final"] == 0.4       # manipulation: raw success rates
