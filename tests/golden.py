"""Golden metrics: a few generations of every preset on a tiny task with a fixed seed, on the CPU, pinned in
``tests/data/golden-metrics.json`` so that a refactor of the generation step can show it changes no number
(``tests/test_golden.py`` compares; issue 28 asks for it before the step is touched).

    python tests/golden.py --write     # re-pin, only when a change is MEANT to change the numbers (say why)
    python tests/golden.py             # print how far today's numbers are from the pinned ones

Every case runs its preset with small sizes (short warm-up, a small buffer and batch) for enough generations
that the warm-up ends, the learner trains, the EA evolves and (where the preset has them) the surrogate, the soft
update and the injection act. Recorded: every metric of every generation, and per state component (learner, EA,
buffer, champion) the float64 sum and sum of squares of all its leaves, which moves if any number inside moves.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jerl import presets  # noqa: E402
from jerl.train import make_train, stack_hparams  # noqa: E402

PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "golden-metrics.json")
GENERATIONS = 6
_SMALL = dict(learner=dict(hidden=(16, 16), critic_hidden=(16, 16), batch_size=16), surrogate=dict(horizon=10),
              buffer_size=4_000, warmup_frames=100, learning_starts=100, num_test_episodes=2,
              gens_per_chunk=GENERATIONS)
_MINATAR_NET = dict(hidden=(8,), critic_hidden=(16, 16), batch_size=8)
# name -> (preset, task, Config overrides)
CASES = {
    **{f"{algo}-point": (algo, "point", _SMALL) for algo in presets.names() if algo not in ("dqn", "cem-rl")},
    "cem-rl-point": ("cem-rl", "point", dict(_SMALL, warmup_frames=0)),   # EA-Master plays from frame 0
    "evorainbow-pendulum": ("evorainbow", "pendulum", dict(_SMALL, surrogate=dict(horizon=20))),
    "dqn-breakout": ("dqn", "breakout", dict(_SMALL, learner=_MINATAR_NET, surrogate=dict(horizon=5), warmup_frames=40,
                                             learning_starts=20, env_options=(("episode_length", 40),))),
    "evorainbow-breakout": ("evorainbow", "breakout", dict(_SMALL, learner=_MINATAR_NET, ea=dict(pop_size=3),
                                                           surrogate=dict(horizon=5), warmup_frames=40,
                                                           learning_starts=20, env_options=(("episode_length", 40),))),
}


def _fingerprint(tree) -> list[float]:
    leaves = [np.asarray(x, np.float64) for x in jax.tree.leaves(tree)]
    return [float(sum(x.sum() for x in leaves)), float(sum((x * x).sum() for x in leaves))]


def run_case(name: str) -> dict:
    algo, env, overrides = CASES[name]
    config, hp = presets.make(algo, env, **overrides)
    _, init, run_chunk = make_train(config)
    states = init(jax.random.PRNGKey(0)[None], stack_hparams([hp]))
    states, metrics = run_chunk(states)
    metrics = {k: np.asarray(v)[0].tolist() for k, v in jax.device_get(metrics).items()}
    one = jax.tree.map(lambda x: x[0], states)
    state = {part: _fingerprint(getattr(one, part)) for part in ("learner", "ea", "buffer", "champion")}
    return {"metrics": metrics, "state": state}


def cpu_key() -> str:
    """``vendor-family-model`` of this machine's CPU (from /proc/cpuinfo; "" where unknown). The pins hold to 1e-6
    only on one kind of CPU: another one's vector units round differently, and a few generations amplify that
    (2026-12-23: an Intel family 6 model 106 moved the losses of 9 cases by up to 5% from the file of 2026-12-18)."""
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(line.split(":", 1) for line in f.read().split("\n\n")[0].splitlines() if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        return f"{info['vendor_id']}-{info['cpu family']}-{info['model']}"
    except (OSError, KeyError):
        return ""


def this_cpu_path() -> str:
    """Where this CPU kind's own pins go (``--write --this-cpu``), beside the default file."""
    return PATH.replace(".json", f"-{cpu_key()}.json")


# The tolerance of a comparison on the kind of CPU that pinned the numbers (test_golden.assert_same), and the
# looser one of a comparison with another kind's pins over the generations where every pinned kind agrees.
RTOL, ATOL = 1e-6, 1e-7
PORTABLE_RTOL, PORTABLE_ATOL = 1e-5, 1e-6


def pin_paths() -> list[str]:
    """Every pin file committed: the default one and each CPU kind's."""
    folder = os.path.dirname(PATH)
    return sorted(os.path.join(folder, n) for n in os.listdir(folder)
                  if n.startswith("golden-metrics") and n.endswith(".json"))


def _agree(a, b, rtol: float, atol: float) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "biu" and b.dtype.kind in "biu":
        return bool(np.array_equal(a, b))
    return bool(np.allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=rtol, atol=atol,
                            equal_nan=True))


def portable_generations(pins: list[dict]) -> dict[str, int]:
    """Per case, how many first generations every pinned CPU kind logs the same metrics in, to the tolerance of a
    comparison on one kind. Past them the kinds' rounding has been amplified (on the point mass an episode that ends
    a step earlier moves every later number), so only this prefix says anything on a CPU kind without pins."""
    out = {}
    for name, case in pins[0]["cases"].items():
        n = pins[0]["generations"]
        for other in pins[1:]:
            theirs = other["cases"].get(name, {}).get("metrics", {})
            for key, ours in case["metrics"].items():
                if key not in theirs:
                    n = 0
                    continue
                n = min(n, next((g for g in range(n) if not _agree(ours[g], theirs[key][g], RTOL, ATOL)), n))
        out[name] = n
    return out


def load() -> dict:
    """This CPU kind's pins where they exist (``golden-metrics-<cpu>.json``). Elsewhere the default file, with
    ``portable_generations``: per case, the first generations on which every committed kind's pins agree, the part
    of the run that a CPU kind without its own pins can be held to (``test_golden`` does, at a looser tolerance)."""
    if cpu_key() and os.path.exists(this_cpu_path()):
        with open(this_cpu_path()) as f:
            return json.load(f)
    pins = []
    for path in [PATH] + [p for p in pin_paths() if p != PATH]:
        with open(path) as f:
            pins.append(json.load(f))
    out = pins[0]
    out["portable_generations"] = portable_generations(pins)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--write", action="store_true")
    p.add_argument("--this-cpu", action="store_true", help="with --write: pin for this CPU kind only "
                   "(golden-metrics-<vendor>-<family>-<model>.json, which load() prefers on that kind)")
    p.add_argument("--out", default=None, help="with --write: another file to write")
    p.add_argument("cases", nargs="*", default=list(CASES))
    a = p.parse_args()
    out = {"jax": jax.__version__, "device": jax.devices()[0].device_kind, "cpu": cpu_key(),
           "generations": GENERATIONS, "cases": {}}
    for name in a.cases:
        out["cases"][name] = run_case(name)
        print(name, "done", flush=True)
    if a.write:
        path = a.out or (this_cpu_path() if a.this_cpu else PATH)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            json.dump(out, f, indent=1, sort_keys=True)
        print(f"wrote {path}")
    else:
        pinned = load()["cases"]
        for name, got in out["cases"].items():
            ref = pinned.get(name)
            if ref is None:
                print(f"{name}: not pinned")
                continue
            worst = max(float(np.nanmax(np.abs(np.asarray(got["state"][k]) - np.asarray(ref["state"][k]))))
                        for k in got["state"])
            print(f"{name}: largest state-fingerprint difference {worst:.3g}")


if __name__ == "__main__":
    main()
