"""Throughput harness: raw batched env steps/s, TD3 updates/s, and whole runs' frames/s, measured side by
side in one process on whatever device JAX sees. Prints a table and writes JSON.

    python benchmarks/throughput.py --env ant --out benchmarks/results/throughput.json
    python benchmarks/throughput.py --quick          # small sizes, a minute on a CPU

Each whole run is also timed as a plain Python loop over the jitted generation step (the ratio says what the
chunked scan buys), and against its physical bound: the env-step latency and the update rate measured above.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from jerl import presets  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.learners import PopulationSignals  # noqa: E402
from jerl.replay import replay_add, replay_init  # noqa: E402
from jerl.train import stack_hparams  # noqa: E402
from benchmarks.aot import compiled, scan_loop, until_frames  # noqa: E402


def best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return min(times)


def env_steps(env_name, batches, steps, backend):
    env = envs.make(env_name, **({"backend": backend} if backend else {}))
    rows = []
    for b in batches:
        def run(key):
            states = jax.vmap(env.reset)(jax.random.split(key, b))

            def body(s, k):
                a = jax.random.uniform(k, (b, env.action_size), minval=-1, maxval=1)
                return jax.vmap(env.step)(s, a), ()
            s, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
            return s.obs
        f = jax.jit(run)
        t = time.perf_counter()
        jax.block_until_ready(f(jax.random.PRNGKey(0)))
        compile_s = time.perf_counter() - t
        sec = best_of(lambda: f(jax.random.PRNGKey(1)))
        rows.append({"batch": b, "steps_per_s": b * steps / sec, "ms_per_batched_step": 1e3 * sec / steps,
                     "compile_s": compile_s})
    return rows


def learner_program(env_name, algo, n_seeds, n_updates, config_overrides, traced_count=False):
    """The update loop alone, as td3_updates times it: ``(f, states, keys)`` where ``f(states, keys)`` (jitted,
    vmapped over ``n_seeds``) runs ``n_updates`` gradient updates per seed on a buffer of random rows. With
    ``traced_count`` the count is a traced argument instead, ``f(states, keys, n)``, as in a run (whose count is
    the frames a generation stored), so that the loop is not a fixed-trip one: ``benchmarks/device_profile.py
    --updates`` profiles that form, where the rates here keep the form they were first measured in."""
    config, hp = presets.make(algo, env_name, **config_overrides)
    erl = ERL(config)
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    hps = stack_hparams([hp] * n_seeds)
    obs_size, act_size = erl.env.spec.observation_size, erl.env.spec.action_size
    fill = min(config.buffer_size, 100_000)

    def setup(key, hp):
        s = erl.init(key, hp)
        k1, k2 = jax.random.split(key)
        rows = {"obs": jax.random.normal(k1, (fill, obs_size)), "action": jnp.tanh(jax.random.normal(k2, (fill, act_size))),
                "reward": jax.random.normal(k1, (fill,)), "next_obs": jax.random.normal(k2, (fill, obs_size)),
                "terminated": jnp.zeros((fill,), bool)}
        return s.replace(buffer=replay_add(replay_init(jax.tree.map(lambda x: x[0], rows), config.buffer_size),
                                           rows, jnp.ones((fill,), bool)))
    states = jax.jit(jax.vmap(setup))(keys, hps)

    def train_n(s, key, n=n_updates):
        heads = None
        if erl.config.learner.use_pevfa:
            heads = jnp.stack([erl.arch.head(s.learner.actor)] * (config.ea.pop_size + 1))
        signals = PopulationSignals(heads=heads, ea_active=True)
        learner, _ = erl.learner.train(s.learner, s.buffer, key, n, erl.rl_hparams(s.hp), signals)
        return learner.critic
    if traced_count:
        return jax.jit(jax.vmap(train_n, in_axes=(0, 0, None))), states, keys
    return jax.jit(jax.vmap(train_n)), states, keys


def td3_updates(env_name, algo, seeds_list, n_updates, config_overrides):
    rows = []
    for n_seeds in seeds_list:
        f, states, keys = learner_program(env_name, algo, n_seeds, n_updates, config_overrides)
        jax.block_until_ready(f(states, keys))
        sec = best_of(lambda: f(states, keys))
        rows.append({"algo": algo, "seeds": n_seeds, "updates_per_s_per_seed": n_updates / sec,
                     "updates_per_s_total": n_updates * n_seeds / sec})
    return rows


def plain_loop(env_name, algo, seeds, frames, config_overrides):
    """The same algorithm as a plain Python loop over generations, each calling the jitted (vmapped) generation
    step and waiting for it: what a straightforward port would do. Compile time is kept out of the rate."""
    config, hp = presets.make(algo, env_name, frames=frames, **config_overrides)
    erl = ERL(config)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    states = jax.jit(jax.vmap(erl.init))(keys, stack_hparams([hp] * seeds))
    # Donated, as jerl's chunks are: otherwise each call would also copy the replay buffer, a cost of the port's
    # carelessness rather than of the loop.
    step, compile_s = compiled(jax.jit(jax.vmap(erl.step), donate_argnums=0), states)
    states, wall, _, gens = until_frames(step, states, frames)
    return {"algo": algo, "seeds": seeds, "generations": gens, "wall_s": wall, "compile_s": compile_s,
            "frames_per_s_total": int(np.asarray(states.frames).sum()) / wall if wall > 0 else float("nan")}


def bound(run: dict, env_rows: list, update_rows: list, episode_length: int, batch: int, untrained: int) -> dict:
    """The physical floor of a run measured in the same process: its generations times the episode length (every
    generation's rollout runs until its longest episode ends; on Ant the RL and test episodes usually last the
    full T) times the batched env-step latency at the nearest measured batch size, plus its gradient updates (one
    per stored frame once training has started: the ``untrained`` warm-up frames get none) over the learner's
    measured rate for that many seeds."""
    step = min(env_rows, key=lambda r: abs(r["batch"] - batch))
    upd = [r for r in update_rows if r["algo"] == run["algo"]]
    if not upd:
        return {}
    upd = min(upd, key=lambda r: abs(r["seeds"] - run["seeds"]))
    gens = max(run["generations"])
    env_s = gens * episode_length * step["ms_per_batched_step"] / 1e3
    learn_s = max(run["frames_per_seed"] - untrained, 0) / upd["updates_per_s_per_seed"]
    return {"bound_s": env_s + learn_s, "bound_env_s": env_s, "bound_learner_s": learn_s,
            "bound_batch_measured": step["batch"]}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--backend", default=None)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 6, 26, 64, 256, 1024, 4096])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--update-seeds", type=int, nargs="+", default=[1, 3, 5])
    p.add_argument("--run-frames", type=int, default=30_000)
    p.add_argument("--run-seeds", type=int, default=3)
    p.add_argument("--algos", nargs="+", default=["td3", "evorainbow", "evorainbow-exp"])
    p.add_argument("--run-algos", nargs="+", default=None,
                   help="algorithms timed as whole runs (default: --algos; each costs two compiles: the scanned chunk and "
                        "the plain loop's step)")
    p.add_argument("--no-runs", action="store_true", help="skip the whole-run measurements")
    p.add_argument("--no-plain", action="store_true", help="skip the plain-loop comparison")
    p.add_argument("--quick", action="store_true", help="tiny sizes for a smoke test on a CPU")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    overrides = {}
    if a.backend:
        overrides["env_options"] = (("backend", a.backend),)
    if a.quick:
        a.env, a.batches, a.steps, a.updates, a.update_seeds, a.run_frames, a.run_seeds = (
            "pendulum", [1, 16], 50, 200, [1, 2], 3000, 2)
    def save():
        if a.out:
            os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
            with open(a.out, "w") as f:
                json.dump(result, f, indent=2)

    device = jax.devices()[0]
    result = {"device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
              "python": platform.python_version(), "xla_flags": os.environ.get("XLA_FLAGS", ""), "env": a.env,
              "backend": a.backend}
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}", flush=True)
    result["env_steps"] = env_steps(a.env, a.batches, a.steps, a.backend)
    for r in result["env_steps"]:
        print(f"env {a.env} batch {r['batch']:>5}: {r['steps_per_s']:>12,.0f} steps/s "
              f"({r['ms_per_batched_step']:.2f} ms per batched step, compile {r['compile_s']:.1f}s)", flush=True)
    save()
    result["updates"] = []
    for algo in a.algos:
        result["updates"] += td3_updates(a.env, algo, a.update_seeds, a.updates, overrides)
    for r in result["updates"]:
        print(f"learner of {r['algo']:<15} x{r['seeds']}: {r['updates_per_s_per_seed']:>9,.0f} updates/s per seed, "
              f"{r['updates_per_s_total']:>9,.0f} total", flush=True)
    save()
    result["runs"] = []
    for algo in [] if a.no_runs else (a.run_algos or a.algos):
        r = scan_loop(a.env, algo, a.run_seeds, a.run_frames, overrides)
        r.update(bound(r, result["env_steps"], result["updates"], r["episode_length"], r["env_batch"],
                       r["untrained_frames"]))
        if not a.no_plain:
            r["plain_loop"] = plain_loop(a.env, algo, a.run_seeds, a.run_frames, overrides)
        result["runs"].append(r)
        save()
        line = (f"run {r['algo']:<15} x{r['seeds']} seeds, {r['frames_per_seed']} frames: {r['wall_s']:.1f}s "
                f"({r['frames_per_s_total']:,.0f} frames/s total; compile {r['compile_s']:.1f}s)")
        if "bound_s" in r:
            line += f" | bound {r['bound_s']:.1f}s (env {r['bound_env_s']:.1f} + learner {r['bound_learner_s']:.1f})"
        if "plain_loop" in r:
            pl = r["plain_loop"]
            line += f" | plain loop {pl['frames_per_s_total']:,.0f} frames/s"
        print(line, flush=True)
    if result["runs"]:
        # Rates without compile on both sides (both compiled ahead of time), over the same run.
        print("\n| algo | seeds | jerl frames/s | plain loop frames/s | jerl / plain | wall (s) | bound (s) | wall / bound |")
        print("|---|---|---|---|---|---|---|---|")
        for r in result["runs"]:
            pl = r.get("plain_loop", {}).get("frames_per_s_total", float("nan"))
            b = r.get("bound_s", float("nan"))
            j = r["frames_per_s_total"]
            print(f"| {r['algo']} | {r['seeds']} | {j:,.0f} | {pl:,.0f} | {j / pl:.2f} | {r['wall_s']:.1f} | "
                  f"{b:.1f} | {r['wall_s'] / b:.2f} |")
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
