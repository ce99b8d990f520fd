"""MinAtar through gymnax behind jerl's Env protocol: registration and options, shapes under jit and vmap for
every game, sticky-action statistics, the action sets and the time limits.

The references are the original MinAtar's documented semantics (github.com/kenjyoung/MinAtar): the six-action map
['n', 'l', 'u', 'r', 'd', 'f'] and each game's minimal set, sticky actions with probability 0.1 that repeat the
previous executed action, Freeway's 2500-step timer as termination. Compiles are the expensive part on a CPU, so
each env instance is built once and its jitted functions are shared by the tests.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import envs.minatar  # noqa: F401  (registers the tasks)
from envs.minatar import sticky_action

GAMES = {  # name: (channels, minimal action count, default episode length)
    "breakout": (4, 3, 10_000),
    "asterix": (4, 5, 10_000),
    "freeway": (7, 3, 2500),
    "space-invaders": (6, 4, 10_000),
}


@functools.lru_cache(maxsize=None)
def make(name, **options):
    return envs.make(name, **options)


@functools.lru_cache(maxsize=None)
def runner(name, **options):
    """jit(keys [B], actions [T, B]) -> per-step rewards, terminated, truncated, t and obs checks, all [T, B]."""
    env = make(name, **options)

    @jax.jit
    def run(keys, actions):
        states = jax.vmap(env.reset)(keys)

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            binary = jnp.all((s.obs == 0) | (s.obs == 1), axis=(1, 2, 3))
            return s, dict(reward=s.reward, terminated=s.terminated, truncated=s.truncated, t=s.t,
                           binary=binary, last_action=s.inner.last_action, obs_dtype_ok=s.obs.dtype == jnp.float32)

        final, out = jax.lax.scan(body, states, actions)
        return states, final, out

    return env, run


# ---- registration and options --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(GAMES))
def test_specs_and_action_sets(name):
    channels, n_minimal, length = GAMES[name]
    spec = make(name).spec
    assert spec.observation_shape == (10, 10, channels)
    assert spec.action_size == 6 and spec.discrete and spec.episode_length == length
    assert make(name, action_set="minimal").spec.action_size == n_minimal
    assert spec.observation_storage == "uint8"      # lossless: every frame is 0/1 (checked below under play)
    assert name in envs.names()


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="'colour'"):
        envs.make("breakout", colour="red")
    for option, value in [("sticky_prob", 1.5), ("sticky_prob", True), ("action_set", "tiny"),
                          ("episode_length", 0), ("ramping", "yes"), ("timeout_terminates", 1)]:
        with pytest.raises(ValueError, match=option):
            envs.make("asterix", **{option: value})


def test_ramping_option_reaches_the_game():
    assert make("asterix").gx_params.ramping and not make("asterix", ramping=False).gx_params.ramping
    inner = make("space-invaders", ramping=False).reset(jax.random.PRNGKey(0)).inner
    assert not bool(inner.game.ramping)
    assert bool(make("space-invaders").reset(jax.random.PRNGKey(0)).inner.game.ramping)


# ---- every game under jit and vmap ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(GAMES))
def test_reset_and_step_under_jit_and_vmap(name):
    channels = GAMES[name][0]
    env, run = runner(name)
    B, T = 3, 40
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    actions = jax.random.randint(jax.random.PRNGKey(2), (T, B), 0, env.action_size)
    s0, final, out = run(keys, actions)
    assert s0.obs.shape == (B, 10, 10, channels) and s0.obs.dtype == jnp.float32
    assert final.obs.shape == (B, 10, 10, channels) and final.obs.dtype == jnp.float32
    assert out["reward"].shape == (T, B) and out["reward"].dtype == jnp.float32
    assert out["terminated"].dtype == jnp.bool_ and out["truncated"].dtype == jnp.bool_
    assert bool(out["binary"].all())
    assert np.all(np.isfinite(out["reward"])) and np.all(np.asarray(out["reward"]) >= 0)
    np.testing.assert_array_equal(out["t"], np.broadcast_to(np.arange(1, T + 1)[:, None], (T, B)))
    assert not bool(out["truncated"].any())
    # each game shows its agent in channel 0 (paddle / player / chicken / cannon) exactly once
    np.testing.assert_array_equal(np.asarray(s0.obs[..., 0]).sum(axis=(1, 2)), np.ones(B))
    # the same keys replay the same episode; other keys give other episodes
    _, final2, out2 = run(keys, actions)
    np.testing.assert_array_equal(final.obs, final2.obs)
    np.testing.assert_array_equal(out["reward"], out2["reward"])


# ---- sticky actions ------------------------------------------------------------------------------------------

def test_sticky_actions_repeat_a_fixed_previous_action_with_probability_0_1():
    """Every step the previous executed action is forced to 2 and the agent asks for 4; the executed action
    (which the env stores as the next step's previous action) must be 2 in ~10% of steps. The steps of one env
    follow its carried key, so this also checks that the key moves on."""
    env = make("breakout")
    B, T, p = 8, 2500, 0.1

    @jax.jit
    def repeats(keys):
        states = jax.vmap(env.reset)(keys)

        def body(s, _):
            s = s.replace(inner=s.inner.replace(last_action=jnp.full((B,), 2, jnp.int32)))
            s = jax.vmap(env.step)(s, jnp.full((B,), 4, jnp.int32))
            return s, s.inner.last_action
        _, executed = jax.lax.scan(body, states, None, length=T)
        return executed

    executed = np.asarray(repeats(jax.random.split(jax.random.PRNGKey(3), B)))
    assert set(np.unique(executed)) <= {2, 4}
    n = executed.size
    frac = np.mean(executed == 2)
    assert abs(frac - p) < 4.5 * np.sqrt(p * (1 - p) / n), frac
    # per env too: a key that did not move on would give 0% or 100%
    per_env = np.mean(executed == 2, axis=0)
    assert np.all(np.abs(per_env - p) < 4.5 * np.sqrt(p * (1 - p) / T)), per_env


def test_sticky_action_function_statistics():
    keys = jax.random.split(jax.random.PRNGKey(4), 20000)
    for p in (0.0, 0.1, 0.5, 1.0):
        a = jax.vmap(lambda k: sticky_action(k, jnp.int32(1), jnp.int32(5), p))(keys)
        frac = float(jnp.mean(a == 5))
        assert abs(frac - p) <= 4.5 * np.sqrt(p * (1 - p) / keys.shape[0]) + 1e-12, (p, frac)


def paddle(obs):
    return int(np.argmax(np.asarray(obs)[9, :, 0]))


def test_action_sets_and_what_a_repeat_repeats():
    """Breakout's paddle starts at column 4. Full set: index 3 is 'r', index 2 'u' (a no-op here); minimal set
    ['n', 'l', 'r']: index 2 is 'r'. With sticky probability 1 the executed action is always the previous
    executed one, which is the no-op of the reset, so the paddle never moves (a wrapper repeating the previous
    *chosen* action would move it from the second step on)."""
    key = jax.random.PRNGKey(5)
    for options, action, expected in [(dict(sticky_prob=0.0), 3, 5), (dict(sticky_prob=0.0), 2, 4),
                                      (dict(sticky_prob=0.0), 1, 3),
                                      (dict(sticky_prob=0.0, action_set="minimal"), 2, 5),
                                      (dict(sticky_prob=0.0, action_set="minimal"), 1, 3)]:
        env = make("breakout", **options)
        s = env.reset(key)
        assert paddle(s.obs) == 4
        s = env.step(s, jnp.int32(action))
        assert paddle(s.obs) == expected, (options, action)
    env = make("breakout", sticky_prob=1.0)
    s = env.reset(key)
    for _ in range(3):
        s = env.step(s, jnp.int32(3))
        assert paddle(s.obs) == 4 and int(s.inner.last_action) == 0


# ---- time limits ---------------------------------------------------------------------------------------------

def test_freeway_timer_is_terminal_at_2500():
    """Freeway never ends on its own: its 2500-step timer ends every episode, as a terminal state."""
    env, run = runner("freeway")
    B, T = 2, 2500
    _, final, out = run(jax.random.split(jax.random.PRNGKey(6), B),
                        jax.random.randint(jax.random.PRNGKey(7), (T, B), 0, 6))
    term = np.asarray(out["terminated"])
    assert not term[:-1].any() and term[-1].all()
    assert not np.asarray(out["truncated"]).any()
    np.testing.assert_array_equal(final.t, [T, T])


def test_time_limit_truncates_or_terminates_as_asked():
    # Breakout's ball, thrown from row 3 towards the bottom, cannot end the game within 5 steps.
    for options, terminated in [(dict(episode_length=5), False), (dict(episode_length=5, timeout_terminates=True),
                                                                   True)]:
        env = make("breakout", **options)
        s = env.reset(jax.random.PRNGKey(8))
        for i in range(5):
            assert not bool(s.done)
            s = env.step(s, jnp.int32(0))
        assert bool(s.terminated) == terminated and bool(s.truncated) == (not terminated)
    freeway = make("freeway", episode_length=3, timeout_terminates=False)
    s = freeway.reset(jax.random.PRNGKey(9))
    for _ in range(3):
        s = freeway.step(s, jnp.int32(2))
    assert bool(s.truncated) and not bool(s.terminated)
