"""Reliability: exact resume after a real SIGKILL, determinism, validated configs (fuzzed), the NaN guard."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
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


def _run(args, **kw):
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kw)


def _latest_step(out):
    d = os.path.join(out, "checkpoints")
    steps = [int(n) for n in os.listdir(d) if n.isdigit()] if os.path.isdir(d) else []
    return max(steps, default=0)


def _kill_after(out, step, proc, timeout=240):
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


def test_killed_twice_and_resumed_run_equals_uninterrupted_run(tmp_path):
    straight, killed = str(tmp_path / "straight"), str(tmp_path / "killed")
    p = _run(CLI + ["--out", straight])
    q = _run(CLI + ["--out", killed])
    _kill_after(killed, 3, q)
    assert not os.path.exists(os.path.join(killed, "final.json"))
    q = _run(CLI[:4] + ["--resume", killed, "--no-progress"])
    _kill_after(killed, 7, q)
    q = _run(CLI[:4] + ["--resume", killed, "--no-progress"])
    assert q.wait(timeout=300) == 0, q.stderr.read().decode()[-3000:]
    assert p.wait(timeout=300) == 0, p.stderr.read().decode()[-3000:]

    with open(os.path.join(straight, "metrics.csv")) as f:
        rows_straight = f.read().splitlines()
    with open(os.path.join(killed, "metrics.csv")) as f:
        rows_killed = f.read().splitlines()
    assert len(rows_straight) > 20
    assert rows_killed == rows_straight            # same rows, none torn, none duplicated

    a, meta_a = _final_state(straight)
    b, meta_b = _final_state(killed)
    assert meta_a == meta_b
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))   # bit for bit
    fa, fb = (json.load(open(os.path.join(d, "final.json"))) for d in (straight, killed))
    assert fa["rl_return"] == fb["rl_return"] and fa["champion_return"] == fb["champion_return"]

    # Resuming into a different config is refused with the field named, and changes nothing on disk.
    r = _run(CLI[:4] + ["--resume", killed, "--pop-size", "7"])
    assert r.wait(timeout=120) != 0
    assert "config.pop_size was 5 in the saved run, now 7" in r.stderr.read().decode()
    with open(os.path.join(killed, "metrics.csv")) as f:
        assert f.read().splitlines() == rows_straight


def _small():
    return presets.make("evorainbow", "point", frames=1500, gens_per_chunk=2, num_test_episodes=2)


def test_same_seed_same_result_and_other_seed_differs():
    # Two separate programs (each traced and compiled anew), each running seeds 3 and 4 side by side.
    config, hp = _small()
    a, sa = train(config, hp, [3, 4], progress=None)
    b, sb = train(config, hp, [3, 4], progress=None)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert sa["rl_return"] == sb["rl_return"]
    critic = np.asarray(jax.tree.leaves(a.learner.critic)[0])
    assert not np.array_equal(critic[0], critic[1])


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


# ---- config validation, fuzzed --------------------------------------------------------------------------------

BAD_CONFIG = {
    "pop_size": st.sampled_from([-1, 1, 2.5, "5", None, True]),
    "horizon": st.one_of(st.integers(max_value=0), st.integers(min_value=51, max_value=10**6)),
    "batch_size": st.one_of(st.integers(max_value=0), st.just(10**9), st.floats(allow_nan=True)),
    "buffer_size": st.one_of(st.integers(max_value=0), st.just(3.5)),
    "num_envs": st.integers(max_value=0),
    "frames": st.integers(max_value=0),
    "gens_per_chunk": st.one_of(st.integers(max_value=0), st.just(None)),
    "num_test_episodes": st.integers(max_value=-1),
    "warmup_frames": st.integers(max_value=-1),
    "learning_starts": st.integers(max_value=-1),
    "inject_every": st.integers(max_value=-1),
    "hidden": st.sampled_from([(), (0,), (-3, 4), (2.5,), ("64",)]),
    "critic_hidden": st.sampled_from([(), (0, 8), (1.0,)]),
    "architecture": st.text(max_size=8).filter(lambda s: s not in ("shared", "private")),
    "ea": st.text(max_size=8).filter(lambda s: s not in ("cem", "none")),
    "surrogate": st.text(max_size=8).filter(lambda s: s not in ("none", "critic_hstep")),
    "soft_update": st.sampled_from([0, 1, "yes", None]),
    "use_pevfa": st.sampled_from([1, "no", None]),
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
    config = config.replace(**{field: value})
    with pytest.raises(ValueError) as err:
        ERL(config)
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
        ERL(config.replace(use_pevfa=True))        # a PeVFA reads linear heads: private actors have none
    with pytest.raises(ValueError, match="pop_size"):
        ERL(config.replace(ea="none"))             # a population without an EA
    with pytest.raises(ValueError, match="unknown algo 'nope'"):
        presets.make("nope", "point")
