"""Timing jerl's own program without its compile: the chunk of scanned generations (``make_train``) is compiled
ahead of time, then called until every run has its frames. Shared by the throughput and scaling harnesses, so
that a measurement costs one compile of the chunk (plus the small init) instead of ``train``'s three."""
from __future__ import annotations

import time

import jax
import numpy as np

from jerl import presets
from jerl.train import make_train, stack_hparams


def compiled(fn, *args):
    """``fn`` (a jitted function) compiled for ``args``, and the seconds that took."""
    t = time.perf_counter()
    exe = fn.lower(*args).compile()
    return exe, time.perf_counter() - t


def until_frames(fn, states, frames, max_wall_s=None, on_chunk=None):
    """Call ``fn`` (a compiled step or chunk) until every run has ``frames`` frames, or (with ``max_wall_s``)
    until the next call would likely end past that many seconds; (states, seconds, last metrics, calls).
    ``on_chunk(metrics)``, if given, sees every call's metrics (inside the timing: keep it to a host copy)."""
    t, calls, m = time.perf_counter(), 0, None
    while int(np.asarray(states.frames).min()) < frames:
        elapsed = time.perf_counter() - t
        if max_wall_s is not None and calls and elapsed * (calls + 1) / calls > max_wall_s:
            break
        states, m = fn(states)
        jax.block_until_ready(m)
        if on_chunk is not None:
            on_chunk(m)
        calls += 1
    return states, time.perf_counter() - t, m, calls


def last_active(metrics, key):
    """Per run, the value of ``key`` in the last generation of this chunk that ran (NaN where none did)."""
    values, active = np.asarray(metrics[key]), np.asarray(metrics["active"])
    out = []
    for v, a in zip(values, active):
        idx = np.flatnonzero(a)
        out.append(float(v[idx[-1]]) if idx.size else float("nan"))
    return out


def scan_loop(env_name, algo, seeds, frames, config_overrides, max_wall_s=None):
    """jerl's program for ``seeds`` vmapped runs of ``frames`` frames each, timed without its compile; no
    logging or checkpoints. ``s_per_generation`` counts every scanned generation (those after a run reached its
    frames still execute, masked, until the chunk ends). With ``max_wall_s`` a run that would take longer stops
    early: ``complete`` is False, and ``wall_s_for_frames_est`` extrapolates its rate to all ``frames``."""
    config, hp = presets.make(algo, env_name, frames=frames, **config_overrides)
    erl, init, run_chunk = make_train(config)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    states = init(keys, stack_hparams([hp] * seeds))
    chunk, compile_s = compiled(run_chunk, states)
    states, wall, metrics, chunks = until_frames(chunk, states, frames, max_wall_s)
    rl = [r for r in last_active(metrics, "rl_test_return") if np.isfinite(r)] if "rl_test_return" in metrics else []
    done = int(np.asarray(states.frames).min())
    return {"algo": algo, "seeds": seeds, "frames_per_seed": frames, "pop_size": config.ea.pop_size, "wall_s": wall,
            "complete": done >= frames, "frames_per_seed_done": done,
            "wall_s_for_frames_est": wall * frames / done if done else float("nan"),
            "episode_length": erl.env.spec.episode_length, "env_batch": erl.batch_size,
            "untrained_frames": max(config.warmup_frames, config.learning_starts),
            "compile_s": compile_s, "chunks": chunks, "generations": np.asarray(states.generation).tolist(),
            "s_per_generation": wall / (chunks * config.gens_per_chunk),
            "frames_per_s_total": int(np.asarray(states.frames).sum()) / wall,
            "rl_test_return_mean": float(np.mean(rl)) if rl else float("nan")}
