"""Reliability: exact resume after a real SIGKILL, determinism, validated configs (fuzzed), the NaN guard."""
from __future__ import annotations

import atexit
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jerl import presets
from jerl.algorithm import ERL
from jerl.checkpoint import Checkpointer
from jerl.config import HParams, replace_hparams, validate_hparams
from jerl.train import NonFiniteError, load_run, make_train, stack_hparams, train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = [sys.executable, "-m", "jerl.cli", "train", "--env", "point", "--algo", "evorainbow", "--frames", "5000",
       "--gens-per-chunk", "2", "--checkpoint-every", "1", "--keep-checkpoints", "2", "--seeds", "0", "1",
       "--no-progress"]


# Every CLI process here compiles the same programs: one persistent compilation cache for the session's processes
# makes the second and later compiles a disk read (a cached executable is the same executable, so no number moves).
# The uninterrupted reference run compiles without it, so that it runs as long as ever (the folder-lock test needs
# it still running while two other processes are refused).
CACHE = tempfile.mkdtemp(prefix="jerl-test-jax-cache-")
atexit.register(shutil.rmtree, CACHE, True)


def _run(args, cache=True, **kw):
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    if cache:
        env.update(JAX_COMPILATION_CACHE_DIR=CACHE, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)


def _latest_step(out):
    d = os.path.join(out, "checkpoints")
    steps = [int(n) for n in os.listdir(d) if n.isdigit()] if os.path.isdir(d) else []
    return max(steps, default=0)


def _kill_after(out, step, proc, timeout=600):
    t0 = time.time()
    while _latest_step(out) < step:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}")
        if time.time() - t0 > timeout:
            proc.kill()
            pytest.fail("no checkpoint appeared in time")
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


def _final_state(out):
    config, hps, seeds = load_run(out)
    _, init, _ = make_train(config)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    abstract = jax.eval_shape(init, keys, stack_hparams(hps))
    ckpt = Checkpointer(os.path.join(out, "checkpoints"))
    state, meta = ckpt.restore(abstract)
    ckpt.close()
    return state, meta


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """The uninterrupted run that the interrupted ones must equal: started once, in the background, while the
    tests that need it running (the folder lock) or finished (everything else) go on."""
    out = str(tmp_path_factory.mktemp("straight") / "run")
    p = _run(CLI + ["--out", out], cache=False)
    yield out, p
    if p.poll() is None:
        p.kill()


def _finished(straight):
    out, p = straight
    assert p.wait(timeout=900) == 0, p.stderr.read().decode()[-3000:]
    return out


def _lines(path):
    with open(path) as f:
        return f.read().splitlines()


def _same_result(out, ref):
    assert _lines(os.path.join(out, "metrics.csv")) == _lines(os.path.join(ref, "metrics.csv"))
    a, meta_a = _final_state(ref)
    b, meta_b = _final_state(out)
    assert meta_a == meta_b
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))   # bit for bit
    fa, fb = (json.load(open(os.path.join(d, "final.json"))) for d in (ref, out))
    assert fa["rl_return"] == fb["rl_return"] and fa["champion_return"] == fb["champion_return"]


def _flip_a_bit(step_dir):
    """Flip one bit in the middle of the checkpoint's largest data file (the replay buffer's)."""
    files = [os.path.join(d, n) for d, _, names in os.walk(os.path.join(step_dir, "state")) for n in names]
    path = max(files, key=os.path.getsize)
    with open(path, "r+b") as f:
        f.seek(os.path.getsize(path) // 2)
        byte = f.read(1)[0]
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte ^ 0x10]))


def test_a_run_folder_in_use_is_refused_naming_its_holder(straight, tmp_path):
    out, p = straight
    t0 = time.time()
    while _latest_step(out) < 1 and p.poll() is None and time.time() - t0 < 600:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before its folder could be tried"
    for args in (CLI[:4] + ["--resume", out, "--no-progress"], CLI + ["--out", out]):
        r = _run(args)
        assert r.wait(timeout=120) != 0
        err = r.stderr.read().decode()
        assert f"{out} is in use by pid {p.pid} on {socket.gethostname()}" in err, err[-2000:]
        assert "Traceback" not in err
    assert p.poll() is None, "the refusals must not have waited for the run to end"
    _finished(straight)
    assert not os.path.exists(os.path.join(out, "run.lock"))       # released at the end
    assert sum(line.startswith("run,") for line in _lines(os.path.join(out, "metrics.csv"))) == 1

    # A lock left by a process that is gone is stale: the next run takes it over and says so.
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    from jerl.lock import RunLock
    folder = str(tmp_path / "stale")
    os.makedirs(folder)
    with open(os.path.join(folder, "run.lock"), "w") as f:
        json.dump({"pid": gone.pid, "host": socket.gethostname()}, f)
    notes = []
    with RunLock(folder, report=notes.append):
        with open(os.path.join(folder, "run.lock")) as f:
            assert json.load(f)["pid"] == os.getpid()
    assert any(f"stale lock of pid {gone.pid}" in n for n in notes), notes
    assert not os.path.exists(os.path.join(folder, "run.lock"))
    with pytest.raises(RuntimeError, match="boom"), RunLock(folder):   # released on an error too
        raise RuntimeError("boom")
    assert not os.path.exists(os.path.join(folder, "run.lock"))


def test_killed_twice_and_resumed_run_equals_uninterrupted_run(straight, tmp_path):
    killed = str(tmp_path / "killed")
    q = _run(CLI + ["--out", killed])
    _kill_after(killed, 3, q)
    assert not os.path.exists(os.path.join(killed, "final.json"))
    q = _run(CLI[:4] + ["--resume", killed, "--no-progress"])
    _kill_after(killed, 7, q)
    assert "stale lock" in q.stderr.read().decode()       # the first kill left its lock behind

    # A flipped bit in the latest checkpoint: it is named, and the previous one is used instead.
    latest = os.path.join(killed, "checkpoints", str(_latest_step(killed)))
    _flip_a_bit(latest)
    q = _run(CLI[:4] + ["--resume", killed, "--no-progress"])
    assert q.wait(timeout=900) == 0, q.stderr.read().decode()[-3000:]
    err = q.stderr.read().decode()
    assert f"checkpoint {latest} is damaged" in err and "resuming from the previous one" in err, err[-3000:]
    assert os.path.isdir(latest + ".damaged")

    ref = _finished(straight)
    assert len(_lines(os.path.join(ref, "metrics.csv"))) > 20
    _same_result(killed, ref)                          # same rows, none torn, none duplicated; same state
    # The resumes kept the saved cadence (--checkpoint-every 1 --keep-checkpoints 2), not the flags' defaults.
    assert _steps(killed) == _steps(ref)

    # Resuming into a different config is refused with the field named, and changes nothing on disk.
    r = _run(CLI[:4] + ["--resume", killed, "--pop-size", "7"])
    assert r.wait(timeout=120) != 0
    assert "config.ea.pop_size was 5 in the saved run, now 7" in r.stderr.read().decode()
    assert _lines(os.path.join(killed, "metrics.csv")) == _lines(os.path.join(ref, "metrics.csv"))


def _steps(out):
    return sorted(int(n) for n in os.listdir(os.path.join(out, "checkpoints")) if n.isdigit())


def test_sigterm_saves_a_checkpoint_and_the_resumed_run_equals_the_uninterrupted_one(straight, tmp_path):
    out = str(tmp_path / "preempted")
    args = [*CLI, "--out", out]
    args[args.index("--checkpoint-every") + 1] = "0"            # only at the end: any other is SIGTERM's
    q = _run(args)
    t0 = time.time()
    while not (os.path.exists(os.path.join(out, "metrics.csv")) and len(_lines(os.path.join(out, "metrics.csv")))
               > 2):
        assert q.poll() is None and time.time() - t0 < 600, q.stderr.read().decode()[-2000:]
        time.sleep(0.02)
    q.send_signal(signal.SIGTERM)
    assert q.wait(timeout=600) == 128 + signal.SIGTERM
    err = q.stderr.read().decode()
    assert "SIGTERM" in err and f"jerl train --resume {out}" in err and "Traceback" not in err, err[-2000:]
    assert not os.path.exists(os.path.join(out, "run.lock"))
    _, meta = _final_state(out)
    assert meta["rows"] == len(_lines(os.path.join(out, "metrics.csv"))) - 1   # saved where the rows stop
    q = _run(CLI[:4] + ["--resume", out, "--no-progress"])
    assert q.wait(timeout=900) == 0, q.stderr.read().decode()[-3000:]
    _same_result(out, _finished(straight))


def test_resume_refuses_flags_that_change_the_run_and_leaves_a_finished_run_alone(straight, tmp_path, capsys):
    from jerl import cli
    out = _finished(straight)
    for kw, msg in ((dict(cfg=("buffer_size=1234",)), "config.buffer_size was 50000 in the saved run, now 1234"),
                    (dict(visit_bins=4), "config.visit_bins = 4 is not allowed for env 'point'"),
                    (dict(hp=("theta=0.25",)), "hparams[0].theta was 0.5 in the saved run, now 0.25")):
        with pytest.raises(ValueError, match=re.escape(msg)):
            cli.train(resume=out, progress=False, **kw)
    with pytest.raises(SystemExit, match="bogus"):
        cli.train(resume=out, cfg=("bogus=1",))
    with pytest.raises(SystemExit, match="--out"):
        cli.train(resume=out, out=str(tmp_path / "elsewhere"))

    before = {n: open(os.path.join(out, n), "rb").read() for n in ("final.json", "metrics.csv", "config.json")}
    steps = _steps(out)
    summary = cli.train(resume=out, progress=False)
    assert "already finished" in capsys.readouterr().out
    assert summary["rl_return"] == json.loads(before["final.json"])["rl_return"]
    assert {n: open(os.path.join(out, n), "rb").read() for n in before} == before and _steps(out) == steps

    # Without metrics.csv a resume would silently drop the rows before its checkpoint: refused.
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy)
    os.remove(os.path.join(copy, "final.json"))
    os.remove(os.path.join(copy, "metrics.csv"))
    with pytest.raises(ValueError, match=re.escape(os.path.join(copy, "metrics.csv"))):
        cli.train(resume=copy, progress=False)


FULL_DISK = """
import errno, os, sys
import tensorboardX.record_writer as rw
left, real_open = int(sys.argv[1]), rw.open_file

class Full:   # the events file of a disk with `left` bytes free
    def __init__(self, f):
        self.f, self.left = f, left
    def write(self, b):
        self.left -= len(b)
        if self.left < 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.f.write(b)
    def __getattr__(self, name):
        return getattr(self.f, name)

rw.open_file = lambda path: Full(real_open(path))
from jerl.cli import main
main(sys.argv[2:])
"""


def test_a_full_disk_stops_the_run_with_one_line_and_keeps_what_was_written(straight, tmp_path):
    out = str(tmp_path / "full")
    q = _run([sys.executable, "-c", FULL_DISK, "30000", *CLI[3:], "--out", out])
    try:
        rc = q.wait(timeout=900)
    except subprocess.TimeoutExpired:
        q.kill()
        pytest.fail("the run hung on the full disk")
    err = q.stderr.read().decode()
    assert rc == 1 and "Traceback" not in err, err[-3000:]
    line = err.strip().splitlines()[-1]
    assert line.startswith("error: cannot write TensorBoard events to " + os.path.join(out, "tb", "events"))
    assert line.endswith("No space left on device"), line
    assert not os.path.exists(os.path.join(out, "run.lock"))
    assert not [n for n in os.listdir(os.path.join(out, "checkpoints")) if not n.isdigit()]   # no temporary one
    rows = _lines(os.path.join(out, "metrics.csv"))
    ref = _lines(os.path.join(_finished(straight), "metrics.csv"))
    assert 2 < len(rows) < len(ref) and rows == ref[:len(rows)]    # whole rows, the uninterrupted run's
    _, meta = _final_state(out)                                   # the last good checkpoint reads back
    assert 1 <= meta["rows"] <= len(rows) - 1


class _Unraisable:
    """Raises in ``__del__``, where Python can only pass the error to ``sys.unraisablehook``."""

    def __init__(self, message):
        self.message = message

    def __del__(self):
        raise RuntimeError(self.message)


def test_a_checkpoint_that_cannot_be_written_names_its_folder_and_leaves_no_temporary_one(tmp_path, monkeypatch):
    import orbax.checkpoint as ocp
    tree = {"a": jnp.arange(1000.0), "b": jnp.ones((3, 4))}
    printed = []                                 # what Python would print as "Exception ignored in ..."
    monkeypatch.setattr(sys, "unraisablehook", lambda u: printed.append(str(u.exc_value)))
    ckpt = Checkpointer(str(tmp_path / "ck"))
    ckpt.save(1, tree, {"chunks": 1})

    def full_disk(self, step, *a, **kw):     # what orbax does on a full disk: a partial temporary folder, then
        tmp = os.path.join(str(self.directory), f"{step}.orbax-checkpoint-tmp", "state")   # TensorStore's error
        os.makedirs(tmp)
        open(os.path.join(tmp, "_sharding"), "w").close()
        raise ValueError(f'RESOURCE_EXHAUSTED: Error writing "a/0" in OCDBT database at local file "{tmp}/": '
                         f'Failed writing: "{tmp}/d/0": Failed to write 6815 bytes to file 7: No space left on '
                         "device [tensorstore_spec='{...}'] [os_error_code='28']\nmore lines")

    monkeypatch.setattr(ocp.CheckpointManager, "save", full_disk)
    with pytest.raises(Exception) as e:
        ckpt.save(2, tree, {"chunks": 2})
    assert type(e.value).__name__ == "CheckpointError"
    assert str(e.value) == f"cannot write checkpoint 2 to {tmp_path / 'ck'}: No space left on device"
    assert sorted(os.listdir(tmp_path / "ck")) == ["1"]
    # TensorStore's writes still in flight complete into orbax's closed event loop, each with a traceback (300
    # lines on a real full disk): those are dropped, nothing else is.
    for message in ("Event loop is closed", "something else"):
        _Unraisable(message)
    assert printed == ["something else"]
    monkeypatch.undo()
    state, meta = ckpt.restore(jax.eval_shape(lambda: tree))
    assert meta == {"chunks": 1}
    ckpt.close()


def test_zero_size_leaves_round_trip_through_a_checkpoint(tmp_path):
    """orbax refuses zero-size arrays; MuJoCo's state has them (no actuator activations, no mocap bodies), and
    persistent explorers carry that state: they come back with their shapes and dtypes, and the rest exactly."""
    tree = {"a": jnp.arange(6.0).reshape(2, 3), "act": jnp.zeros((2, 0)), "mocap": jnp.zeros((2, 0, 4), jnp.int32),
            "nested": ({"n": jnp.int32(7)}, jnp.zeros((0,), bool))}
    ckpt = Checkpointer(str(tmp_path / "ck"))
    ckpt.save(1, tree, {"chunks": 1})
    state, meta = ckpt.restore(jax.eval_shape(lambda: tree))
    ckpt.close()
    assert meta == {"chunks": 1} and jax.tree.structure(state) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(tree)):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("persistent_tests", [False, True])
def test_a_run_with_persistent_explorers_resumes_to_the_uninterrupted_result(tmp_path, persistent_tests):
    """The explorers' episodes in progress are part of the checkpointed state: a run paused between chunks goes on
    exactly where the uninterrupted run does. So is a persistent test under way (5 windows of 40 steps a test, so
    the one begun in generation 0 is still going at the pause after 3)."""
    config, hp = presets.make("td3", "pendulum", frames=1040, gens_per_chunk=3, num_test_episodes=2, num_envs=2,
                              restart_explorers=True, explore_window=40, test_every=4, warmup_frames=400,
                              learning_starts=200, learner=dict(hidden=(16, 16), critic_hidden=(16, 16)),
                              persistent_tests=persistent_tests)
    straight, _ = train(config, hp, [2], out_dir=str(tmp_path / "straight"), progress=None)
    out = str(tmp_path / "sliced")
    _, s1 = train(config, hp, [2], out_dir=out, progress=None, max_wall_s=1e-3)      # stops after one chunk
    assert s1["paused"] and 0 < s1["frames"][0] < config.frames
    done, _ = train(config, hp, [2], out_dir=out, progress=None, resume=True)
    assert int(np.asarray(done.explorers.states.t)[0, 0]) == (1040 // 2) % 200     # 13 windows of 40 steps
    for x, y in zip(jax.tree.leaves(straight), jax.tree.leaves(done)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with open(os.path.join(out, "metrics.csv")) as f, open(tmp_path / "straight" / "metrics.csv") as g:
        text = f.read()
        assert text == g.read()
    assert ("rl_test_frames" in text.splitlines()[0]) == persistent_tests


def test_a_damaged_checkpoint_is_named_and_the_previous_good_one_is_used(tmp_path, capsys):
    tree = {"a": jnp.arange(20000.0), "b": jnp.ones((3, 4))}
    abstract = jax.eval_shape(lambda: tree)
    d = tmp_path / "ck"
    ckpt = Checkpointer(str(d), keep=3)
    for step in (1, 2, 3):
        ckpt.save(step, jax.tree.map(lambda x: x + step, tree), {"chunks": step})
    ckpt.close()

    _flip_a_bit(str(d / "3"))
    ckpt = Checkpointer(str(d), keep=3)
    state, meta = ckpt.restore(abstract)
    assert meta == {"chunks": 2} and float(state["a"][5]) == 7.0
    err = capsys.readouterr().err
    assert f"checkpoint {d / '3'} is damaged (state/" in err and "does not match its checksum" in err, err
    assert f"resuming from the previous one, {d / '2'}" in err
    assert (d / "3.damaged").is_dir() and ckpt.latest_step() == 2
    ckpt.close()

    with open(d / "2" / "state" / "_sharding", "r+b") as f:       # truncated
        f.truncate(10)
    (d / "1" / "state" / "_METADATA").write_bytes(b"")               # emptied
    ckpt = Checkpointer(str(d), keep=3)
    with pytest.raises(Exception) as e:
        ckpt.restore(abstract)
    assert type(e.value).__name__ == "CheckpointError"
    message = str(e.value)
    assert "\n" not in message and f"no usable checkpoint in {d}" in message
    assert f"{d / '2'}: state/_sharding does not match its checksum" in message
    assert f"{d / '1'}: state/_METADATA does not match its checksum" in message
    ckpt.close()

    # Nothing was set aside when no checkpoint was usable (a resume must not start the run again from scratch).
    assert sorted(os.listdir(d)) == ["1", "2", "3.damaged"]
    ckpt.close()

    # Checkpoints of an older jerl have no checksums: still read, and their errors name the file, in one line.
    shutil.rmtree(d / "2")
    os.remove(d / "1" / "jerl-checksums.json")
    ckpt = Checkpointer(str(d), keep=3)
    with pytest.raises(Exception) as e:
        ckpt.restore(abstract)
    assert type(e.value).__name__ == "CheckpointError"
    assert "\n" not in str(e.value) and f"{d / '1'}: cannot be read" in str(e.value), str(e.value)
    ckpt.save(4, tree, {"chunks": 4})
    os.remove(d / "4" / "jerl-checksums.json")
    assert ckpt.restore(abstract)[1] == {"chunks": 4}
    ckpt.close()


def _small():
    return presets.make("evorainbow", "point", frames=1500, gens_per_chunk=2, num_test_episodes=2, test_every=3)


def test_same_seed_same_result_and_other_seed_differs(capsys):
    # Two separate programs (each traced and compiled anew), each running seeds 3 and 4 side by side.
    config, hp = _small()
    a, sa = train(config, hp, [3, 4], progress=False)
    # The progress lines show the latest test, though most chunks end between tests (test_every 3, 2 generations
    # a chunk; persistent tests end on few rows too), not the chunk's last row's "nan".
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("frames ")]
    assert len(lines) > 2 and all("rl_test nan" not in x for x in lines), lines
    b, sb = train(config, hp, [3, 4], progress=None)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert sa["rl_return"] == sb["rl_return"]
    critic = np.asarray(jax.tree.leaves(a.learner.critic)[0])
    assert not np.array_equal(critic[0], critic[1])


def test_the_same_config_reuses_its_jitted_program_and_another_config_does_not():
    # a resume or a run in slices in one process then compiles once (make_train is kept per config); the
    # resume tests here show that the reused program gives the uninterrupted result
    config, _ = _small()
    again, _ = _small()
    assert make_train(config) is make_train(again)
    assert make_train(config.replace(frames=config.frames + 100)) is not make_train(config)


def test_a_run_paused_by_max_wall_s_resumes_to_the_uninterrupted_result(tmp_path):
    config, hp = _small()
    straight, _ = train(config, hp, [5], out_dir=str(tmp_path / "straight"), progress=None)
    out = str(tmp_path / "sliced")
    paused, s1 = train(config, hp, [5], out_dir=out, progress=None, max_wall_s=1e-3)   # stops after one chunk
    assert s1["paused"] and 0 < s1["frames"][0] < config.frames
    assert not os.path.exists(os.path.join(out, "final.json"))
    done, s2 = train(config, hp, [5], out_dir=out, progress=None, resume=True)
    assert "paused" not in s2 and s2["frames"][0] >= config.frames
    for x, y in zip(jax.tree.leaves(straight), jax.tree.leaves(done)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with open(os.path.join(out, "metrics.csv")) as f, open(tmp_path / "straight" / "metrics.csv") as g:
        assert f.read() == g.read()
    # Each call's wall time is kept, so a run made in slices says what it cost in all, not only its last slice.
    with open(os.path.join(out, "calls.json")) as f:
        calls = json.load(f)
    assert [r["ended"] for r in calls] == ["paused", "finished"]
    assert [r["wall_s"] for r in calls] == [s1["wall_s"], s2["wall_s"]] and calls[0]["frames"] == s1["frames"]
    assert s2["calls"] == 2 and s2["wall_s_all_calls"] == s1["wall_s"] + s2["wall_s"]
    with open(tmp_path / "straight" / "final.json") as f:
        one = json.load(f)
    assert one["calls"] == 1 and one["wall_s_all_calls"] == one["wall_s"]
    # A run started afresh in that folder (its checkpoints gone) forgets the calls of the run it replaces.
    shutil.rmtree(os.path.join(out, "checkpoints"))
    os.remove(os.path.join(out, "final.json"))
    _, s3 = train(config, hp, [5], out_dir=out, progress=None)
    assert s3["calls"] == 1
    with pytest.raises(ValueError, match="max_wall_s"):
        train(config, hp, [5], progress=None, max_wall_s=10.0)     # nowhere to keep the paused state


def test_nan_guard_stops_with_a_named_quantity_and_keeps_the_last_good_checkpoint(tmp_path):
    config, hp = _small()
    config = config.replace(frames=6000)
    hp = replace_hparams(hp, {"td3.lr_critic": 1e30, "td3.max_grad_norm": 1e30})
    out = str(tmp_path / "nan")
    with pytest.raises(NonFiniteError, match=r"non-finite (critic_loss|actor_loss|pevfa_loss|parameters).* at "
                                             r"generation \d+ \(run 0, seed 0"):
        train(config, hp, [0], out_dir=out, progress=None, checkpoint_every=1)
    assert _latest_step(out) >= 1                           # the last good checkpoint is there
    with open(os.path.join(out, "metrics.csv")) as f:
        header, *rows = [line.split(",") for line in f.read().splitlines()]
    assert rows
    for name in ("critic_loss", "actor_loss"):
        col = header.index(name)
        assert all(math.isfinite(float(r[col])) for r in rows)   # nothing non-finite was written
    state, meta = _final_state(out)
    assert meta["rows"] <= len(rows)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(state.learner.critic))


def test_a_nan_in_the_first_chunk_does_not_claim_a_checkpoint(tmp_path):
    config, hp = _small()
    config = config.replace(frames=6000, gens_per_chunk=100)          # the whole run is one chunk
    hp = replace_hparams(hp, {"td3.lr_critic": 1e30, "td3.max_grad_norm": 1e30})
    with pytest.raises(NonFiniteError) as e:
        train(config, hp, [0], out_dir=str(tmp_path / "nan"), progress=None, checkpoint_every=1)
    assert "no checkpoint was written before it" in str(e.value) and "last good" not in str(e.value)
    assert _latest_step(str(tmp_path / "nan")) == 0


def test_seeds_must_be_given_and_distinct():
    from jerl import cli
    config, hp = _small()
    with pytest.raises(ValueError, match=r"seed 3 is given twice with the same hyperparameters"):
        train(config, hp, [3, 4, 3], progress=None)
    with pytest.raises(SystemExit, match="--seeds needs at least one seed"):
        cli.train(env="point", seeds=())


def test_an_unwritable_out_is_named_in_one_line(tmp_path):
    from jerl.cli import main
    (tmp_path / "file").write_text("")
    for out in ("/proc/jerl-run", str(tmp_path / "file" / "run")):
        with pytest.raises(SystemExit) as e:
            main(["train", "--env", "point", "--frames", "500", "--no-progress", "--out", out])
        assert str(e.value).startswith(f"error: cannot create the run folder {out}: ") and "\n" not in str(e.value)


def test_settings_that_can_never_train_are_refused_up_front():
    from jerl import cli
    config, _ = presets.make("evorainbow", "point")
    msg = re.escape("config.learning_starts = 1000 is not allowed: learning_starts must be <= buffer_size (300)")
    with pytest.raises(ValueError, match=msg):
        ERL(config.replace(buffer_size=300, learning_starts=1000))
    with pytest.raises(ValueError, match=msg):
        cli.train(env="point", cfg=("buffer_size=300", "learning_starts=1000"), progress=False)
    ERL(config.replace(learner=dict(batch_size=64), buffer_size=300, learning_starts=300))     # a full buffer is enough


# ---- config validation, fuzzed --------------------------------------------------------------------------------

BAD_CONFIG = {
    "ea.pop_size": st.sampled_from([-1, 1, 2.5, "5", None, True]),
    "surrogate.horizon": st.one_of(st.integers(max_value=0), st.integers(min_value=51, max_value=10**6)),
    "surrogate.states": st.one_of(st.integers(max_value=0), st.just(2.5)),
    "learner.batch_size": st.one_of(st.integers(max_value=0), st.just(10**9), st.floats(allow_nan=True)),
    "buffer_size": st.one_of(st.integers(max_value=0), st.just(3.5)),
    "num_envs": st.integers(max_value=0),
    "frames": st.integers(max_value=0),
    "gens_per_chunk": st.one_of(st.integers(max_value=0), st.just(None)),
    "num_test_episodes": st.integers(max_value=-1),
    "warmup_frames": st.integers(max_value=-1),
    "learning_starts": st.integers(max_value=-1),
    "interaction.inject_every": st.integers(max_value=-1),
    "interaction.mode": st.text(max_size=8).filter(lambda s: s not in ("parallel", "ea_master", "rl_master")),
    "learner.hidden": st.sampled_from([(), (0,), (-3, 4), (2.5,), ("64",)]),
    "learner.critic_hidden": st.sampled_from([(), (0, 8), (1.0,)]),
    "learner.architecture": st.text(max_size=8).filter(lambda s: s not in ("shared", "private")),
    "learner.name": st.text(max_size=8).filter(lambda s: s not in ("td3", "sac", "dqn")),
    "ea.name": st.text(max_size=8).filter(lambda s: s not in ("cem", "ga", "bga", "pdga", "none")),
    "surrogate.source": st.text(max_size=8).filter(lambda s: s not in ("none", "critic", "pevfa")),
    "surrogate.form": st.text(max_size=8).filter(lambda s: s not in ("hstep", "buffer")),
    "interaction.soft_update": st.sampled_from([0, 1, "yes", None]),
    "learner.use_pevfa": st.sampled_from([1, "no", None]),
    "env": st.text(min_size=1, max_size=10).filter(lambda s: s not in ("point", "pendulum", "ant", "humanoid",
                                                                       "walker2d", "hopper", "halfcheetah",
                                                                       "swimmer")),
}
BAD_HPARAMS = {
    "theta": st.one_of(st.floats(max_value=-1e-6), st.floats(min_value=1.000001), st.just(float("nan"))),
    "tau_ea": st.one_of(st.floats(min_value=1.001, max_value=1e9), st.floats(max_value=-0.001, min_value=-1e9)),
    "td3.gamma": st.floats(min_value=1.0001, max_value=100),
    "td3.tau": st.floats(max_value=-1e-9, min_value=-5),
    "td3.lr_critic": st.sampled_from([-1e-3, float("inf"), float("nan")]),
    "td3.expl_noise": st.floats(max_value=-1e-9, min_value=-5),
    "cem.damp_init": st.sampled_from([-1.0, float("nan"), float("inf")]),
    "cem.sigma_init": st.floats(max_value=-1e-12, min_value=-1.0),
    "cem.damp_decay": st.floats(min_value=1.01, max_value=10.0),
}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(BAD_CONFIG)).flatmap(lambda f: st.tuples(st.just(f), BAD_CONFIG[f])))
def test_every_bad_config_fails_with_an_error_naming_its_field(field_value):
    field, value = field_value
    config, _ = presets.make("evorainbow", "point")
    with pytest.raises(ValueError) as err:      # the Config refuses it when made, or ERL (against the task)
        ERL(config.override({field: value}))
    message = str(err.value)
    assert (field in message) or (field == "env" and "env must be one of" in message), message


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(sorted(BAD_HPARAMS)).flatmap(lambda f: st.tuples(st.just(f), BAD_HPARAMS[f])))
def test_every_bad_hyperparameter_fails_with_an_error_naming_it(field_value):
    field, value = field_value
    hp = replace_hparams(HParams(), {field: value})
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        validate_hparams(hp)


def test_incompatible_mechanisms_say_why():
    config, _ = presets.make("evorainbow-exp", "point")
    with pytest.raises(ValueError, match="use_pevfa"):
        ERL(config.replace(learner=dict(use_pevfa=True)))        # a PeVFA reads linear heads: private actors have none
    with pytest.raises(ValueError, match="pop_size"):
        ERL(config.replace(ea=dict(name="none")))             # a population without an EA
    with pytest.raises(ValueError, match="unknown algo 'nope'"):
        presets.make("nope", "point")

