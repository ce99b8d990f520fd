"""Scores and curves for a folder of jerl runs, as the paper reports them: per task, each algorithm's final score
and area under the curve (seed-mean curve, 95% bootstrap band), both normalised by the best algorithm on that task.

    python experiments/report.py experiments/results/locomotion --frames 1000000

Reads every run folder under RESULTS (any depth) that holds config.json and metrics.csv; groups them by task.
Writes RESULTS/scores.json (per task, per algorithm: final, AUC, normalised values, per-seed finals, the curve),
RESULTS/scores.md (the table) and RESULTS/curves-TASK.png.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import scores  # noqa: E402
from jerl.logger import write_json  # noqa: E402

# Tasks the paper ranks by final value rather than area (its Appendix C: "for the Maze tasks, we use the final
# performance since we find the area can not capture the final performance").
FINAL_ONLY = ("trap-maze", "wall-task", "large-maze", "ant-maze")


def find_runs(root: str) -> dict[str, dict[str, str]]:
    """{task: {algorithm: run folder}}; two folders of one (task, algorithm) are kept apart by folder name."""
    found: dict[str, dict[str, str]] = {}
    for d, _, files in sorted(os.walk(root)):
        if "config.json" in files and "metrics.csv" in files:
            with open(os.path.join(d, "config.json")) as f:
                cfg = json.load(f)["config"]
            name = cfg["algo"]
            task = found.setdefault(cfg["env"], {})
            if name in task:
                name = f"{name} ({os.path.basename(d)})"
            task[name] = d
    return found


def report(root: str, frames: float, metric: str = "best", plot: bool = True, quantity: str = "return") -> dict:
    runs = find_runs(root)
    if not runs:
        raise FileNotFoundError(f"no run folders (config.json + metrics.csv) under {root}")
    out, rows = {}, []
    for task, algos in sorted(runs.items()):
        s = scores.summarise(algos, frames, metric, use_auc=task not in FINAL_ONLY, quantity=quantity)
        out[task] = s
        rows += [(task, a, s[a]) for a in sorted(s)]
        if plot:
            from jerl.plots.curves import plot_curves
            plot_curves(s, os.path.join(root, f"curves-{task}.png"), title=task, ylabel=f"{metric} test {quantity}")
    write_json(os.path.join(root, "scores.json"), out)
    table = scores.format_table(rows, digits=2 if quantity == "success" else 1)
    with open(os.path.join(root, "scores.md"), "w") as f:
        f.write(table + "\n")
    return {"scores": out, "table": table}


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
