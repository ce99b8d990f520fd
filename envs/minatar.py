"""MinAtar (Young & Tian 2019) through gymnax's JAX port, behind jerl's ``Env`` protocol.

Tasks: ``breakout``, ``asterix``, ``freeway``, ``space-invaders``. Observations are float32 ``[10, 10, C]``
(C = 4, 4, 7, 6), actions are integers in ``[0, n_actions)``.

Where gymnax's defaults differ from the original MinAtar (github.com/kenjyoung/MinAtar, ``minatar.Environment``)
the original's are restored:

* **Sticky actions**, probability 0.1 (``sticky_prob``): with that probability the previous *executed* action is
  repeated instead of the chosen one, as ``Environment.act`` does. gymnax has no sticky actions. The previous
  action is 0 (no-op) at every reset: the original keeps it across episodes, but jerl starts every episode from
  ``reset(key)`` alone, and 0 is also the original's value at the start of a run.
* **Action set**: the full set of 6 actions (``action_set="full"``): ``Environment.num_actions()`` is 6, the
  reference DQN (``examples/dqn.py``) uses it, and the README says the published results use the full set.
  gymnax defaults to each game's minimal set; ``action_set="minimal"`` gives that (MinAtar's gym ``-v1`` ids).
* **Difficulty ramping** on (``ramping=True``, Asterix and Space Invaders; Breakout and Freeway have none), as
  the original's ``difficulty_ramping=True``.
* **Time limits**: Freeway ends after 2500 steps, and, as in the original, that end is a *terminal* state (the
  game's own timer; gymnax 1.0.1 reports it as truncation). The other games have no time limit in the original;
  gymnax cuts them at 1000 steps, which a good agent reaches (a Space Invaders or Breakout return of 100 takes a
  few thousand steps). jerl needs a finite ``episode_length`` (rollout buffers are sized by it), so these games
  are cut at 10,000 steps, far beyond typical DQN-level episodes, and the cut is a *truncation* (bootstrapped).
  ``timeout_terminates`` switches either behaviour.

The stochastic games (Asterix spawns, Freeway car speeds, Breakout's start side) and the sticky-action coin draw
from a PRNG key carried in ``inner``, since jerl's ``Env`` has no auto-reset and ``step`` takes no key.

gymnax is imported inside the factory, so ``import envs.minatar`` (which registers the tasks) stays cheap.
"""
from __future__ import annotations

import numbers
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import Env, EnvSpec
from envs.options import check_episode_length
from envs.registry import register

STICKY_PROB = 0.1                       # minatar.Environment(sticky_action_prob=0.1)
FULL_ACTIONS = 6                        # minatar.Environment.num_actions()
DEFAULT_EPISODE_LENGTH = 10_000         # no limit in the original; see the module docstring
FREEWAY_TIME_LIMIT = 2500               # minatar/environments/freeway.py: time_limit

# name -> (gymnax class name, channels, minimal action count, default episode length, timer is terminal)
GAMES = {
    "breakout": ("MinBreakout", 4, 3, DEFAULT_EPISODE_LENGTH, False),
    "asterix": ("MinAsterix", 4, 5, DEFAULT_EPISODE_LENGTH, False),
    "freeway": ("MinFreeway", 7, 3, FREEWAY_TIME_LIMIT, True),
    "space-invaders": ("MinSpaceInvaders", 6, 4, DEFAULT_EPISODE_LENGTH, False),
}
ACTION_SETS = ("full", "minimal")
OPTIONS = ("sticky_prob", "action_set", "ramping", "episode_length", "timeout_terminates")


@struct.dataclass
class MinAtarInner:
    game: Any                 # gymnax's EnvState for the game
    key: jax.Array            # PRNG key for the game's randomness and the sticky-action coin
    last_action: jax.Array    # int32: the action executed at the previous step (0 after reset)


def _check_bool(name, value) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def check_sticky_prob(p) -> float:
    if isinstance(p, bool) or not isinstance(p, numbers.Real) or not 0.0 <= p <= 1.0:
        raise ValueError(f"sticky_prob must be a number in [0, 1], got {p!r}")
    return float(p)


def sticky_action(key, action, last_action, prob):
    """The action MinAtar executes: ``last_action`` with probability ``prob``, else ``action``."""
    repeat = jax.random.uniform(key) < prob
    return jnp.where(repeat, last_action, action).astype(jnp.int32)


class MinAtar(Env):
    def __init__(self, game: str, sticky_prob: float = STICKY_PROB, action_set: str = "full",
                 ramping: bool = True, episode_length: int | None = None, timeout_terminates: bool | None = None):
        if game not in GAMES:
            raise ValueError(f"game must be one of {', '.join(GAMES)}, got {game!r}")
        cls_name, channels, n_minimal, default_length, default_terminal = GAMES[game]
        self.sticky_prob = check_sticky_prob(sticky_prob)
        if action_set not in ACTION_SETS:
            raise ValueError(f"action_set must be one of {', '.join(ACTION_SETS)}, got {action_set!r}")
        self.ramping = _check_bool("ramping", ramping)
        episode_length = check_episode_length(default_length if episode_length is None else episode_length)
        self.timeout_terminates = default_terminal if timeout_terminates is None else \
            _check_bool("timeout_terminates", timeout_terminates)

        from gymnax.environments import minatar as gx

        self.game = game
        self.gx_env = getattr(gx, cls_name)(use_minimal_action_set=(action_set == "minimal"))
        params = self.gx_env.default_params
        if hasattr(params, "ramping"):                     # Asterix keeps the flag in its params
            params = params.replace(ramping=self.ramping)
        self.gx_params = params
        n_actions = FULL_ACTIONS if action_set == "full" else n_minimal
        assert self.gx_env.num_actions == n_actions, (game, action_set, self.gx_env.num_actions)
        # gymnax gives the 0/1 planes as float32; stored as uint8 they take a quarter of the replay memory
        self.spec = EnvSpec(game, (10, 10, channels), n_actions, episode_length, discrete=True,
                            observation_storage="uint8")

    def _reset(self, key):
        k_game, k_carry = jax.random.split(key)
        obs, game = self.gx_env.reset_env(k_game, self.gx_params)
        if hasattr(game, "ramping"):                       # Space Invaders keeps it in its state
            game = game.replace(ramping=jnp.asarray(self.ramping))
        inner = MinAtarInner(game=game, key=k_carry, last_action=jnp.zeros((), jnp.int32))
        return inner, obs, {}

    def _step(self, inner: MinAtarInner, action):
        key, k_sticky, k_game = jax.random.split(inner.key, 3)
        action = jnp.clip(jnp.asarray(action, jnp.int32).reshape(()), 0, self.spec.action_size - 1)
        executed = sticky_action(k_sticky, action, inner.last_action, self.sticky_prob)
        obs, game, reward, terminated, _ = self.gx_env.step_env(k_game, inner.game, executed, self.gx_params)
        # gymnax counts steps in ``time`` (0 after reset); the time limit itself lives in jerl's Env base, which
        # marks it as truncation unless the game's timer is terminal (Freeway, as in the original).
        if self.timeout_terminates:
            terminated = jnp.logical_or(terminated, game.time >= self.spec.episode_length)
        inner = MinAtarInner(game=game, key=key, last_action=executed)
        return inner, obs, reward, terminated, {}


def _factory(game: str):
    def factory(**options) -> Env:
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for env {game!r}: "
                             f"options are {', '.join(OPTIONS)}")
        return MinAtar(game, **options)
    return factory


for _game in GAMES:
    register(_game)(_factory(_game))
