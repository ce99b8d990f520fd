"""The Meta-World tasks on MJX (envs/metaworld_port.py). Building one needs the metaworld package for its XMLs
(``pip install --no-deps metaworld==3.1.1``, as the README's test command and ``.ci/run`` do): those tests are
skipped where it is not installed. The registry listing and the ImportError are checked everywhere. Each task
costs minutes on a CPU, most of it building the env (its hand-reset simulation) and compiling; with
``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false`` the compile is about 3.5x and the steps about 100x faster, and
with LLVM's optimisation off (``--xla_backend_optimization_level=0``) the compile takes a third less again, so each
task's checks run in a fresh process with those flags (they are process-wide and change float rounding, which the
rest of the suite, the golden metrics above all, must not see)."""
import importlib.util
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import metaworld_port as mw

needs_metaworld = pytest.mark.skipif(importlib.util.find_spec("metaworld") is None,
                                     reason="metaworld is not installed (pip install --no-deps metaworld==3.1.1)")


def test_listed_without_metaworld_and_a_clear_import_error(monkeypatch):
    assert "metaworld-push-back" in envs.names()
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "metaworld" else real(name, *a))
    with pytest.raises(ImportError, match=r"pip install --no-deps metaworld==3\.1\.1"):
        envs.make("metaworld-push-back")


# A check compiles an MJX program (about 4.7 MB of StableHLO for a step) and runs it a few times: compile speed is
# what counts.
FAST_CPU_FLAGS = "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"


@needs_metaworld
@pytest.mark.parametrize("task", mw.REGISTERED)
def test_task_resets_and_steps_under_jit_and_vmap(task):
    _in_fresh_process("check_task", task)


@needs_metaworld
def test_push_back_meets_every_tasks_generic_conformance():
    _in_fresh_process("check_generic", "metaworld-push-back")


def check_generic(name):
    """tests/test_envs.py's conformance, determinism, truncation and clipping tests, on one Meta-World task."""
    import test_envs
    for test in (test_envs.test_conformance, test_envs.test_determinism_and_key_dependence,
                 test_envs.test_truncation_at_episode_length, test_envs.test_actions_are_clipped):
        test(name)


def _in_fresh_process(check: str, *args: str):
    """Run ``check(*args)`` of this module in a new Python with FAST_CPU_FLAGS (on the CPU)."""
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {FAST_CPU_FLAGS}".strip(),
               JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), check, *args], env=env, cwd=root,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0 and proc.stdout.strip().endswith(f"{check} ok"), \
        proc.stdout[-3000:] + proc.stderr[-3000:]


def check_task(task):
    """Reset and step under jit and vmap, frame stacking, the reward's range, the info keys and mocap control.
    The hand reset runs on MuJoCo's C engine: these checks do not depend on the arm's last 7e-3 rad, and the MJX
    hand reset (the default, about 50 s to compile here) is the same code for every task; push-back's fidelity
    and conformance checks below run it."""
    env = mw.make(task, hand_reset="c")
    assert env.spec.observation_shape == (39,) and env.spec.action_size == 4 and env.spec.episode_length == 500
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 2))
    assert not np.allclose(s.obs[0], s.obs[1])                       # the random vector is re-drawn per episode
    np.testing.assert_array_equal(s.obs[:, 18:36], s.obs[:, :18])    # reset: the previous frame is this one
    step = jax.jit(jax.vmap(env.step))
    for a in ([0.0, 0.0, -1.0, 1.0], [1.0, 1.0, 0.0, -1.0]):
        prev = s
        s = step(s, jnp.tile(jnp.array(a), (2, 1)))
    np.testing.assert_array_equal(s.obs[:, 18:36], prev.obs[:, :18])  # frame stacking
    r = np.asarray(s.reward)
    assert np.isfinite(np.asarray(s.obs)).all() and ((r >= 0) & (r <= 10)).all()
    assert set(s.info) == set(env.info_keys) and not np.asarray(s.info["success"]).any()
    # mocap control: the last action (+1, +1, 0) moved the mocap target by action_scale = 0.01 in x (y may sit on
    # the hand box's edge; the hand itself follows through the weld a few steps later)
    dx = np.asarray(s.inner.data.mocap_pos - prev.inner.data.mocap_pos)[:, 0, 0]
    np.testing.assert_allclose(dx, 0.01, rtol=1e-4)


FIDELITY_REF = __import__("pathlib").Path(__file__).parent / "data" / "metaworld-push-back-30.npz"


def _fidelity_tool():
    path = FIDELITY_REF.parents[2] / "experiments" / "metaworld_fidelity.py"
    spec = importlib.util.spec_from_file_location("metaworld_fidelity", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@needs_metaworld
def test_push_back_follows_cpu_metaworld_on_a_short_sequence():
    _in_fresh_process("check_fidelity")


def check_fidelity():
    """The fidelity check on a short sequence, against a committed recording of CPU Meta-World 3.1.1 on its pinned
    MuJoCo 3.3.0 (``experiments/metaworld_fidelity.py --task push-back --episodes 2 --steps 30 --dump``): the port's
    reset from the same random vectors, and 30 scripted and 30 random steps from Meta-World's physics state. In
    those steps the gripper does not reach the block, where the port matches to float32 precision (the block's
    resting height differs by 3e-5 m; docs/metaworld-notes.md)."""
    ref = np.load(FIDELITY_REF)
    env = mw.make("push-back")
    obs0 = jax.jit(jax.vmap(lambda v: env.reset_to(v)[1]))(jnp.asarray(ref["rand_vecs"], jnp.float32))
    assert np.abs(np.asarray(obs0) - ref["init_obs"]).max() < 1e-4
    tool = _fidelity_tool()
    for name in ("scripted", "random"):
        res = tool.compare_open_loop(env, ref, name, ref["rand_vecs"][0], lambda msg: None)
        assert res["hand"] < 1e-4 and res["obj"] < 2e-4 and res["reward"] < 1e-3, (name, res)
        assert res["success_mismatch"] == 0 and res["one_step_obj"] < 2e-4, (name, res)


if __name__ == "__main__":      # one check in this process: the tests above run it with FAST_CPU_FLAGS
    globals()[sys.argv[1]](*sys.argv[2:])
    print(f"{sys.argv[1]} ok")
