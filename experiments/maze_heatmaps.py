"""Where the agents went while they learned, as the paper's Figure 4: per algorithm, a visitation heatmap of the
population's and of the RL explorer's stored steps over the whole run, summed over seeds.

    python experiments/maze_heatmaps.py --env trap-maze --algos evorainbow-exp evorainbow sac --seeds 0 1 2 \
        --out experiments/results/heatmaps

Writes OUT/ALGO-ENV/ (the run folder: metrics.csv, final.json, visits.npy [seeds, 2, x bins, y bins]),
OUT/heatmap-ALGO-ENV-{population,rl}.png and OUT/summary.json (final returns, goal reached). For runs made
elsewhere (`jerl train --visit-bins 8`), `experiments/report.py` draws the same pictures from their folders.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from jerl import presets  # noqa: E402
from jerl.logger import write_json  # noqa: E402
from jerl.plots.heatmap import counts_heatmap  # noqa: E402
from jerl.train import load_run, train  # noqa: E402


def run(env_name, algo, seeds, frames, out, bins=8, **overrides):
    config, hp = presets.make(algo, env_name, frames=frames, visit_bins=bins, **overrides)
    run_dir = os.path.join(out, f"{algo}-{env_name}")
    _, summary = train(config, hp, seeds, out_dir=run_dir, progress=False)
    return {**{k: summary[k] for k in summary if k.endswith(("_mean", "_std")) or k in ("wall_s", "frames")},
            **run_pictures(run_dir, out)}


def run_pictures(run_dir: str | list[str], out: str | None) -> dict:
    """The heatmaps of one maze run folder (its visits.npy, summed over seeds), or of several folders holding
    different seeds of one run (their counts put together in seed order), as
    OUT/heatmap-ALGO-ENV-{population,rl}.png (none when ``out`` is None), and which seeds' stored steps reached
    the goal."""
    dirs = [run_dir] if isinstance(run_dir, str) else list(run_dir)
    config, seeds, counts = None, [], []
    for d in dirs:
        config, _, folder_seeds = load_run(d)
        path = os.path.join(d, "visits.npy")
        if not config.visit_bins or not os.path.exists(path):
            raise FileNotFoundError(f"{d}: no visits.npy; the run must be made with --visit-bins N (N > 0)")
        seeds += list(folder_seeds)
        counts.append(np.load(path))
    # [seeds, 2, x, y] in seed order, as the scores' per-seed lists are
    per_seed = np.concatenate(counts)[np.argsort(seeds, kind="stable")]
    seeds = sorted(seeds)
    visits = per_seed.sum(axis=0)
    env = envs.make(config.env, **config.env_kwargs)
    pictures = {}
    for i, who in enumerate(("population", "rl") if out is not None else ()):
        if who == "population" and not config.ea.pop_size:
            continue
        picture = os.path.join(out, f"heatmap-{config.algo}-{config.env}-{who}.png")
        counts_heatmap(visits[i], env, picture, title=f"{config.algo} on {config.env}: {who} ({len(seeds)} seeds)")
        pictures[who] = picture
    # A seed reached the goal in training when some stored step lies in a bin wholly within the task's success
    # radius (``env.success_radius``: the point mazes' 0.5; their episodes go on at the goal), so that every step
    # counted was a success. On a task whose episodes end
    # on entering the radius (Ant Maze: ``env.ends_at_goal``), the step that enters it ends the episode and the
    # stored steps stop short of it, so there the count says nothing and is left out (None); the test episodes'
    # success rate is the measure. The closest stored step (its bin's centre) is given for every task.
    gx, gy = (float(v) for v in env.goal)
    x0, _, y0, _ = env.position_extent
    bins = config.visit_bins
    nx, ny = per_seed.shape[2:]
    cx, cy = x0 + (np.arange(nx) + 0.5) / bins, y0 + (np.arange(ny) + 0.5) / bins
    distance = np.hypot(cx[:, None] - gx, cy[None, :] - gy)                 # bin centres to the goal [x, y]
    visited = per_seed.sum(axis=1) > 0                                        # [seeds, x, y]
    if env.ends_at_goal:
        reached = None
    else:
        # a bin lies wholly within the disc when its farthest corner does (the disc is convex)
        far_x = np.maximum(np.abs(cx - 0.5 / bins - gx), np.abs(cx + 0.5 / bins - gx))
        far_y = np.maximum(np.abs(cy - 0.5 / bins - gy), np.abs(cy + 0.5 / bins - gy))
        inside = np.hypot(far_x[:, None], far_y[None, :]) <= env.success_radius
        reached = [bool((v & inside).any()) for v in visited]
    closest = [float(distance[v].min()) if v.any() else float("nan") for v in visited]
    return {"reached_goal_per_seed": reached, "closest_to_goal_per_seed": closest, "pictures": pictures}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="trap-maze")
    p.add_argument("--algos", nargs="+", default=["evorainbow-exp", "evorainbow", "sac"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--bins", type=int, default=8, help="bins per maze cell")
    p.add_argument("--out", default="experiments/results/heatmaps")
    a = p.parse_args(argv)
    print("reproduce with: python experiments/maze_heatmaps.py " + " ".join(shlex.quote(x) for x in sys.argv[1:]))
    os.makedirs(a.out, exist_ok=True)
    summary = {}
    for algo in a.algos:
        summary[f"{algo}/{a.env}"] = run(a.env, algo, a.seeds, a.frames, a.out, a.bins)
        write_json(os.path.join(a.out, "summary.json"), summary)
        print(json.dumps({algo: summary[f"{algo}/{a.env}"]}, indent=1), flush=True)


if __name__ == "__main__":
    main()
