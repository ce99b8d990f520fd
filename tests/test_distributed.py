"""Runs sharded over several devices (``jerl.distributed``, ``train(..., devices=...)``), on 8 fake CPU devices.

The device count of the CPU backend is fixed when JAX starts (``--xla_force_host_platform_device_count``), and
other test files start JAX in this process long before these tests run, so the sharded runs happen in
subprocesses started with 8 devices, which print their findings as JSON (and save final states as .npz); the tests
below read them."""
from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jerl.distributed import check_divisible, mesh_for, run_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEVICES = 8

# One mode per subprocess, run side by side: compiling a run's programs takes most of the time and is mostly one
# thread, so the three compile at once on a 2-core machine.
SCRIPT = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from jerl import presets
from jerl.checkpoint import Checkpointer
from jerl.distributed import abstract_runs, run_mesh
from jerl.train import make_train, stack_hparams, train

mode, out = sys.argv[1], sys.argv[2]
# 500 frames: nine warm-up generations (rollouts, CEM, replay writes, no gradient step), then one generation of
# TD3 updates, so both the exact part of a run and its floating-point learning are compared.
config, hp = presets.make("evorainbow", "point", frames=500, gens_per_chunk=2, num_test_episodes=2)
seeds = list(range(8))

def sharding(tree):
    leaves = jax.tree.leaves(tree)
    return {"specs": sorted({"/".join(map(str, x.sharding.spec)) for x in leaves}),
            "device_sets": sorted({len(x.sharding.device_set) for x in leaves}),
            "shard_rows": sorted({s.data.shape[0] for x in leaves for s in x.addressable_shards}),
            "shard_devices": sorted({len({s.device for s in x.addressable_shards}) for x in leaves})}

def same(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

def save(state, name):
    flat = jax.tree_util.tree_flatten_with_path(state)[0]
    np.savez(f"{out}/{name}.npz", **{f"leaf{i}": np.asarray(x) for i, (_, x) in enumerate(flat)})
    return [jax.tree_util.keystr(p) for p, _ in flat]

res = {"devices": len(jax.devices())}
if mode == "single":
    state, s = train(config, hp, seeds, progress=None, devices=1)
    res.update(sharding=sharding(state), summary_devices=s["devices"], frames=s["frames"],
               paths=save(state, "single"))
elif mode == "sharded":
    state, s = train(config, hp, seeds, out_dir=out + "/run8", progress=None, checkpoint_every=1)
    res.update(sharding=sharding(state), summary_devices=s["devices"], frames=s["frames"],
               paths=save(state, "sharded"))
    try:
        train(config, hp, seeds[:6], progress=None, devices=8)
        res["six_on_eight"] = None
    except ValueError as e:
        res["six_on_eight"] = str(e)
    # A finished run resumed: the loop does not run, so what comes back is exactly the restored checkpoint.
    resumed, sr = train(config, hp, seeds, out_dir=out + "/run8", progress=None, resume=True)
    res.update(resumed=sharding(resumed), resumed_bitwise=same(state, resumed),
               resumed_summary_same=sr["rl_return"] == s["rl_return"])
    # The 8-device checkpoint read onto a 2-device mesh: orbax reshards to the target sharding it is given.
    _, init, _ = make_train(config)
    keys = jnp.stack([jax.random.PRNGKey(k) for k in seeds])
    ckpt = Checkpointer(out + "/run8/checkpoints")
    onto2, _ = ckpt.restore(abstract_runs(jax.eval_shape(init, keys, stack_hparams([hp] * 8)),
                                          run_mesh(jax.devices()[:2])))
    ckpt.close()
    res.update(restored_onto_two=sharding(onto2), restored_onto_two_bitwise=same(state, onto2))
elif mode == "six_on_two":
    state, s = train(config, hp, seeds[:6], progress=None, devices=2)
    res.update(sharding=sharding(state), frames=s["frames"])
print("RESULT " + json.dumps(res))
"""
MODES = ("single", "sharded", "six_on_two")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("distributed"))
    # The runs are tiny, so XLA's optimisation passes cost more than they save: without them the three compile
    # in about half the CPU time.
    flags = (f"--xla_force_host_platform_device_count={DEVICES} --xla_backend_optimization_level=0 "
             "--xla_llvm_disable_expensive_passes=true")
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    procs = {m: subprocess.Popen([sys.executable, "-c", SCRIPT, m, out], cwd=ROOT, env=env, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE) for m in MODES}
    res = {}
    try:
        for mode, p in procs.items():
            stdout, stderr = p.communicate(timeout=600)
            lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
            assert p.returncode == 0 and lines, f"{mode}: {stderr[-4000:]}"
            res[mode] = json.loads(lines[-1][len("RESULT "):])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for mode in ("single", "sharded"):
        with np.load(os.path.join(out, f"{mode}.npz")) as f:
            res[mode]["leaves"] = [f[f"leaf{i}"] for i in range(len(res[mode]["paths"]))]
    return res


def test_the_subprocesses_see_eight_devices(runs):
    assert [runs[m]["devices"] for m in MODES] == [DEVICES] * len(MODES)


def test_state_is_split_over_every_device_one_run_each(runs):
    assert runs["sharded"]["sharding"] == {"specs": ["runs"], "device_sets": [DEVICES], "shard_rows": [1],
                                           "shard_devices": [DEVICES]}
    assert runs["single"]["sharding"]["device_sets"] == [1] and runs["single"]["sharding"]["shard_rows"] == [8]
    assert (runs["single"]["summary_devices"], runs["sharded"]["summary_devices"]) == (1, DEVICES)


def test_sharded_run_equals_the_single_device_run(runs):
    single, sharded = runs["single"], runs["sharded"]
    assert single["frames"] == sharded["frames"] == [500] * 8
    assert single["paths"] == sharded["paths"]
    for path, x, y in zip(single["paths"], single["leaves"], sharded["leaves"]):
        assert x.shape == y.shape and x.dtype == y.dtype, path
        if not np.issubdtype(x.dtype, np.floating) or path.startswith((".buffer", ".ea", ".hp", ".champion")):
            # Everything the warm-up computes, and every counter and key, is bit for bit.
            np.testing.assert_array_equal(x, y, err_msg=path)
        else:
            # The learner's floats after its first gradient steps differ by a few ulps: XLA compiles a program
            # for 1 run per device rather than 8 on one, and its CPU kernels (the twin critic's batched matmul)
            # round differently; training amplifies that a little. Nothing else differs.
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5, err_msg=path)


def test_default_device_count_splits_the_runs_evenly():
    from jerl.distributed import devices_for_runs
    assert [devices_for_runs(n, 8) for n in (1, 2, 3, 6, 8, 12, 16, 7)] == [1, 2, 3, 6, 8, 6, 8, 7]
    assert devices_for_runs(5, 1) == 1


def test_a_run_count_that_does_not_divide_is_refused_by_name(runs):
    msg = runs["sharded"]["six_on_eight"]
    assert msg is not None, "6 runs on 8 devices should be refused"
    assert "6 runs" in msg and "8 devices" in msg and "multiple of 8 seeds" in msg and "--devices K" in msg


def test_devices_two_splits_six_runs_over_two_devices(runs):
    assert runs["six_on_two"]["sharding"] == {"specs": ["runs"], "device_sets": [2], "shard_rows": [3],
                                              "shard_devices": [2]}
    assert runs["six_on_two"]["frames"] == [500] * 6


def test_checkpoints_restore_onto_the_run_sharding_on_any_device_count(runs):
    r = runs["sharded"]
    assert r["resumed"] == r["sharding"]
    assert r["resumed_bitwise"] and r["resumed_summary_same"]
    assert r["restored_onto_two"] == {"specs": ["runs"], "device_sets": [2], "shard_rows": [4], "shard_devices": [2]}
    assert r["restored_onto_two_bitwise"]


# ---- in this process (whatever devices it has) ---------------------------------------------------------------

def test_mesh_has_one_runs_axis_over_the_devices():
    mesh = run_mesh()
    assert mesh.axis_names == ("runs",) and mesh.devices.size == len(jax.devices())
    assert mesh_for(1).devices.size == 1
    check_divisible(3 * len(jax.devices()), mesh)


@pytest.mark.parametrize("bad", [0, -1, len(jax.devices()) + 1, 1.5, True])
def test_a_device_count_jax_does_not_have_is_refused(bad):
    with pytest.raises(ValueError, match="devices"):
        mesh_for(bad)


def test_cli_has_a_devices_flag():
    from jerl.cli import main
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "--devices" in buf.getvalue()
