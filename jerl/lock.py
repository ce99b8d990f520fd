"""A lock on a run folder: one run (or resume) writes a folder at a time.

Two runs writing one folder interleave their metrics rows and delete each other's checkpoints, and one of them may
still report success. ``RunLock`` holds an exclusive ``flock`` on ``OUT/run.lock`` for the run's life, with the
holder's pid, host and start time written in it for the refusal message. The kernel drops the lock when its
process ends, however it ends (SIGKILL included), so a lock file left by a dead run is stale by construction: the
next run takes it over and says so; no pid is guessed at, so a reused pid cannot block a folder. The file is
removed on every exit that Python sees."""
from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time

NAME = "run.lock"


class RunInUseError(RuntimeError):
    """The run folder is locked by a live run."""


def _report(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class RunLock:
    """``with RunLock(out_dir):`` holds ``out_dir/run.lock`` (creating ``out_dir``) for the block."""

    def __init__(self, out_dir: str, report=_report):
        self.out_dir = out_dir
        self.path = os.path.join(out_dir, NAME)
        self._report = report
        self._fd = None

    def __enter__(self) -> "RunLock":
        try:
            os.makedirs(self.out_dir, exist_ok=True)
        except OSError as e:
            raise OSError(e.errno, f"cannot create the run folder {self.out_dir}: {e.strerror}") from None
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd, wait=True)
                os.close(fd)
                raise RunInUseError(f"{self.out_dir} is in use by pid {holder.get('pid', '?')} on "
                                    f"{holder.get('host', '?')} since {holder.get('since', '?')}: wait for that "
                                    "run to end, or use another folder") from None
            except OSError as e:     # a file system without locks
                os.close(fd)
                raise OSError(e.errno, f"cannot lock {self.path} ({e.strerror})") from None
            # The holder before us may have removed the file between our open and our lock: then this inode is
            # no longer the folder's lock, and a third run could lock the new file. Lock the file at the path.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        before = _read(fd)
        if before.get("pid") is not None:
            self._report(f"{self.out_dir}: took over the stale lock of pid {before['pid']} on "
                         f"{before.get('host', '?')} (that run is gone)")
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                  "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode(), 0)
        self._fd = fd
        return self

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OSError(e.errno, f"cannot create the run folder {self.out_dir}: cannot write {self.path} "
                                   f"({e.strerror})") from None

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            try:
                os.remove(self.path)      # before unlocking, so no other run locks the file being removed
            except FileNotFoundError:
                pass
            os.close(self._fd)
            self._fd = None


def _read(fd: int, wait: bool = False) -> dict:
    """The holder's record; with ``wait``, give a holder that has just taken the lock a moment to write it."""
    for _ in range(20 if wait else 1):
        try:
            record = json.loads(os.pread(fd, 4096, 0) or b"{}")
        except ValueError:
            record = {}
        if record or not wait:
            return record
        time.sleep(0.05)
    return record
