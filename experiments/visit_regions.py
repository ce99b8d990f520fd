"""Where a maze run's stored steps went, seed by seed, in numbers: the figures that the heatmaps show by eye.

    python experiments/visit_regions.py experiments/results/ant-maze-1m/sac-8-ant-maze --region "x<-2" "y>1" "x<-6"

Reads RUN_DIR/visits.npy (``jerl train --visit-bins N``: [seeds, 2, x bins, y bins], the population's and the RL
explorers' stored steps) and prints, per seed and group, the steps stored, the span of x and y they reached, the
closest of them to the goal and, per region, the share and count of steps inside it. A region is one or more
bounds on the torso's x or y in metres, joined by commas: "x<-6" (west of x = -6 m), "x<-6,y>2" (the bend's column
north of y = 2 m). Positions are the centres of the bins (1/N m wide), so a bound between two bin centres decides
alike for every step in a bin. Session 31 wrote Ant Maze's README from these figures, computed by hand then.
"""
from __future__ import annotations

import argparse
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

GROUPS = ("population", "rl")
_BOUND = re.compile(r"^\s*([xy])\s*(<=|>=|<|>)\s*(-?\d+(?:\.\d*)?|-?\.\d+)\s*$")
_OPS = {"<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal}


def parse_region(text: str) -> list[tuple[str, str, float]]:
    """'x<-6,y>2' -> [('x', '<', -6.0), ('y', '>', 2.0)]."""
    bounds = []
    for part in text.split(","):
        m = _BOUND.match(part)
        if m is None:
            raise ValueError(f"region {text!r}: {part.strip()!r} is not a bound; a region is bounds joined by commas, "
                             "each 'x' or 'y', then one of < <= > >=, then a number of metres (e.g. 'x<-6,y>2')")
        bounds.append((m.group(1), m.group(2), float(m.group(3))))
    return bounds


def region_summary(counts: np.ndarray, x0: float, y0: float, bins: int, goal, regions: list[str]) -> list[dict]:
    """One row per seed and group with steps stored: counts [seeds, groups, x bins, y bins] on a grid whose lower
    left corner is (x0, y0) with ``bins`` bins a metre."""
    counts = np.asarray(counts)
    nx, ny = counts.shape[2:]
    cx, cy = x0 + (np.arange(nx) + 0.5) / bins, y0 + (np.arange(ny) + 0.5) / bins
    X, Y = np.meshgrid(cx, cy, indexing="ij")
    distance = np.hypot(X - float(goal[0]), Y - float(goal[1]))
    masks = {}
    for text in regions:
        inside = np.ones((nx, ny), bool)
        for axis, op, value in parse_region(text):
            inside &= _OPS[op](X if axis == "x" else Y, value)
        masks[text] = inside
    rows = []
    for seed in range(counts.shape[0]):
        for g in range(counts.shape[1]):
            h = counts[seed, g]
            total = int(h.sum())
            if total == 0:
                continue
            xs, ys = np.nonzero(h.sum(axis=1))[0], np.nonzero(h.sum(axis=0))[0]
            rows.append({"seed": seed, "group": GROUPS[g] if g < len(GROUPS) else str(g), "steps": total,
                         "x": (float(cx[xs.min()]), float(cx[xs.max()])), "y": (float(cy[ys.min()]), float(cy[ys.max()])),
                         "closest_to_goal": float(distance[h > 0].min()),
                         "regions": {t: (int(h[m].sum()), float(h[m].sum()) / total) for t, m in masks.items()}})
    return rows


def run_summary(run_dir: str, regions: list[str]) -> list[dict]:
    """``region_summary`` of a run folder, with its seeds' own numbers and its env's grid and goal."""
    import envs
    from jerl.train import load_run
    for text in regions:            # bad input is refused before the env is built
        parse_region(text)
    config, _, seeds = load_run(run_dir)
    path = os.path.join(run_dir, "visits.npy")
    if not config.visit_bins or not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir}: no visits.npy; the run must be made with --visit-bins N (N > 0)")
    env = envs.make(config.env, **config.env_kwargs)
    x0, _, y0, _ = env.position_extent
    rows = region_summary(np.load(path), x0, y0, config.visit_bins, env.goal, regions)
    for r in rows:
        r["seed"] = int(seeds[r["seed"]])
    return rows


def table(rows: list[dict], regions: list[str]) -> str:
    head = ["seed", "group", "steps", "x reached (m)", "y reached (m)", "closest to the goal (m)"] + \
        [f"{t} (share, steps)" for t in regions]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["seed"]), r["group"], f"{r['steps']:,}", f"{r['x'][0]:.2f} to {r['x'][1]:.2f}",
                 f"{r['y'][0]:.2f} to {r['y'][1]:.2f}", f"{r['closest_to_goal']:.2f}"]
        cells += [f"{share:.2%} ({n:,})" for n, share in (r["regions"][t] for t in regions)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--region", nargs="*", default=[], help="bounds joined by commas, e.g. 'x<-6,y>2'")
    a = p.parse_args(argv)
    try:
        rows = run_summary(a.run_dir, a.region)
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))
    print(table(rows, a.region))


if __name__ == "__main__":
    main()
