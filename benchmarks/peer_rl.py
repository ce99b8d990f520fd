"""Peer benchmark for the RL learner every ERL result stands on: Brax's own SAC trainer
(``brax.training.agents.sac``) and rejax's TD3 (rejax 0.1.3) beside jerl's TD3 and SAC, on the same Brax task,
physics backend and card, with one gradient update per stored env step. One learner per process (so several can
share a card at once); each writes a JSON with its learning curve as it goes, and ``--table`` merges them.

    python benchmarks/peer_rl.py --learner brax-sac --out runs/peer-rl/brax-sac.json
    python benchmarks/peer_rl.py --learner rejax-td3 --out runs/peer-rl/rejax-td3.json
    python benchmarks/peer_rl.py --learner jerl-td3-8 --out runs/peer-rl/jerl-td3-8.json   # 8 explorers
    python benchmarks/peer_rl.py --learner jerl-td3 --out runs/peer-rl/jerl-td3.json       # the release's loop
    python benchmarks/peer_rl.py --learner jerl-sac-8 --out runs/peer-rl/jerl-sac-8.json
    python benchmarks/peer_rl.py --table runs/peer-rl/*.json --out benchmarks/results/peer-rl.json
    python benchmarks/peer_rl.py --tiny --learner all          # every learner at smoke-test sizes, on a CPU

Every final score is the same measurement for every learner, made here and not by the library under test: the
trained policy's deterministic action (Brax SAC: the tanh of its Gaussian mean; TD3: the actor's output) on 10
episodes of ``brax.envs.get_environment(env, backend=...)``, summed until the env's ``done`` or the episode
length. The curves during training are each library's own greedy test (jerl: 10 test episodes of the RL actor per
generation; Brax: its evaluator with 10 deterministic envs; rejax: its ``evaluate`` with 10 episodes).

Wall times include compilation for the peers (neither separates it); jerl's exclude it (its chunk is compiled
ahead of time, the compile time is recorded separately).
"""
from __future__ import annotations

import argparse
import functools
import glob
import importlib.metadata as md
import json
import math
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

LEARNERS = ("brax-sac", "rejax-td3", "jerl-td3", "jerl-td3-8", "jerl-sac-8")
# jerl's variants: (preset, explorers per generation); with 8, explorers restart their episodes (frame-driven, one
# update per frame, as Brax's SAC and rejax's TD3 run with 8 envs); with 1, the release's loop (one exploration
# episode, then as many updates as its frames).
JERL = {"jerl-td3": ("td3", 1), "jerl-td3-8": ("td3", 8), "jerl-sac-8": ("sac", 8)}


def _version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


class Recorder:
    """The JSON of one learner's run, rewritten after every curve point so that a run killed by a time limit
    still leaves its curve."""

    def __init__(self, a, settings: dict, deviations: list[str]):
        device = jax.devices()[0]
        self.path = a.out
        self.t0 = time.perf_counter()
        self.rec = {"learner": a.learner, "env": a.env, "backend": a.backend, "seed": a.seed, "frames": a.frames,
                    "device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
                    "python": platform.python_version(),
                    "versions": {d: _version(d) for d in ("brax", "rejax", "mujoco-mjx", "flax", "optax")},
                    "settings": settings, "deviations": deviations, "curve": [], "complete": False}
        self.save()

    def point(self, frames: int, ret: float, **extra):
        self.rec["curve"].append({"frames": int(frames), "return": float(ret),
                                  "wall_s": time.perf_counter() - self.t0, **extra})
        print(f"{self.rec['learner']}: {int(frames):>9,} frames  return {ret:9.1f}  "
              f"({time.perf_counter() - self.t0:7.1f} s)", flush=True)
        self.save()

    def finish(self, **fields):
        self.rec.update(fields, complete=True)
        self.save()

    def save(self):
        if self.path:
            os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
            tmp = self.path + ".tmp"
            with open(tmp, "w") as f:
                json.dump(self.rec, f, indent=2)
            os.replace(tmp, self.path)


def greedy_returns(policy, env_name: str, backend: str, episode_length: int, episodes: int, seed: int):
    """The common final score: ``policy(obs_batch) -> actions`` on ``episodes`` fresh episodes of Brax's env,
    rewards summed while no ``done`` has been seen, for at most ``episode_length`` steps."""
    from brax import envs as brax_envs

    env = brax_envs.get_environment(env_name, backend=backend)

    @jax.jit
    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, episodes))

        def body(carry, _):
            s, total, alive = carry
            s = jax.vmap(env.step)(s, policy(s.obs))
            total = total + alive * s.reward
            return (s, total, alive * (1.0 - s.done)), None

        zeros = jnp.zeros(episodes)
        (_, total, _), _ = jax.lax.scan(body, (state, zeros, zeros + 1.0), None, length=episode_length)
        return total

    return np.asarray(run(jax.random.PRNGKey(10_000 + seed))).tolist()


def _restore_device_put_replicated():
    """Brax 0.14.2's trainers (its newest release) replicate their state with ``jax.device_put_replicated``, which
    jax 0.10 removed; its documented replacement is ``jax.device_put`` of the value stacked once per device."""
    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:

        def device_put_replicated(x, devices):
            stacked = jax.tree.map(lambda v: jnp.stack([jnp.asarray(v)] * len(devices)), x)
            if len(devices) == 1:
                return jax.device_put(stacked, devices[0])
            mesh = jax.sharding.Mesh(np.array(devices), ("d",))
            return jax.device_put(stacked, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d")))

        jax.device_put_replicated = device_put_replicated


# ---- Brax's SAC -------------------------------------------------------------------------------------------

def run_brax_sac(a, rec_settings):
    from brax import envs as brax_envs
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    s = dict(num_envs=a.explorers, grad_updates_per_step=a.explorers, batch_size=256, learning_rate=3e-4,
             discounting=0.99, tau=0.005, reward_scaling=1.0, min_replay_size=a.warmup, max_replay_size=1_000_000,
             normalize_observations=False, hidden=list(a.hidden or (256, 256)))
    deviations = [
        "Brax's SAC with the SAC paper's settings (Haarnoja et al. 2018: Adam 3e-4, batch 256, 256-256 ReLU "
        "networks, gamma 0.99, tau 0.005, automatic temperature toward -|A|), 8 envs stepped together and 8 "
        "updates after each batched step (one update per stored frame).",
        f"Warm-up: Brax fills {a.warmup} transitions with its initial (random-weight) policy before training; "
        "jerl plays uniform random actions for its warmup_frames.",
        "Time limits: Brax's replay stores the truncation flag and bootstraps through it, as jerl does.",
    ]
    rec = Recorder(a, {**rec_settings, **s}, deviations)
    _restore_device_put_replicated()
    env = brax_envs.get_environment(a.env, backend=a.backend)
    net = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=tuple(s["hidden"]))

    def progress(step, metrics):
        if "eval/episode_reward" in metrics:
            rec.point(step, float(metrics["eval/episode_reward"]))

    t = time.perf_counter()
    make_policy, params, _ = sac_train.train(
        environment=env, num_timesteps=a.frames, episode_length=a.episode_length, num_envs=s["num_envs"],
        num_eval_envs=10, learning_rate=s["learning_rate"], discounting=s["discounting"], seed=a.seed,
        batch_size=s["batch_size"], num_evals=a.evals + 1, normalize_observations=s["normalize_observations"],
        reward_scaling=s["reward_scaling"], tau=s["tau"], min_replay_size=s["min_replay_size"],
        max_replay_size=s["max_replay_size"], grad_updates_per_step=s["grad_updates_per_step"],
        deterministic_eval=True, network_factory=net, progress_fn=progress)
    wall = time.perf_counter() - t
    policy = make_policy(params, deterministic=True)
    act = lambda obs: policy(obs, jax.random.PRNGKey(0))[0]  # noqa: E731
    return rec, wall, act, {}


# ---- rejax's TD3 ------------------------------------------------------------------------------------------

def run_rejax_td3(a, rec_settings):
    from flax import linen as nn
    from rejax import TD3
    from rejax.compat.brax2gymnax import Brax2GymnaxEnv
    from rejax.evaluate import evaluate
    from rejax.networks import DeterministicPolicy, QNetwork

    hidden = tuple(a.hidden or (400, 300))

    class ReleaseNetsTD3(TD3):
        """rejax's TD3 with the TD3 paper's 400-300 ReLU actor and critics (rejax fixes 64-64 in create_agent)."""

        @classmethod
        def create_agent(cls, config, env, env_params):
            space = env.action_space(env_params)
            actor = DeterministicPolicy(int(np.prod(space.shape)), (space.low, space.high),
                                        hidden_layer_sizes=hidden, activation=nn.relu)
            return {"actor": actor, "critic": QNetwork(hidden_layer_sizes=hidden, activation=nn.relu)}

    class Brax2Gymnax(Brax2GymnaxEnv):
        """rejax 0.1.3's Brax adapter with the step and reset of gymnax 0.0.x, which rejax is written against
        (its TD3 unpacks five values from step; gymnax 1.0's Environment.step returns six and reads a
        ``state.time`` that Brax's state lacks). Brax's own AutoResetWrapper (``brax.envs.create``) resets."""

        def step(self, key, state, action, params=None):
            return self.step_env(key, state, action, params)

        def reset(self, key, params=None):
            return self.reset_env(key, params)

    from brax import envs as brax_envs
    env = Brax2Gymnax(brax_envs.create(a.env, episode_length=a.episode_length, backend=a.backend))
    eval_every = a.frames // a.evals
    s = dict(num_envs=a.explorers, num_epochs=a.explorers, policy_delay=2, batch_size=128, learning_rate=1e-3,
             gamma=0.99, polyak=0.995, exploration_noise=0.1, target_noise=0.2, target_noise_clip=0.5,
             fill_buffer=a.warmup, buffer_size=1_000_000, hidden=list(hidden), eval_freq=eval_every)
    deviations = [
        "rejax's TD3 with the release's TD3 settings (Adam 1e-3, batch 128, exploration noise 0.1, target noise "
        "0.2 clipped at 0.5, policy delay 2, tau 0.005, gamma 0.99) and 400-300 ReLU networks without LayerNorm "
        "(jerl's TD3: LayerNorm after each hidden layer, as the release); 8 envs, each critic step after 8 new "
        "frames repeated 8 times (one critic update per stored frame, one actor update per two).",
        f"Warm-up: uniform random actions until {a.warmup} frames, as jerl.",
        "Time limits: rejax stores the env's done, which Brax's EpisodeWrapper also raises at the episode length, "
        "so rejax treats a time-out as a terminal state (no bootstrap); jerl bootstraps through it.",
        "Target networks: rejax updates both targets after every critic step; the release only with the actor.",
    ]
    rec = Recorder(a, {**rec_settings, **s}, deviations)
    algo = ReleaseNetsTD3.create(
        env=env, env_params=env.default_params,
        **{k: v for k, v in s.items() if k != "hidden"}, total_timesteps=eval_every, skip_initial_evaluation=True)
    algo = algo.replace(eval_callback=lambda al, ts, rng: evaluate(
        al.make_act(ts), rng, al.env, al.env_params, 10, al.env_params.max_steps_in_episode))
    # rejax runs its whole schedule as one jitted scan: it is called once per curve point with the state carried
    # over, so that a run stopped by a time limit still has its curve.
    train = jax.jit(lambda rng, ts: algo.train(rng, ts))
    t = time.perf_counter()
    ts = algo.init_state(jax.random.PRNGKey(a.seed))
    for i in range(a.evals):
        ts, (_, returns) = train(jax.random.PRNGKey(a.seed), ts)
        rec.point(int(ts.global_step), float(np.mean(np.asarray(returns)[-1])))
    wall = time.perf_counter() - t
    act_one = algo.make_act(ts)
    act = lambda obs: jax.vmap(act_one)(obs, jax.random.split(jax.random.PRNGKey(0), obs.shape[0]))  # noqa: E731
    return rec, wall, act, {}


# ---- jerl ------------------------------------------------------------------------------------------------

def run_jerl(a, rec_settings):
    sys.path.insert(0, ROOT)
    from jerl import presets
    from jerl.train import make_train, stack_hparams
    from benchmarks.aot import compiled

    algo_name, explorers = JERL[a.learner]
    if a.explorers != 8 and explorers == 8:
        explorers = a.explorers
    overrides = dict(frames=a.frames, num_envs=explorers, restart_explorers=explorers > 1,
                     env_options=(("backend", a.backend), ("episode_length", a.episode_length)),
                     warmup_frames=a.warmup, learning_starts=min(5_000, a.warmup))
    if a.hidden:
        overrides["learner"] = dict(hidden=tuple(a.hidden), critic_hidden=tuple(a.hidden))
    if a.episode_length < 200:    # a smoke-test episode: the (unused) surrogate horizon must fit in it
        overrides["surrogate"] = dict(horizon=a.episode_length)
    if a.window and explorers > 1:
        # Tests cost a whole episode of sequential steps: about 4 per curve point, as the loop below reads them.
        per_gen = a.window * explorers
        overrides.update(explore_window=a.window, test_every=max(1, a.frames // (4 * a.evals) // per_gen))
    config, hp = presets.make(algo_name, a.env, **overrides)
    cfg_flags = " --cfg restart_explorers=true" if explorers > 1 else ""
    if "explore_window" in overrides:
        cfg_flags += f" explore_window={overrides['explore_window']} test_every={overrides['test_every']}"
    deviations = ["jerl's own preset, as `jerl train --env %s --algo %s --num-envs %d%s` runs it." % (
        a.env, algo_name, explorers, cfg_flags)]
    if explorers == 1:
        deviations.append("The release's loop: one exploration episode per generation, then as many updates as "
                          "its frames (the policy changes once per episode, not once per 8 frames).")
    rec = Recorder(a, {**rec_settings, "config": config.to_dict(), "hparams": hp.to_dict()}, deviations)
    erl, init, run_chunk = make_train(config)
    states = init(jax.random.PRNGKey(a.seed)[None], stack_hparams([hp]))
    chunk, compile_s = compiled(run_chunk, states)
    rec.rec["compile_s"] = compile_s
    t, updates = time.perf_counter(), 0
    next_point = 0
    while int(np.asarray(states.frames).min()) < a.frames:
        states, m = chunk(states)
        m = jax.tree.map(lambda x: np.asarray(x)[0], m)
        updates += int(m["n_updates"][m["active"]].sum())
        for f, r, on in zip(m["frames"], m["rl_test_return"], m["active"]):
            if on and np.isfinite(r) and f >= next_point:
                rec.point(int(f), float(r), updates=updates)
                next_point = f + a.frames // (4 * a.evals)
    wall = time.perf_counter() - t
    learner = jax.tree.map(lambda x: x[0], states.learner)
    act = jax.vmap(lambda obs: erl.arch.act(learner.shared, learner.actor, obs))
    return rec, wall, act, {"updates": updates, "generations": int(np.asarray(states.generation)[0])}


RUNNERS = {"brax-sac": run_brax_sac, "rejax-td3": run_rejax_td3, **{k: run_jerl for k in JERL}}


def run_one(a):
    settings = {"explorers": a.explorers, "episode_length": a.episode_length, "warmup": a.warmup,
                "window": a.window}
    rec, wall, act, extra = RUNNERS[a.learner](a, settings)
    final = greedy_returns(act, a.env, a.backend, a.episode_length, 10, a.seed)
    rec.finish(wall_s=wall, final_returns=final, final_return=float(np.mean(final)), **extra)
    print(f"{a.learner}: final greedy return {np.mean(final):.1f} +- {np.std(final):.1f} "
          f"(10 episodes), {wall:.1f} s", flush=True)
    return rec.rec


def last_point_by(curve: list[dict], frames: int, slack: float = 0.01) -> dict | None:
    """The curve's last point at or before ``frames`` (None if it has none). Learners evaluate on their own
    grids (Brax's SAC in whole batched steps: 96,008 for 96,000), so a point up to ``slack`` past counts."""
    return next((p for p in reversed(curve) if p["frames"] <= frames * (1 + slack)), None)


def table(paths, out=None):
    recs = [json.load(open(p)) for p in sorted(paths)]
    recs = [r for r in recs if "learner" in r]
    # Runs cut short (a device's time ran out) are still comparable at the frames every one of them reached. A
    # finished run reached its budget even where its last test came earlier (jerl's test_every).
    reached_by = lambda r: r["frames"] if r.get("complete") else (r["curve"][-1]["frames"] if r["curve"] else 0)
    common = min((reached_by(r) for r in recs), default=0)
    print("| learner | device | frames reached | final greedy return (10 ep.) | best curve point | "
          f"last point by {common:,} frames (all reached) | wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for r in sorted(recs, key=lambda r: LEARNERS.index(r["learner"]) if r["learner"] in LEARNERS else 99):
        reached = reached_by(r)
        window = r.get("settings", {}).get("window")
        name = r["learner"] + (f" (window {window})" if window and r["learner"] in JERL else "")
        best = max((p["return"] for p in r["curve"]), default=float("nan"))
        fin = f"{r['final_return']:.1f} +- {np.std(r['final_returns']):.1f}" if r.get("complete") else "(not finished)"
        wall = r.get("wall_s", r["curve"][-1]["wall_s"] if r["curve"] else float("nan"))
        at = last_point_by(r["curve"], common)
        at = f"{at['return']:.1f} (at {at['frames']:,})" if at else ""
        print(f"| {name} | {r['device']} | {reached:,} of {r['frames']:,} | {fin} | {best:.1f} | {at} | "
              f"{wall:.0f} |")
    if out:
        os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
        with open(out, "w") as f:
            json.dump({"runs": recs}, f, indent=2)
        print(f"wrote {out}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--learner", choices=(*LEARNERS, "all"))
    p.add_argument("--env", default="ant")
    p.add_argument("--backend", default="mjx")
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--explorers", type=int, default=8, help="envs stepped together (peers, jerl's -8 variants)")
    p.add_argument("--warmup", type=int, default=10_000, help="frames before learning (uniform random for TD3)")
    p.add_argument("--evals", type=int, default=10, help="curve points (Brax and rejax evaluate this many times)")
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden sizes for every learner")
    p.add_argument("--window", type=int, default=0,
                   help="jerl's -8 variants: explorers play this many steps per generation and carry their "
                        "episodes on (config explore_window; 0: a whole episode per generation)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tiny", action="store_true", help="smoke-test sizes (a few minutes on a CPU)")
    p.add_argument("--table", nargs="+", default=None, metavar="JSON", help="merge these runs into one table")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    if a.table:
        return table([q for pat in a.table for q in sorted(glob.glob(pat))], a.out)
    if a.learner is None:
        p.error("--learner is required (one of %s, or all), unless --table is given" % ", ".join(LEARNERS))
    if a.tiny:
        a.frames, a.episode_length, a.warmup, a.evals, a.hidden = 1_600, 50, 400, 2, a.hidden or [32, 32]
    if a.frames % a.evals or (a.frames // a.evals) % (2 * a.explorers):
        p.error(f"--frames ({a.frames}) must split into --evals ({a.evals}) parts of a multiple of "
                f"2 x --explorers ({2 * a.explorers}) frames")
    names = LEARNERS if a.learner == "all" else (a.learner,)
    out = a.out
    for name in names:
        a.learner = name
        a.out = (os.path.join(out, f"{name}.json") if out and (len(names) > 1 or os.path.isdir(out)) else out)
        run_one(a)


if __name__ == "__main__":
    main()
