"""How many kernels one env step, one learner update and one generation launch: read from the optimised HLO that
XLA compiles for this device (issue 26, item 1). Every jerl program on a GPU is launch-bound, so the kernel count of
a loop body times its trip count is what a step or an update costs; this says where those kernels are before any
profile is taken, and after a change it says whether the change removed any.

    python benchmarks/kernels.py --env ant --batch 26 --algos td3 evorainbow --seeds 3 --out kernels.json
    python benchmarks/kernels.py --quick                 # pendulum, small sizes (a CPU smoke test)

A kernel here is an instruction that launches device work: a fusion, a custom call (cuBLAS, cuDNN), or an op XLA
left unfused; tuples, parameters, bitcasts and constants launch nothing, and ``while`` / ``conditional`` / ``call``
count what they run. Each ``while`` loop is listed with its trip count where XLA knows it and the kernels of one
iteration (its own, without the loops nested in it, which are listed below it). On a CPU the same HLO passes run
with other fusion rules, so CPU counts show the structure, not the GPU's numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from jerl import presets  # noqa: E402
from jerl.algorithm import ERL  # noqa: E402
from jerl.train import stack_hparams  # noqa: E402

# Instructions that launch nothing themselves.
FREE = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant", "after-all", "add-dependency",
        "opt-barrier", "partition-id", "replica-id", "get-dimension-size"}
CONTROL = {"while", "conditional", "call"}
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_CALLS = re.compile(r"\b(calls|body|condition|to_apply|true_computation|false_computation)=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_TRIP = re.compile(r'"known_trip_count"\s*:\s*\{\s*"n"\s*:\s*"(\d+)"')
_OP_NAME = re.compile(r'op_name="([^"]*)"')
# jerl's named loops (jax.named_scope in jerl.rollout and the learners): one env step of the whole batch, and one
# learner update.
NAMED = ("rollout", "learner_updates")
# The parts of those loops, named where jerl defines them (jax.named_scope: the rollout body's blocks in
# jerl.rollout; the losses, ``adam``, ``blend`` and ``replay_sample`` as decorators): each kernel of a named loop
# is put under the first of these on its op_name path, PRNG work outside them under "prng", and the rest
# (the loop's own bookkeeping, copies XLA adds without a name) under "other".
PARTS = ("policy", "env_step", "record", "episode_sums", "mask_states", "replay_sample", "critic_loss",
         "actor_loss", "guided_actor_loss", "pevfa_loss", "policy_and_representation_loss", "temperature_loss",
         "q_loss", "adam", "blend")
_PRNG = ("_threefry", "_randint", "_normal", "_uniform", "_random_bits", "_split", "_fold_in", "threefry")
_WRAPPER = re.compile(r"[\w.\-]+\(|\)")


def _opcode(rest: str) -> str:
    """The opcode of an instruction's right-hand side ``<shape> <opcode>(...)``; a tuple shape has parentheses."""
    i = 0
    if rest.startswith("("):
        depth = 0
        for i, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                break
        i += 1
    else:
        i = rest.find(" ")
    m = re.match(r"\s*([\w\-]+)\(", rest[i:])
    return m.group(1) if m else ""


def parse_hlo(text: str) -> tuple[dict, str]:
    """``{computation: [(opcode, {role: callee}, attrs, instruction name)]}`` and the entry computation's name."""
    comps, entry, current = {}, None, None
    for line in text.splitlines():
        if not line.startswith(" ") and line.rstrip().endswith("{"):
            head = line.split("(")[0].split("{")[0].strip()
            is_entry = head.startswith("ENTRY")
            current = head.replace("ENTRY", "").strip().lstrip("%").split()[0]
            comps[current] = []
            if is_entry:
                entry = current
            continue
        if line.startswith("}"):
            current = None
            continue
        m = _INSTR.match(line) if current else None
        if not m:
            continue
        rest = m.group(2)
        callees = {role: name for role, name in _CALLS.findall(rest)}
        branches = _BRANCHES.search(rest)
        if branches:
            callees["branches"] = [b.strip().lstrip("%") for b in branches.group(1).split(",") if b.strip()]
        comps[current].append((_opcode(rest), callees, rest, m.group(1)))
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    return comps, entry


def loop_tree(comps: dict, name: str, depth: int = 0, trip=None) -> dict:
    """Kernels of one pass through computation ``name`` (nested loops not included) and its loops, recursively."""
    own, loops = 0, []

    def visit(comp):
        nonlocal own
        for op, callees, rest, _ in comps.get(comp, []):
            if op == "while":
                t = _TRIP.search(rest)
                body = loop_tree(comps, callees["body"], depth + 1, int(t.group(1)) if t else None)
                body["kernels_per_iteration"] += count_flat(comps, callees["condition"])
                body["name"] = _loop_name(rest)
                if body["name"]:
                    body["parts"] = _summed(parts(comps, callees[k], body["name"]) for k in ("body", "condition"))
                loops.append(body)
            elif op == "conditional":
                trees = [loop_tree(comps, b, depth) for b in _branches(callees)]
                # The branch taken runs; count the dearest (a bound, not an average).
                own += max((_one_pass(t) for t in trees), default=0)
                loops.extend(lp for t in trees for lp in t["loops"])
            elif op == "call":
                visit(callees["to_apply"])
            elif op and op not in FREE:
                own += 1
    visit(name)
    return {"computation": name, "depth": depth, "trip_count": trip, "kernels_per_iteration": own, "loops": loops}


def _loop_name(rest: str) -> str:
    """Which of jerl's ``NAMED`` loops a ``while`` instruction (its right-hand side) is, or ""."""
    name = _OP_NAME.search(rest)
    # The loop's own op is named ".../<scope>/while", or ".../vmap(<scope>)/while" under vmap (ops nested in it
    # carry the scope further up their path).
    path = re.sub(r"vmap\(|\)", "", name.group(1)) if name else ""
    # jerl's loops have traced bounds; a fixed-trip loop under the scope is a helper's (a PRNG's rounds).
    return next((n for n in NAMED if path.endswith(f"/{n}/while") and not _TRIP.search(rest)), "")


def instruction_index(comps: dict, entry: str) -> dict:
    """``{instruction name: (loop, part, direct)}`` for every instruction that launches work: ``loop`` the innermost
    of jerl's named loops it runs in ("" outside them), ``part`` its part there (``part_of``, inherited as in
    ``parts``), ``direct`` whether it sits in that loop's body itself (so it runs exactly once per iteration; the
    condition runs once more) rather than in the condition or in a loop, conditional or call nested there. A
    profile's events name the instruction that launched them (``hlo_op``); this says where each belongs. ``while``, ``conditional`` and ``call`` are
    indexed with part "control" (they launch nothing of their own but may leave events)."""
    index = {}

    def visit(comp, loop, inherited, direct):
        for op, callees, rest, name in comps.get(comp, []):
            own = part_of(rest, loop) if loop else "outside"
            own = inherited if own == "other" else own
            if op in CONTROL:
                # The control op's own events (a CPU's thunk around what it runs; a GPU's copy of a loop's
                # predicate to the host) overlap or stand beside its kernels: indexed, but as "control".
                index[name] = (loop, "control", False)
            if op == "while":
                named = _loop_name(rest)
                for k in ("body", "condition"):
                    if named:
                        visit(callees[k], named, "other", k == "body")
                    else:
                        visit(callees[k], loop, own, False)
            elif op == "conditional":
                for b in _branches(callees):
                    visit(b, loop, own, False)
            elif op == "call":
                visit(callees["to_apply"], loop, own, False)
            elif op and op not in FREE:
                index[name] = (loop, own, direct)
    visit(entry, "", "outside", False)
    return index


def part_of(rest: str, anchor: str) -> str:
    """Which of ``PARTS`` an instruction (its right-hand side) belongs to inside the loop named ``anchor``."""
    m = _OP_NAME.search(rest)
    if not m:
        return "other"
    path = _WRAPPER.sub("", m.group(1)).split("/")
    # What follows the anchor's ``while/body`` (or ``while/cond``); the whole path where the anchor is not on it.
    cut = max((i for i, seg in enumerate(path) if seg == anchor), default=-1)
    path = path[cut + 1:]
    part = next((seg for seg in path if seg in PARTS), None)
    if part:
        return part
    return "prng" if any(seg.startswith(_PRNG) for seg in path) else "other"


def parts(comps: dict, name: str, anchor: str, inherited: str = "other") -> dict:
    """``{part: launches}`` of one pass through computation ``name`` (nested loops at their trip counts, a dynamic
    one once; a conditional's dearest branch), each kernel under ``part_of`` its instruction. A nested loop, a
    conditional and a call are looked into; what in them has no part of its own (a loop's counter, the copies XLA
    adds to its carry) goes to the part of the instruction that runs them (MJX's substep loop: the env's)."""
    counted = []                        # ({part: launches}, how many times it runs)
    for op, callees, rest, _ in comps.get(name, []):
        own = part_of(rest, anchor)
        own = inherited if own == "other" else own
        if op == "while":
            t = _TRIP.search(rest)
            n = int(t.group(1)) if t else 1
            counted += [(parts(comps, callees[k], anchor, own), n) for k in ("body", "condition")]
        elif op == "conditional":
            branches = [parts(comps, b, anchor, own) for b in _branches(callees)]
            if branches:
                counted.append((max(branches, key=lambda d: sum(d.values())), 1))
        elif op == "call":
            counted.append((parts(comps, callees["to_apply"], anchor, own), 1))
        elif op and op not in FREE:
            counted.append(({own: 1}, 1))
    return _summed({k: n * v for k, v in d.items()} for d, n in counted)


def _branches(callees: dict) -> list[str]:
    """The branch computations of a ``conditional`` (indexed or true/false form)."""
    return callees.get("branches") or [callees[k] for k in ("true_computation", "false_computation") if k in callees]


def _summed(dicts) -> dict:
    out = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out


def _one_pass(tree: dict) -> int:
    return tree["kernels_per_iteration"] + sum(_one_pass(lp) for lp in tree["loops"])


def count_flat(comps: dict, name: str) -> int:
    """Kernels of one pass through ``name`` including one iteration of every loop in it."""
    return _one_pass(loop_tree(comps, name))


def kernels(fn, *args) -> dict:
    """The loop tree of ``jax.jit(fn)`` compiled for ``args`` on the default device."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    comps, entry = parse_hlo(text)
    tree = loop_tree(comps, entry)
    tree["kernels_one_pass"] = count_flat(comps, entry)
    return tree


def _lines(tree: dict, label: str) -> list[str]:
    out = [f"{label}: {tree['kernels_per_iteration']} kernels outside loops, {tree['kernels_one_pass']} with one "
           "iteration of every loop"]

    def walk(t):
        # Plain loops of one shape (a PRNG's rounds on a CPU, say) are shown once, with their number.
        shown = []                      # [loop, how many, shape or None]
        for lp in t["loops"]:
            shape = None if lp["loops"] or lp["name"] else (lp["trip_count"], lp["kernels_per_iteration"])
            same = next((item for item in shown if shape is not None and item[2] == shape), None)
            if same:
                same[1] += 1
            else:
                shown.append([lp, 1, shape])
        for lp, n, _ in shown:
            trip = lp["trip_count"] if lp["trip_count"] is not None else "dynamic"
            label = f" [{lp['name']}]" if lp["name"] else ""
            times = f"{n} x " if n > 1 else ""
            out.append(f"{'  ' * lp['depth']}{times}while{label} (trips {trip}): {lp['kernels_per_iteration']} "
                       "kernels per iteration")
            walk(lp)
    walk(tree)
    return out


def launches(loop: dict) -> int:
    """Kernels of one iteration of ``loop`` (or one pass of a program) with its nested loops run their trip counts
    (a dynamic one once)."""
    return loop["kernels_per_iteration"] + sum((lp["trip_count"] or 1) * launches(lp) for lp in loop["loops"])


def named_parts(tree: dict) -> dict:
    """``{name: {part: launches of one iteration}}`` of jerl's named loops in ``tree`` (the first of each name)."""
    out = {}

    def walk(t):
        for lp in t["loops"]:
            if lp.get("name") and lp["name"] not in out:
                out[lp["name"]] = lp.get("parts", {})
            walk(lp)
    walk(tree)
    return out


def named_loops(tree: dict) -> dict:
    """``{name: kernels of one iteration, nested loops included}`` of jerl's named loops in ``tree`` (the first
    of each name)."""
    out = {}

    def walk(t):
        for lp in t["loops"]:
            if lp.get("name") and lp["name"] not in out:
                out[lp["name"]] = launches(lp)
            walk(lp)
    walk(tree)
    return out


def measure(env_name: str, batch: int, algos: list[str], seeds: int, overrides: dict, on_program=None) -> dict:
    """The loop trees of the raw batched env step and of each algorithm's vmapped generation. ``on_program(result)``
    runs after each program is counted (compiling a generation takes a minute or more on a GPU: a command cut
    short by a time limit keeps what it had)."""
    done = on_program or (lambda result: None)
    env = envs.make(env_name)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    actions = jnp.zeros((batch, env.spec.action_size))
    result = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "env": env_name,
              "batch": batch, "seeds": seeds, "programs": {}}
    result["programs"]["env_step"] = kernels(jax.vmap(env.step), states, actions)
    result["programs"]["env_step"]["launches"] = launches(result["programs"]["env_step"])
    done(result)
    for algo in algos:
        config, hp = presets.make(algo, env_name, **overrides.get("config", {}))
        erl = ERL(config)
        keys = jax.random.split(jax.random.PRNGKey(0), seeds)
        s = jax.jit(jax.vmap(erl.init))(keys, stack_hparams([hp] * seeds))
        tree = kernels(jax.vmap(erl.step), s)
        tree["named"] = named_loops(tree)
        tree["named_parts"] = named_parts(tree)
        # TD3 runs ``policy_delay`` gradient iterations per trip of its update loop (the policy step is static
        # structure); the other learners one.
        tree["updates_per_trip"] = int(getattr(erl.learner, "policy_delay", 1))
        result["programs"][f"{algo}_generation"] = tree
        done(result)
    return result


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--batch", type=int, default=26)
    p.add_argument("--algos", nargs="*", default=["td3", "evorainbow"])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="pendulum, batch 4, small networks: a CPU smoke test")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    overrides = {}
    if a.quick:
        a.env, a.batch, a.seeds = "pendulum", 4, 2
        overrides["config"] = dict(learner=dict(hidden=(8, 8), critic_hidden=(8, 8)), buffer_size=10_000)
    def save(result):
        if a.out:
            with open(a.out, "w") as f:
                json.dump(result, f, indent=1)
        print(f"counted {list(result['programs'])[-1]}", flush=True)

    r = measure(a.env, a.batch, a.algos, a.seeds, overrides, on_program=save)
    print(f"{r['env']} on {r['device']} (jax {r['jax']}), env batch {r['batch']}, {r['seeds']} vmapped seeds")
    for name, tree in r["programs"].items():
        print("\n".join(_lines(tree, name)))
    # Both columns count launches: every nested loop (MJX's substeps and solver, a CPU's PRNG rounds) run its trip
    # count, so the rollout's column is comparable with the raw step's.
    raw = r["programs"]["env_step"]["launches"]
    print("\n| program | kernels per env step (rollout iteration) | vs raw step | kernels per gradient update |"
          "\n|---|---|---|---|")
    print(f"| raw env step, batch {r['batch']} | {raw} | 1.00 | |")
    for name, tree in r["programs"].items():
        if "named" in tree:
            step, upd = tree["named"].get("rollout"), tree["named"].get("learner_updates")
            per_update = f"{upd / tree['updates_per_trip']:.0f}" if upd else ""
            print(f"| {name} | {step or ''} | {step / raw:.2f} | {per_update} |" if step else
                  f"| {name} | | | {per_update} |")
    # Where the kernels of one rollout step and one loop trip of the learner go (item 1: how much of a step is the
    # env, the policy of all members, the masking and the recording).
    for name, tree in r["programs"].items():
        for loop, counted in tree.get("named_parts", {}).items():
            total = sum(counted.values()) or 1
            print(f"\n{name}, one iteration of [{loop}]: " + ", ".join(
                f"{k} {v} ({100 * v / total:.0f}%)" for k, v in sorted(counted.items(), key=lambda kv: -kv[1])))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(r, f, indent=1)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
