"""Scores and curves for a folder of jerl runs, as the paper reports them: per task, each algorithm's final score
and area under the curve (seed-mean curve, 95% bootstrap band), both normalised by the best algorithm on that task.

    python experiments/report.py experiments/results/locomotion --frames 1000000

Reads every run folder under RESULTS (any depth) that holds config.json and metrics.csv (or, landed,
metrics.csv.gz); groups them by task.
Folders of one algorithm with the same config and different seeds (a run split by ``--seeds`` over sessions or
machines) are scored as one run; folders that differ in config or share a seed are scored apart.
Writes RESULTS/scores.json (per task, per algorithm: final, AUC, normalised values, per-seed finals, the curve),
RESULTS/scores.md (the table) and RESULTS/curves-TASK.png; with `--quantity success`, scores-success.json,
scores-success.md and curves-TASK-success.png beside them, so that a maze family keeps both its returns (which
experiments/overview.py normalises to SAC's, as the paper's Figure 1 does) and its success rates. Maze runs made with `--visit-bins N` also get the
paper's Figure 4 pictures, RESULTS/heatmap-ALGO-TASK-{population,rl}.png, and a table of the seeds whose stored
steps reached the goal (`experiments/maze_heatmaps.py`'s pictures, drawn from the run folders).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import scores  # noqa: E402
from jerl.logger import metrics_file, write_json  # noqa: E402

# Tasks the paper ranks by final value rather than area (its Appendix C: "for the Maze tasks, we use the final
# performance since we find the area can not capture the final performance").
FINAL_ONLY = ("trap-maze", "wall-task", "large-maze", "ant-maze")


def find_runs(root: str) -> dict[str, dict[str, list[str]]]:
    """{task: {algorithm: run folders}}. Folders of one (task, algorithm) with the same config and different seeds
    are one run split by ``--seeds`` (over sessions or machines) and are scored together; folders that differ in
    config (or share a seed) are kept apart, the later ones named by folder."""
    found: dict[str, dict[str, list[str]]] = {}
    groups: dict[str, list[tuple[str, str, set]]] = {}     # task: [(name, what the run computes, its seeds)]
    for d, _, files in sorted(os.walk(root)):
        if "config.json" in files and metrics_file(d) is not None:
            with open(os.path.join(d, "config.json")) as f:
                saved = json.load(f)
            cfg, seeds, hps = saved["config"], set(saved.get("seeds") or []), saved.get("hparams") or []
            # Only a folder whose seeds all ran one setting (not a sweep) and that says which seeds it holds can
            # be part of a run split by seeds.
            # The task's version (jerl.train's record of a task changed since its first runs) is part of the key:
            # folders made on two versions of a task are two runs.
            key = (json.dumps([cfg, hps[0], saved.get("task_version")], sort_keys=True)
                   if seeds and hps and all(h == hps[0] for h in hps) else None)
            task = found.setdefault(cfg["env"], {})
            # The key holds the config, so a group with this key is of this algorithm.
            group = next((g for g in groups.get(cfg["env"], []) if key is not None and g[1] == key
                          and not g[2] & seeds), None)
            if group is not None:
                task[group[0]].append(d)
                group[2].update(seeds)
                continue
            name = cfg["algo"] if cfg["algo"] not in task else f"{cfg['algo']} ({os.path.basename(d)})"
            task[name] = [d]
            groups.setdefault(cfg["env"], []).append((name, key, set(seeds)))
    return found


def report(root: str, frames: float, metric: str = "best", plot: bool = True, quantity: str = "return") -> dict:
    runs = find_runs(root)
    suffix = "" if quantity == "return" else f"-{quantity}"
    if not runs:
        raise FileNotFoundError(f"no run folders (config.json + metrics.csv or metrics.csv.gz) under {root}")
    out, rows = {}, []
    for task, algos in sorted(runs.items()):
        s = scores.summarise(algos, frames, metric, use_auc=task not in FINAL_ONLY, quantity=quantity)
        out[task] = s
        rows += [(task, a, s[a]) for a in sorted(s)]
        if plot:
            from jerl.plots.curves import plot_curves
            plot_curves(s, os.path.join(root, f"curves-{task}{suffix}.png"), title=task, ylabel=f"{metric} test {quantity}")
    table = scores.format_table(rows, digits=2 if quantity == "success" else 1)
    visits = goal_visits(runs, root, plot)
    for task, algo, r in visits:
        out[task][algo]["reached_goal_per_seed"] = r["reached_goal_per_seed"]
        out[task][algo]["closest_to_goal_per_seed"] = r["closest_to_goal_per_seed"]
    if visits:
        table += "\n\n" + visits_table(visits)
    write_json(os.path.join(root, f"scores{suffix}.json"), out)
    with open(os.path.join(root, f"scores{suffix}.md"), "w") as f:
        f.write(table + "\n")
    return {"scores": out, "table": table}


def goal_visits(runs: dict, root: str, plot: bool = True) -> list[tuple[str, str, dict]]:
    """(task, algorithm, maze_heatmaps.run_pictures' answer) for each run folder that counted visits (a maze run
    with --visit-bins); its heatmaps are drawn into root when plot."""
    from experiments.maze_heatmaps import run_pictures
    found = []
    for task, algos in sorted(runs.items()):
        for algo, dirs in sorted(algos.items()):
            if all(os.path.exists(os.path.join(d, "visits.npy")) for d in dirs):
                found.append((task, algo, run_pictures(dirs, root if plot else None)))
    return found


def visits_table(visits: list[tuple[str, str, dict]]) -> str:
    """The Figure 4 claim as a table: how many seeds' stored steps (population or RL explorer) came within the
    task's success radius at least once during training (maze_heatmaps.run_pictures: bins wholly inside it; not
    counted where reaching the goal ends the episode), each seed's closest stored step to the goal, and links to
    the heatmaps."""
    lines = ["| task | algorithm | seeds that reached the goal in training | heatmaps | closest stored step to the goal, "
             "by seed (bin centres) |", "|---|---|---|---|---|"]
    for task, algo, r in visits:
        hit, closest = r["reached_goal_per_seed"], r["closest_to_goal_per_seed"]
        pictures = ", ".join(f"[{who}]({os.path.basename(p)})" for who, p in r["pictures"].items())
        count = (f"{sum(hit)} of {len(hit)}" if hit is not None
                 else "not counted: reaching the goal ends the episode")
        lines.append(f"| {task} | {algo} | {count} | {pictures or '-'} | {', '.join(f'{d:.2f}' for d in closest)} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results")
    p.add_argument("--frames", type=float, default=1_000_000, help="the frame span the scores cover")
    p.add_argument("--metric", choices=scores.METRICS, default="best")
    p.add_argument("--quantity", choices=scores.QUANTITIES, default="return",
                   help="score the test return, or the test episodes' success rate (mazes, Meta-World)")
    p.add_argument("--no-plot", action="store_true")
    a = p.parse_args(argv)
    print("reproduce with: python experiments/report.py " + " ".join(shlex.quote(x) for x in sys.argv[1:]))
    r = report(a.results, a.frames, a.metric, plot=not a.no_plot, quantity=a.quantity)
    print(r["table"])


if __name__ == "__main__":
    main()
