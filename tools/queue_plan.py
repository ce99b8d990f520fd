"""How long the runs of a device_slice.sh queue should take on a GPU, before spending device time on them.

    python tools/queue_plan.py tools/ant-1m.queue --ms-per-step 1.4 --updates-per-s evorainbow=2300 td3=5300

Per run it works out, from the preset and the flags, the expected stored frames per generation (a real
generation: population and explorers play whole episodes; with probability 1 - theta the population plays H
steps instead; explorers that restart play exactly one episode length), hence the generations to FRAMES, the
sequential env steps (generations x episode length: a generation's rollout lasts until its longest episode,
test episodes included, ends; persistent explorers' generations last their window, except every
``test_every``-th) and the gradient updates (one per stored frame after the warm-up). Episodes that
terminate early make real runs shorter than this. The time is sequential steps x ms-per-step + updates /
updates-per-s (the learner's per-seed rate at the run's seed count, from benchmarks/throughput.py; default for
every algorithm with ``--updates-per-s default=...``). It is a floor, not a forecast: compilation, logging and
checkpoint writes between chunks are left out. TD3 on Ant (tools/td3-ant-1m.queue) plans at 362 s with the H100's
rates; the H200 run took 488 s in steady state plus 70 s to compile, so budget about 1.4x the plan.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def plan(preset_config, theta: float, episode_length: int) -> dict:
    """Expected generations, sequential steps and updates of one run (see the module docstring)."""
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
    gens = -(-c.frames // int(round(per_gen)))
    tests = -(-gens // c.test_every) if c.num_test_episodes else 0
    steps = gens * T if N else tests * T + (gens - tests) * W
    return {"frames_per_generation": per_gen, "generations": gens, "sequential_steps": steps,
            "updates": max(c.frames - max(c.warmup_frames, c.learning_starts), 0)}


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
    p.add_argument("queue")
    p.add_argument("--ms-per-step", nargs="+", required=True, metavar="[ENV=]MS",
                   help="batched env step latency on the card, per env ('ant=1.4 trap-maze=0.1'); a bare number "
                        "or 'default=MS' for the rest (a point-mass maze steps far faster than MJX's Ant)")
    p.add_argument("--updates-per-s", nargs="+", default=[], metavar="ALGO=RATE",
                   help="per-seed learner rates; 'default=RATE' for the rest")
    p.add_argument("--overhead", type=float, default=1.4,
                   help="expected wall time over the floor (compiles, logging, checkpoints): TD3 on Ant took 1.4x")
    p.add_argument("--session-s", type=float, default=1800.0,
                   help="device time one session holds: a run's replay buffer does not outlive its machine, so a "
                        "run must finish within one")
    a = p.parse_args()
    from jerl import presets
    from jerl.algorithm import ERL
    from jerl.cli import _parse_config
    rates = _by_name(a.updates_per_s)
    step_ms = _by_name(a.ms_per_step)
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
        r = plan(config, float(getattr(hp, "theta", 1.0)), T)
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
