"""Where one generation's time goes on the device, from a profile (issue 26, item 1): the kernels that ran, their
count and their device time, by jerl's named loop (``rollout``: one env step of the whole batch; ``learner_updates``:
one trip of the update loop) and by part within it (``env_step``, ``policy``, ``record``, ``replay_sample``, each
loss, ``adam``, ...), and how much of the traced span the device was idle (launch gaps and host work).

    python benchmarks/device_profile.py --env ant --algos td3 evorainbow --seeds 3 --warm 3 --until-training 200 \
        --gens 1 --cfg warmup_frames=2000 learning_starts=2000 --out profile.json
    python benchmarks/device_profile.py --env ant --algos td3 evorainbow --seeds 3 --updates 200 --out upd.json
    python benchmarks/device_profile.py --quick               # pendulum, small sizes (a CPU smoke test)

``--updates N`` profiles the update loop alone instead of a generation: ``benchmarks/throughput.py``'s program (N
updates per seed on a buffer of random rows, seeds vmapped), the same one whose updates/s that harness reports,
so a trip's device time and kernels sit beside the rate (a trip of TD3's loop is its policy delay's 2 updates).

``benchmarks/kernels.py`` counts launches from the compiled HLO; this runs the same program (the vmapped
generation, ``ERL.step``) under ``jax.profiler.trace`` after ``--warm`` untimed generations and reads the trace back
with ``jax.profiler.ProfileData`` (no TensorBoard needed). Every device event carries the HLO instruction that
launched it (its ``hlo_op`` stat); ``kernels.instruction_index`` says which loop and part that instruction belongs
to. A loop's iterations are counted from its own body: an instruction placed directly in the body runs once per
iteration, so the fewest events among them is the trip count.

On a GPU the events are the kernels on the device's streams (CUPTI); on a CPU they are the thunks of XLA's CPU
runtime, so a CPU profile shows the shape of the program and its parts, not a GPU's times.

XLA's command buffers are off here unless ``--command-buffers`` is given (``--xla_gpu_enable_command_buffer=``):
XLA on a GPU records runs of kernels as CUDA graphs by default, and the kernels of a graph reach the trace under
the graph's name and as thousands of ``memcpy32_post`` events that no HLO instruction owns. The first H100 profile
(2026-12-22, command buffers on) placed only 535 of a rollout step's 1,191 kernels and found one trip of the update
loop where a generation makes hundreds. With them off every kernel is its own launch, so the times are those of
that program; jerl's runs keep XLA's default (item 2 compared it with more command buffers, not with none).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import tempfile
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.kernels import _OP_NAME, instruction_index, parse_hlo  # noqa: E402
from jerl import presets  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.train import stack_hparams  # noqa: E402


def _module_name(hlo_text: str) -> str:
    first = hlo_text.lstrip().splitlines()[0]
    if not first.startswith("HloModule "):
        raise ValueError(f"compiled HLO text does not start with 'HloModule': {first[:80]!r}")
    return first.split()[1].rstrip(",")


def device_events(xspace_path: str, module: str) -> tuple[list[dict], str]:
    """The events of HLO module ``module`` in a trace, as ``{op, start_ns, end_ns, line}``, from the device planes
    (``/device:GPU:N``) if there are any, else from the host's (a CPU run)."""
    from jax.profiler import ProfileData
    data = ProfileData.from_file(xspace_path)
    planes = list(data.planes)
    devices = [p for p in planes if p.name.startswith("/device:") and "CPU" not in p.name]
    chosen = devices or [p for p in planes if p.name.startswith("/host:CPU")]
    out = []
    for plane in chosen:
        for line in plane.lines:
            for e in line.events:
                stats = dict(e.stats)
                op = stats.get("hlo_op")
                if op is None or stats.get("hlo_module", module) != module:
                    continue
                out.append({"op": str(op), "name": str(e.name), "start_ns": float(e.start_ns),
                            "end_ns": float(e.end_ns), "line": f"{plane.name}/{line.name}"})
    return out, ("device" if devices else "host")


def busy_ns(events: list[dict]) -> float:
    """Time covered by at least one event (the union of their intervals)."""
    total, end = 0.0, -float("inf")
    for e in sorted(events, key=lambda e: e["start_ns"]):
        if e["start_ns"] > end:
            total += e["end_ns"] - e["start_ns"]
            end = e["end_ns"]
        elif e["end_ns"] > end:
            total += e["end_ns"] - end
            end = e["end_ns"]
    return total


def _kernel_key(name: str) -> str:
    """An HLO instruction's name as XLA spells the kernel it emits for it (``loop_add_fusion.3`` ->
    ``loop_add_fusion_3``)."""
    return name.replace(".", "_").replace("-", "_")


def instruction_of(event: dict, index: dict, by_kernel: dict) -> str | None:
    """The HLO instruction behind a device event: its ``hlo_op`` where the index has it, else the instruction whose
    kernel the event's own name is. On a GPU, XLA records runs of kernels as command buffers (CUDA graphs) by
    default; their kernels' ``hlo_op`` is then the command buffer's (``command_buffer_306``), a name the optimised
    HLO does not have, while the event's name is still the kernel's."""
    if event["op"] in index:
        return event["op"]
    return by_kernel.get(_kernel_key(event.get("name", "")))


def summarise(events: list[dict], index: dict, gens: int, scopes: dict | None = None, top: int = 40) -> dict:
    """Counts and device time by loop and part, the trips of each named loop, and the idle share of the span.
    ``outside_top`` lists the ``top`` instructions outside jerl's named loops with the most device time, with
    their ``op_name`` from ``scopes`` ({instruction: op_name}): the H100 profile of 2026-12-22 found 28-30k
    kernels a generation there, where the CPU's HLO has about 2,400, and kept nothing to say what they were."""
    by_kernel = {_kernel_key(k): k for k in index}
    by_op, missing, by_name = {}, {}, 0
    for e in events:
        op = instruction_of(e, index, by_kernel)
        if op is None:
            key = e.get("name") or e["op"]
            missing[key] = missing.get(key, 0) + 1
            continue
        by_name += op != e["op"]
        n, t = by_op.get(op, (0, 0.0))
        by_op[op] = (n + 1, t + e["end_ns"] - e["start_ns"])
    loops, control, trips = {}, 0, {}
    for op, (n, t) in by_op.items():
        loop, part, direct = index[op]
        if part == "control":
            control += n
            continue
        row = loops.setdefault(loop or "outside", {}).setdefault(part, {"kernels": 0, "device_ms": 0.0})
        row["kernels"] += n
        row["device_ms"] += t / 1e6
        if loop and direct:
            trips[loop] = min(trips.get(loop, n), n)
    outside = sorted(((op, n, t) for op, (n, t) in by_op.items() if not index[op][0] and index[op][1] != "control"),
                     key=lambda x: -x[2])[:top]
    span = (max(e["end_ns"] for e in events) - min(e["start_ns"] for e in events)) if events else 0.0
    busy = busy_ns(events)
    out = {"gens": gens, "events": len(events), "unmapped_events": sum(missing.values()), "control_events": control,
           # Placed through the kernel's name, not the instruction's (events inside a command buffer): XLA
           # compiles identical fusions once and names the kernel after the first, so these can land in the wrong
           # loop (session 24 found the rollout's physics substeps under the generation's reset this way).
           "placed_by_kernel_name": by_name,
           # what could not be placed, most frequent first (a cuBLAS kernel is named by cuBLAS, not by XLA)
           "unmapped": sorted(missing.items(), key=lambda kv: -kv[1])[:30], "span_ms": span / 1e6,
           "busy_ms": busy / 1e6, "idle_share": (1 - busy / span) if span else None,
           "outside_top": [{"op": op, "kernels": n, "device_ms": t / 1e6, "op_name": (scopes or {}).get(op, "")}
                           for op, n, t in outside], "loops": {}}
    for loop, rows in loops.items():
        kernels = sum(r["kernels"] for r in rows.values())
        ms = sum(r["device_ms"] for r in rows.values())
        it = trips.get(loop)
        out["loops"][loop] = {
            "iterations": it, "kernels": kernels, "device_ms": ms,
            "kernels_per_iteration": kernels / it if it else None,
            "device_us_per_iteration": 1e3 * ms / it if it else None,
            "parts": {p: {**r, "share": r["device_ms"] / ms if ms else None}
                      for p, r in sorted(rows.items(), key=lambda kv: -kv[1]["device_ms"])}}
    return out


def profile(algo: str, env_name: str, seeds: int, gens: int, warm: int, overrides: dict, trace_dir: str,
            cfg: tuple = (), until_training: int = 0) -> dict:
    """``until_training``: after the ``warm`` generations, up to that many more, until a generation makes updates in
    every seed, so that the traced ones train (on Ant the RL warm-up lasts about 50 generations of 40 frames for
    2,000 frames; sessions 23 and 27 traced warm-up generations by guessing ``--warm``). 0: ``warm`` alone."""
    if until_training < 0:
        raise SystemExit(f"device_profile: --until-training must be >= 0 generations, got {until_training}")
    from jerl.cli import _parse_config
    config, hp = presets.make(algo, env_name, **overrides)
    config = config.override(_parse_config(list(cfg)))
    erl = ERL(config)
    s = jax.jit(jax.vmap(erl.init))(jax.random.split(jax.random.PRNGKey(0), seeds), stack_hparams([hp] * seeds))
    t0 = time.perf_counter()
    # Donated, as jerl.train's chunks are: without it each call copies the replay buffer (the CPU's profile of
    # Ant found 200 ms of copies a generation outside the loops), which no run pays.
    step = jax.jit(jax.vmap(erl.step), donate_argnums=0).lower(s).compile()
    compile_s = time.perf_counter() - t0
    for _ in range(warm):
        s, _m = step(s)
    extra = 0
    # the last untimed generation (if any ran) trained in every seed, so the traced ones will
    while until_training and not (warm + extra and bool(jax.numpy.all(_m["n_updates"] > 0))):
        if extra == until_training:
            raise SystemExit(f"device_profile: no generation made updates in every seed within --warm {warm} "
                             f"+ --until-training {until_training} generations; pass a larger "
                             "--until-training, or --cfg warmup_frames=... learning_starts=...")
        s, _m = step(s)
        extra += 1
    jax.block_until_ready(s)
    state, seen = [s], []

    def one_generation():
        state[0], m = step(state[0])
        seen.append(m)
        return state[0]
    result = traced(step, one_generation, gens, trace_dir)
    # What the traced generations did, per seed: a generation still in the RL warm-up makes no update at all
    # (session 23's H100 profile traced one such and could not tell).
    did = {k: [jax.device_get(m[k]).tolist() for m in seen] for k in ("n_updates", "rollout_steps", "stored_frames")
           if k in seen[0]}
    result.update(algo=algo, env=env_name, seeds=seeds, warm=warm + extra, compile_s=compile_s,
                  traced_generations=did)
    return result


def profile_updates(algo: str, env_name: str, seeds: int, n_updates: int, overrides: dict, trace_dir: str) -> dict:
    from benchmarks.throughput import learner_program
    f, states, keys = learner_program(env_name, algo, seeds, n_updates, overrides, traced_count=True)
    n = jax.numpy.int32(n_updates)
    t0 = time.perf_counter()
    program = f.lower(states, keys, n).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(program(states, keys, n))
    result = traced(program, lambda: program(states, keys, n), 1, trace_dir)
    result.update(algo=algo, env=env_name, seeds=seeds, warm=1, compile_s=compile_s, program="learner",
                  updates=n_updates)
    return result


def traced(compiled, run, times: int, trace_dir: str) -> dict:
    """``summarise`` of ``times`` calls of ``run()`` (which calls ``compiled``, a ``jax.stages.Compiled``) under the
    profiler."""
    text = compiled.as_text()
    comps, entry = parse_hlo(text)
    index = instruction_index(comps, entry)
    scopes = {name: m.group(1) for instrs in comps.values() for _, _, rest, name in instrs
              if (m := _OP_NAME.search(rest))}
    t0 = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for _ in range(times):
            out = run()
        jax.block_until_ready(out)
    wall = time.perf_counter() - t0
    paths = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True), key=os.path.getmtime)
    if not paths:
        raise SystemExit(f"no .xplane.pb under {trace_dir}: the profiler wrote no trace")
    events, source = device_events(paths[-1], _module_name(text))
    result = summarise(events, index, times, scopes)
    result.update(source=source, wall_s_traced=wall, device=str(jax.devices()[0].device_kind), jax=jax.__version__)
    return result


def table(r: dict) -> list[str]:
    what = (f"{r['updates']} updates per seed (the update loop alone)" if r.get("program") == "learner"
            else f"{r['gens']} generation(s)")
    out = [f"{r['algo']} on {r['env']}, {r['seeds']} vmapped seeds, {what} traced on "
           f"{r['device']} (jax {r['jax']}, {r['source']} events): span {r['span_ms']:.1f} ms, device busy "
           f"{r['busy_ms']:.1f} ms (idle {100 * (r['idle_share'] or 0):.0f}%), {r['events']} events "
           f"({r['control_events']} of loops and calls themselves, {r['unmapped_events']} not in the program's HLO)",
           "", "| loop | iterations | kernels per iteration | device us per iteration | by part (device time) |",
           "|---|---|---|---|---|"]
    if r.get("placed_by_kernel_name"):
        out[1:1] = ["", f"**{r['placed_by_kernel_name']} events were placed by their kernel's name, not their "
                    "instruction** (command buffers on?): a kernel shared by identical fusions is placed under the "
                    "first of them, so the loop rows below can put work in the wrong loop."]
    per = "per call" if r.get("program") == "learner" else "per generation"
    for loop, row in r["loops"].items():
        if loop != "outside" and not row["iterations"]:
            out.append(f"| {loop} | 0 (its body never ran: a generation still in warm-up? pass more --warm, or "
                       "--cfg warmup_frames=... learning_starts=...) | | | |")
            continue
        if not row["iterations"]:       # outside jerl's loops: once per generation
            out.append(f"| {loop} ({per}) | | {row['kernels'] / r['gens']:.0f} | "
                       f"{1e3 * row['device_ms'] / r['gens']:.0f} | |")
            continue
        parts = ", ".join(f"{p} {100 * v['share']:.0f}% ({v['kernels'] / row['iterations']:.0f} kernels)"
                          for p, v in row["parts"].items() if (v["share"] or 0) >= 0.005)
        out.append(f"| {loop} | {row['iterations'] / r['gens']:.0f} {per} | "
                   f"{row['kernels_per_iteration']:.1f} | {row['device_us_per_iteration']:.1f} | {parts} |")
    for k, per_gen in r.get("traced_generations", {}).items():
        out.append(f"\n{k} per seed in the traced generation(s): {per_gen}")
    if r.get("outside_top"):
        out += ["", "| outside jerl's loops, by device time | kernels | device ms | op_name |", "|---|---|---|---|"]
        out += [f"| {o['op']} | {o['kernels']} | {o['device_ms']:.3f} | {o['op_name'][-90:]} |"
                for o in r["outside_top"][:12]]
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--algos", nargs="*", default=["evorainbow"])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--gens", type=int, default=1, help="generations traced")
    p.add_argument("--warm", type=int, default=2, help="untimed generations first (the buffer fills, updates start)")
    p.add_argument("--until-training", type=int, default=0, metavar="N",
                   help="then up to N more untimed generations, until one makes updates in every seed")
    p.add_argument("--quick", action="store_true", help="pendulum, small networks, 1 seed: a CPU smoke test")
    p.add_argument("--cfg", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="config overrides as jerl train's --cfg takes them (warmup_frames=1000 learning_starts=1000)")
    p.add_argument("--updates", type=int, default=0,
                   help="profile N updates per seed of the update loop alone (throughput.py's program), not a generation")
    p.add_argument("--trace-dir", default=None, help="keep the raw trace here (default: a temporary folder)")
    p.add_argument("--command-buffers", action="store_true",
                   help="keep XLA's default command buffers (CUDA graphs), whose kernels the trace cannot place")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    if not a.command_buffers:
        from jax._src import xla_bridge
        # XLA reads its flags once, when the backend starts. Until 2026-12-22 an import (sac/losses.py's jnp
        # constant) started it first, so the "command buffers off" profiles of session 23 still ran with them on.
        if xla_bridge.backends_are_initialized():
            raise SystemExit("device_profile: JAX's backend started before XLA_FLAGS could be set (a computation "
                             "at import?), so command buffers cannot be turned off; pass --command-buffers to keep them")
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_gpu_enable_command_buffer=").strip()
    overrides = {}
    if a.quick:
        a.env, a.seeds = "pendulum", 1
        overrides = dict(learner=dict(hidden=(8, 8), critic_hidden=(8, 8)), buffer_size=10_000,
                         warmup_frames=200, learning_starts=200)
    results = []
    for algo in a.algos:
        with tempfile.TemporaryDirectory() as tmp:
            if a.updates:
                r = profile_updates(algo, a.env, a.seeds, a.updates, overrides, a.trace_dir or tmp)
            else:
                r = profile(algo, a.env, a.seeds, a.gens, a.warm, overrides, a.trace_dir or tmp, tuple(a.cfg),
                            a.until_training)
        r["cfg"] = list(a.cfg)
        r["xla_flags"] = os.environ.get("XLA_FLAGS", "")
        results.append(r)
        print("\n".join(table(r)) + "\n", flush=True)
        if a.out:
            with open(a.out, "w") as f:
                json.dump(results, f, indent=1)
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
