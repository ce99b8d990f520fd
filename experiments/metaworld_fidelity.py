"""Fidelity check of jerl's Meta-World port (envs/metaworld_port.py) against CPU Meta-World, per task.

Two halves, in two virtual environments, because Meta-World 3.1.1 pins mujoco 3.3.0 while mujoco-mjx needs a newer
mujoco, whose C engine moves the arm differently (docs/metaworld-notes.md, section 5):

1. ``--dump FILE.npz`` runs CPU Meta-World only (no jax, no jerl import), in a venv with ``pip install
   metaworld==3.1.1 packaging`` (its own pin, mujoco 3.3.0). For ``--episodes`` random vectors drawn by Meta-World's
   own sampler it records the scripted policy's closed-loop first-success step; for the first vector it records an
   open-loop trajectory (actions, observations, rewards, success, the physics state after every step) of the
   scripted policy and of uniform random actions.
2. ``--ref FILE.npz`` runs the port (jerl's venv with ``pip install --no-deps metaworld==3.1.1``) and compares:
   - reset: the port's own reset from each recorded random vector against Meta-World's initial observation;
   - open loop: the recorded actions from Meta-World's exact initial physics state; per step the hand (obs 0:3),
     the object (obs 4:7), all 39 numbers, the reward and success (contact sequences are chaotic: this drifts once
     the gripper touches the object);
   - one step: the port restarted from Meta-World's state after every step t and stepped once with action t+1
     (the per-step error, without accumulation);
   - closed loop: Meta-World's scripted policy on the port's own observations from the same random vectors
     (success rate and first-success steps, next to Meta-World's).

Example (on a CPU set the XLA flag, see the notes):
    /tmp/mw-ref-venv/bin/python experiments/metaworld_fidelity.py --task push-back --dump /tmp/pb.npz
    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false python experiments/metaworld_fidelity.py --task push-back \\
        --ref /tmp/pb.npz
The scripted policies are loaded from ``metaworld/policies/`` without importing the rest of metaworld (which would
need gymnasium's MuJoCo extras in jerl's venv).
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import re
import sys
import time
import types
from pathlib import Path

import numpy as np

POLICIES = {   # task -> metaworld.policies class (file name = snake case of it)
    "push-back": "SawyerPushBackV3Policy",
    "sweep-into": "SawyerSweepIntoV3Policy",
    "peg-insert-side": "SawyerPegInsertionSideV3Policy",
    "plate-slide": "SawyerPlateSlideV3Policy",
    "soccer": "SawyerSoccerV3Policy",
    "peg-unplug-side": "SawyerPegUnplugSideV3Policy",
    "coffee-push": "SawyerCoffeePushV3Policy",
    "button-press-topdown": "SawyerButtonPressTopdownV3Policy",
}
PHYSICS = ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl", "qacc_warmstart")
WELD_DATA = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]


def load_policy(task: str):
    """Meta-World's scripted policy for ``task`` (numpy only). Where ``import metaworld`` fails (jerl's venv has no
    imageio for gymnasium's MuJoCo renderer), the policies folder is loaded under a bare stand-in package."""
    cls = POLICIES[task]
    snake = re.sub(r"(?<!^)(?=[A-Z])", "_", cls).lower()          # SawyerPushBackV3Policy -> sawyer_push_back_v3_policy
    try:
        import metaworld  # noqa: F401
    except ImportError:
        spec = importlib.util.find_spec("metaworld")
        if spec is None:
            raise
        stub = types.ModuleType("metaworld")
        stub.__path__ = list(spec.submodule_search_locations)
        sys.modules["metaworld"] = stub
    module = importlib.import_module("metaworld.policies." + snake)
    return getattr(module, cls)()


# ---- CPU Meta-World (the --dump half) -------------------------------------------------------------------------
def cpu_env(task: str):
    import mujoco
    import metaworld.sawyer_xyz_env as sxe

    if mujoco.mjNEQDATA != 11:
        # metaworld 3.1.1 writes 11 weld numbers into eq_data; MuJoCo >= 3.4 has 12 per row: write the first 11.
        def reset_mocap_welds(self):
            for i in range(self.model.eq_data.shape[0]):
                if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                    self.model.eq_data[i, :11] = WELD_DATA
        sxe.SawyerMocapBase.reset_mocap_welds = reset_mocap_welds
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE as GO

    return GO[f"{task}-v3-goal-observable"](seed=0), mujoco.__version__


def draw_rand_vecs(env, n: int, seed: int) -> np.ndarray:
    """Meta-World's own sampler (``_get_state_rand_vec`` with the vector unfrozen), seeded; a task whose
    ``reset_model`` re-draws (push-back: object and goal too close) leaves the accepted vector in ``_last_rand_vec``."""
    env._freeze_rand_vec = False
    env.seeded_rand_vec = False          # then _get_state_rand_vec draws from numpy's global generator: seed that
    np.random.seed(seed)
    vecs = []
    for _ in range(n):
        env.reset()
        vecs.append(np.array(env._last_rand_vec))
    env._freeze_rand_vec = True
    return np.array(vecs)


def cpu_reset(env, rand_vec):
    env._freeze_rand_vec = True
    env._last_rand_vec = np.asarray(rand_vec, np.float64)
    obs, _ = env.reset()
    return obs


def cpu_physics(env) -> dict:
    return {k: np.array(getattr(env.data, k)) for k in PHYSICS}


def cpu_open_loop(env, rand_vec, steps: int, actions_from, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    obs = cpu_reset(env, rand_vec)
    init = cpu_physics(env)
    out = {"obs": [obs], "reward": [], "success": [], "actions": [], "ncon": [env.data.ncon],
           **{"states_" + k: [init[k]] for k in PHYSICS}}
    for _ in range(steps):
        a = actions_from(obs) if actions_from is not None else rng.uniform(-1, 1, 4)
        a = np.clip(a, -1, 1).astype(np.float32)
        obs, r, _, _, info = env.step(a)
        out["obs"].append(obs); out["reward"].append(r); out["success"].append(info["success"])
        out["actions"].append(a); out["ncon"].append(env.data.ncon)
        for k, v in cpu_physics(env).items():
            out["states_" + k].append(v)
    return {k: np.array(v) for k, v in out.items()}


def cpu_closed_loop(env, rand_vec, policy, steps: int = 500):
    obs = cpu_reset(env, rand_vec)
    for t in range(steps):
        obs, _, _, _, info = env.step(np.clip(policy.get_action(obs), -1, 1))
        if info["success"]:
            return t + 1
    return -1


def dump(args):
    env, version = cpu_env(args.task)
    policy = load_policy(args.task)
    vecs = draw_rand_vecs(env, args.episodes, args.seed)
    out = {"task": args.task, "mujoco": version, "rand_vecs": vecs, "init_obs": np.array([cpu_reset(env, v) for v in vecs])}
    t0 = time.time()
    out["first_success"] = np.array([cpu_closed_loop(env, v, policy) for v in vecs])
    print(f"CPU MuJoCo {version}: scripted closed loop solves {np.mean(out['first_success'] > 0):.2f} "
          f"({time.time() - t0:.1f} s), first-success steps {out['first_success'].tolist()}")
    for name, fn in (("scripted", policy.get_action), ("random", None)):
        run = cpu_open_loop(env, vecs[0], args.steps, fn, args.seed)
        out.update({f"{name}/{k}": v for k, v in run.items()})
    np.savez(args.dump, **out)
    print("wrote", args.dump)


# ---- the port (the --ref half) --------------------------------------------------------------------------------
def port_env(task: str):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from envs import metaworld_port

    return metaworld_port.make(task)


_JITTED = {}


def _jitted(env, name, build):
    """One compiled function per env and purpose (compiling a Meta-World step takes 20-60 s on a CPU)."""
    return _JITTED.setdefault((id(env), name), build())


def as_env_state(env, inner, obs):
    import jax.numpy as jnp
    from envs.base import EnvState

    z = jnp.zeros((), jnp.float32)
    return EnvState(inner=inner, obs=obs, reward=z, terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                    t=jnp.zeros((), jnp.int32), info={k: z for k in env.info_keys})


def compare_open_loop(env, ref, name, rand_vec, log):
    import jax
    import jax.numpy as jnp

    cpu = {k.split("/", 1)[1]: ref[k] for k in ref.files if k.startswith(name + "/")}
    inner, _ = env.reset_to(jnp.asarray(rand_vec, jnp.float32))
    inner, obs = env.with_physics(inner, **{k: cpu["states_" + k][0] for k in PHYSICS})
    state, step = as_env_state(env, inner, obs), _jitted(env, "step", lambda: jax.jit(env.step))
    obs_l, rew, succ = [np.asarray(obs)], [], []
    for a in cpu["actions"]:
        state = step(state, jnp.asarray(a))
        obs_l.append(np.asarray(state.obs)); rew.append(float(state.reward)); succ.append(float(state.info["success"]))
    o_c, o_p = cpu["obs"], np.array(obs_l)
    dev = lambda a, b: np.abs(a - b).max(axis=-1)
    hand, obj, allobs = dev(o_c[:, 0:3], o_p[:, 0:3]), dev(o_c[:, 4:7], o_p[:, 4:7]), dev(o_c, o_p)
    rdev = np.abs(cpu["reward"] - np.array(rew))
    sm = int((cpu["success"] != np.array(succ)).sum())
    log(f"open loop [{name}], {len(rew)} steps from Meta-World's initial state: hand max {hand.max():.2e}, object max "
        f"{obj.max():.2e}, obs max {allobs.max():.2e}, reward max {rdev.max():.2e}, success mismatches {sm} "
        f"(CPU successes {int(cpu['success'].sum())}, port {int(np.sum(succ))})")
    marks = [k for k in (1, 10, 25, 50, 100, 200, 300, 500) if k < len(hand)]
    log("  per step: " + "; ".join(f"{k}: hand {hand[k]:.1e} obj {obj[k]:.1e}" for k in marks))
    res = dict(hand=hand.max(), obj=obj.max(), obs=allobs.max(), reward=rdev.max(), success_mismatch=sm)
    res.update({f"one_step_{k}": v for k, v in one_step(env, cpu, rand_vec, name, log).items()})
    return res


def one_step(env, cpu, rand_vec, name, log, chunk=25):
    """Port restarted from Meta-World's state after step t (vmapped over t, in chunks: one vmap over 500 restarts
    runs out of memory on 24 GB), stepped once with action t+1, compared with Meta-World's step t+1."""
    import jax
    import jax.numpy as jnp

    inner0, _ = env.reset_to(jnp.asarray(rand_vec, jnp.float32))

    def f(inner0, phys, a):
        inner, _ = env.with_physics(inner0, **phys)
        _, obs, reward, _, info = env._step(inner, a)
        return obs, reward, info["success"]

    n = len(cpu["actions"])
    args = ({k: cpu["states_" + k][:n] for k in PHYSICS}, cpu["actions"])
    vf = _jitted(env, "one_step", lambda: jax.jit(jax.vmap(f, in_axes=(None, 0, 0))))
    g, outs = (lambda *a: vf(inner0, *a)), []
    for i in range(0, n, chunk):
        part = jax.tree.map(lambda x: x[i:i + chunk], args)
        m = len(part[1])
        part = jax.tree.map(lambda x: np.concatenate([x, np.repeat(x[-1:], chunk - m, 0)]), part)
        outs.append([np.asarray(x)[:m] for x in g(*part)])
    obs, rew, succ = (np.concatenate(x) for x in zip(*outs))
    o_c = cpu["obs"][1:]
    hand, obj = np.abs(obs[:, 0:3] - o_c[:, 0:3]).max(1), np.abs(obs[:, 4:7] - o_c[:, 4:7]).max(1)
    rdev, sm = np.abs(rew - cpu["reward"]), int((succ != cpu["success"]).sum())
    log(f"one step [{name}]: hand max {hand.max():.2e} (median {np.median(hand):.1e}), object max {obj.max():.2e} "
        f"(median {np.median(obj):.1e}), reward max {rdev.max():.2e} (median {np.median(rdev):.1e}), success "
        f"mismatches {sm}; worst object steps {(np.argsort(-obj)[:3] + 1).tolist()}")
    return dict(hand=hand.max(), hand_median=np.median(hand), obj=obj.max(), obj_median=np.median(obj),
                reward=rdev.max(), reward_median=np.median(rdev), success_mismatch=sm)


def port_closed_loop(env, vecs, policy, steps=500):
    import jax
    import jax.numpy as jnp

    reset = jax.jit(jax.vmap(lambda v: as_env_state(env, *env.reset_to(v))))
    step = jax.jit(jax.vmap(env.step))
    s = reset(jnp.asarray(vecs, jnp.float32))
    first = np.full(len(vecs), -1)
    for t in range(steps):
        obs = np.asarray(s.obs, np.float64)
        s = step(s, jnp.asarray(np.clip([policy.get_action(o) for o in obs], -1, 1), jnp.float32))
        done = np.asarray(s.info["success"]) > 0
        first = np.where((first < 0) & done, t + 1, first)
        if (first > 0).all():         # every episode has succeeded: the rest cannot change the answer
            break
    return first


def compare(args):
    ref = np.load(args.ref, allow_pickle=True)
    task = str(ref["task"])
    lines = []

    def log(msg):
        print(msg, flush=True)
        lines.append(msg)

    t0 = time.time()
    env = port_env(task)
    log(f"== {task}: CPU Meta-World on MuJoCo {ref['mujoco']} against the MJX port (built in {time.time() - t0:.0f} s) ==")
    import jax
    import jax.numpy as jnp

    vecs = ref["rand_vecs"]
    obs0 = np.asarray(jax.jit(jax.vmap(lambda v: env.reset_to(v)[1]))(jnp.asarray(vecs, jnp.float32)))
    rdev = np.abs(obs0 - ref["init_obs"]).max(1)
    log(f"reset from {len(vecs)} random vectors: obs max |diff| {rdev.max():.2e} (median {np.median(rdev):.1e})")
    results = {"task": task, "reset_obs": rdev.max()}
    if not args.open_loop_only:
        t0 = time.time()
        first = port_closed_loop(env, vecs, load_policy(task))
        cpu_first = ref["first_success"]
        log(f"closed loop, scripted policy, same {len(vecs)} random vectors: port solves {int((first > 0).sum())}/"
            f"{len(vecs)}, CPU {int((cpu_first > 0).sum())}/{len(vecs)} ({time.time() - t0:.0f} s)")
        log(f"  first-success steps port {first.tolist()}")
        log(f"  first-success steps CPU  {cpu_first.tolist()}")
        results.update(port_solved=int((first > 0).sum()), cpu_solved=int((cpu_first > 0).sum()))
    for name in () if args.closed_loop_only else ("scripted", "random"):
        results[name] = compare_open_loop(env, ref, name, vecs[0], log)
    results["episodes"] = len(vecs)
    rounded = json.loads(json.dumps(results, default=float), parse_float=lambda x: float(f"{float(x):.3g}"))
    log("SUMMARY " + json.dumps(rounded))
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="push-back", choices=sorted(POLICIES))
    p.add_argument("--episodes", type=int, default=10, help="random vectors for the reset and closed-loop checks")
    p.add_argument("--steps", type=int, default=500, help="open-loop steps (scripted and random)")
    p.add_argument("--seed", type=int, default=0)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--dump", help="run CPU Meta-World and write this .npz (reference venv, mujoco 3.3.0)")
    g.add_argument("--ref", help="compare the port against this .npz (jerl's venv)")
    p.add_argument("--out", help="also write the report to this file")
    p.add_argument("--closed-loop-only", action="store_true", help="with --ref: only the reset and closed-loop checks")
    p.add_argument("--open-loop-only", action="store_true", help="with --ref: skip the closed-loop check")
    args = p.parse_args()
    dump(args) if args.dump else compare(args)


if __name__ == "__main__":
    main()
