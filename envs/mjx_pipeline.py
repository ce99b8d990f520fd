"""Brax's MJX tasks on either of MJX's implementations of MuJoCo: ``impl="jax"`` (what Brax runs) or
``impl="warp"`` (MuJoCo Warp behind XLA's FFI, NVIDIA GPUs only; ``pip install warp-lang``).

Brax builds its MJX model once, as a ``brax.System``, and its pipeline makes the simulation data from that model;
MJX's Warp implementation makes its data only from a ``mujoco.MjModel``. So the option swaps the env's physics
pipeline for :class:`Pipeline`, which puts the task's MuJoCo model on the device with the implementation asked
for and builds Brax's pipeline state (``brax.mjx.base.State``) from MJX's data, as Brax's own MJX pipeline does.
The task's reward, observation and termination code (Brax's) is unchanged. With ``impl="jax"`` this pipeline gives
Brax's results bit for bit (tests/test_envs.py). Warp is another implementation of the same physics, not the same
arithmetic: its trajectories agree with JAX's to round-off at first and drift apart later
(``benchmarks/mjx_impl.py`` measures by how much).

Written by hand because Brax offers no switch for it: ``brax.envs`` builds MJX models with the default
implementation only.
"""
from __future__ import annotations

import copy
import dataclasses

import jax

IMPLS = ("jax", "warp")


def check_impl(impl: str) -> str:
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(IMPLS)}, got {impl!r}")
    return impl


def mj_model_of(sys):
    """A copy of the ``mujoco.MjModel`` behind a Brax ``System`` with the System's solver options written into it.
    Brax's tasks set those options (Ant: Newton, 1 iteration, 4 line-search iterations, Euler damping off) on the
    device model with ``tree_replace``, after the MuJoCo model was read: the copy must carry them, or another
    implementation would run the XML's defaults."""
    mj = copy.deepcopy(sys.mj_model)
    for field in dataclasses.fields(type(sys.opt)):
        if field.name.startswith("_") or not hasattr(mj.opt, field.name):
            continue
        value = getattr(sys.opt, field.name)
        current = getattr(mj.opt, field.name)
        if hasattr(current, "shape") and getattr(current, "shape", ()) != ():
            current[...] = value
        else:
            setattr(mj.opt, field.name, type(current)(value) if not hasattr(value, "value") else value.value)
    return mj


class Pipeline:
    """``init`` / ``step`` with the signatures of ``brax.mjx.pipeline`` (the ``sys`` they are passed is Brax's and is
    read only for the body indices of the pipeline state), over the model put with ``impl``."""

    def __init__(self, sys, impl: str = "jax", naconmax: int = 16384, njmax: int = 256):
        from mujoco import mjx
        self.impl = check_impl(impl)
        self.mj = mj_model_of(sys)
        self.model = mjx.put_model(self.mj, impl=impl)
        self._warp_sizes = dict(naconmax=naconmax, njmax=njmax)

    def data(self):
        """Fresh simulation data of one world for the model, in the implementation's own form."""
        from mujoco import mjx
        if self.impl == "warp":
            return mjx.make_data(self.mj, impl="warp", **self._warp_sizes)
        return mjx.make_data(self.model)

    def init(self, sys, q, qd, act=None, ctrl=None, unused_debug=False):
        from mujoco import mjx
        data = self.data().replace(qpos=q, qvel=qd)
        if act is not None:
            data = data.replace(act=act)
        if ctrl is not None:
            data = data.replace(ctrl=ctrl)
        return self._state(sys, mjx.forward(self.model, data))

    def step(self, sys, state, act, unused_debug=False):
        from mujoco import mjx
        data = mjx.step(self.model, self._data_of(state).replace(ctrl=act))
        return self._state(sys, data)

    @staticmethod
    def _data_of(state):
        """The MJX data inside a Brax pipeline state (its Brax-only fields dropped)."""
        from mujoco import mjx
        names = [f.name for f in dataclasses.fields(mjx.Data)]
        return mjx.Data(**{n: getattr(state, n) for n in names})

    @staticmethod
    def _state(sys, data):
        """Brax's pipeline state from MJX data: link transforms and motions of bodies 1.. (the world is body 0)
        and the joint coordinates, as ``brax.mjx.pipeline`` computes them. Contacts are not carried (None): no task
        jerl wraps reads them from the pipeline state."""
        from brax.base import Motion, Transform
        from brax.mjx.base import State
        x = Transform(pos=data.xpos[1:], rot=data.xquat[1:])
        cvel = Motion(vel=data.cvel[1:, 3:], ang=data.cvel[1:, :3])
        offset = Transform.create(pos=data.xpos[1:, :] - data.subtree_com[jax.numpy.asarray(sys.body_rootid)[1:]])
        xd = offset.vmap().do(cvel)
        fields = {f.name: getattr(data, f.name) for f in dataclasses.fields(type(data))}
        return State(q=data.qpos, qd=data.qvel, x=x, xd=xd, contact=None, **fields)
