"""The paper's MuJoCo comparison (its Figure 10, locomotion part): EvoRainbow, EvoRainbow-Exp and TD3 with the
release's per-task settings, seeds vmapped in one program per (algorithm, task).

    python experiments/locomotion.py --envs ant --algos evorainbow evorainbow-exp td3 --seeds 0 1 2 \
        --out experiments/results/locomotion

Writes, per (algo, env): OUT/ALGO-ENV/{config.json, metrics.csv, final.json, tb/}, and OUT/summary.json with the
final greedy returns (mean and spread over seeds), wall time and frames/s.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets  # noqa: E402
from jerl.logger import write_json  # noqa: E402
from jerl.train import train  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant"])
    p.add_argument("--algos", nargs="+", default=["evorainbow", "evorainbow-exp", "td3"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--td3-num-envs", type=int, default=1,
                   help="exploration episodes per generation for the td3 baseline")
    p.add_argument("--out", default="experiments/results/locomotion")
    a = p.parse_args()
    print("reproduce with: python " + " ".join(shlex.quote(x) for x in sys.argv), flush=True)
    summary_path = os.path.join(a.out, "summary.json")
    summary = json.load(open(summary_path)) if os.path.exists(summary_path) else {}
    for env in a.envs:
        for algo in a.algos:
            extra = {"num_envs": a.td3_num_envs} if algo == "td3" else {}
            config, hp = presets.make(algo, env, frames=a.frames, **extra)
            _, s = train(config, hp, a.seeds, out_dir=os.path.join(a.out, f"{algo}-{env}"), progress=False)
            summary[f"{algo}/{env}"] = s
            os.makedirs(a.out, exist_ok=True)
            write_json(summary_path, summary)
            print(f"{algo:>15} {env:<10} rl {s['rl_return_mean']:9.1f} +- {s['rl_return_std']:7.1f}"
                  + (f" | champion {s['champion_return_mean']:9.1f} +- {s['champion_return_std']:7.1f}"
                     if "champion_return_mean" in s else "")
                  + f" | {s['wall_s']:7.1f}s, {s['frames_per_s']:,.0f} frames/s", flush=True)


if __name__ == "__main__":
    main()
