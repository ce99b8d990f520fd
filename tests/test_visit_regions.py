"""experiments/visit_regions.py: per-seed shares of stored steps in regions, against counts placed by hand."""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from experiments.visit_regions import parse_region, region_summary, run_summary  # noqa: E402


def test_region_shares_spans_and_closest_step_of_counts_placed_by_hand():
    # a 4 x 4 grid of half-metre bins from (-1, -1): bin centres -0.75, -0.25, 0.25, 0.75 on each axis
    counts = np.zeros((2, 2, 4, 4), int)
    counts[0, 0, 0, 0] = 3          # seed 0's population: 3 steps at (-0.75, -0.75)
    counts[0, 0, 3, 2] = 1          # and 1 at (0.75, 0.25)
    counts[1, 1, 1, 3] = 5          # seed 1's RL explorers: 5 at (-0.25, 0.75); seed 0's RL and 1's population: none
    rows = region_summary(counts, -1.0, -1.0, 2, (1.0, 1.0), ["x<0", "x>0,y>0", "y>=0.75"])
    assert [(r["seed"], r["group"], r["steps"]) for r in rows] == [(0, "population", 4), (1, "rl", 5)]
    pop, rl = rows
    assert pop["x"] == (-0.75, 0.75) and pop["y"] == (-0.75, 0.25)
    assert pop["closest_to_goal"] == pytest.approx(np.hypot(0.25, 0.75))
    assert pop["regions"] == {"x<0": (3, 0.75), "x>0,y>0": (1, 0.25), "y>=0.75": (0, 0.0)}
    assert rl["regions"] == {"x<0": (5, 1.0), "x>0,y>0": (0, 0.0), "y>=0.75": (5, 1.0)}
    assert rl["closest_to_goal"] == pytest.approx(np.hypot(1.25, 0.25))


def test_a_bad_region_is_refused_naming_it_and_the_allowed_form():
    assert parse_region(" x <= -6 , y>2.5") == [("x", "<=", -6.0), ("y", ">", 2.5)]
    for bad in ("z<3", "x=2", "x<", "x<-6;y>2"):
        with pytest.raises(ValueError, match="is not a bound.*'x' or 'y'.*< <= > >="):
            parse_region(bad)


def test_a_landed_ant_maze_run_reads_as_its_readme_says():
    """sac-8-ant-maze's README: 1M stored steps a seed, none in the bend's column (x < -6 m), 70-76% in the metre
    below the wall's face (y > 1 m), the closest 6.19 m from the goal."""
    rows = run_summary(os.path.join(ROOT, "experiments", "results", "ant-maze-1m", "sac-8-ant-maze"), ["x<-6", "y>1"])
    assert [r["seed"] for r in rows] == [0, 1, 2, 3, 4] and {r["group"] for r in rows} == {"rl"}
    assert all(r["steps"] == 1_000_000 and r["regions"]["x<-6"] == (0, 0.0) for r in rows)
    assert all(0.70 < r["regions"]["y>1"][1] < 0.77 for r in rows)
    assert all(r["closest_to_goal"] == pytest.approx(6.19, abs=0.005) for r in rows)
