"""The paper's Figure 1 from jerl's results: per task family, each algorithm's final score divided by the family's
plain-RL baseline on the same task (TD3 on locomotion, SAC on the mazes, DQN on MinAtar; raw success rates on
manipulation), averaged over the family's tasks, beside the values read from the authors' figure.

    python experiments/overview.py experiments/results          # after experiments/report.py on each family

Reads every RESULTS/**/scores.json that ``experiments/report.py`` wrote (scores-success.json, its
``--quantity success`` output, for manipulation) and writes RESULTS/overview.json,
RESULTS/overview.md and RESULTS/overview.png. A task counts for an algorithm only where both it and the
baseline have a final score; how many tasks each value averages is in the table. ``--baseline
locomotion=NAME`` picks another run as a family's baseline (the release-loop TD3 of a folder, say, which
``report.py`` names ``td3 (FOLDER)`` when two TD3 runs share a task).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl.logger import write_json  # noqa: E402

# The families of the paper's overview, their tasks (jerl's env names) and the baseline that is 1.0 (None: the
# raw success rate, as the paper's manipulation panel shows it).
FAMILIES = {
    "locomotion": (("ant", "walker2d", "humanoid", "swimmer", "hopper", "halfcheetah"), "td3"),
    "maze": (("trap-maze", "wall-task", "large-maze", "ant-maze"), "sac"),
    "minatar": (("breakout", "asterix", "freeway", "space-invaders"), "dqn"),
    "manipulation": (("metaworld-button-press-topdown", "metaworld-coffee-push", "metaworld-peg-insert-side",
                      "metaworld-peg-unplug-side", "metaworld-plate-slide", "metaworld-push-back", "metaworld-soccer",
                      "metaworld-sweep-into"), None),
}
# Read by eye from the authors' overview figure (../shared/reference/evorainbow-spec.md, "Reported outcome").
PAPER = {
    "locomotion": {"td3": 1.0, "erl": 1.2, "cem-rl": 0.83, "erl-re2": 2.15, "evorainbow-exp": 1.76, "evorainbow": 2.4},
    "maze": {"sac": 1.0, "erl": 6.6, "cem-rl": 0.75, "erl-re2": 4.0, "evorainbow-exp": 7.3, "evorainbow": 6.7},
    "minatar": {"dqn": 1.0, "erl": 0.88, "erl-re2": 1.08, "evorainbow-exp": 1.52, "evorainbow": 1.65},
    "manipulation": {"sac": 0.47, "erl": 0.27, "cem-rl": 0.1, "erl-re2": 0.72, "evorainbow-exp": 0.79,
                     "evorainbow": 0.85},
}


SUPERSEDED = "superseded"


def load_scores(root: str, name: str = "scores.json") -> dict[str, dict[str, dict]]:
    """{task: {algorithm: summary}} from every ``name`` (experiments/report.py's scores.json, or
    scores-success.json) under ``root``; a task found twice is an error (its runs would be scored apart, and one
    would hide the other). Folders under a ``superseded`` folder (runs of a task since fixed, kept as a record) are
    not read."""
    tasks: dict[str, dict[str, dict]] = {}
    where: dict[str, str] = {}
    for d, _, files in sorted(os.walk(root)):
        if name not in files or SUPERSEDED in os.path.relpath(d, root).split(os.sep):
            continue
        path = os.path.join(d, name)
        with open(path) as f:
            for task, algos in json.load(f).items():
                if task in tasks:
                    raise ValueError(f"task {task!r} is scored in both {where[task]} and {path}: put its runs in "
                                     "one family folder and run experiments/report.py there")
                tasks[task], where[task] = algos, path
    return tasks


def family_scores(root: str) -> dict[str, dict[str, dict]]:
    """What each family's panel reads: test returns (scores.json) for the families normalised to a baseline, and
    success rates (scores-success.json, where report.py wrote one) for those shown raw, as manipulation is."""
    tasks = load_scores(root)
    raw = {task for members, base in FAMILIES.values() if base is None for task in members}
    tasks.update({t: s for t, s in load_scores(root, "scores-success.json").items() if t in raw})
    return tasks


def overview(tasks: dict[str, dict[str, dict]], baselines: dict[str, str | None] | None = None) -> dict:
    """{family: {algorithm: {"score", "tasks", "paper"}}}: the mean over the family's tasks of final / the
    baseline's final on that task (the final itself where the family has no baseline)."""
    out = {}
    for family, (members, default) in FAMILIES.items():
        base = (baselines or {}).get(family, default)
        ratios: dict[str, list[float]] = {}
        for task in members:
            algos = tasks.get(task, {})
            if base is not None and base not in algos:
                continue
            ref = algos[base]["final"] if base is not None else 1.0
            if not (math.isfinite(ref) and ref > 0):
                continue                    # a ratio to a non-positive or unknown baseline means nothing
            for name, s in algos.items():
                if math.isfinite(s["final"]):
                    ratios.setdefault(name, []).append(s["final"] / ref)
        if ratios:
            paper = PAPER.get(family, {})
            out[family] = {"baseline": base, "algorithms": {
                name: {"score": sum(v) / len(v), "tasks": len(v), "paper": paper.get(name.split(" (")[0])}
                for name, v in sorted(ratios.items())}}
    return out


def table(result: dict) -> str:
    lines = ["| family | normalised to | algorithm | tasks | jerl | paper (Figure 1, by eye) |", "|---|---|---|---|---|---|"]
    for family, f in result.items():
        for name, r in f["algorithms"].items():
            paper = "" if r["paper"] is None else f"{r['paper']:.2f}"
            lines.append(f"| {family} | {f['baseline'] or 'raw success rate'} | {name} | {r['tasks']} | "
                         f"{r['score']:.2f} | {paper} |")
    return "\n".join(lines)


def plot(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(result), figsize=(4 * len(result), 3.2), squeeze=False)
    for ax, (family, f) in zip(axes[0], result.items()):
        names = list(f["algorithms"])
        x = range(len(names))
        ax.bar([i - 0.2 for i in x], [f["algorithms"][n]["score"] for n in names], 0.4, label="jerl")
        ax.bar([i + 0.2 for i in x], [f["algorithms"][n]["paper"] or 0.0 for n in names], 0.4, label="paper")
        ax.set_xticks(list(x), names, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{family} ({f['baseline'] or 'success'} = 1)" if f["baseline"] else f"{family} (success)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", help="the folder whose family folders hold scores.json (experiments/results)")
    p.add_argument("--baseline", nargs="*", default=[], metavar="FAMILY=ALGORITHM",
                   help=f"another baseline for a family (families: {', '.join(FAMILIES)})")
    p.add_argument("--no-plot", action="store_true")
    a = p.parse_args(argv)
    baselines = {}
    for item in a.baseline:
        family, sep, name = item.partition("=")
        if not sep or family not in FAMILIES or not name:
            p.error(f"--baseline expects FAMILY=ALGORITHM with FAMILY one of {', '.join(FAMILIES)}, got {item!r}")
        baselines[family] = name
    result = overview(family_scores(a.results), baselines)
    if not result:
        raise SystemExit(f"no family under {a.results} has both an algorithm and its baseline scored "
                         "(run experiments/report.py on each family folder first)")
    write_json(os.path.join(a.results, "overview.json"), result)
    text = table(result)
    with open(os.path.join(a.results, "overview.md"), "w") as f:
        f.write(text + "\n")
    if not a.no_plot:
        plot(result, os.path.join(a.results, "overview.png"))
    print(text)


if __name__ == "__main__":
    main()
