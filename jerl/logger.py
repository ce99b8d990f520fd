"""What a run leaves on disk: ``config.json``, ``metrics.csv`` (one row per run and generation),
TensorBoard events under ``tb/`` and ``final.json``. Rows are written whole and flushed, so a killed run never
leaves a torn row; JSON files are written to a temporary name and renamed. A write that fails (a full disk)
raises an ``OSError`` whose message names the file and what could not be written, and leaves the files as they
were before it: metrics.csv is cut back to its last whole row, a JSON file keeps its previous version.
Landed results (tools/land_runs.py) keep metrics.csv gzipped as metrics.csv.gz; ``open_metrics`` reads either."""
from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import os
import socket
import time
import zlib
from typing import Any

import numpy as np


@contextlib.contextmanager
def writing(what: str, path: str):
    """Re-raise an OSError in the block as one naming ``what`` and ``path`` (an OSError of a full disk names
    neither)."""
    try:
        yield
    except OSError as e:
        raise OSError(e.errno, f"cannot write {what} to {path}: {e.strerror or e}") from None


def write_json(path: str, obj: Any) -> None:
    tmp = path + ".tmp"
    try:
        with writing(os.path.basename(path), path):
            with open(tmp, "w") as f:
                json.dump(obj, f, indent=2, default=_jsonable)
            os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _jsonable(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot write {type(x).__name__} to JSON")


def metrics_file(run_dir: str) -> str | None:
    """The run folder's metrics.csv (a live run's), else its metrics.csv.gz (a landed run's), else None."""
    plain, packed = os.path.join(run_dir, "metrics.csv"), os.path.join(run_dir, "metrics.csv.gz")
    if os.path.exists(plain) and os.path.exists(packed):
        # they may differ, and a reader picking one would hide the other
        raise ValueError(f"{run_dir} holds both metrics.csv and metrics.csv.gz: which one is its metrics is ambiguous")
    return plain if os.path.exists(plain) else packed if os.path.exists(packed) else None


def open_metrics(path: str):
    """A text stream (newline="", as csv wants) of a run folder's metrics, or of a metrics.csv or .csv.gz file."""
    if os.path.isdir(path):
        found = metrics_file(path)
        if found is None:
            raise FileNotFoundError(f"{path}: no metrics.csv or metrics.csv.gz")
        path = found
    if path.endswith(".gz"):
        # Decompressed whole here (a landed run's metrics are a few MB) so that a torn gzip, a copy cut short, is
        # named now, for every reader; gzip's own errors, raised mid-read, name no file.
        try:
            with gzip.open(path, "rt", newline="") as f:
                return io.StringIO(f.read(), newline="")
        except (EOFError, zlib.error, gzip.BadGzipFile) as e:
            raise ValueError(f"{path}: not a whole gzip ({e})") from e
    return open(path, newline="")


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


class TensorBoard:
    """Scalars in a TensorBoard event file, written by the caller's thread. tensorboardX's SummaryWriter writes
    from a thread of its own, which dies on a write error (a full disk); ``add_scalar`` then blocks forever on
    that thread's full queue, and the run hangs. Here the error reaches the run, naming the file."""

    def __init__(self, logdir: str):
        from tensorboardX.record_writer import RecordWriter
        os.makedirs(logdir, exist_ok=True)
        self.path = os.path.join(logdir, f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}")
        with writing("TensorBoard events", self.path):
            self._file = RecordWriter(self.path)
        self._event(file_version="brain.Event:2")

    def _event(self, **fields) -> None:
        from tensorboardX.proto.event_pb2 import Event
        with writing("TensorBoard events", self.path):
            self._file.write(Event(wall_time=time.time(), **fields).SerializeToString())

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        from tensorboardX.summary import scalar
        self._event(step=int(step), summary=scalar(tag, value))

    def flush(self) -> None:
        with writing("TensorBoard events", self.path):
            self._file.flush()

    def close(self) -> None:
        with writing("TensorBoard events", self.path):
            self._file.close()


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
            self._tb = TensorBoard(os.path.join(out_dir, "tb"))

    @property
    def metrics_path(self) -> str:
        return os.path.join(self.out_dir, "metrics.csv")

    def write_config(self, obj: dict) -> None:
        if self.out_dir:
            write_json(os.path.join(self.out_dir, "config.json"), obj)

    def count_rows(self) -> int | None:
        """Rows in metrics.csv (without the header), None if there is no such file."""
        if not self.out_dir or not os.path.exists(self.metrics_path):
            return None
        with open(self.metrics_path, newline="") as f:
            return max(sum(1 for _ in f) - 1, 0)

    def truncate_rows(self, n: int) -> None:
        """Keep the header and the first ``n`` rows of metrics.csv (a resume recomputes the rest; a torn last row
        from a killed run goes too)."""
        if not self.out_dir:
            return
        path = self.metrics_path
        if not os.path.exists(path):
            return
        with open(path, newline="") as f:
            lines = f.read().splitlines(keepends=True)
        keep = lines[:n + 1] if n else []
        tmp = path + ".tmp"
        with writing("metrics rows", path):
            with open(tmp, "w", newline="") as f:
                f.writelines(keep)
            os.replace(tmp, path)

    def write_rows(self, rows: list[dict]) -> None:
        if not self.out_dir or not rows:
            return
        path = self.metrics_path
        with writing("metrics rows", path):
            if self._csv is None:
                self._fields = list(rows[0])
                header = not os.path.exists(path) or os.path.getsize(path) == 0
                self._csv = open(path, "a", newline="")
                self._writer = csv.DictWriter(self._csv, fieldnames=self._fields, extrasaction="ignore")
            else:
                header = False
            whole = os.fstat(self._csv.fileno()).st_size
            try:
                if header:
                    self._writer.writeheader()
                for row in rows:
                    self._writer.writerow(row)
                self._csv.flush()
                os.fsync(self._csv.fileno())
            except OSError:
                self._cut_csv(whole)
                raise
        if self._tb is not None:
            for row in rows:
                run, step = row["run"], row["frames"]
                # a persistent test (Config.persistent_tests) is drawn at the row of the policy it tested
                tested_at = row.get("rl_test_frames")
                for k, v in row.items():
                    if k not in ("run", "seed", "rl_test_frames") and isinstance(v, (int, float)) and math.isfinite(v):
                        at = tested_at if k.startswith("rl_test_") and tested_at is not None else step
                        self._tb.add_scalar(f"run{run}/{k}", v, at)
            self._tb.flush()

    def _cut_csv(self, size: int) -> None:
        """After a failed write: drop the rows that may have reached the file in part, so that it ends with a whole
        row (cutting a file back needs no space), and reopen it on the next write."""
        with contextlib.suppress(OSError):
            self._csv.close()          # its buffer cannot be written either
        self._csv = None
        with contextlib.suppress(OSError):
            os.truncate(self.metrics_path, size)

    def write_final(self, obj: dict) -> None:
        if self.out_dir:
            write_json(os.path.join(self.out_dir, "final.json"), obj)

    @property
    def calls_path(self) -> str:
        return os.path.join(self.out_dir, "calls.json")

    def add_call(self, record: dict) -> list[dict]:
        """Append one ``train`` call's record (its wall time, frames and how it ended) to calls.json and return
        every call's so far. A run paused and resumed over several calls (a GPU lent in slices) keeps each
        call's time there; final.json's own ``wall_s`` is its last call's. A call killed without the chance to
        pause leaves no record."""
        if not self.out_dir:
            return [record]
        calls = []
        if os.path.exists(self.calls_path):
            with open(self.calls_path) as f:
                calls = json.load(f)
        calls.append(record)
        write_json(self.calls_path, calls)
        return calls

    def reset_calls(self) -> None:
        """A run started afresh in a folder forgets the calls of the run that was there."""
        if self.out_dir and os.path.exists(self.calls_path):
            os.remove(self.calls_path)

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self._tb is not None:
            tb, self._tb = self._tb, None
            tb.close()

    def abandon(self) -> None:
        """Close after an error: what cannot be written any more is dropped, and no second error is raised."""
        with contextlib.suppress(OSError):
            if self._csv is not None:
                self._csv.close()
        self._csv = None
        with contextlib.suppress(OSError):
            if self._tb is not None:
                self._tb.close()
        self._tb = None
