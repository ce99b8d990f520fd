"""A step of jerl's rollout against the raw env step at the same batch (issue 26, the first target: "a batched Ant
step inside jerl's rollout (26 members) within 1.1x of the raw env step at the same batch"), in one process.

    python benchmarks/rollout_step.py --env ant --algos td3 evorainbow evorainbow-exp --seeds 1 3 --out rollout_step.json
    python benchmarks/rollout_step.py --quick          # pendulum, 1 seed: a CPU smoke test

For each algorithm's generation it plays ``jerl.rollout.rollout`` as ``ERL._play`` calls it: the generation's
batch (population, explorers, the champion's and the RL actor's tests), the policy of every member through
``ERL._policy``, the first N + E members recorded into rows of the episode length, over ``--seeds`` vmapped runs.
Every member plays the RL actor's genome and restarts its episode when it ends, so that the loop runs exactly its
limit whatever the falls. Beside it, the raw batched step (``vmap(env.step)`` under uniform random actions) at the
members' batch and at seeds x members, in the same kind of loop (a ``while`` with a traced trip count). Each loop
is timed at two trip counts and the difference is divided by the extra steps, so resets, the rows' zeroing and
the call itself cancel out.

Whole runs measured 2.1-2.3 ms a generation step at 3 seeds x 26 members on an H100 (EvoRainbow-Exp on Ant,
2026-12-22, from its chunk times less its updates) where the raw step at 26 was 1.45-1.6 ms: this says how much of
that is jerl's rollout and how much the batch of 78.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.throughput import best_of  # noqa: E402
from jerl import presets  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.rollout import rollout  # noqa: E402
from jerl.train import stack_hparams  # noqa: E402


def per_step_ms(fn, short: int, long: int, repeats: int) -> float:
    """Milliseconds of one more loop trip: ``fn(steps)`` timed at two trip counts (the first calls compile); NaN
    where the longer loop did not take longer (the trips are below the timer's noise: give more --steps)."""
    jax.block_until_ready(fn(short))
    jax.block_until_ready(fn(long))
    ms = 1e3 * (best_of(lambda: fn(long), repeats) - best_of(lambda: fn(short), repeats)) / (long - short)
    if ms <= 0:
        print(f"the {long}-trip loop was no slower than the {short}-trip one: below the timer's noise, "
              "give more --steps", file=sys.stderr)
    return ms if ms > 0 else float("nan")


def raw_step(env, batch: int):
    """``steps`` -> final observations: ``batch`` envs stepped ``steps`` times under uniform random actions."""
    lo, hi = env.spec.action_low, env.spec.action_high

    @jax.jit
    def run(steps):
        key = jax.random.PRNGKey(0)
        states = jax.vmap(env.reset)(jax.random.split(key, batch))

        def body(c):
            i, s, k = c
            k, ka = jax.random.split(k)
            a = jax.random.uniform(ka, (batch, env.spec.action_size), minval=lo, maxval=hi)
            return i + 1, jax.vmap(env.step)(s, a), k
        return jax.lax.while_loop(lambda c: c[0] < steps, body, (jnp.int32(0), states, key))[1].obs
    return lambda steps: run(jnp.int32(steps))


def jerl_step(erl: ERL, seeds: int, hp):
    """``steps`` -> returns: the generation's batched rollout of ``seeds`` vmapped runs, ``steps`` steps long."""
    cfg, N, E, T = erl.config, erl.n_pop, erl.n_explore, erl.env.spec.episode_length
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    states = jax.jit(jax.vmap(erl.init))(keys, stack_hparams([hp] * seeds))

    def play(s, key, steps):
        flat = jnp.tile(erl._own_policy(s), (erl.batch_size, 1))
        limits = jnp.full((erl.batch_size,), steps, jnp.int32)
        traj = rollout(erl.env, erl._policy(s, flat, jnp.bool_(False)), key, limits, T,
                       erl.rl_hparams(s.hp).gamma, restart=jnp.ones((erl.batch_size,), bool), record=N + E)
        return traj.returns, traj.valid.sum()
    run = jax.jit(jax.vmap(play, (0, 0, None)))
    return lambda steps: run(states, keys, jnp.int32(steps))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--algos", nargs="+", default=["td3", "evorainbow", "evorainbow-exp"])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3])
    p.add_argument("--steps", type=int, nargs=2, default=[50, 250], metavar=("SHORT", "LONG"),
                   help="the two trip counts each loop is timed at")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="pendulum, 1 seed, short loops: a CPU smoke test")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    if a.quick:
        a.env, a.algos, a.seeds, a.steps, a.repeats = "pendulum", ["evorainbow"], [1], [20, 400], 3
    short, long = a.steps
    if not 0 < short < long:
        p.error(f"--steps SHORT LONG must satisfy 0 < SHORT < LONG, got {short} {long}")
    rows, raw = [], {}
    print("| algo | seeds | members | ms per rollout step | raw step, members' batch | raw step, seeds x members "
          "| rollout / raw (seeds x members) |\n|---|---|---|---|---|---|---|", flush=True)
    for algo in a.algos:
        config, hp = presets.make(algo, a.env)
        erl = ERL(config)
        for seeds in a.seeds:
            for b in (erl.batch_size, seeds * erl.batch_size):
                if b not in raw:
                    raw[b] = per_step_ms(raw_step(erl.env, b), short, long, a.repeats)
            ms = per_step_ms(jerl_step(erl, seeds, hp), short, long, a.repeats)
            row = {"algo": algo, "seeds": seeds, "members": erl.batch_size, "ms_per_rollout_step": ms,
                   "raw_ms_members": raw[erl.batch_size], "raw_ms_seeds_x_members": raw[seeds * erl.batch_size]}
            row["ratio"] = ms / row["raw_ms_seeds_x_members"]
            rows.append(row)
            print(f"| {algo} | {seeds} | {erl.batch_size} | {ms:.3f} | {row['raw_ms_members']:.3f} | "
                  f"{row['raw_ms_seeds_x_members']:.3f} | {row['ratio']:.2f} |", flush=True)
            if a.out:
                with open(a.out, "w") as f:
                    json.dump({"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "env": a.env,
                               "steps": [short, long], "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
