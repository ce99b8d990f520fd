"""What a run leaves on disk: ``config.json``, ``metrics.csv`` (one row per run and generation),
TensorBoard events under ``tb/`` and ``final.json``. Rows are written whole and flushed, so a killed run never
leaves a torn row; JSON files are written to a temporary name and renamed."""
from __future__ import annotations

import csv
import json
import math
import os
from typing import Any

import numpy as np


def write_json(path: str, obj: Any) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, default=_jsonable)
    os.replace(tmp, path)


def _jsonable(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot write {type(x).__name__} to JSON")


def flat_row(metrics: dict) -> dict:
    """Scalars as they are, vectors as name_0, name_1, ..."""
    row = {}
    for k, v in metrics.items():
        v = np.asarray(v)
        if v.ndim == 0:
            row[k] = v.item()
        else:
            for i, x in enumerate(v.reshape(-1)):
                row[f"{k}_{i}"] = x.item()
    return row


class RunLogger:
    def __init__(self, out_dir: str | None, tensorboard: bool = True):
        self.out_dir = out_dir
        self._csv = None
        self._fields = None
        self._tb = None
        if out_dir is None:
            return
        os.makedirs(out_dir, exist_ok=True)
        if tensorboard:
            from tensorboardX import SummaryWriter
            self._tb = SummaryWriter(os.path.join(out_dir, "tb"))

    def write_config(self, obj: dict) -> None:
        if self.out_dir:
            write_json(os.path.join(self.out_dir, "config.json"), obj)

    def truncate_rows(self, n: int) -> None:
        """Keep the header and the first ``n`` rows of metrics.csv (a resume recomputes the rest; a torn last row
        from a killed run goes too)."""
        if not self.out_dir:
            return
        path = os.path.join(self.out_dir, "metrics.csv")
        if not os.path.exists(path):
            return
        with open(path, newline="") as f:
            lines = f.read().splitlines(keepends=True)
        keep = lines[:n + 1] if n else []
        tmp = path + ".tmp"
        with open(tmp, "w", newline="") as f:
            f.writelines(keep)
        os.replace(tmp, path)

    def write_rows(self, rows: list[dict]) -> None:
        if not self.out_dir or not rows:
            return
        if self._csv is None:
            path = os.path.join(self.out_dir, "metrics.csv")
            self._fields = list(rows[0])
            new = not os.path.exists(path) or os.path.getsize(path) == 0
            self._csv = open(path, "a", newline="")
            self._writer = csv.DictWriter(self._csv, fieldnames=self._fields, extrasaction="ignore")
            if new:
                self._writer.writeheader()
        for row in rows:
            self._writer.writerow(row)
            if self._tb is not None:
                run, step = row["run"], row["frames"]
                for k, v in row.items():
                    if k not in ("run", "seed") and isinstance(v, (int, float)) and math.isfinite(v):
                        self._tb.add_scalar(f"run{run}/{k}", v, step)
        self._csv.flush()
        os.fsync(self._csv.fileno())

    def write_final(self, obj: dict) -> None:
        if self.out_dir:
            write_json(os.path.join(self.out_dir, "final.json"), obj)

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
        if self._tb is not None:
            self._tb.close()
