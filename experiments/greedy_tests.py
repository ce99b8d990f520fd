"""A run's greedy tests in the figures its write-up quotes: per seed, then averaged over spans of frames.

    python experiments/greedy_tests.py experiments/results/ant-maze-1m/sac-8-ant-maze --spans 0 100k 200k 400k 1M \
        --under 7

Reads RUN_DIR/metrics.csv (a landed run's metrics.csv.gz) and, for the RL actor (``rl_test_*``) and the champion
(``champion_test_*``) where the run tested it, prints per seed: how many tests, the first, the best and the last
return, how many tests succeeded and the closest final distance to the goal (goal-reaching tasks log them), and with
``--under D`` the frames of the first test that ended under D metres from the goal. Then, per span (a, b] of
frames, the seed mean of each seed's mean test return (and distance) in that span: the curve in a few numbers.
Frames take k and M suffixes.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl.logger import metrics_file  # noqa: E402
from jerl.scores import read_metrics  # noqa: E402

WHO = ("rl", "champion")


def parse_frames(text: str) -> int:
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*([kKmM]?)\s*", text)
    if m is None:
        raise ValueError(f"frames {text!r}: expected a whole number, optionally with k or M (e.g. 100k, 1M)")
    return int(round(float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6}[m.group(2).lower()]))


def read_tests(run_dir: str) -> dict[str, dict[int, list[dict]]]:
    """{who: {seed: [{"frames", "return", "distance", "success"}, ...] in order}} for the tested policies, each test
    at the frames of the policy it tested (``jerl.scores.read_metrics`` puts a persistent test back on that row)."""
    tests: dict[str, dict[int, list[dict]]] = {}
    for seed, cols in read_metrics(run_dir).items():
        nan = np.full(len(cols["frames"]), np.nan)
        for who in WHO:
            returns = cols.get(f"{who}_test_return")
            if returns is None:
                continue
            distance, success = (cols.get(f"{who}_test_{key}", nan) for key in ("distance", "success"))
            for i in np.flatnonzero(~np.isnan(returns)):
                tests.setdefault(who, {}).setdefault(seed, []).append(
                    {"frames": int(cols["frames"][i]), "return": float(returns[i]),
                     "distance": float(distance[i]), "success": float(success[i])})
    return tests


def _mean(values):
    values = [v for v in values if not math.isnan(v)]
    return sum(values) / len(values) if values else float("nan")


def per_seed(tests: dict[int, list[dict]], under: float | None = None) -> list[dict]:
    rows = []
    for seed, ts in sorted(tests.items()):
        row = {"seed": seed, "tests": len(ts), "first": ts[0]["return"], "best": max(t["return"] for t in ts),
               "last": ts[-1]["return"], "last_frames": ts[-1]["frames"],
               "successes": int(sum(t["success"] > 0 for t in ts if not math.isnan(t["success"]))),
               "closest": min((t["distance"] for t in ts if not math.isnan(t["distance"])), default=float("nan"))}
        if under is not None:
            row["first_under"] = next((t["frames"] for t in ts if t["distance"] < under), None)
        rows.append(row)
    return rows


def spans(tests: dict[int, list[dict]], edges: list[int]) -> list[dict]:
    """Per span (a, b]: the mean over seeds (those with a test in it) of each seed's mean return and distance."""
    out = []
    for a, b in zip(edges, edges[1:]):
        by_seed = [[t for t in ts if a < t["frames"] <= b] for ts in tests.values()]
        by_seed = [ts for ts in by_seed if ts]
        out.append({"from": a, "to": b, "seeds": len(by_seed),
                    "return": _mean([_mean([t["return"] for t in ts]) for ts in by_seed]),
                    "distance": _mean([_mean([t["distance"] for t in ts]) for ts in by_seed])})
    return out


def report(run_dir: str, edges: list[int], under: float | None = None) -> str:
    tests = read_tests(run_dir)
    if not tests:
        raise ValueError(f"{metrics_file(run_dir)} has no greedy test yet")
    lines = []
    for who in WHO:
        if who not in tests:
            continue
        # success and distance are logged on goal-reaching tasks only; elsewhere their columns are left out
        goal = any(not math.isnan(t["distance"]) for ts in tests[who].values() for t in ts)
        under_col = goal and under is not None
        head = ["seed", "tests", "first", "best", "last (at frames)"] + (["successes", "closest (m)"] if goal else []) \
            + ([f"first under {under:g} m (frames)"] if under_col else [])
        lines += [f"{who} actor's tests" if who == "rl" else "champion's tests", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in per_seed(tests[who], under):
            cells = [str(r["seed"]), str(r["tests"]), f"{r['first']:.1f}", f"{r['best']:.1f}",
                     f"{r['last']:.1f} ({r['last_frames']:,})"]
            cells += [str(r["successes"]), f"{r['closest']:.2f}"] if goal else []
            cells += ["never" if r["first_under"] is None else f"{r['first_under']:,}"] if under_col else []
            lines.append("| " + " | ".join(cells) + " |")
        if len(edges) > 1:
            lines += ["", "| frames (a, b] | seeds | seed-mean return" + (" | seed-mean distance (m)" if goal else "")
                      + " |", "|---|---|---|" + ("---|" if goal else "")]
            for s in spans(tests[who], edges):
                lines.append(f"| {s['from']:,}-{s['to']:,} | {s['seeds']} | {s['return']:.1f}"
                             + (f" | {s['distance']:.2f}" if goal else "") + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--spans", nargs="*", default=[], help="span edges in frames, e.g. 0 100k 200k 1M")
    p.add_argument("--under", type=float, default=None, help="report each seed's first test under this distance (m)")
    a = p.parse_args(argv)
    try:
        edges = [parse_frames(x) for x in a.spans]
        if edges != sorted(set(edges)):
            raise ValueError(f"--spans {' '.join(a.spans)}: the edges must increase")
        print(report(a.run_dir, edges, a.under))
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))


if __name__ == "__main__":
    main()
