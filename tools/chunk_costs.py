"""What a finished run's time went on, from its own files: the env step, the update and the generation's own work.

    python tools/chunk_costs.py RUN_DIR [--out costs.json]

A run writes its TensorBoard file once per chunk (``gens_per_chunk`` generations, one jitted call), so the wall
times of those writes give each chunk's cost. metrics.csv gives what each chunk did: per generation, the rollout's
sequential steps and the updates, each the largest over the vmapped seeds, since the program waits for the seed
with the most. A least-squares fit over the chunks after the first (which compiles)

    chunk seconds = steps x (a step) + updates x (an update) + generations x (a generation's own work)

gives the three costs on the card the run was made on, with R^2. Where every chunk did the same work (Ant Maze's
EvoRainbow-Exp: 10 generations of 1,000 steps and 6,000 updates each) the three cannot be told apart; the fit then
says so and gives the chunks' median time alone. Where only some of the three vary from chunk to chunk (Ant Maze's
EvoRainbow: every chunk 10,000 steps and 10 generations, a few with fewer updates when every seed drew the
surrogate), the fit gives the cost of those that vary and, as one figure, the rest of a chunk (the work that is the
same in every chunk): ``partly separable``. A chunk that also saved a checkpoint or ran the final test is
slower; the largest residual shows how much.

The TensorBoard file is not landed with the results (it can be large); run this on the copy that came back from the
device machine, before landing. Session 30 (H100): EvoRainbow-Exp on Breakout, 384 chunks, R^2 0.9995: 0.43 ms a
step, 198 us an update (5,045 updates/s per seed at 3 seeds), 6.6 ms a generation.
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import struct
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl.logger import metrics_file, open_metrics  # noqa: E402


def generation_wall_times(tb_dir: str, run: int = 0) -> dict[int, float]:
    """Generation number -> wall time of the write that logged it (run ``run``'s ``generation`` scalar)."""
    from tensorboardX.proto.event_pb2 import Event
    files = sorted(glob.glob(os.path.join(tb_dir, "events.out.tfevents.*")))
    if not files:
        raise FileNotFoundError(f"{tb_dir}: no TensorBoard event file (the run was made with --no-tensorboard?)")
    tag, out = f"run{run}/generation", {}
    for path in files:                     # a resumed run writes one file per call, in time order
        data, i = open(path, "rb").read(), 0
        while i + 12 <= len(data):         # TFRecord: length (8 bytes), its CRC (4), the record, its CRC (4)
            (n,) = struct.unpack("<Q", data[i:i + 8])
            event = Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                if v.tag == tag:
                    out[int(round(v.simple_value))] = event.wall_time
    return out


def generation_maxima(run_dir: str) -> dict[int, dict]:
    """Per generation, what the vmapped program waited for: the most updates and rollout steps over its seeds.

    ``rollout_steps`` (the loop's trips, tests included) and ``train_rollout_steps`` (without them) are logged since
    2026-12-22; in an older metrics.csv they are None. Reads metrics.csv or a landed run's metrics.csv.gz."""
    most: dict[int, dict] = {}
    with open_metrics(run_dir) as f:
        for row in csv.DictReader(f):
            m = most.setdefault(int(row["generation"]),
                                {"n_updates": 0, "rollout_steps": None, "train_rollout_steps": None})
            m["n_updates"] = max(m["n_updates"], int(float(row["n_updates"])))
            for key in ("rollout_steps", "train_rollout_steps"):
                if row.get(key) not in (None, ""):
                    m[key] = max(m[key] or 0, int(row[key]))
    return most


def chunk_table(run_dir: str, gens_per_chunk: int | None = None) -> list[dict]:
    """One row per whole chunk after the first: its seconds, sequential steps, updates and generations."""
    if gens_per_chunk is None:
        gens_per_chunk = int(json.load(open(os.path.join(run_dir, "config.json")))["config"]["gens_per_chunk"])
    most = generation_maxima(run_dir)
    if any(m["rollout_steps"] is None for m in most.values()):
        raise KeyError(f"{metrics_file(run_dir)} has no rollout_steps (logged since 2026-12-22)")
    steps = {g: m["rollout_steps"] for g, m in most.items()}
    updates = {g: m["n_updates"] for g, m in most.items()}
    wall = generation_wall_times(os.path.join(run_dir, "tb"))
    rows, k = [], 1
    while True:
        gens = range(k * gens_per_chunk, (k + 1) * gens_per_chunk)
        last, before = gens[-1], gens[0] - 1
        if last not in wall or before not in wall:
            break
        rows.append({"seconds": wall[last] - wall[before], "steps": sum(steps.get(g, 0) for g in gens),
                     "updates": sum(updates.get(g, 0) for g in gens), "generations": len(gens)})
        k += 1
    return rows


_COSTS = (("steps", "step_ms", 1e3), ("updates", "update_us", 1e6), ("generations", "generation_ms", 1e3))


def _least_squares(A: np.ndarray, y: np.ndarray):
    """Least squares of ``y`` on the columns of ``A``, scaled to one so that the rank test does not depend on their
    units: ``(coefficients, R^2, largest residual)``, or None where the columns do not determine them."""
    scale = np.abs(A).max(axis=0)
    scale[scale == 0] = 1.0
    coef, _, rank, _ = np.linalg.lstsq(A / scale, y, rcond=None)
    if rank < A.shape[1]:
        return None
    coef = coef / scale
    residual = y - A @ coef
    return coef, float(1 - (residual ** 2).sum() / ((y - y.mean()) ** 2).sum()), float(np.abs(residual).max())


def _partial_fit(X: np.ndarray, y: np.ndarray) -> dict:
    """The costs of the columns that vary over the chunks, with one intercept for the work every chunk does alike
    (the columns that do not vary, and any fixed cost of a chunk). Empty where nothing varies; only
    ``varies_together`` where what varies does so in proportion, so no cost is determined."""
    varying = [i for i in range(3) if np.ptp(X[:, i]) > 0]
    if not varying:
        return {}
    solved = _least_squares(np.column_stack([X[:, varying], np.ones(len(y))]), y)
    if solved is None:
        return {"varies_together": True}
    coef, r2, largest = solved
    out = {"partly_separable": True, "rest_of_chunk_s": float(coef[-1]),
           "rest_of_chunk": {_COSTS[i][0]: float(X[0, i]) for i in range(3) if i not in varying},
           "chunks_unlike_the_median": int(sum(any(X[k, i] != np.median(X[:, i]) for i in varying)
                                               for k in range(len(y)))),
           "r2": r2, "largest_residual_s": largest}
    for j, i in enumerate(varying):
        out[_COSTS[i][1]] = float(coef[j] * _COSTS[i][2])
    if 1 in varying and coef[varying.index(1)] > 0:
        out["updates_per_s_per_seed"] = float(1 / coef[varying.index(1)])
    return out


def fit(rows: list[dict]) -> dict:
    """Least squares of the chunks' seconds on their steps, updates and generations."""
    if len(rows) < 3:
        raise ValueError(f"{len(rows)} whole chunks after the first: a fit of three costs needs at least 3")
    X = np.array([[r["steps"], r["updates"], r["generations"]] for r in rows], float)
    y = np.array([r["seconds"] for r in rows], float)
    out = {"chunks": len(rows), "median_chunk_s": float(np.median(y)), "steps_per_chunk": float(np.median(X[:, 0])),
           "updates_per_chunk": float(np.median(X[:, 1]))}
    solved = _least_squares(X, y)
    if solved is None:
        out["separable"] = False
        out.update(_partial_fit(X, y))
        return out
    coef, r2, largest = solved
    out.update(separable=True, step_ms=coef[0] * 1e3, update_us=coef[1] * 1e6, generation_ms=coef[2] * 1e3,
               r2=r2, largest_residual_s=largest,
               updates_per_s_per_seed=float(1 / coef[1]) if coef[1] > 0 else float("nan"))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--gens-per-chunk", type=int, help="default: the run's own, from its config.json")
    p.add_argument("--out", help="also write the result as JSON here")
    a = p.parse_args(argv)
    result = {"run": a.run_dir, **fit(chunk_table(a.run_dir, a.gens_per_chunk))}
    print("| run | chunks | median chunk | a step | an update (per seed/s) | a generation | R^2 | largest residual |")
    print("|---|---|---|---|---|---|---|---|")
    if result["separable"]:
        print(f"| {a.run_dir} | {result['chunks']} | {result['median_chunk_s']:.2f} s | {result['step_ms']:.3f} ms | "
              f"{result['update_us']:.1f} us ({result['updates_per_s_per_seed']:,.0f}) | "
              f"{result['generation_ms']:.2f} ms | {result['r2']:.4f} | {result['largest_residual_s']:.2f} s |")
    elif result.get("partly_separable"):
        step = f"{result['step_ms']:.3f} ms" if "step_ms" in result else ""
        update = (f"{result['update_us']:.1f} us ({result['updates_per_s_per_seed']:,.0f})"
                  if "updates_per_s_per_seed" in result else "")
        gen = f"{result['generation_ms']:.2f} ms" if "generation_ms" in result else ""
        rest = ", ".join(f"{v:,.0f} {k}" for k, v in result["rest_of_chunk"].items())
        print(f"| {a.run_dir} | {result['chunks']} | {result['median_chunk_s']:.2f} s | {step} | {update} | {gen} | "
              f"{result['r2']:.4f} | {result['largest_residual_s']:.2f} s |")
        print(f"partly separable: {result['chunks_unlike_the_median']} of {result['chunks']} chunks differ from the "
              f"median chunk; the rest of a chunk ({rest}, alike in every chunk) took {result['rest_of_chunk_s']:.2f} s")
    else:
        what = ("every chunk did the same work" if not result.get("varies_together")
                else "what varies between chunks varies in proportion")
        print(f"| {a.run_dir} | {result['chunks']} | {result['median_chunk_s']:.2f} s | {what} "
              f"({result['steps_per_chunk']:,.0f} steps, {result['updates_per_chunk']:,.0f} updates): not separable "
              "| | | | |")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
