"""Peer benchmark: EvoRL's CEM-RL (PyPI ``evorl-jax``, its ``CEMRLWorkflow``) on a Brax task, frames/s on whatever
device JAX sees, with its settings aligned to CEM-RL's paper defaults (Pourchot & Sigaud 2019) and jerl's
``cem-rl`` preset as far as EvoRL allows. Prints a table and writes JSON.

    python benchmarks/peer_evorl.py --frames 100000 --out benchmarks/results/peer-evorl.json
    python benchmarks/peer_evorl.py --frames 100000 --jerl --out ...   # also jerl's cem-rl, same process and card
    python benchmarks/peer_evorl.py --tiny                              # a smoke test on a CPU (minutes)
    python benchmarks/peer_evorl.py --frames 50000 --jerl --max-s 150 --out ...   # EvoRL's timed loop cut at 150 s

It imports nothing of jerl unless ``--jerl`` is given (then it loads benchmarks/throughput.py and runs its
``scan_loop`` for the cem-rl preset with one seed on the same env, backend and network sizes).

Timing: the workflow is built and its state set up, then one warm-up iteration (two with ``--variant origin``,
whose gradient scan compiles on its first use) compiles ``step`` and ``evaluate``; the timed run then starts again
from the state set up before the warm-up (EvoRL's jitted step does not donate its input), so compilation stays
out of the rate. The timed loop is EvoRL's ``learn()`` without its recorders, checkpoints and per-iteration
host-side statistics: ``step`` and ``evaluate`` every iteration, one device->host read of the frame count per
iteration, until ``--frames`` population frames (EvoRL's ``sampled_timesteps``, jerl's ``frames``) are reached.
"""
from __future__ import annotations

import argparse
import functools
import importlib.metadata as md
import json
import math
import os
import platform
import sys
import time

import jax
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


def evorl_config(a) -> dict:
    """The EvoRL config (its Hydra keys: configs/config.yaml, configs/agent/erl/cemrl.yaml and configs/env/brax/
    <env>.yaml of the EvoRL repository, as overridden by its configs/agent/exp/cemrl/brax-default.yaml), set to
    CEM-RL's paper defaults."""
    pop, T = a.pop_size, a.episode_length
    # EvoRL's RL phase starts after ``warmup_iters`` CEM-only iterations (not after a number of stored frames):
    # CEM-RL / jerl start once ``learning_starts`` frames are stored, i.e. after ceil(ls / (pop * T)) full-length
    # generations.
    warmup_iters = max(1, math.ceil(a.learning_starts / (pop * T)))
    rl_updates = a.rl_updates if a.rl_updates > 0 else pop * T
    return {
        # configs/config.yaml
        "seed": a.seed,
        "enable_jit": True,
        "checkpoint": {"enable": False, "save_interval_steps": 100, "max_to_keep": None},
        "output_dir": "",
        # configs/env/brax/<env>.yaml
        "env": {"env_name": a.env, "env_type": "brax", "max_episode_steps": T},
        # configs/agent/erl/cemrl.yaml (+ brax-default.yaml)
        "num_envs": 1,
        "normalize_obs": False,
        "discount": 0.99,
        "total_episodes": 10**9,            # unused: the timed loop stops at --frames
        "random_timesteps": 0,              # CEM-RL fills its buffer with the population's own episodes
        "batch_size": a.batch_size,
        "replay_buffer_capacity": 1_000_000,
        "tau": 0.005,
        "exploration_epsilon": 0.1,         # unused: fitness_with_exploration is off
        "policy_noise": 0.2,
        "clip_policy_noise": 0.5,
        "actor_update_interval": 1,         # CEM-RL has no policy delay in its gradient phase
        "critics_in_actor_loss": "first",   # actor loss -Q1(s, pi(s)), as TD3 / CEM-RL / jerl
        "warmup_iters": warmup_iters,
        "pop_size": pop,
        "num_learning_offspring": a.n_grad,
        "num_elites": pop // 2,             # CEM-RL's parents = pop / 2
        "cov_eps": {"init": 1e-3, "final": 1e-5, "decay": 0.05},  # damp 1e-3 -> 1e-5, damp <- .95 damp + .05 limit
        "weighted_update": True,            # log-rank weights
        "rank_weight_shift": 1.0,           # log((parents + 1) / i), as CEM-RL
        "mirror_sampling": True,            # CEM-RL's antithetic pairs (jerl: antithetic=True)
        "fitness_with_exploration": False,  # the population plays its actions without noise
        "episodes_for_fitness": 1,
        "num_rl_updates_per_iter": rl_updates,   # variant "jit": a fixed count per iteration
        "rl_updates_frac": 1.0,             # variant "origin": as many updates as frames of the last iteration
        "optimizer": {"lr": 1e-3, "grad_clip_norm": 0},  # CEM-RL: Adam 1e-3 for actor and critic, no clipping
        "agent_network": {
            "norm_layer_type": "layer_norm",
            "num_critics": 2,
            "critic_hidden_layer_sizes": list(a.hidden),
            "actor_hidden_layer_sizes": list(a.hidden),
        },
        "num_eval_envs": a.eval_episodes,   # all test episodes of an iteration in one batch
        "eval_episodes": a.eval_episodes,
        "eval_interval": 1,
        "save_replay_buffer": False,
    }


def deviations(a, cfg: dict) -> list[str]:
    """Every difference from jerl's cem-rl preset (jerl/presets.py ``_cem_rl`` and jerl's defaults) that this
    script knows of, for the settings used."""
    d = [
        "RL-updated individuals: EvoRL picks num_learning_offspring of the pop at random each iteration "
        "(jax.random.choice); jerl (like CEM-RL's es_grad.py) always takes the first n_grad samples. With mirrored "
        "sampling jerl's first 5 are 5 independent draws; EvoRL's random 5 may include both members of a pair.",
        "Gradient phase order: EvoRL trains the 5 actors in parallel (vmapped) against ONE shared critic, "
        "interleaving each critic step with one step of every actor; jerl (like CEM-RL) improves the individuals "
        "one after another, each with last_frames // n_grad critic steps and then last_frames actor steps.",
        "Critic batch: each EvoRL critic step averages the loss over 5 batches of batch_size (one per learning "
        "actor, with that actor's smoothed target actions), i.e. 5 x batch_size transitions per critic step; "
        "jerl's critic step reads one batch of batch_size.",
        "Hidden activations: EvoRL's MLPs use ReLU for actor and critics (LayerNorm before the activation, tanh "
        "output for the actor, lecun_uniform init); jerl's cem-rl actor uses tanh and its critics leaky_relu "
        "(LayerNorm, PyTorch-style init, critic output layer scaled by 0.1).",
        "Test episodes: EvoRL's evaluate() tests the CEM mean on eval_episodes episodes in a separate rollout "
        f"after each step (here {a.eval_episodes} episodes every iteration); jerl plays num_test_episodes=10 of "
        "the CEM mean and 10 of the last champion inside the same batched rollout as the population. "
        + ("The count (20 uncounted test episodes per generation) is matched, what is tested is not (no champion "
           "test in EvoRL)." if a.eval_episodes == 20 else "The count is not matched (jerl: 20)."),
        "Rollouts: EvoRL's EpisodeCollector/Evaluator scan max_episode_steps steps and keep stepping (then "
        "discarding) after an episode ends; jerl's rollout stops when the batch's longest episode ends.",
        "Learning start: EvoRL counts CEM-only warm-up iterations (warmup_iters="
        f"{cfg['warmup_iters']}, from --learning-starts {a.learning_starts} / (pop x episode length)); jerl starts "
        "once learning_starts frames are stored. The same when every episode runs full length.",
        "Seeds: EvoRL's workflow runs one seed per process (no vmap over seeds, and build_from_config refuses "
        "more than one device); compare with jerl's cem-rl at one seed (--jerl does so).",
        "Adam: EvoRL keeps one critic Adam state across iterations and re-initialises the learning actors' Adam "
        "each iteration (as jerl and CEM-RL do for the actors); both use one learning rate (1e-3) for actor and "
        "critic.",
    ]
    if a.variant == "jit":
        d.insert(0, "Gradient updates per generation: EvoRL's main CEMRL workflow (evorl.algorithms.erl."
                    "cemrl_td3.cemrl) runs a FIXED num_rl_updates_per_iter="
                    f"{cfg['num_rl_updates_per_iter']} updates per iteration ({a.rl_updates_source}; each update: "
                    "1 shared-critic step and 1 step of each of the 5 actors), compiled into one jitted step; jerl "
                    "(and CEM-RL) run as many as the frames of the previous generation (<= pop x episode length). "
                    "The critic/actor step totals of both are in the JSON.")
    else:
        d.insert(0, "Variant 'origin' (evorl.algorithms.erl.cemrl_td3.cemrl_origin, 'Original CEMRL impl'): "
                    "as many updates per iteration as frames of the previous iteration (rl_updates_frac=1.0), "
                    "like jerl, but its step is a Python function calling several jitted pieces, and its "
                    "gradient scan (outside jit, its length a concrete value) compiles once per distinct "
                    "update count: each new previous-generation frame count costs a compile inside the timed "
                    "loop.")
    if a.backend == "default":
        d.append("Physics backend: Brax's default for the task (generalized for ant, as EvoRL runs it), while "
                 "jerl's default is mjx.")
    else:
        d.append(f"Physics backend: EvoRL has no backend option (its create_env passes nothing for it, so Brax's "
                 f"default, generalized for ant, is what EvoRL itself runs); this script passes backend="
                 f"'{a.backend}' through EvoRL's create_env to match jerl's backend.")
    if tuple(a.hidden) != (400, 300):
        d.append(f"Networks: {list(a.hidden)} instead of 400-300 (a smoke-test size).")
    if a.episode_length != 1000:
        d.append(f"Episode length {a.episode_length} instead of 1000 (a smoke-test size).")
    return d


def build_workflow(a, cfg: dict):
    from omegaconf import OmegaConf

    if a.variant == "jit":
        from evorl.algorithms.erl.cemrl_td3 import cemrl as mod
    else:
        from evorl.algorithms.erl.cemrl_td3 import cemrl_origin as mod
        from evorl.algorithms.erl.cemrl_td3 import cemrl as base_mod
    if a.backend != "default":
        # EvoRL's create_env forwards extra keyword arguments to brax.envs.get_environment; its workflows name
        # none, so the backend is added where the CEM-RL workflow module looks create_env up.
        from evorl.algorithms.erl import cemrl_workflow
        from evorl.envs import create_env

        patched = functools.partial(create_env, backend=a.backend)
        for m in {mod, cemrl_workflow, *([base_mod] if a.variant == "origin" else [])}:
            if hasattr(m, "create_env"):
                m.create_env = patched
    config = OmegaConf.create(cfg)
    return mod.CEMRLWorkflow.build_from_config(config, enable_jit=True)


def run_evorl(a, cfg: dict) -> dict:
    t = time.perf_counter()
    wf = build_workflow(a, cfg)
    key = jax.random.PRNGKey(a.seed)
    state0 = wf.init(key)
    jax.block_until_ready(state0)
    setup_s = time.perf_counter() - t
    # Progress lines as each phase ends: a run stopped from outside (a device call's time limit) still says how
    # far it got and where the time went.
    print(f"evorl: workflow built and state set up in {setup_s:.1f}s", flush=True)

    def iteration(state):
        m, state = wf.step(state)
        e, state = wf.evaluate(state)
        return m, e, state

    # Warm-up: compiles step (both branches of its RL cond) and evaluate; "origin" compiles its gradient scan on
    # the first iteration past the warm-up iterations.
    t = time.perf_counter()
    s = state0
    warm = 1 if a.variant == "jit" else cfg["warmup_iters"] + 1
    for _ in range(warm):
        m, e, s = iteration(s)
    jax.block_until_ready((m, e, s))
    warmup_s = time.perf_counter() - t
    del s
    print(f"evorl: warm-up ({warm} iteration(s), compilation included) in {warmup_s:.1f}s", flush=True)

    state, iters, frames = state0, 0, 0
    per_iter, kept = [], []
    t0 = time.perf_counter()
    stopped_by_max_s = False
    while frames < a.frames:
        if a.max_s and iters and time.perf_counter() - t0 >= a.max_s:
            stopped_by_max_s = True       # the rate is then over the iterations that ran
            break
        ti = time.perf_counter()
        m, e, state = iteration(state)
        frames = int(np.asarray(state.metrics.sampled_timesteps))   # the one device->host read per iteration
        iters += 1
        per_iter.append(time.perf_counter() - ti)
        print(f"evorl: iteration {iters}, {frames:,} frames, {per_iter[-1]:.1f}s", flush=True)
        kept.append((m.pop_episode_lengths, getattr(m, "num_updates_per_iter", None), e.pop_center_episode_returns))
    wall = time.perf_counter() - t0
    ep_len = [float(np.asarray(x).mean()) for x, _, _ in kept]
    returns = [float(np.asarray(x)) for _, _, x in kept]
    if a.variant == "origin":
        n_updates = [int(np.asarray(u)) for _, u, _ in kept]
    else:
        n_updates = [cfg["num_rl_updates_per_iter"] if i + 1 > cfg["warmup_iters"] else 0 for i in range(iters)]
    L = cfg["num_learning_offspring"]
    updates = int(sum(n_updates))
    return {
        "frames": frames, "iterations": iters, "wall_s": wall, "frames_per_s": frames / wall,
        "stopped_by_max_s": stopped_by_max_s, "setup_s": setup_s, "warmup_s_incl_compile": warmup_s,
        "warmup_iterations": warm,
        "iteration_s": per_iter, "pop_episode_length_mean": ep_len,
        "rl_updates_per_iteration": n_updates,
        # Per EvoRL update: one step of the shared critic (on L batches) and one step of each of the L actors.
        "critic_steps": updates, "actor_steps": updates * L,
        "critic_transitions_per_step": L * cfg["batch_size"],
        "cem_mean_test_return": returns,
        "final_cem_mean_test_return": returns[-1] if returns else None,
    }


def run_jerl(a) -> dict:
    """jerl's cem-rl preset on the same task, backend, network sizes and frame budget, one seed: its own program
    (``make_train``'s chunks of a scanned generation step), compiled ahead of time, no logging, timed as
    benchmarks/throughput.py's ``scan_loop`` times it; the metrics of every generation are kept to count its
    gradient steps."""
    sys.path.insert(0, ROOT)
    from jerl import presets
    from jerl.train import make_train, stack_hparams

    from benchmarks import aot

    options = [("backend", a.backend if a.backend != "default" else "generalized")]
    if a.episode_length != 1000:
        options.append(("episode_length", a.episode_length))
    overrides = {"env_options": tuple(sorted(options)), "learning_starts": a.learning_starts,
                 "learner": dict(hidden=tuple(a.hidden), critic_hidden=tuple(a.hidden), batch_size=a.batch_size),
                 "ea": dict(pop_size=a.pop_size), "interaction": dict(n_grad=a.n_grad)}
    if a.episode_length < 200:        # the (unused: surrogate none) H-step horizon must fit in an episode
        overrides["surrogate"] = dict(horizon=a.episode_length)
    config, hp = presets.make("cem-rl", a.env, frames=a.frames, **overrides)
    _, init, run_chunk = make_train(config)
    states = init(jax.random.split(jax.random.PRNGKey(a.seed), 1), stack_hparams([hp]))
    chunk, compile_s = aot.compiled(run_chunk, states)
    ms = []
    keep = lambda m: ms.append({k: np.asarray(m[k])[0] for k in ("active", "frames", "n_updates", "rl_test_return")})
    states, wall, _, chunks = aot.until_frames(chunk, states, a.frames, on_chunk=keep)
    act = np.concatenate([m["active"] for m in ms])
    cum = np.concatenate([m["frames"] for m in ms])[act].astype(np.int64)
    n_upd = np.concatenate([m["n_updates"] for m in ms])[act].astype(np.int64)
    ret = np.concatenate([m["rl_test_return"] for m in ms])[act]
    new = np.diff(np.concatenate([[0], cum]))
    prev = np.concatenate([[0], new[:-1]])           # jerl trains on the frames of the previous generation
    G = config.interaction.n_grad
    trained = n_upd > 0
    critic = int((G * (prev // G))[trained].sum())
    actor = int((G * prev)[trained].sum())
    frames = int(cum[-1])
    return {"frames": frames, "generations": int(act.sum()), "chunks": chunks, "wall_s": wall,
            "frames_per_s": frames / wall, "compile_s": compile_s, "critic_steps": critic, "actor_steps": actor,
            "critic_transitions_per_step": config.learner.batch_size,
            "updates_per_rl_generation_mean": float(prev[trained].mean()) if trained.any() else 0.0,
            "pop_episode_length_mean": (new / config.ea.pop_size).tolist(),
            "final_cem_mean_test_return": float(ret[-1]),
            "overrides": {k: (list(v) if isinstance(v, tuple) else v) for k, v in overrides.items()},
            "config": config.to_dict()}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--backend", default="mjx",
                   help="Brax backend passed through EvoRL's create_env (jerl's default is mjx); 'default' "
                        "leaves Brax's own default (generalized for ant), as EvoRL runs it")
    p.add_argument("--frames", type=int, default=100_000, help="population frames per run")
    p.add_argument("--variant", choices=("jit", "origin"), default="jit",
                   help="jit: EvoRL's main CEMRL workflow (fixed updates per iteration, one jitted step); "
                        "origin: its CEMRL-Origin (updates = frames of the previous iteration)")
    p.add_argument("--rl-updates", type=int, default=0,
                   help="variant jit: updates per iteration; 0 = with --jerl, jerl's mean count per generation in "
                        "the same budget (it trains on as many frames as the previous generation played), else "
                        "pop_size x episode_length (jerl's count on generations of full-length episodes)")
    p.add_argument("--pop-size", type=int, default=10)
    p.add_argument("--n-grad", type=int, default=5, help="individuals improved by gradient each iteration")
    p.add_argument("--batch-size", type=int, default=100)
    p.add_argument("--hidden", type=int, nargs="+", default=[400, 300], help="actor and critic hidden sizes")
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--learning-starts", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=20,
                   help="test episodes of the CEM mean per iteration (jerl plays 10 + 10 per generation)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jerl", action="store_true", help="also run jerl's cem-rl (one seed) and print the ratio")
    p.add_argument("--tiny", action="store_true",
                   help="smoke test: 32-32 networks, 100-step episodes, learning after 1 iteration, 3,000 frames")
    p.add_argument("--max-s", type=float, default=0.0,
                   help="stop EvoRL's timed loop after the iteration that passes this many seconds (0: run to "
                        "--frames); its frames/s is then over the iterations that ran, and the JSON says so")
    p.add_argument("--out", default=None)
    return p


def main():
    a = parser().parse_args()
    if a.tiny:
        a.hidden, a.episode_length, a.learning_starts, a.frames = [32, 32], 100, 1, 3_000
        a.eval_episodes = min(a.eval_episodes, 4)
        if a.rl_updates == 0 and not a.jerl:
            a.rl_updates = 100

    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, evorl-jax "
          f"{_version('evorl-jax')}, brax {_version('brax')}", flush=True)
    result = {
        "peer": "evorl", "device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
        "evorl_jax": _version("evorl-jax"), "brax": _version("brax"), "mujoco_mjx": _version("mujoco-mjx"),
        "python": platform.python_version(), "env": a.env, "backend": a.backend, "variant": a.variant,
        "frames_budget": a.frames,
        "workflow": ("evorl.algorithms.erl.cemrl_td3.cemrl.CEMRLWorkflow" if a.variant == "jit"
                     else "evorl.algorithms.erl.cemrl_td3.cemrl_origin.CEMRLWorkflow"),
    }

    def save():
        if a.out:
            os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
            with open(a.out, "w") as f:
                json.dump(result, f, indent=2)

    rows = []
    if a.jerl:       # first, so that EvoRL's fixed update count can match jerl's mean
        j = run_jerl(a)
        result["jerl"] = j
        rows.append(("jerl cem-rl (1 seed)", j["frames"], j["generations"], j["wall_s"], j["frames_per_s"],
                     j["critic_steps"], j["actor_steps"], j["compile_s"]))
        print(f"jerl cem-rl: {j['frames']:,} frames in {j['wall_s']:.1f}s, {j['frames_per_s']:,.0f} frames/s", flush=True)
    if a.variant == "jit" and a.rl_updates == 0:
        if a.jerl:
            a.rl_updates = max(1, int(round(result["jerl"]["updates_per_rl_generation_mean"])))
            a.rl_updates_source = "jerl's mean updates per RL generation in this run"
        else:
            a.rl_updates_source = "pop_size x episode_length"
    else:
        a.rl_updates_source = "--rl-updates" if a.variant == "jit" else "frames of the previous iteration"
    result["rl_updates_source"] = a.rl_updates_source
    cfg = evorl_config(a)
    result["evorl_config"] = cfg
    result["deviations_from_jerl_cem_rl"] = deviations(a, cfg)
    save()

    r = run_evorl(a, cfg)
    result["evorl"] = r
    rows.insert(0, ("EvoRL CEMRL" + ("" if a.variant == "jit" else "-Origin"), r["frames"], r["iterations"],
                    r["wall_s"], r["frames_per_s"], r["critic_steps"], r["actor_steps"], r["warmup_s_incl_compile"]))
    if a.jerl:
        result["ratio_jerl_over_evorl_frames_per_s"] = result["jerl"]["frames_per_s"] / r["frames_per_s"]
    save()
    print(f"\n{a.env} ({a.backend}), {a.frames:,} frames, pop {a.pop_size}, {a.n_grad} improved by gradient, "
          f"batch {a.batch_size}, nets {'-'.join(map(str, a.hidden))}, episodes of {a.episode_length}")
    print("| run | frames | generations | wall (s) | frames/s | critic steps | actor steps | compile/warm-up (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, fr, it, w, fps, cs, acts, c in rows:
        print(f"| {name} | {fr:,} | {it} | {w:.1f} | {fps:,.0f} | {cs:,} | {acts:,} | {c:.1f} |")
    if r["stopped_by_max_s"]:
        print(f"EvoRL's timed loop stopped at --max-s {a.max_s:g} after {r['iterations']} iteration(s), short of "
              f"--frames: its frames/s is over those iterations, jerl's over the whole budget")
    if "ratio_jerl_over_evorl_frames_per_s" in result:
        print(f"jerl / EvoRL frames/s: {result['ratio_jerl_over_evorl_frames_per_s']:.2f}")
    print("\ndeviations from jerl's cem-rl preset:")
    for x in result["deviations_from_jerl_cem_rl"]:
        print(f"- {x}")
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
