"""Conformance of every registered env to ``envs.base``, plus task-specific checks.

Brax envs compile in 10-35 s on a CPU, so each env gets ONE jitted program (vmapped reset + a 3-step scan)
whose outputs every conformance test reads from a cache.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.classic import angle_normalize

T = 3  # steps per rollout == episode_length, so the last step must truncate


@functools.lru_cache(maxsize=None)
def rollout(name: str):
    """Batch of 4: rows 0 and 1 share a key and in-bounds actions (determinism), row 2 has another key
    (keys matter), row 3 has row 0's key with the actions scaled by 10 (clipping must make it equal row 0)."""
    env = envs.make(name, episode_length=T)
    a = jax.random.uniform(jax.random.PRNGKey(7), (T, env.action_size), minval=-1.0, maxval=1.0)
    clipped = jnp.clip(10 * a, env.spec.action_low, env.spec.action_high)
    actions = jnp.stack([clipped, clipped, clipped, 10 * a])
    k0, k1 = jax.random.split(jax.random.PRNGKey(0))
    keys = jnp.stack([k0, k0, k1, k0])

    def one(key, acts):
        s0 = env.reset(key)

        def body(s, act):
            s = env.step(s, act)
            return s, (s.obs, s.reward, s.terminated, s.truncated, s.t, s.info)

        return s0, jax.lax.scan(body, s0, acts)[1]

    s0, (obs, rew, term, trunc, t, info) = jax.jit(jax.vmap(one))(keys, actions)
    return env, jax.device_get(dict(s0=s0, obs=obs, rew=rew, term=term, trunc=trunc, t=t, info=info))


# Continuous-control tasks; MinAtar's discrete games have their own tests (tests/test_minatar.py).
DISCRETE = {"breakout", "asterix", "freeway", "space-invaders"}
# The Meta-World tasks are listed everywhere but built only where the metaworld package (their XMLs) is installed
# (CI installs it: .ci/run). They are one class over eight XMLs and reward functions: tests/test_metaworld_port.py
# runs the generic conformance below on one of them (push-back) and every task's own reset, step, frame stacking,
# reward range and info keys, each in a process with XLA flags that make Meta-World 3.5x cheaper on a CPU.
METAWORLD = {n for n in envs.names() if n.startswith("metaworld-")}
NAMES = [n for n in envs.names() if n not in DISCRETE and n not in METAWORLD]


def test_registry_lists_all_tasks():
    assert set(envs.names()) - DISCRETE - METAWORLD == {
        "ant", "halfcheetah", "hopper", "humanoid", "walker2d", "swimmer", "pendulum", "point", "trap-maze",
        "wall-task", "large-maze", "ant-maze"}
    assert DISCRETE <= set(envs.names()) and "metaworld-push-back" in METAWORLD


@pytest.mark.parametrize("name", NAMES)
def test_conformance(name):
    env, r = rollout(name)
    spec = env.spec
    assert spec.name == name and spec.episode_length == T and not spec.discrete
    s0 = r["s0"]
    assert s0.obs.shape == (4, *spec.observation_shape) and s0.obs.dtype == np.float32
    assert s0.reward.dtype == np.float32 and not s0.reward.any()
    assert s0.terminated.dtype == bool and s0.truncated.dtype == bool and not s0.done.any()
    assert s0.t.dtype == np.int32 and not s0.t.any()
    assert r["obs"].shape == (4, T, *spec.observation_shape) and r["obs"].dtype == np.float32
    assert np.isfinite(r["obs"]).all() and np.isfinite(r["rew"]).all()
    assert r["rew"].shape == (4, T) and r["rew"].dtype == np.float32
    assert r["term"].dtype == bool and r["trunc"].dtype == bool
    np.testing.assert_array_equal(r["t"], np.broadcast_to(np.arange(1, T + 1, dtype=np.int32), (4, T)))
    # info: same keys after reset and step, float32 scalars (so a rollout can stack them).
    assert set(r["info"]) == set(s0.info)
    for k, v in r["info"].items():
        assert v.shape == (4, T) and v.dtype == np.float32, k
        assert s0.info[k].shape == (4,) and s0.info[k].dtype == np.float32, k


@pytest.mark.parametrize("name", NAMES)
def test_determinism_and_key_dependence(name):
    _, r = rollout(name)
    np.testing.assert_array_equal(r["s0"].obs[0], r["s0"].obs[1])
    np.testing.assert_array_equal(r["obs"][0, 1], r["obs"][1, 1])  # after 2 steps
    assert not np.array_equal(r["s0"].obs[0], r["s0"].obs[2])


@pytest.mark.parametrize("name", NAMES)
def test_truncation_at_episode_length(name):
    _, r = rollout(name)
    term, trunc = r["term"], r["trunc"]
    assert not trunc[:, :-1].any()
    np.testing.assert_array_equal(trunc[:, -1], ~term[:, -1])
    assert not (term & trunc).any()


@pytest.mark.parametrize("name", NAMES)
def test_actions_are_clipped(name):
    _, r = rollout(name)
    np.testing.assert_array_equal(r["obs"][3], r["obs"][0])
    np.testing.assert_array_equal(r["rew"][3], r["rew"][0])


def test_pendulum_matches_gym_formulas():
    env = envs.make("pendulum")
    step = jax.jit(env.step)
    s = env.reset(jax.random.PRNGKey(0))
    for th, thdot, a in [(1.0, 0.5, 0.3), (4.0, -7.9, -1.0), (-2.5, 7.5, 1.0)]:
        nxt = step(s.replace(inner=jnp.array([th, thdot], jnp.float32)), jnp.array([a], jnp.float32))
        u = 2.0 * a
        cost = (((th + np.pi) % (2 * np.pi)) - np.pi) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2
        new_thdot = np.clip(thdot + (3 * 10.0 / 2 * np.sin(th) + 3.0 * u) * 0.05, -8.0, 8.0)
        new_th = th + new_thdot * 0.05
        np.testing.assert_allclose(nxt.reward, -cost, rtol=1e-5)
        np.testing.assert_allclose(nxt.obs, [np.cos(new_th), np.sin(new_th), new_thdot], rtol=1e-5, atol=1e-6)
        assert not nxt.terminated
    assert env.spec.episode_length == 200 and env.spec.observation_shape == (3,)
    np.testing.assert_allclose(angle_normalize(jnp.float32(3 * np.pi / 2)), -np.pi / 2, rtol=1e-6)


def test_pendulum_reset_ranges():
    env = envs.make("pendulum")
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 256))
    th = np.arctan2(s.obs[:, 1], s.obs[:, 0])
    assert np.abs(th).max() <= np.pi and np.abs(s.obs[:, 2]).max() <= 1.0
    assert np.abs(th).max() > 2.5 and np.abs(s.obs[:, 2]).max() > 0.8  # spans the ranges, not a point


def test_point_reward_and_termination():
    env = envs.make("point")
    assert env.spec.episode_length == 50 and env.spec.observation_shape == (4,)
    s = env.reset(jax.random.PRNGKey(0))
    assert np.abs(np.asarray(s.obs[:2]) + 0.5).max() <= 0.1
    step = jax.jit(env.step)

    def at(p, a):
        return step(s.replace(inner=jnp.array(p, jnp.float32)), jnp.array(a, jnp.float32))

    far = at([0.0, 0.0], [0.0, 0.0])
    np.testing.assert_allclose(far.reward, -np.sqrt(0.5), rtol=1e-6)
    np.testing.assert_allclose(far.obs, [0.0, 0.0, 0.5, 0.5])
    assert not far.terminated

    near = at([0.45, 0.45], [1.0, 1.0])  # lands on (0.55, 0.55), 0.07 from the goal
    np.testing.assert_allclose(near.reward, 10.0 - np.sqrt(2 * 0.05 ** 2), rtol=1e-5)
    assert near.terminated and not near.truncated

    wall = at([0.95, -0.95], [1.0, -1.0])
    np.testing.assert_allclose(wall.obs[:2], [1.0, -1.0])


def test_swimmer_obs_and_no_termination():
    env, r = rollout("swimmer")
    assert env.spec.observation_shape == (8,) and env.spec.action_size == 2
    assert envs.make("swimmer").spec.episode_length == 1000
    assert not r["term"].any()
    assert np.abs(r["s0"].obs).max() <= 0.1 + 1e-6  # reset noise is U(-0.1, 0.1) on qpos[2:] and qvel


def test_unknown_env_lists_valid_names():
    with pytest.raises(ValueError) as e:
        envs.make("nope")
    for name in set(envs.names()) - DISCRETE:
        assert name in str(e.value)


@pytest.mark.parametrize("name", ["ant", "swimmer"])
def test_bad_backend(name):
    with pytest.raises(ValueError, match="backend"):
        envs.make(name, backend="bogus")


def test_an_option_a_task_does_not_take_is_named():
    with pytest.raises(ValueError, match="env 'pendulum' has no option 'impl'"):
        envs.make("pendulum", impl="warp")


def test_bad_mjx_impl_names_the_option():
    with pytest.raises(ValueError, match="impl must be one of jax, warp, got 'bogus'"):
        envs.make("ant", impl="bogus")
    with pytest.raises(ValueError, match="needs backend 'mjx'"):
        envs.make("ant", impl="warp", backend="positional")


def test_mjx_pipeline_carries_braxs_solver_options_and_gives_braxs_steps():
    """The pipeline that puts MJX's other implementation behind Brax's task code, run with the JAX implementation,
    equals Brax's own pipeline bit for bit; and the MuJoCo model it puts on the device has the solver options Brax
    set on its System (Ant: Newton, 1 iteration, 4 line-search iterations, Euler damping off), not the XML's."""
    import mujoco
    from envs.mjx_pipeline import Pipeline, mj_model_of

    ours, brax_own = envs.make("ant"), envs.make("ant")
    mj = mj_model_of(ours.brax_env.sys)
    assert (mj.opt.solver, mj.opt.iterations, mj.opt.ls_iterations) == (mujoco.mjtSolver.mjSOL_NEWTON, 1, 4)
    assert mj.opt.disableflags == mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    assert ours.brax_env.sys.mj_model.opt.iterations != 1         # the XML's own value, which Brax overrides
    ours.brax_env._pipeline = Pipeline(ours.brax_env.sys, "jax")

    def play(env):
        def step(s, action):
            s = env.step(s, action)
            return s, (s.obs, s.reward, s.terminated, s.inner.pipeline_state.qpos)
        s = env.reset(jax.random.PRNGKey(3))
        return [s.obs, *jax.lax.scan(step, s, jnp.linspace(-0.3, 0.3, 3)[:, None] * jnp.ones((3, 8)))[1]]
    for a, b in zip(jax.jit(lambda: play(ours))(), jax.jit(lambda: play(brax_own))()):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("name", ["pendulum", "point", "hopper", "swimmer"])
def test_bad_episode_length(name):
    with pytest.raises(ValueError, match="episode_length"):
        envs.make(name, episode_length=0)
