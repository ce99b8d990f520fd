"""Gym Swimmer-v4 on MJX, with jerl's own MJCF (``assets/swimmer.xml``).

Brax's swimmer only runs on its ``generalized`` backend (and breaks with numpy 2), so this one drives
``mujoco.mjx`` directly: the MJX JAX implementation has the RK4 integrator and the inertia-box fluid model
(viscosity + density passive forces) that the swimmer depends on.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from envs.base import Env, EnvSpec
from envs.options import check_backend, check_episode_length

XML = Path(__file__).parent / "assets" / "swimmer.xml"
FRAME_SKIP = 4


class Swimmer(Env):
    """``inner`` is the ``mjx.Data``.  Never terminates: only the time limit ends an episode."""

    def __init__(self, episode_length: int = 1000, backend: str = "mjx", forward_reward_weight: float = 1.0,
                 ctrl_cost_weight: float = 1e-4, reset_noise_scale: float = 0.1):
        # ``backend`` is accepted so one locomotion config can name it for every task; only MJX exists here.
        check_backend(backend, allowed=("mjx",))
        episode_length = check_episode_length(episode_length)
        mj_model = mujoco.MjModel.from_xml_path(str(XML))
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model)
        self._init_qpos = jnp.asarray(mj_model.qpos0, jnp.float32)
        self.dt = mj_model.opt.timestep * FRAME_SKIP
        self.forward_reward_weight = forward_reward_weight
        self.ctrl_cost_weight = ctrl_cost_weight
        self.reset_noise_scale = reset_noise_scale
        # Gym drops the (x, y) root position from the observation: the task is translation invariant.
        self.spec = EnvSpec("swimmer", (mj_model.nq - 2 + mj_model.nv,), mj_model.nu, episode_length)

    def _obs(self, d):
        return jnp.concatenate([d.qpos[2:], d.qvel])

    def _reset(self, key):
        kq, kv = jax.random.split(key)
        nq, nv, s = self.model.nq, self.model.nv, self.reset_noise_scale
        qpos = self._init_qpos + jax.random.uniform(kq, (nq,), minval=-s, maxval=s)
        qvel = jax.random.uniform(kv, (nv,), minval=-s, maxval=s)
        d = self._data0.replace(qpos=qpos, qvel=qvel)
        zero = jnp.zeros((), jnp.float32)
        info = {k: zero for k in ("x_position", "y_position", "x_velocity", "y_velocity", "reward_fwd", "reward_ctrl")}
        return d, self._obs(d), info

    def _step(self, d, action):
        xy_before = d.qpos[:2]
        d = jax.lax.scan(lambda d, _: (mjx.step(self.model, d), None), d.replace(ctrl=action), None, FRAME_SKIP)[0]
        xy = d.qpos[:2]
        velocity = (xy - xy_before) / self.dt
        forward = self.forward_reward_weight * velocity[0]
        ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(action))
        info = {"x_position": xy[0], "y_position": xy[1], "x_velocity": velocity[0], "y_velocity": velocity[1],
                "reward_fwd": forward, "reward_ctrl": -ctrl_cost}
        return d, self._obs(d), forward - ctrl_cost, False, info
