"""Scaling harness: whole runs' frames/s (``jerl.train.train``, progress off) against the number of devices the
runs are split over, with the same number of runs on every device (weak scaling: 1 device runs R runs, 8 devices
8R). Prints a table and writes JSON.

    python benchmarks/scaling.py --env ant --runs-per-device 4 --out benchmarks/results/scaling.json
    XLA_FLAGS=--xla_force_host_platform_device_count=8 JAX_PLATFORMS=cpu python benchmarks/scaling.py --quick

Each device count is its own program and is compiled in its run's first chunk, so the figure that scales is the
frames/s after the first chunk (``frames/s``, which needs a run of several chunks); ``with compile`` is the
whole run's. On a CPU with fake devices every "device" shares the same cores, so ``--quick`` there checks that the
harness works, not how jerl scales.

``--axis population`` and ``--axis seeds`` measure one device instead: the wall time per generation and the
frames/s against the population size (``--runs-per-device`` runs per size) or against the number of vmapped seeds,
each compiled ahead of time and timed without its compile:

    python benchmarks/scaling.py --axis population --values 5 10 50 200 1000 --out benchmarks/results/pop.json
    python benchmarks/scaling.py --axis seeds --values 1 5 20 64 --out benchmarks/results/seeds.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets  # noqa: E402
from jerl.train import train  # noqa: E402
from benchmarks.aot import scan_loop  # noqa: E402


def measure(algo, env, n_devices, runs_per_device, frames, overrides):
    config, hp = presets.make(algo, env, frames=frames, **overrides)
    n_runs = n_devices * runs_per_device
    _, s = train(config, hp, list(range(n_runs)), out_dir=None, progress=None, devices=n_devices)
    gens_after = max(s["generations"]) - config.gens_per_chunk
    return {"devices": n_devices, "runs": n_runs, "frames_per_run": frames, "pop_size": config.ea.pop_size,
            "frames_per_s": s["frames_per_s_after_first_chunk"],
            "frames_per_s_per_device": s["frames_per_s_after_first_chunk"] / n_devices,
            "frames_per_s_incl_compile": s["frames_per_s"], "wall_s": s["wall_s"],
            "first_chunk_s_incl_compile": s["first_chunk_s_incl_compile"], "generations": s["generations"],
            "s_per_generation": ((s["wall_s"] - s["first_chunk_s_incl_compile"]) / gens_after
                                 if gens_after > 0 else float("nan"))}


def one_device_rows(a, overrides, result, save):
    """Population size or vmapped seeds against wall time per generation, on one device. Each value is one
    program, compiled ahead of time (``benchmarks/aot.py``), so its rate leaves the compile out."""
    name = {"population": "pop_size", "seeds": "seeds"}[a.axis]
    print(f"{name:>8} {'frames/s':>12} {'s / generation':>14} {'generations':>11} {'compile s':>10}", flush=True)
    for v in a.values:
        extra = dict(overrides, ea=dict(pop_size=v)) if a.axis == "population" else overrides
        runs = v if a.axis == "seeds" else a.runs_per_device
        row = scan_loop(a.env, a.algo, runs, a.frames, extra, a.max_wall_s)
        row.update({name: v, "frames_per_s": row["frames_per_s_total"]})
        result["rows"].append(row)
        print(f"{v:>8} {row['frames_per_s']:>12,.0f} {row['s_per_generation']:>14.3f} "
              f"{max(row['generations']):>11} {row['compile_s']:>10.1f}"
              + ("" if row["complete"] else f"  (stopped at {row['frames_per_seed_done']:,} frames per run; "
                 f"{a.frames:,} would take about {row['wall_s_for_frames_est']:.0f}s)"), flush=True)
        save()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--algo", default="evorainbow")
    p.add_argument("--backend", default=None)
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8],
                   help="device counts to measure; those above what JAX sees are skipped")
    p.add_argument("--axis", choices=["devices", "population", "seeds"], default="devices",
                   help="what to vary: devices (weak scaling, --devices), or on one device the population size or "
                        "the number of vmapped seeds (--values)")
    p.add_argument("--values", type=int, nargs="+", default=None,
                   help="population sizes or seed counts for --axis population / seeds")
    p.add_argument("--runs-per-device", type=int, default=4)
    p.add_argument("--frames", type=int, default=30_000, help="frames per run")
    p.add_argument("--gens-per-chunk", type=int, default=None)
    p.add_argument("--max-wall-s", type=float, default=None,
                   help="--axis population/seeds: stop a run that would take longer and extrapolate its wall time "
                        "for --frames from its rate (marked in the table and JSON; warm-up frames train nothing and are "
                        "cheaper, so give it time to get well past them)")
    p.add_argument("--quick", action="store_true", help="a tiny task for a smoke test on a CPU")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    if a.quick:
        a.env, a.runs_per_device, a.frames, a.gens_per_chunk = "point", 1, 1000, 2
    overrides = {}
    if a.backend:
        overrides["env_options"] = (("backend", a.backend),)
    if a.gens_per_chunk:
        overrides["gens_per_chunk"] = a.gens_per_chunk
    if a.quick:
        overrides["num_test_episodes"] = 2

    if a.axis != "devices" and not a.values:
        p.error(f"--axis {a.axis} needs --values (the population sizes or seed counts to measure)")
    if a.values and min(a.values) < 1:
        p.error(f"--values must be >= 1, got {a.values}")
    available = len(jax.devices())
    counts = [n for n in a.devices if 1 <= n <= available]
    skipped = [n for n in a.devices if n not in counts]
    device = jax.devices()[0]
    result = {"device": device.device_kind, "platform": device.platform, "devices_available": available,
              "processes": jax.process_count(), "jax": jax.__version__, "python": platform.python_version(),
              "cpu_count": os.cpu_count(), "env": a.env, "algo": a.algo, "backend": a.backend,
              "runs_per_device": a.runs_per_device, "frames_per_run": a.frames, "skipped_device_counts": skipped,
              "rows": []}
    result["axis"] = a.axis

    def save():
        if a.out:
            os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
            with open(a.out, "w") as f:
                json.dump(result, f, indent=2)

    if a.axis != "devices":
        print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}; {a.algo} on {a.env}, "
              f"{a.frames} frames per run, varying {a.axis}", flush=True)
        one_device_rows(a, overrides, result, save)
        if a.out:
            print(f"wrote {a.out}")
        return
    print(f"device: {device.device_kind} ({device.platform}) x{available}, jax {jax.__version__}; "
          f"{a.algo} on {a.env}, {a.runs_per_device} run(s) per device, {a.frames} frames each"
          + (f"; skipped {skipped} (not that many devices)" if skipped else ""), flush=True)
    print(f"{'devices':>7} {'runs':>5} {'frames/s':>12} {'per device':>11} {'speed-up':>9} {'efficiency':>10} "
          f"{'with compile':>12} {'1st chunk s':>11}", flush=True)
    for n in counts:
        row = measure(a.algo, a.env, n, a.runs_per_device, a.frames, overrides)
        base = result["rows"][0] if result["rows"] else row
        row["speedup"] = row["frames_per_s"] / base["frames_per_s"]
        row["efficiency"] = row["speedup"] * base["devices"] / n
        result["rows"].append(row)
        print(f"{n:>7} {row['runs']:>5} {row['frames_per_s']:>12,.0f} {row['frames_per_s_per_device']:>11,.0f} "
              f"{row['speedup']:>8.2f}x {row['efficiency']:>10.0%} {row['frames_per_s_incl_compile']:>12,.0f} "
              f"{row['first_chunk_s_incl_compile']:>11.1f}", flush=True)
        save()
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
