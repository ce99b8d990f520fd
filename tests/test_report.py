"""experiments/report.py on the committed Trap Maze runs: the Figure 4 table (which seeds' stored steps reached the
goal) against the goal's bin counted here from visits.npy, and the heatmaps it draws."""
import json
import os
import shutil

import numpy as np
import pytest

from experiments import report

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "results",
                       "trap-maze-1m")


@pytest.fixture
def results(tmp_path):
    if not os.path.isdir(RESULTS):
        pytest.skip("experiments/results/trap-maze-1m is not in this checkout")
    out = tmp_path / "trap-maze-1m"
    shutil.copytree(RESULTS, out, ignore=shutil.ignore_patterns("*.png", "scores.*"))
    return out


def _goal_bin_hits(run: str) -> list[bool]:
    # Trap Maze is 9 x 7 unit cells centred on integers, so its box starts at (-0.5, -0.5); its goal is the
    # centre of cell (7, 5); 8 bins per unit.
    v = np.load(os.path.join(run, "visits.npy"))                      # [seeds, population/rl, x, y]
    assert v.shape[2:] == (9 * 8, 7 * 8)
    x, y = int((7.0 + 0.5) * 8), int((5.0 + 0.5) * 8)
    return [bool(v[s, :, x, y].sum() > 0) for s in range(v.shape[0])]


def test_report_counts_the_seeds_that_reached_the_goal_and_draws_their_heatmaps(results):
    r = report.report(str(results), frames=1_000_000, quantity="success")
    for algo in ("evorainbow-exp", "evorainbow", "sac"):
        run = str(results / f"{algo}-trap-maze")
        hits = _goal_bin_hits(run)
        assert r["scores"]["trap-maze"][algo]["goal_bin_visited_per_seed"] == hits
        assert f"| trap-maze | {algo} | {sum(hits)} of 5 |" in r["table"]
        assert (results / f"heatmap-{algo}-trap-maze-rl.png").stat().st_size > 0
    assert not (results / "heatmap-sac-trap-maze-population.png").exists()    # SAC has no population
    assert sum(_goal_bin_hits(str(results / "evorainbow-exp-trap-maze"))) == 2
    # Success rates are written beside the returns' files, not over them.
    assert json.loads((results / "scores-success.json").read_text())["trap-maze"]["sac"][
        "goal_bin_visited_per_seed"] == [False] * 5
    assert (results / "curves-trap-maze-success.png").exists() and not (results / "scores.json").exists()
    returns = report.report(str(results), frames=1_000_000, plot=False)
    assert returns["scores"]["trap-maze"]["sac"]["final"] > 100 and (results / "scores.json").exists()

    # A run whose counts never enter the goal's bin reaches it in no seed.
    run = results / "evorainbow-exp-trap-maze"
    v = np.load(run / "visits.npy")
    v[:, :, int(7.5 * 8), int(5.5 * 8)] = 0
    np.save(run / "visits.npy", v)
    r = report.report(str(results), frames=1_000_000, quantity="success", plot=False)
    assert "| trap-maze | evorainbow-exp | 0 of 5 | - |" in r["table"]
