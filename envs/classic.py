"""Small pure-JAX tasks: they compile in well under a second, so algorithm tests can run them on a CPU."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import Env, EnvSpec
from envs.options import check_episode_length
from envs.registry import register


def angle_normalize(x):
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


class Pendulum(Env):
    """Gym Pendulum-v1, formula for formula; ``inner`` is ``[theta, theta_dot]``."""

    G, M, L, DT = 10.0, 1.0, 1.0, 0.05
    MAX_SPEED, MAX_TORQUE = 8.0, 2.0

    def __init__(self, episode_length: int = 200):
        self.spec = EnvSpec("pendulum", (3,), 1, check_episode_length(episode_length))

    @staticmethod
    def _obs(inner):
        th, thdot = inner
        return jnp.stack([jnp.cos(th), jnp.sin(th), thdot])

    def _reset(self, key):
        inner = jax.random.uniform(key, (2,), minval=jnp.array([-jnp.pi, -1.0]), maxval=jnp.array([jnp.pi, 1.0]))
        return inner, self._obs(inner), {}

    def _step(self, inner, action):
        th, thdot = inner
        # Actions live in [-1, 1] like every other jerl task; Gym's torque box is [-2, 2].
        u = self.MAX_TORQUE * action[0]
        # Gym charges the cost on the state *before* the update.
        cost = angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2
        g, m, l, dt = self.G, self.M, self.L, self.DT
        thdot = thdot + (3 * g / (2 * l) * jnp.sin(th) + 3.0 / (m * l ** 2) * u) * dt
        thdot = jnp.clip(thdot, -self.MAX_SPEED, self.MAX_SPEED)
        th = th + thdot * dt
        inner = jnp.stack([th, thdot])
        return inner, self._obs(inner), -cost, False, {}


class Point(Env):
    """2-D point mass reaching a fixed goal; the +10 bonus on arrival makes learning show up clearly in returns.

    ``inner`` is the position ``p``.
    """

    GOAL = (0.5, 0.5)
    START = (-0.5, -0.5)
    GOAL_RADIUS = 0.1
    BONUS = 10.0

    def __init__(self, episode_length: int = 50):
        self.spec = EnvSpec("point", (4,), 2, check_episode_length(episode_length))

    def _obs(self, p):
        return jnp.concatenate([p, jnp.asarray(self.GOAL) - p])

    def _info(self, p):
        return {"distance": jnp.linalg.norm(jnp.asarray(self.GOAL) - p)}

    def _reset(self, key):
        p = jnp.asarray(self.START) + jax.random.uniform(key, (2,), minval=-0.1, maxval=0.1)
        return p, self._obs(p), self._info(p)

    def _step(self, p, action):
        p = jnp.clip(p + 0.1 * action, -1.0, 1.0)
        info = self._info(p)
        reached = info["distance"] < self.GOAL_RADIUS
        reward = -info["distance"] + self.BONUS * reached
        return p, self._obs(p), reward, reached, info


@register("pendulum")
def _pendulum(**options) -> Env:
    return Pendulum(**options)


@register("point")
def _point(**options) -> Env:
    return Point(**options)
