"""How long the runs of a device_slice.sh queue should take on a GPU, before spending device time on them.

    python tools/queue_plan.py tools/ant-1m.queue --ms-per-step 1.4 --updates-per-s evorainbow=2300 td3=5300

Per run it works out, from the preset and the flags, the expected stored frames per generation (a real
generation: population and explorers play whole episodes; with probability 1 - theta the population plays H
steps instead; explorers that restart play exactly one episode length), hence the generations to FRAMES, the
sequential env steps (generations x episode length: a generation's rollout lasts until its longest episode,
test episodes included, ends; persistent explorers' generations last their window, except every
``test_every``-th) and the gradient updates (one per stored frame after the warm-up). The time is sequential
steps x ms-per-step + updates / updates-per-s (the learner's per-seed rate at the run's seed count, from
benchmarks/throughput.py; default for every algorithm with ``--updates-per-s default=...``). It is a floor, not a
forecast: compilation, logging and checkpoint writes between chunks are left out. TD3 on Ant
(tools/td3-ant-1m.queue) plans at 362 s with the H100's rates; the H200 run took 488 s in steady state plus 70 s
to compile, so budget about 1.4x the plan.

Episodes that end early make runs LONGER, not shorter: a generation then stores fewer frames, while it still
lasts until its longest episode (the greedy tests' included) ends, so a run needs more generations of about the
same length. ``--fill ENV=F`` says what share of the planned frames a real generation stores; ``--measure RUN...``
reads it from finished or paused run folders (EvoRainbow-Exp on Ant, 2026-12-22: 0.33, that is 499 generations
where the plan without it has 167, and a wall time 1.04x the plan with it).

    python tools/queue_plan.py --measure experiments/results/ant-1m/evorainbow-exp-ant
    python tools/queue_plan.py tools/ant-1m.queue --ms-per-step 1.4 --updates-per-s 5300 --fill ant=0.33
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def plan(preset_config, theta: float, episode_length: int, fill: float = 1.0) -> dict:
    """Expected generations, sequential steps and updates of one run (see the module docstring); ``fill`` is the
    share of the planned frames per generation that a real generation stores."""
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"fill must be in (0, 1] (the share of a generation's planned frames it stores), got {fill}")
    c, T = preset_config, episode_length
    # Persistent explorers (explore_window) play W steps per generation; the generation still lasts a whole
    # episode when it tests (every test_every-th) or when a population plays.
    W = c.explore_window or T
    explorers = c.num_envs * W
    N, sur = c.ea.pop_size, c.surrogate
    real = N * T + explorers
    surrogate_on = N > 0 and sur.source != "none" and sur.form == "hstep" and sur.usage == "generation"
    short = N * min(sur.horizon, T) + explorers
    per_gen = theta * real + (1 - theta) * short if surrogate_on else real
    gens = -(-c.frames // max(int(round(per_gen * fill)), 1))
    tests = -(-gens // c.test_every) if c.num_test_episodes else 0
    steps = gens * T if N else tests * T + (gens - tests) * W
    return {"frames_per_generation": per_gen, "generations": gens, "sequential_steps": steps,
            "updates": max(c.frames - max(c.warmup_frames, c.learning_starts), 0)}


def measured_fill(run_dir: str) -> dict:
    """A run folder's frames per generation against its plan's: the fill that ``plan`` takes (the mean over seeds
    of frames reached / generations played, divided by the plan's frames per generation)."""
    import csv

    from jerl.algorithm import ERL
    from jerl.train import load_run
    config, hps, seeds = load_run(run_dir)
    planned = plan(config, float(hps[0].theta), ERL(config).env.spec.episode_length)["frames_per_generation"]
    last = {}
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        for row in csv.DictReader(f):
            last[row["seed"]] = (int(row["generation"]) + 1, int(row["frames"]))
    if not last:
        raise ValueError(f"{run_dir}/metrics.csv has no generations yet")
    per_gen = sum(frames / gens for gens, frames in last.values()) / len(last)
    return {"run": run_dir, "seeds": len(last), "generations": [g for g, _ in last.values()],
            "frames_per_generation": per_gen, "planned_frames_per_generation": planned, "fill": per_gen / planned}


def _queue_runs(path):
    for line in open(path):
        if line.strip():
            name, *flags = line.split()
            yield name, flags


def _flag(flags, name, default=None, many=False):
    if name not in flags:
        return default
    i = flags.index(name) + 1
    if not many:
        return flags[i]
    out = []
    while i < len(flags) and not flags[i].startswith("--"):
        out.append(flags[i])
        i += 1
    return out


def _by_name(items) -> dict:
    """'name=value' items (a bare value is 'default=value') as a dict of floats."""
    return {k: float(v) for k, v in (item.split("=", 1) if "=" in item else ("default", item) for item in items)}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("queue", nargs="?")
    p.add_argument("--measure", nargs="+", metavar="RUN_DIR",
                   help="print the fill of these run folders (config.json, metrics.csv) instead of a plan")
    p.add_argument("--ms-per-step", nargs="+", metavar="[ENV=]MS",
                   help="batched env step latency on the card, per env ('ant=1.4 trap-maze=0.1'); a bare number "
                        "or 'default=MS' for the rest (a point-mass maze steps far faster than MJX's Ant)")
    p.add_argument("--updates-per-s", nargs="+", default=[], metavar="ALGO=RATE",
                   help="per-seed learner rates; 'default=RATE' for the rest")
    p.add_argument("--overhead", type=float, default=1.4,
                   help="expected wall time over the floor (compiles, logging, checkpoints): TD3 on Ant took 1.4x")
    p.add_argument("--session-s", type=float, default=1800.0,
                   help="device time one session holds: a run's replay buffer does not outlive its machine, so a "
                        "run must finish within one")
    p.add_argument("--fill", nargs="+", default=[], metavar="[ENV=]F",
                   help="share of a generation's planned frames that it stores, per env (episodes that end early; "
                        "--measure gives it); 1 where not given")
    a = p.parse_args()
    if a.measure:
        print("| run | seeds | generations | frames per generation | planned | fill |\n|---|---|---|---|---|---|")
        for d in a.measure:
            m = measured_fill(d)
            print(f"| {d} | {m['seeds']} | {', '.join(map(str, m['generations']))} | {m['frames_per_generation']:,.0f} "
                  f"| {m['planned_frames_per_generation']:,.0f} | {m['fill']:.2f} |")
        return
    if not a.queue or not a.ms_per_step:
        p.error("a plan needs QUEUE and --ms-per-step (or give --measure RUN_DIR...)")
    from jerl import presets
    from jerl.algorithm import ERL
    from jerl.cli import _parse_config
    rates = _by_name(a.updates_per_s)
    step_ms = _by_name(a.ms_per_step)
    fills = _by_name(a.fill)
    total = 0.0
    print(f"| run | generations | sequential steps | updates | env s | learner s | total s | x{a.overhead:g} | fits a "
          f"session ({a.session_s:,.0f} s) |\n|---|---|---|---|---|---|---|---|---|")
    for name, flags in _queue_runs(a.queue):
        algo, env = _flag(flags, "--algo", "evorainbow"), _flag(flags, "--env", "pendulum")
        overrides = _parse_config(_flag(flags, "--cfg", [], many=True))
        for flag, field in (("--num-envs", "num_envs"), ("--pop-size", "ea.pop_size"), ("--frames", "frames")):
            if _flag(flags, flag) is not None:
                overrides[field] = int(_flag(flags, flag))
        config, hp = presets.make(algo, env)
        config = config.override(overrides)
        T = ERL(config).env.spec.episode_length
        fill = fills.get(env, fills.get("default", 1.0))
        if not 0.0 < fill <= 1.0:
            p.error(f"--fill for {env!r} must be in (0, 1], got {fill:g}")
        r = plan(config, float(getattr(hp, "theta", 1.0)), T, fill)
        rate = rates.get(algo, rates.get("default"))
        ms = step_ms.get(env, step_ms.get("default"))
        if ms is None:
            p.error(f"--ms-per-step has no value for env {env!r} (give '{env}=MS' or 'default=MS')")
        env_s = r["sequential_steps"] * ms / 1e3
        learn_s = r["updates"] / rate if rate else float("nan")
        total += env_s + learn_s
        expected = a.overhead * (env_s + learn_s)
        fits = "yes" if expected <= a.session_s else "no: needs a cheaper step or update"
        print(f"| {name} | {r['generations']:,} | {r['sequential_steps']:,} | {r['updates']:,} | {env_s:,.0f} | "
              f"{learn_s:,.0f} | {env_s + learn_s:,.0f} | {expected:,.0f} | {fits} |")
    print(f"\nall runs, one after the other: {total:,.0f} s")


if __name__ == "__main__":
    main()
