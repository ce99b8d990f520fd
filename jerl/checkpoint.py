"""Checkpoints of the whole training state with orbax: params, optimiser states, replay buffer, EA state, keys and
counters, every leaf of the vmapped ``State``; plus a little JSON metadata (chunks done, metrics rows written).

orbax writes each checkpoint to a temporary directory and renames it when complete, so a run killed while saving
still has its previous checkpoint. A failed save (a full disk) removes that temporary directory and raises a
``CheckpointError`` of one line. After orbax, jerl writes ``STEP/jerl-checksums.json``, the SHA-256 and size of
every file of the checkpoint; ``restore`` verifies them and takes the newest checkpoint that verifies and reads,
naming each one it passes over (moved aside to ``STEP.damaged``, so that the run can save that step again)."""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import shutil
import sys
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

CHECKSUMS = "jerl-checksums.json"


class CheckpointError(RuntimeError):
    """A checkpoint could not be written, or no checkpoint could be read back; the message is one line."""


class Checkpointer:
    def __init__(self, directory: str, keep: int = 3):
        if keep < 1:
            raise ValueError(f"keep_checkpoints = {keep} is not allowed: keep_checkpoints must be >= 1")
        self.directory = os.path.abspath(directory)
        with _quiet_orbax(), _named(f"cannot open the checkpoint folder {self.directory}"):
            self._manager = ocp.CheckpointManager(
                self.directory,
                options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                                     enable_async_checkpointing=False))

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def step_dir(self, step: int) -> str:
        return os.path.join(self.directory, str(step))

    def save(self, step: int, state: Any, meta: dict, primary: bool = True) -> None:
        """``primary``: this process writes the checksums (with several processes, process 0, once every
        process has written its shards)."""
        _drop_orphaned_callbacks()
        try:
            with _quiet_orbax():
                self._manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_empty_to_none(state)),
                                                                 meta=ocp.args.JsonSave(meta)), force=True)
                self._manager.wait_until_finished()
            if primary:
                _write_checksums(self.step_dir(step))
        except Exception as e:
            self._remove_temporary(step)
            raise CheckpointError(f"cannot write checkpoint {step} to {self.directory}: {_reason(e)}") from None

    def _remove_temporary(self, step: int) -> None:
        for name in os.listdir(self.directory) if os.path.isdir(self.directory) else ():
            if name.startswith(f"{step}.orbax-checkpoint-tmp"):
                shutil.rmtree(os.path.join(self.directory, name), ignore_errors=True)

    def restore(self, abstract_state: Any, step: int | None = None, primary: bool = True) -> tuple[Any, dict]:
        """The newest checkpoint (or ``step``) that verifies and reads. Each damaged one passed over is named on
        stderr and moved aside (by the ``primary`` process); when none is usable, nothing is moved and the error
        names every one."""
        steps = sorted(self._manager.all_steps(), reverse=True) if step is None else [step]
        if not steps:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        legacy = not any(os.path.exists(os.path.join(self.step_dir(s), CHECKSUMS)) for s in steps)
        damaged = []
        for s in steps:
            problem = None if legacy else _verify(self.step_dir(s))
            if problem is None:
                try:
                    with _quiet_orbax():
                        out = self._manager.restore(s, args=ocp.args.Composite(
                            state=ocp.args.StandardRestore(_empty_to_none(abstract_state)),
                            meta=ocp.args.JsonRestore()))
                    break
                except Exception as e:
                    problem = f"cannot be read ({_reason(e)})"
            damaged.append((s, problem))
        else:
            raise CheckpointError(f"no usable checkpoint in {self.directory}: "
                                  + "; ".join(f"{self.step_dir(s)}: {p}" for s, p in damaged))
        for bad, problem in damaged:
            aside = _set_aside(self.step_dir(bad)) if primary else self.step_dir(bad) + ".damaged"
            print(f"checkpoint {self.step_dir(bad)} is damaged ({problem}); set aside as {aside}, resuming from "
                  f"the previous one, {self.step_dir(s)}", file=sys.stderr, flush=True)
        if damaged:
            self._manager.reload()
        return _refill_empty(abstract_state, out["state"]), out["meta"]

    def close(self) -> None:
        self._manager.close()


# orbax refuses zero-size arrays, and MuJoCo's state has several (no actuator activations, no mocap bodies: what
# persistent explorers carry, see Config.explore_window). They hold nothing, so they are saved as empty nodes and
# made again from the abstract state on restore; a state without any is saved exactly as before.
def _is_empty(x) -> bool:
    return np.prod(x.shape) == 0


def _empty_to_none(tree):
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _refill_empty(abstract, restored):
    leaves, treedef = jax.tree.flatten(abstract)
    kept = iter(jax.tree.leaves(restored))

    def empty(like):
        x = np.zeros(like.shape, like.dtype)
        sharding = getattr(like, "sharding", None)
        return jax.device_put(x, sharding) if sharding is not None else jax.numpy.asarray(x)
    return jax.tree.unflatten(treedef, [empty(a) if _is_empty(a) else next(kept) for a in leaves])


def _set_aside(step_dir: str) -> str:
    aside, n = step_dir + ".damaged", 1
    while os.path.exists(aside):
        n += 1
        aside = f"{step_dir}.damaged{n}"
    os.replace(step_dir, aside)
    return aside


def _files(step_dir: str) -> list[str]:
    return sorted(os.path.relpath(os.path.join(d, n), step_dir) for d, _, names in os.walk(step_dir)
                  for n in names if n != CHECKSUMS)


def _digest(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _write_checksums(step_dir: str) -> None:
    sums = {rel: {"size": os.path.getsize(os.path.join(step_dir, rel)), "sha256": _digest(os.path.join(step_dir, rel))}
            for rel in _files(step_dir)}
    tmp = os.path.join(step_dir, CHECKSUMS + ".tmp")
    with open(tmp, "w") as f:
        json.dump(sums, f, indent=0)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, os.path.join(step_dir, CHECKSUMS))


def _verify(step_dir: str) -> str | None:
    """None if every file of the checkpoint is there with its size and SHA-256, else what is wrong (one line)."""
    try:
        with open(os.path.join(step_dir, CHECKSUMS)) as f:
            sums = json.load(f)
    except FileNotFoundError:
        return f"it has no {CHECKSUMS} (a run killed while saving it)"
    except (OSError, ValueError) as e:
        return f"{CHECKSUMS} cannot be read ({e})"
    for rel, want in sums.items():
        path = os.path.join(step_dir, rel)
        try:
            ok = os.path.getsize(path) == want["size"] and _digest(path) == want["sha256"]
        except FileNotFoundError:
            return f"{rel} is missing"
        except OSError as e:
            return f"{rel} cannot be read ({e.strerror})"
        if not ok:
            return f"{rel} does not match its checksum"
    return None


def _reason(e: BaseException) -> str:
    """One line out of an orbax/TensorStore error: the OS's reason when it gives one (TensorStore appends
    ``[os_error_code='28']``), else the first line without TensorStore's spec."""
    text = str(e)
    code = re.search(r"os_error_code='?(\d+)", text)
    if code:
        return os.strerror(int(code.group(1)))
    if isinstance(e, OSError) and e.strerror:
        return f"{e.strerror}: {e.filename}" if e.filename else e.strerror
    line = re.sub(r"\s*\[tensorstore_spec=.*", "", text.strip().splitlines()[0] if text.strip() else "")
    return f"{type(e).__name__}: {line}" if line else type(e).__name__


@contextlib.contextmanager
def _named(message: str):
    try:
        yield
    except Exception as e:
        raise CheckpointError(f"{message}: {_reason(e)}") from None


def _drop_orphaned_callbacks() -> None:
    """After a failed save, TensorStore's writes still in flight complete into orbax's event loop, which is closed
    by then: each prints a "RuntimeError: Event loop is closed" traceback through ``sys.unraisablehook`` (300 lines
    on a full disk) while orbax unwinds. Those alone are dropped, from the first save on."""
    before = sys.unraisablehook
    if getattr(before, "_jerl_drops_orphans", False):
        return

    def hook(unraisable):
        e = unraisable.exc_value
        if not (isinstance(e, RuntimeError) and str(e) == "Event loop is closed"):
            before(unraisable)

    hook._jerl_drops_orphans = True
    sys.unraisablehook = hook


@contextlib.contextmanager
def _quiet_orbax():
    """orbax logs each failure of its worker threads with a traceback (100+ lines on a full disk) before raising
    it; jerl reports the error itself, in one line."""
    log = logging.getLogger("absl")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)
