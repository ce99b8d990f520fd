"""Brax locomotion tasks behind jerl's ``Env`` protocol, plus jerl's own MJX swimmer (``envs.swimmer``).

brax and mujoco are imported inside the factories: importing them costs seconds, and ``import envs`` must not.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import Env, EnvSpec
from envs.options import check_backend, check_episode_length
from envs.registry import register

BRAX_TASKS = ("ant", "humanoid", "walker2d", "hopper", "halfcheetah")


def _float32_metrics(metrics: dict) -> dict:
    return {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}


class BraxEnv(Env):
    """``inner`` is the Brax ``State``; ``terminated`` is Brax's ``done`` (unhealthy), never the time limit,
    because the Brax env is used bare, without Brax's EpisodeWrapper/AutoResetWrapper."""

    def __init__(self, name: str, backend: str = "mjx", episode_length: int = 1000, impl: str = "jax", **kwargs):
        check_backend(backend)
        episode_length = check_episode_length(episode_length)
        from envs.mjx_pipeline import check_impl
        if check_impl(impl) != "jax" and backend != "mjx":
            raise ValueError(f"impl={impl!r} is an implementation of MJX: it needs backend 'mjx', got {backend!r}")
        from brax import envs as brax_envs

        self.brax_env = brax_envs.get_environment(name, backend=backend, **kwargs)
        if impl != "jax":
            # MJX's Warp implementation behind Brax's task code (envs.mjx_pipeline says why it is swapped in).
            from envs.mjx_pipeline import Pipeline
            self.brax_env._pipeline = Pipeline(self.brax_env.sys, impl)
        # Brax's own observation_size runs a full eager reset; shape inference only needs a trace.
        obs = jax.eval_shape(self.brax_env.reset, jax.random.PRNGKey(0)).obs
        self.spec = EnvSpec(name, tuple(obs.shape), self.brax_env.action_size, episode_length)

    def _reset(self, key):
        s = self.brax_env.reset(key)
        return s, s.obs, _float32_metrics(s.metrics)

    def _step(self, inner, action):
        # Brax's step calls ``state.metrics.update(...)``: copy the dict so an eagerly held old state is not mutated.
        s = self.brax_env.step(inner.replace(metrics=dict(inner.metrics)), action)
        return s, s.obs, s.reward, jnp.asarray(s.done) > 0.5, _float32_metrics(s.metrics)


def _brax_factory(name: str):
    def factory(**options) -> Env:
        return BraxEnv(name, **options)
    return factory


for _name in BRAX_TASKS:
    register(_name)(_brax_factory(_name))


@register("swimmer")
def _swimmer(**options) -> Env:
    from envs.swimmer import Swimmer
    return Swimmer(**options)
