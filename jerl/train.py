"""The run loop: a chunked ``lax.scan`` of generation steps, ``vmap``-ed over runs (seeds and/or sweep points),
with logging between chunks.  ``make_train`` is the pure core (PureJaxRL style); ``train`` adds the host loop."""
from __future__ import annotations

import dataclasses
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jerl.algorithm import ERL, State
from jerl.config import Config, HParams, validate
from jerl.logger import RunLogger, flat_row


def stack_hparams(hps: Sequence[HParams]) -> HParams:
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x, np.float32) for x in xs])), *hps)


def make_train(config: Config):
    """Returns ``(algo, init, run_chunk)``: ``init(keys, hps) -> states`` and ``run_chunk(states) ->
    (states, metrics[runs, gens_per_chunk])``, both jitted and vmapped over the leading run axis.  A run that has
    reached ``config.frames`` stops changing (its later generations are reported with ``active = False``)."""
    algo = ERL(config)

    def guarded_step(s: State, _):
        new, metrics = algo.step(s)
        active = s.frames < config.frames
        new = jax.tree.map(lambda a, b: jnp.where(active, a, b), new, s)
        return new, {**metrics, "active": active}

    def chunk(s: State):
        return jax.lax.scan(guarded_step, s, None, length=config.gens_per_chunk)

    init = jax.jit(jax.vmap(algo.init))
    run_chunk = jax.jit(jax.vmap(chunk), donate_argnums=0)
    return algo, init, run_chunk


def train(config: Config, hparams: HParams | Sequence[HParams], seeds: Sequence[int], out_dir: str | None = None,
          progress: bool | None = True, final_episodes: int = 10):
    """Run ``len(seeds)`` runs side by side in one program. ``hparams`` is one HParams for every run or one per
    seed (a sweep). ``progress``: True a progress bar, False a line per chunk, None silence.
    Returns the final states and a summary dict (also written to ``out_dir/final.json``)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one seed")
    hps = list(hparams) if isinstance(hparams, (list, tuple)) else [hparams] * len(seeds)
    if len(hps) != len(seeds):
        raise ValueError(f"got {len(hps)} hparams for {len(seeds)} seeds: give one, or one per seed")
    algo, init, run_chunk = make_train(config)
    for hp in hps:
        validate(config, hp, algo.env.spec.episode_length)

    logger = RunLogger(out_dir)
    logger.write_config({"config": config.to_dict(), "hparams": [hp.to_dict() for hp in hps], "seeds": seeds,
                         "jax": jax.__version__, "device": str(jax.devices()[0].device_kind)})
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    state = init(keys, stack_hparams(hps))

    bar = None
    if progress is True:
        from tqdm import tqdm
        bar = tqdm(total=config.frames, unit="frame", unit_scale=True, dynamic_ncols=True)
    start = time.perf_counter()
    compile_s = None
    done_frames = 0
    last = {}
    try:
        while True:
            t0 = time.perf_counter()
            state, metrics = run_chunk(state)
            metrics = jax.device_get(metrics)
            if compile_s is None:
                compile_s = time.perf_counter() - t0
            rows = _rows(metrics, seeds)
            logger.write_rows(rows)
            for row in rows:
                last[row["run"]] = row
            frames = np.asarray(metrics["frames"][:, -1])
            new_done = int(min(frames.min(), config.frames))
            if bar is not None:
                bar.update(new_done - done_frames)
                rl = _nanmean(r.get("rl_test_return") for r in last.values())
                champ = _nanmean(r.get("champion_test_return") for r in last.values())
                elapsed = time.perf_counter() - start
                bar.set_postfix(fps=f"{frames.mean() / elapsed:,.0f}", rl_test=f"{rl:.1f}",
                                champion=f"{champ:.1f}", refresh=False)
            if bar is None and progress is not None:
                _print_chunk(last, frames, time.perf_counter() - start, compile_s)
            done_frames = new_done
            if frames.min() >= config.frames:
                break
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    final = jax.device_get(jax.jit(jax.vmap(lambda s, k: algo.evaluate(s, k, final_episodes)))(
        state, jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(keys)))
    frames = np.asarray(jax.device_get(state.frames))
    summary = {
        "algo": config.algo, "env": config.env, "seeds": seeds,
        "frames": frames.tolist(), "generations": np.asarray(jax.device_get(state.generation)).tolist(),
        "wall_s": wall, "first_chunk_s_incl_compile": compile_s,
        "frames_per_s": float(frames.sum() / wall),
        **{k: np.asarray(v).tolist() for k, v in final.items()},
        **{f"{k}_mean": _nanmean(np.asarray(v).reshape(-1)) for k, v in final.items()},
        **{f"{k}_std": _nanstd(np.asarray(v).reshape(-1)) for k, v in final.items()},
    }
    logger.write_final(summary)
    logger.close()
    return state, summary


def _nanmean(values) -> float:
    """Mean of the finite values (NaN marks "not measured yet"), NaN if there are none."""
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _nanstd(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.std(finite)) if finite else float("nan")


def _print_chunk(last: dict, frames, elapsed: float, compile_s: float) -> None:
    rl = _nanmean(r.get("rl_test_return") for r in last.values())
    champ = _nanmean(r.get("champion_test_return") for r in last.values())
    champ = f" champion_test {champ:.1f}" if np.isfinite(champ) else ""
    print(f"frames {int(frames.min()):>9,} | {elapsed:7.1f}s (first chunk {compile_s:.1f}s) | "
          f"{frames.sum() / elapsed:9,.0f} frames/s | rl_test {rl:.1f}{champ}", flush=True)


def _rows(metrics: dict, seeds: list[int]) -> list[dict]:
    """Rows for the generations that ran, per run, in order."""
    runs, gens = np.asarray(metrics["active"]).shape
    rows = []
    for g in range(gens):
        for r in range(runs):
            if not metrics["active"][r, g]:
                continue
            row = {"run": r, "seed": seeds[r]}
            row.update(flat_row({k: v[r, g] for k, v in metrics.items() if k != "active"}))
            rows.append(row)
    return rows
