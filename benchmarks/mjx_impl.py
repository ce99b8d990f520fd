"""MJX's two GPU implementations of the same MuJoCo model side by side (issue 26, item 3: "MJX options that keep
the physics the same"): the JAX one that Brax's Ant runs on today (``impl="jax"``) and MuJoCo Warp
(``impl="warp"``, MJWarp behind XLA's FFI, NVIDIA GPUs only), on Brax's Ant model with Brax's own MJX settings
(Newton, 1 iteration, 4 line-search iterations, Euler damping off, 5 physics substeps per env step).

    python benchmarks/mjx_impl.py --batches 1 26 256 --out mjx_impl.json
    python benchmarks/mjx_impl.py --impls jax --batches 1 --steps 20     # a CPU smoke test (no Warp there)

For each implementation and batch it reports the milliseconds of one batched env step (5 substeps) inside a
jitted loop with a traced trip count (jerl's rollout is such a loop), the same for a step of jerl's Ant task
(``envs.make("ant", impl=...)``: Brax's task code over ``envs.mjx_pipeline``), and, against the JAX implementation, how far
the two trajectories are apart after 1, 10 and 100 env steps from the same state under the same random controls
(two implementations of the same physics agree to float32 round-off at first and drift apart later, since the
Ant's contacts are chaotic).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def brax_ant():
    """Brax's Ant on MJX: its ``System`` (the solver settings Brax sets, which ``envs.mjx_pipeline`` writes into the
    MuJoCo model for either implementation) and its physics substeps per env step."""
    from brax import envs as brax_envs
    env = brax_envs.get_environment("ant", backend="mjx")
    return env.sys, env._n_frames


def make(impl: str, sys, n_frames: int, batch: int, naconmax: int, njmax: int):
    """(batched initial data, one batched env step ``(d, ctrl) -> d``) on the model ``envs.mjx_pipeline`` puts
    on the device for ``impl``."""
    from mujoco import mjx
    from envs.mjx_pipeline import Pipeline
    pipe = Pipeline(sys, impl, naconmax=naconmax * batch, njmax=njmax)
    d = jax.jit(jax.vmap(lambda _: pipe.data()))(jnp.arange(batch))

    def env_step(d, ctrl):
        # The substeps as a scan, as Brax's PipelineEnv.pipeline_step runs them: the program the task step runs.
        substep = lambda d, _: (jax.vmap(mjx.step, in_axes=(None, 0))(pipe.model, d), None)  # noqa: E731
        return jax.lax.scan(substep, d.replace(ctrl=ctrl), None, n_frames)[0]
    return d, env_step


def timed_loop(env_step, d, ctrl, steps: int, repeats: int = 3) -> tuple[float, float]:
    """(ms per env step, compile seconds) of ``steps`` env steps in a ``fori_loop`` with a traced bound."""
    def run(d, n):
        return jax.lax.fori_loop(0, n, lambda i, d: env_step(d, ctrl), d)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(d, jnp.int32(steps)).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(d, jnp.int32(steps)))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(d, jnp.int32(steps)))
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best / steps, compile_s


def task_step_ms(impl: str, batch: int, steps: int) -> float:
    """ms of one batched step of jerl's Ant task (Brax's task code over the pipeline of ``impl``), in the same loop."""
    import envs
    env = envs.make("ant", impl=impl)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
    action = jnp.full((batch, env.action_size), 0.1)
    ms, _ = timed_loop(jax.vmap(env.step), states, action, steps)
    return ms


def trajectory(env_step, d, ctrls, marks):
    """qpos of every member after each env step in ``marks`` under the control sequence ``ctrls`` [T, B, A]."""
    def body(d, ctrl):
        d = env_step(d, ctrl)
        return d, d.qpos
    _, qpos = jax.jit(lambda d, c: jax.lax.scan(body, d, c))(d, ctrls)
    qpos = np.asarray(qpos)
    return {m: qpos[m - 1] for m in marks}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--impls", nargs="*", default=["jax", "warp"], choices=["jax", "warp"])
    p.add_argument("--batches", nargs="*", type=int, default=[1, 26, 256])
    p.add_argument("--steps", type=int, default=200, help="env steps per timed loop")
    p.add_argument("--naconmax", type=int, default=64, help="Warp: contacts per world to allocate")
    p.add_argument("--njmax", type=int, default=256, help="Warp: constraints per world to allocate")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    sys_, n_frames = brax_ant()
    rows, marks = [], (1, 10, 100)
    rec = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "env": "ant (Brax's model and "
           "MJX settings)", "n_frames": n_frames, "rows": rows}
    for batch in a.batches:
        ctrls = jax.random.uniform(jax.random.PRNGKey(batch), (max(marks), batch, sys_.nu), minval=-1.0, maxval=1.0)
        reference = None
        for impl in a.impls:
            row = {"impl": impl, "batch": batch}
            try:
                d, env_step = make(impl, sys_, n_frames, batch, a.naconmax, a.njmax)
                # Start every member from the model's initial state; identical across implementations.
                row["ms_per_env_step"], row["compile_s"] = timed_loop(env_step, d, ctrls[0], a.steps)
                row["ms_per_task_step"] = task_step_ms(impl, batch, a.steps)
                q = trajectory(env_step, d, ctrls, marks)
                if reference is None and impl == "jax":
                    reference = q
                elif reference is not None:
                    row["max_abs_qpos_diff_vs_jax"] = {str(m): float(np.abs(q[m] - reference[m]).max()) for m in marks}
                row["finite"] = bool(all(np.isfinite(v).all() for v in q.values()))
            except Exception as e:     # report and go on: one implementation failing must not hide the other
                row["error"] = f"{type(e).__name__}: {str(e)[:600]}"
            rows.append(row)
            print(json.dumps(row), flush=True)
            if a.out:
                with open(a.out, "w") as f:
                    json.dump(rec, f, indent=1)
    print("\n| impl | batch | ms per env step (5 substeps) | ms per step of jerl's Ant task | compile s | max qpos "
          "diff vs jax after 1 / 10 / 100 steps |\n|---|---|---|---|---|---|")
    for r in rows:
        diff = r.get("max_abs_qpos_diff_vs_jax")
        diff = " / ".join(f"{diff[str(m)]:.2g}" for m in marks) if diff else ""
        ms = f"{r['ms_per_env_step']:.3f}" if "ms_per_env_step" in r else r.get("error", "")[:80]
        task = f"{r['ms_per_task_step']:.3f}" if "ms_per_task_step" in r else ""
        print(f"| {r['impl']} | {r['batch']} | {ms} | {task} | {r.get('compile_s', 0):.1f} | {diff} |")


if __name__ == "__main__":
    main()
