"""The paper's scores, from a run folder's ``metrics.csv`` (a landed run's ``metrics.csv.gz``): learning curves on a
common frame grid, final score and area under the curve, each normalised by the best algorithm on that task, and 95%
confidence bands over seeds.

The paper (its Appendix C) averages each algorithm's score curve over seeds up to 1M frames, takes the area under
it (or, for mazes, the final value) and divides by the largest value any algorithm reached on that task.

Which policy's return is "the score": ``champion`` (the population's best, tested each generation), ``rl`` (the RL
actor, greedy) or ``best`` (the better of the two, the default: what an ERL method can deploy). Runs without a
population have only ``rl``. What is scored: the test ``return`` (default) or, on goal-reaching tasks (mazes,
Meta-World, whose metrics have ``*_test_success``), the ``success`` rate of the test episodes. Pure NumPy: no JAX,
so analysis never competes with a run for the accelerator.
"""
from __future__ import annotations

import csv
import warnings
from typing import Iterable

import numpy as np

from jerl.logger import open_metrics

METRICS = ("best", "champion", "rl")
QUANTITIES = ("return", "success")


def read_metrics(path: str) -> dict[int, dict[str, np.ndarray]]:
    """``{seed: {column: array over generations}}`` from a metrics.csv or metrics.csv.gz (or the run folder holding
    one). A persistent test's metrics (``Config.persistent_tests``) are moved to the row they test."""
    runs: dict[int, dict[str, list]] = {}
    with open_metrics(path) as f:
        for row in csv.DictReader(f):
            per = runs.setdefault(int(row["seed"]), {})
            for k, v in row.items():
                per.setdefault(k, []).append(_number(v))
    return {seed: tests_on_their_rows({k: np.asarray(v) for k, v in cols.items()}) for seed, cols in runs.items()}


def tests_on_their_rows(cols: dict[str, np.ndarray], prefix: str = "rl_test") -> dict[str, np.ndarray]:
    """A persistent test ends some generations after the one it tests; its row names that one's frames in
    ``rl_test_frames``. Move its ``rl_test_*`` values there, so that every test sits on the row of the policy it
    tested, as a synchronous test does (``on_grid`` then reads both alike). Columns without it are returned as
    they are."""
    at = cols.get(f"{prefix}_frames")
    if at is None:
        return cols
    out = dict(cols)
    names = [k for k in cols if k.startswith(prefix + "_") and k != f"{prefix}_frames"]
    for k in names:
        out[k] = np.full(len(cols["frames"]), np.nan)
    for i in np.flatnonzero(~np.isnan(at)):
        rows = np.flatnonzero(cols["frames"] == at[i])
        if len(rows) != 1:
            raise ValueError(f"{prefix}_frames {at[i]:.0f} on the row at {cols['frames'][i]:.0f} frames names no "
                             "single row of this seed (a persistent test names the row of the generation it tests)")
        for k in names:
            out[k][rows[0]] = cols[k][i]
    return out


def read_runs(paths: str | Iterable[str]) -> dict[int, dict[str, np.ndarray]]:
    """``read_metrics`` of one run folder, or of several folders that hold different seeds of one run (a run split
    over machines or sessions by ``--seeds``) merged into one ``{seed: columns}``; a seed found twice is an error."""
    paths = [paths] if isinstance(paths, str) else list(paths)
    merged: dict[int, dict[str, np.ndarray]] = {}
    where: dict[int, str] = {}
    for p in paths:
        for seed, cols in read_metrics(p).items():
            if seed in merged:
                raise ValueError(f"seed {seed} is in both {where[seed]} and {p}: folders merged as one run must hold "
                                 "different seeds")
            merged[seed], where[seed] = cols, p
    return merged


def _number(v: str):
    if v in ("True", "False"):
        return float(v == "True")
    try:
        return float(v)
    except ValueError:
        return np.nan


def score_column(cols: dict[str, np.ndarray], metric: str = "best", quantity: str = "return") -> np.ndarray:
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    rl = cols.get(f"rl_test_{quantity}")
    champ = cols.get(f"champion_test_{quantity}")
    if metric == "rl" or champ is None or np.all(np.isnan(champ)):
        if rl is None:
            raise ValueError(f"metrics have no rl_test_{quantity} column"
                             + (" (success is logged on goal-reaching tasks only)" if quantity == "success" else ""))
        return rl
    if metric == "champion":
        return champ
    return np.where(np.isnan(champ), rl, np.fmax(champ, rl))


def on_grid(frames: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The last value measured at or before each grid point: a step curve, because a generation's test says how
    good the policy was from then until the next test. NaN before the first measurement and past the run's last
    generation (a run cut short says nothing about the frames it never reached)."""
    frames, values = np.asarray(frames, float), np.asarray(values, float)
    end = frames.max() if len(frames) else -np.inf
    ok = ~np.isnan(values)
    frames, values = frames[ok], values[ok]
    idx = np.searchsorted(frames, grid, side="right") - 1
    out = np.where(idx >= 0, values[np.clip(idx, 0, None)] if len(values) else np.nan, np.nan)
    return np.where(np.asarray(grid) > end, np.nan, out).astype(float)


def curves(runs: dict[int, dict[str, np.ndarray]], grid: np.ndarray, metric: str = "best",
           quantity: str = "return") -> np.ndarray:
    """[seeds, len(grid)] score curves of every seed of one run folder."""
    return np.stack([on_grid(c["frames"], score_column(c, metric, quantity), grid) for _, c in sorted(runs.items())])


def final_and_auc(curve: np.ndarray, grid: np.ndarray) -> tuple[float, float]:
    """Value at the last grid point and area under a (mean) curve, the area divided by the frame span so that it
    reads as the curve's average height. Grid points before the first measurement are left out (not zeros); a
    curve that stops before the grid's end (a run cut short) has NaN for both: its score is not known."""
    curve, grid = np.asarray(curve, float), np.asarray(grid, float)
    ok = ~np.isnan(curve)
    if np.isnan(curve[-1]) or ok.sum() < 2:
        return float(curve[-1]), float("nan")
    x, y = grid[ok], curve[ok]
    area = float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2)
    return float(y[-1]), area / float(x[-1] - x[0])


def normalise(table: dict[str, float]) -> dict[str, float]:
    """Divide each algorithm's value by the largest on the task (the paper's normalisation). Values must be
    positive for that to mean anything; a non-positive best gives NaN rather than a misleading ratio."""
    finite = [v for v in table.values() if np.isfinite(v)]
    best = max(finite) if finite else float("nan")
    return {k: (v / best if np.isfinite(v) and best > 0 else float("nan")) for k, v in table.items()}


def confidence_band(curves_: np.ndarray, level: float = 0.95, resamples: int = 2000,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and a percentile-bootstrap ``level`` band of that mean, per grid point (seaborn's
    default, which the ERL papers' figures use). With one seed the band is the curve itself."""
    c = np.asarray(curves_, float)
    with warnings.catch_warnings():          # grid points no seed reached are NaN, and say so quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(c, axis=0)
        if c.shape[0] < 2:
            return mean, mean.copy(), mean.copy()
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, c.shape[0], size=(resamples, c.shape[0]))
        boot = np.nanmean(c[idx], axis=1)                      # [resamples, grid]
        lo, hi = np.nanpercentile(boot, [100 * (1 - level) / 2, 100 * (1 + level) / 2], axis=0)
    return mean, lo, hi


def frame_grid(max_frames: float, points: int = 101) -> np.ndarray:
    return np.linspace(0.0, float(max_frames), points)


def summarise(run_dirs: dict[str, str | list[str]], frames: float, metric: str = "best", use_auc: bool = True,
              points: int = 101, quantity: str = "return") -> dict:
    """Per algorithm (``{name: run folder or folders}``, one task; several folders are one run's seeds): final and
    AUC of the seed-mean curve, both raw and normalised by the best algorithm, plus the per-seed finals. ``use_auc`` False ranks by the final value
    (the paper does so on mazes), which then fills ``score``."""
    grid = frame_grid(frames, points)
    out, finals, aucs = {}, {}, {}
    for name, d in run_dirs.items():
        runs = read_runs(d)
        c = curves(runs, grid, metric, quantity)
        mean, lo, hi = confidence_band(c)
        final, auc = final_and_auc(mean, grid)
        finals[name], aucs[name] = final, auc
        # The 95% interval of the final over seeds: the bootstrap band of the seed mean at the last grid point.
        out[name] = {"final": final, "final_ci": [float(lo[-1]), float(hi[-1])], "auc": auc, "seeds": c.shape[0],
                     "frames_reached": min(float(np.max(r["frames"])) for r in runs.values()),
                     "final_per_seed": [final_and_auc(row, grid)[0] for row in c],
                     "curve": {"frames": grid.tolist(), "mean": mean.tolist(), "lo": lo.tolist(),
                               "hi": hi.tolist()}}
    nf, na = normalise(finals), normalise(aucs)
    for name in out:
        out[name]["final_normalised"], out[name]["auc_normalised"] = nf[name], na[name]
        out[name]["score"] = na[name] if use_auc else nf[name]
    return out


def format_table(rows: Iterable[tuple[str, str, dict]], digits: int = 1) -> str:
    """Markdown table of (task, algorithm, summary entry) rows; ``digits`` after the point for final and AUC."""
    lines = ["| task | algorithm | seeds | final | final, 95% interval over seeds | AUC (mean height) | final / best "
             "| AUC / best |",
             "|---|---|---|---|---|---|---|---|"]
    for task, algo, s in rows:
        lo, hi = s.get("final_ci", (float("nan"), float("nan")))
        lines.append(f"| {task} | {algo} | {s['seeds']} | {s['final']:.{digits}f} | [{lo:.{digits}f}, {hi:.{digits}f}] "
                     f"| {s['auc']:.{digits}f} | {s['final_normalised']:.2f} | {s['auc_normalised']:.2f} |")
    return "\n".join(lines)
