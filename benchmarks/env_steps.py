"""Raw batched env steps/s of several environments (random actions, a ``lax.scan`` of ``vmap(env.step)``, best of
3 after the compile), on whatever device JAX sees. Prints a table and writes JSON; the same measurement as the
throughput harness's first section (``throughput.env_steps``), over many envs at once. For the Meta-World ports
(issue 7), where a GPU machine lacks the metaworld package, ``tools/metaworld_assets.py`` copies what they read:

    python benchmarks/env_steps.py --envs ant humanoid --batches 1 256 4096 --out benchmarks/results/envs.json
    python benchmarks/env_steps.py --metaworld --batches 256 --out benchmarks/results/metaworld-steps.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from benchmarks.throughput import env_steps  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=[])
    p.add_argument("--metaworld", action="store_true", help="add the eight Meta-World ports")
    p.add_argument("--batches", type=int, nargs="+", default=[256])
    p.add_argument("--steps", type=int, default=100, help="steps per timed scan")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    names = list(a.envs) + ([n for n in envs.names() if n.startswith("metaworld-")] if a.metaworld else [])
    if not names:
        p.error("name at least one env (--envs) or pass --metaworld")
    unknown = [n for n in names if n not in envs.names()]
    if unknown:
        p.error(f"unknown env(s) {unknown}; known: {', '.join(envs.names())}")
    device = jax.devices()[0]
    result = {"device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
              "python": platform.python_version(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
              "steps_per_scan": a.steps, "rows": []}
    print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}", flush=True)
    print(f"| env | batch | steps/s | ms per batched step | compile s |\n|---|---|---|---|---|", flush=True)
    for name in names:
        for r in env_steps(name, a.batches, a.steps, None):
            r["env"] = name
            result["rows"].append(r)
            print(f"| {name} | {r['batch']} | {r['steps_per_s']:,.0f} | {r['ms_per_batched_step']:.2f} | "
                  f"{r['compile_s']:.1f} |", flush=True)
            if a.out:
                os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
                with open(a.out, "w") as f:
                    json.dump(result, f, indent=2)
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
