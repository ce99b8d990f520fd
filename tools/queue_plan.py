"""How long the runs of a device_slice.sh queue should take on a GPU, before spending device time on them.

    python tools/queue_plan.py tools/ant-1m.queue --ms-per-step 1.4 --updates-per-s evorainbow=2300 td3=5300

Per run it works out, from the preset and the flags, the expected stored frames per generation (a real
generation: population and explorers play whole episodes; with probability 1 - theta the population plays H
steps instead; explorers that restart play exactly one episode length), hence the generations to FRAMES, the
sequential env steps (generations x episode length: a generation's rollout lasts until its longest episode,
test episodes included, ends; persistent explorers' generations last their window, except every
``test_every``-th, unless its tests are persistent too) and the gradient updates (one per stored frame after the warm-up). The time is sequential
steps x ms-per-step + updates / updates-per-s (the learner's per-seed rate at the run's seed count, from
benchmarks/throughput.py; default for every algorithm with ``--updates-per-s default=...``). It is a floor, not a
forecast: compilation, logging and checkpoint writes between chunks are left out. TD3 on Ant
(tools/td3-ant-1m.queue) plans at 362 s with the H100's rates; the H200 run took 488 s in steady state plus 70 s
to compile, so budget about 1.4x the plan.

Episodes that end early make runs LONGER, not shorter: a generation then stores fewer frames, while it still
lasts until its longest episode (the greedy tests' included) ends, so a run needs more generations of about the
same length. ``--fill ENV=F`` says what share of the planned frames a generation after the RL warm-up stores;
``--measure RUN...`` reads it from finished or paused run folders, with the update spread (``--spread``): seeds
vmapped in one program that store different frames a generation all wait for the one with the most updates.
The RL warm-up is planned apart: only the explorers play, so it costs its frames / explorers steps (its
generation count is a lower bound where random episodes end early; its steps are not). EvoRainbow-Exp on Ant
(2026-12-22): 251-266 warm-up generations, then fill 0.66 and spread 1.25; the plan with them is 597 s, and the
run took 932 s on an H100.

Where episodes end far short of their limit, a generation is not an episode length long either: it lasts until its
longest episode ends. MinAtar's limit is 10,000 steps, and EvoRainbow-Exp's Breakout generations (5 members, the
RL actor, 10 greedy tests each of the champion and the RL actor) lasted 108.9 steps on average after the warm-up.
``--gen-steps NAME|ENV=S`` gives that length (``--measure`` prints it), and ``--fill`` and ``--gen-steps`` take a
queue line's name as well as an env, since both differ by algorithm on the same task. With that run's fill,
length, spread and the rates fitted to its chunk wall times (0.43 ms a step, 5,045 updates/s per seed at 3 seeds,
H100), it plans at 409 s; it took 450 s, 408 s after its first chunk (experiments/results/minatar-1m).

    python tools/queue_plan.py --measure experiments/results/ant-1m/evorainbow-exp-ant
    python tools/queue_plan.py tools/ant-1m.queue --ms-per-step 1.4 --updates-per-s 5300 --fill ant=0.66 --spread 1.25
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def plan(preset_config, theta: float, episode_length: int, fill: float = 1.0, gen_steps: float | None = None,
         seeds: int = 1) -> dict:
    """Expected generations, sequential steps and updates of one run (see the module docstring); ``fill`` is the
    share of the planned frames per generation that a real generation stores, ``gen_steps`` the sequential steps
    a generation after the warm-up lasts where that is not the episode length (episodes that end early).

    ``update_spread`` is what ``seeds`` vmapped seeds' surrogate coins cost the learner: each seed trains on the
    frames it stored, and the vmapped update loop runs as long as the seed with the most. A seed's coin is
    independent of the others', so a generation's most is a real generation's frames unless every seed drew the
    surrogate, (1 - theta)^seeds: the spread is that expected most over one seed's mean."""
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"fill must be in (0, 1] (the share of a generation's planned frames it stores), got {fill}")
    if gen_steps is not None and not 0 < gen_steps <= episode_length:
        raise ValueError(f"gen-steps must be in (0, {episode_length}] (a generation's sequential steps, at most "
                         f"one episode of this env), got {gen_steps}")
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
    all_short = (1 - theta) ** max(int(seeds), 1) if surrogate_on else 0.0
    spread = ((1 - all_short) * real + all_short * short) / per_gen
    # The RL warm-up: only the E explorers play (random actions), nobody is tested after the first generation,
    # nothing trains; E explorers in parallel store E frames a step, so it costs its frames / E steps.
    warm = min(c.warmup_frames, c.frames) if c.num_envs else 0
    warm_gens, warm_steps = (-(-warm // explorers), -(-warm // c.num_envs)) if warm else (0, 0)
    gens = -(-(c.frames - warm) // max(int(round(per_gen * fill)), 1))
    # A persistent test (config.persistent_tests) plays its episodes in the windows: no steps of its own.
    tests = -(-gens // c.test_every) if c.num_test_episodes and not c.persistent_tests else 0
    steps = gens * T if N else tests * T + (gens - tests) * W
    # A measured generation length applies where episodes set it; windows with persistent tests set it exactly
    # (W), so an env's figure measured on a population's whole episodes (``--gen-steps ENV=S``) must not.
    if gen_steps is not None and not (not N and c.explore_window and c.persistent_tests):
        steps = int(round(gens * gen_steps))
    return {"frames_per_generation": per_gen, "update_spread": spread,
            "generations": warm_gens + gens, "warmup_generations": warm_gens,
            "sequential_steps": warm_steps + steps, "updates": max(c.frames - max(c.warmup_frames, c.learning_starts), 0)}


def measured_fill(run_dir: str) -> dict:
    """A run folder's frames per generation after the RL warm-up against its plan's: the fill that ``plan`` takes
    (the mean over seeds of frames stored / generations played after the warm-up, divided by the plan's frames per
    generation). Also the updates the vmapped run paid for: its update loop runs, each generation, as many trips
    as the seed that stored the most frames needs, so ``update_spread`` (those summed, over one seed's updates) is
    what the learner's time is multiplied by."""
    import csv

    from jerl.algorithm import ERL
    from jerl.logger import metrics_file, open_metrics
    from jerl.train import load_run
    from tools.chunk_costs import generation_maxima
    config, hps, _ = load_run(run_dir)
    planned = plan(config, float(hps[0].theta), ERL(config).env.spec.episode_length)["frames_per_generation"]
    per_seed = {}   # per seed: generations, frames, RL frames, after the warm-up (generations, frames)
    trained = set()  # generations that some seed played after its warm-up
    with open_metrics(run_dir) as f:
        for row in csv.DictReader(f):
            gens, frames, rl_frames, post = per_seed.get(row["seed"], (0, 0, 0, (0, 0)))
            stored, g = int(row["frames"]) - frames, int(row["generation"])
            if rl_frames >= config.warmup_frames:          # this generation started after the warm-up
                post = (post[0] + 1, post[1] + stored)
                trained.add(g)
            per_seed[row["seed"]] = (gens + 1, int(row["frames"]), int(row["rl_frames"]), post)
    most = generation_maxima(run_dir)  # per generation, the most updates and rollout steps over the seeds
    steps = {g: (m["rollout_steps"], m["train_rollout_steps"]) for g, m in most.items()
             if m["rollout_steps"] is not None}
    if not per_seed or not any(post[0] for *_, post in per_seed.values()):
        raise ValueError(f"{metrics_file(run_dir)} has no generation after the RL warm-up yet")
    played = [post for *_, post in per_seed.values() if post[0]]
    per_gen = sum(frames / gens for gens, frames in played) / len(played)
    one_seed = max(fr for _, fr, _, _ in per_seed.values()) - max(config.warmup_frames, config.learning_starts)
    return {"run": run_dir, "seeds": len(per_seed), "generations": [v[0] for v in per_seed.values()],
            "warmup_generations": [v[0] - v[3][0] for v in per_seed.values()],
            "frames_per_generation": per_gen, "planned_frames_per_generation": planned, "fill": per_gen / planned,
            "update_spread": sum(m["n_updates"] for m in most.values()) / one_seed if one_seed > 0 else float("nan"),
            # the vmapped program's sequential steps: each generation as long as its longest seed's rollout
            "rollout_steps": sum(a for a, _ in steps.values()) if steps else None,
            "train_rollout_steps": sum(b for _, b in steps.values()) if steps else None,
            # what ``plan``'s gen_steps takes: the program's sequential steps per generation after the warm-up
            "steps_per_generation": (sum(steps[g][0] for g in trained if g in steps) / len(trained)
                                     if steps and trained else None)}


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
                   help="print the fill of these run folders (config.json, metrics.csv or .csv.gz) instead of a plan")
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
    p.add_argument("--fill", nargs="+", default=[], metavar="[NAME|ENV=]F",
                   help="share of a generation's planned frames that it stores, per queue line's name or per env "
                        "(episodes that end early; --measure gives it); 1 where not given")
    p.add_argument("--gen-steps", nargs="+", default=[], metavar="[NAME|ENV=]S",
                   help="sequential steps a generation after the warm-up lasts, per queue line's name or per env, "
                        "where episodes end early "
                        "(MinAtar: a generation lasts until its longest episode ends, far short of the 10,000-step "
                        "limit; --measure gives it); one episode length where not given")
    p.add_argument("--spread", type=float, default=None,
                   help="learner time multiplier for vmapped seeds that store different frames a generation "
                        "(--measure's update spread); default: what the run's surrogate coins give at its seed "
                        "count (1 without a surrogate; EvoRainbow, theta 0.6, 5 seeds: 1.35, measured 1.38)")
    a = p.parse_args()
    if a.measure:
        print("| run | seeds | generations (of them warm-up) | frames per generation after warm-up | planned | fill "
              "| update spread | sequential steps (without the tests) | steps per generation after warm-up |\n"
              "|---|---|---|---|---|---|---|---|---|")
        for d in a.measure:
            m = measured_fill(d)
            gens = ", ".join(f"{g} ({w})" for g, w in zip(m["generations"], m["warmup_generations"]))
            fill = f"{m['fill']:.2f}" if m["fill"] >= 0.01 else f"{m['fill']:.2e}"   # MinAtar's are below 0.01
            print(f"| {d} | {m['seeds']} | {gens} | {m['frames_per_generation']:,.0f} | "
                  f"{m['planned_frames_per_generation']:,.0f} | {fill} | {m['update_spread']:.2f} | "
                  + (f"{m['rollout_steps']:,} ({m['train_rollout_steps']:,}) | {m['steps_per_generation']:,.1f} |"
                     if m["rollout_steps"] is not None else "not logged (a run from before 2026-12-22) | |"))
        return
    if not a.queue or not a.ms_per_step:
        p.error("a plan needs QUEUE and --ms-per-step (or give --measure RUN_DIR...)")
    from jerl import presets
    from jerl.algorithm import ERL
    from jerl.cli import _parse_config
    rates = _by_name(a.updates_per_s)
    step_ms = _by_name(a.ms_per_step)
    fills = _by_name(a.fill)
    gen_steps = _by_name(a.gen_steps)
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
        try:
            # a run's own measured value first (fill and generation length differ by algorithm), then its env's
            r = plan(config, float(getattr(hp, "theta", 1.0)), T,
                     fills.get(name, fills.get(env, fills.get("default", 1.0))),
                     gen_steps.get(name, gen_steps.get(env, gen_steps.get("default"))),
                     seeds=len(_flag(flags, "--seeds", ["0"], many=True)))
        except ValueError as e:
            p.error(f"--fill or --gen-steps for {env!r}: {e}")
        rate = rates.get(algo, rates.get("default"))
        ms = step_ms.get(env, step_ms.get("default"))
        if ms is None:
            p.error(f"--ms-per-step has no value for env {env!r} (give '{env}=MS' or 'default=MS')")
        env_s = r["sequential_steps"] * ms / 1e3
        spread = a.spread if a.spread is not None else r["update_spread"]
        learn_s = spread * r["updates"] / rate if rate else float("nan")
        total += env_s + learn_s
        expected = a.overhead * (env_s + learn_s)
        fits = "yes" if expected <= a.session_s else "no: needs a cheaper step or update"
        print(f"| {name} | {r['generations']:,} | {r['sequential_steps']:,} | {r['updates']:,} | {env_s:,.0f} | "
              f"{learn_s:,.0f} | {env_s + learn_s:,.0f} | {expected:,.0f} | {fits} |")
    print(f"\nall runs, one after the other: {total:,.0f} s")


if __name__ == "__main__":
    main()
