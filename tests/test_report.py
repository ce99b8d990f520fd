"""experiments/report.py on the committed Trap Maze runs: the Figure 4 table (which seeds' stored steps reached the
goal) against the goal's bin counted here from visits.npy, and the heatmaps it draws."""
import json
import os
import shutil

import numpy as np
import pytest

from experiments import report
from jerl.logger import open_metrics

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "results",
                       "trap-maze-1m")
# EvoRainbow's run, made before its preset's representation had the PeVFA's term (session 36), is kept there
EVORAINBOW = os.path.join(os.path.dirname(RESULTS), "superseded", "trap-maze-1m-no-pevfa", "evorainbow-trap-maze")


@pytest.fixture
def results(tmp_path):
    if not os.path.isdir(RESULTS):
        pytest.skip("experiments/results/trap-maze-1m is not in this checkout")
    out = tmp_path / "trap-maze-1m"
    shutil.copytree(RESULTS, out, ignore=shutil.ignore_patterns("*.png", "scores.*"))
    shutil.copytree(EVORAINBOW, out / "evorainbow-trap-maze")
    return out


def _goal_bin_hits(run: str) -> list[bool]:
    # Trap Maze is 9 x 7 unit cells centred on integers, so its box starts at (-0.5, -0.5); its goal is the
    # centre of cell (7, 5); 8 bins per unit.
    v = np.load(os.path.join(run, "visits.npy"))                      # [seeds, population/rl, x, y]
    assert v.shape[2:] == (9 * 8, 7 * 8)
    x, y = int((7.0 + 0.5) * 8), int((5.0 + 0.5) * 8)
    return [bool(v[s, :, x, y].sum() > 0) for s in range(v.shape[0])]


def _success_hits(run: str) -> list[bool]:
    """Seeds with a stored step in a bin whose four corners all lie within 0.5 of the goal (7, 5): every step in
    such a bin was a success (a point maze's info["success"]), counted bin by bin."""
    v = np.load(os.path.join(run, "visits.npy")).sum(axis=1)
    hits = []
    for counts in v:
        hit = False
        for i, j in zip(*np.nonzero(counts)):
            x0, y0 = -0.5 + i / 8, -0.5 + j / 8
            corners = [(x0 + a / 8 - 7.0, y0 + b / 8 - 5.0) for a in (0, 1) for b in (0, 1)]
            hit |= all(dx * dx + dy * dy <= 0.25 for dx, dy in corners)
        hits.append(hit)
    return hits


def test_report_counts_the_seeds_that_reached_the_goal_and_draws_their_heatmaps(results):
    r = report.report(str(results), frames=1_000_000, quantity="success")
    for algo in ("evorainbow-exp", "evorainbow", "sac"):
        run = str(results / f"{algo}-trap-maze")
        hits = _success_hits(run)
        assert r["scores"]["trap-maze"][algo]["reached_goal_per_seed"] == hits
        assert f"| trap-maze | {algo} | {sum(hits)} of 5 |" in r["table"]
        assert (results / f"heatmap-{algo}-trap-maze-rl.png").stat().st_size > 0
    assert not (results / "heatmap-sac-trap-maze-population.png").exists()    # SAC has no population
    # Every seed whose steps entered the goal's own bin (seeds 0 and 4) is counted; so are seeds 2 and 3, whose
    # steps came within the success radius without touching that 1/8 x 1/8 bin; EvoRainbow's seed 4 came within
    # it in 7 stored steps.
    assert _goal_bin_hits(str(results / "evorainbow-exp-trap-maze")) == [True, False, False, False, True]
    assert _success_hits(str(results / "evorainbow-exp-trap-maze")) == [True, False, True, True, True]
    assert _success_hits(str(results / "evorainbow-trap-maze")) == [False] * 4 + [True]
    # The closest stored step: the goal's own bin (its centre 1/16 from the goal on each axis) where it was
    # entered, farther elsewhere; the table lists them by seed.
    closest = r["scores"]["trap-maze"]["evorainbow-exp"]["closest_to_goal_per_seed"]
    hits = _goal_bin_hits(str(results / "evorainbow-exp-trap-maze"))
    for d, hit in zip(closest, hits):                 # the goal is a corner of its bin: its centre is 1/16 off
        assert (abs(d - np.hypot(1 / 16, 1 / 16)) < 1e-9) if hit else d > np.hypot(1 / 16, 1 / 16), (d, hit)
    assert ", ".join(f"{d:.2f}" for d in closest) + " |" in r["table"]
    # Success rates are written beside the returns' files, not over them.
    assert json.loads((results / "scores-success.json").read_text())["trap-maze"]["sac"][
        "reached_goal_per_seed"] == [False] * 5
    assert (results / "curves-trap-maze-success.png").exists() and not (results / "scores.json").exists()
    returns = report.report(str(results), frames=1_000_000, plot=False)
    assert returns["scores"]["trap-maze"]["sac"]["final"] > 100 and (results / "scores.json").exists()

    # A run whose counts never come within the success radius reaches the goal in no seed.
    run = results / "evorainbow-exp-trap-maze"
    v = np.load(run / "visits.npy")
    v[:, :, 7 * 8 - 4:8 * 8 + 4, 5 * 8 - 4:6 * 8 + 4] = 0           # the square of side 1 round the goal
    np.save(run / "visits.npy", v)
    r = report.report(str(results), frames=1_000_000, quantity="success", plot=False)
    assert "| trap-maze | evorainbow-exp | 0 of 5 | - |" in r["table"]


def _split_by_seed(run, out, seeds):
    """A copy of run folder ``run`` in ``out`` holding only ``seeds`` (as `jerl train --seeds ...` would write)."""
    out.mkdir()
    saved = json.loads((run / "config.json").read_text())
    keep = [saved["seeds"].index(s) for s in seeds]
    saved["seeds"] = list(seeds)
    saved["hparams"] = [saved["hparams"][i] for i in keep]
    (out / "config.json").write_text(json.dumps(saved))
    with open_metrics(str(run)) as f:                  # landed as metrics.csv.gz, written here as a run writes it
        lines = f.read().splitlines()
    col = lines[0].split(",").index("seed")
    (out / "metrics.csv").write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if int(ln.split(",")[col]) in seeds])
                                     + "\n")
    np.save(out / "visits.npy", np.load(run / "visits.npy")[keep])


def test_a_run_split_by_seeds_over_folders_is_scored_as_one(results, tmp_path):
    whole = report.report(str(results), frames=1_000_000, quantity="success", plot=False)
    split = tmp_path / "split"
    shutil.copytree(results, split)
    run = split / "evorainbow-exp-trap-maze"
    # The folder with the later seeds comes first: scores and goal counts still line up seed by seed.
    _split_by_seed(run, split / "evorainbow-exp-b", [0, 1, 2])
    _split_by_seed(run, split / "evorainbow-exp-a", [3, 4])
    shutil.rmtree(run)
    merged = report.report(str(split), frames=1_000_000, quantity="success", plot=False)
    assert set(merged["scores"]["trap-maze"]) == set(whole["scores"]["trap-maze"])
    a, b = whole["scores"]["trap-maze"]["evorainbow-exp"], merged["scores"]["trap-maze"]["evorainbow-exp"]
    for key in ("final", "final_ci", "auc", "seeds", "final_per_seed", "reached_goal_per_seed",
                "closest_to_goal_per_seed"):
        assert a[key] == b[key], key
    assert a["reached_goal_per_seed"] == [True, False, True, True, True]
    assert "| trap-maze | evorainbow-exp | 4 of 5 |" in merged["table"]

    # Folders that share a seed are not one run: the later is scored apart, named by its folder; so is one whose
    # hyperparameters differ.
    _split_by_seed(split / "evorainbow-exp-b", split / "evorainbow-exp-c", [2])
    d = split / "evorainbow-exp-d"
    _split_by_seed(split / "evorainbow-exp-b", d, [2])
    saved = json.loads((d / "config.json").read_text())
    saved["seeds"], saved["hparams"][0]["tau_ea"] = [7], 0.01         # a new seed, another tau
    (d / "config.json").write_text(json.dumps(saved))
    lines = (d / "metrics.csv").read_text().splitlines()
    col = lines[0].split(",").index("seed")
    rows = [ln.split(",") for ln in lines[1:]]
    (d / "metrics.csv").write_text("\n".join([lines[0]] + [",".join(r[:col] + ["7"] + r[col + 1:]) for r in rows]) + "\n")
    apart = report.report(str(split), frames=1_000_000, plot=False)["scores"]["trap-maze"]
    assert apart["evorainbow-exp"]["seeds"] == 5 and apart["evorainbow-exp (evorainbow-exp-c)"]["seeds"] == 1
    assert "evorainbow-exp (evorainbow-exp-d)" in apart

    # A folder of a new seed made on another version of the task (jerl.train's task_version) is another run too.
    e = split / "evorainbow-exp-e"
    shutil.copytree(d, e)
    saved = json.loads((e / "config.json").read_text())
    saved["hparams"][0]["tau_ea"] = json.loads((split / "evorainbow-exp-b" / "config.json").read_text())[
        "hparams"][0]["tau_ea"]
    saved["seeds"], saved["task_version"] = [8], 2
    (e / "config.json").write_text(json.dumps(saved))
    lines = (e / "metrics.csv").read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    (e / "metrics.csv").write_text("\n".join([lines[0]] + [",".join(r[:col] + ["8"] + r[col + 1:]) for r in rows]) + "\n")
    apart = report.report(str(split), frames=1_000_000, plot=False)["scores"]["trap-maze"]
    assert apart["evorainbow-exp"]["seeds"] == 5 and "evorainbow-exp (evorainbow-exp-e)" in apart


def test_find_runs_finds_landed_folders_by_their_metrics_csv_gz_and_refuses_a_folder_with_both(tmp_path):
    import gzip
    csv = b"run,seed,frames,rl_test_return\n0,0,0,1.0\n0,0,100,2.0\n"
    for name in ("live", "landed", "no-metrics"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(
            {"config": {"env": "point", "algo": name}, "seeds": [0], "hparams": [{}]}))
    (tmp_path / "live" / "metrics.csv").write_bytes(csv)
    (tmp_path / "landed" / "metrics.csv.gz").write_bytes(gzip.compress(csv))
    assert report.find_runs(str(tmp_path)) == {"point": {"landed": [str(tmp_path / "landed")],
                                                         "live": [str(tmp_path / "live")]}}
    r = report.report(str(tmp_path), frames=100, plot=False)["scores"]["point"]
    assert r["landed"]["final_per_seed"] == r["live"]["final_per_seed"] == [2.0]
    (tmp_path / "landed" / "metrics.csv").write_bytes(csv)
    with pytest.raises(ValueError, match="landed holds both metrics.csv and metrics.csv.gz"):
        report.find_runs(str(tmp_path))


def test_where_reaching_the_goal_ends_the_episode_the_training_count_is_left_out(tmp_path):
    """Ant Maze's episodes end within 1 m of the goal, so its stored steps stop short of it: the table says the
    count does not apply and lists the closest stored steps (the superseded run's: about 1 m, by seed)."""
    src = os.path.join(os.path.dirname(RESULTS), "superseded", "ant-maze-1m-brax-gear")
    if not os.path.isdir(src):
        pytest.skip("experiments/results/superseded/ant-maze-1m-brax-gear is not in this checkout")
    out = tmp_path / "ant-maze"
    shutil.copytree(src, out, ignore=shutil.ignore_patterns("*.png", "scores*", "README.md"))
    r = report.report(str(out), frames=1_000_000, plot=False)
    s = r["scores"]["ant-maze"]["evorainbow-exp"]
    assert s["reached_goal_per_seed"] is None
    assert "| ant-maze | evorainbow-exp | not counted: reaching the goal ends the episode |" in r["table"]
    assert all(0.9 < d < 1.1 for d in s["closest_to_goal_per_seed"]), s["closest_to_goal_per_seed"]
