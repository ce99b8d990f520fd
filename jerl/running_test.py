"""Greedy tests played window by window beside persistent explorers (``Config.persistent_tests``).

A frame-driven learner (TD3, SAC or DQN with ``explore_window``) plays a window of a few dozen steps a generation.
A synchronous greedy test makes its generation last a whole episode instead: in session 35's TD3 run on Ant Maze
(8 explorers, windows of 50, a test every 25 windows) the tests were 95,000 of the run's 220,000 sequential steps.
Here a test's episodes go on in the rollout's test slots, ``explore_window`` steps a generation, played by a copy of
the actor taken when the test began (with the shared architecture, of the representation it is a head on too),
so a window costs what it would without tests. The episodes start from the
resets that a synchronous test in the same generation would have drawn, and are played by the same greedy actor,
so where an env's step does not depend on its batch neighbours they are the same episodes
(``tests/test_algorithm.py`` checks on the CPU that each test's mean return is the synchronous test's to 1e-5,
and that no training number changes).

The test's metrics come on the row of the generation in which its last episode ended, with ``rl_test_frames``
naming the row of the generation it began in (the frames a synchronous test would have been logged at);
``jerl.scores`` and the reports read them there. A test still going when the run reaches its frames is dropped
(nothing of it is logged): with windows of W steps, one begun fewer than episode / W generations before the end
may not finish. With Ant's 1,000 steps, windows of 50 and a test every 25 windows the last one ends in time;
MinAtar's DQN lines (10,000 steps, windows of 100, a test every 50) lose theirs when its greedy episode lasts
more than 5,000 steps, so their curves can end on an earlier test (``final.json``'s greedy evaluation is made at
the end regardless).
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jerl.rollout import Carried


@struct.dataclass
class RunningTest:
    policy: jax.Array       # [genome] the actor as it was when the test began
    shared: Any             # the learner's shared representation then (the shared architecture's genome is
                            # only a head on it; () for the private one)
    carried: Carried        # [n] where the test's episodes stand, and their returns so far
    running: jax.Array      # [n] bool: the episode goes on
    returns: jax.Array      # [n] the return of each episode that has ended
    success: jax.Array      # [n] bool: the episode reached the goal at some step
    distance: jax.Array     # [n] the distance to the goal after its last step (NaN where the task has none)
    frames: jax.Array       # int32: the frames on the row of the generation the test began in


def idle(env, genome_size: int, n: int, shared) -> RunningTest:
    """No test under way (the states and ``shared``, a representation of the right shape, are placeholders: a
    slot that is not running plays no step)."""
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    return RunningTest(policy=jnp.zeros((genome_size,)), shared=shared,
                       carried=Carried(states=states, returns=jnp.zeros((n,))),
                       running=jnp.zeros((n,), bool), returns=jnp.zeros((n,)), success=jnp.zeros((n,), bool),
                       distance=jnp.full((n,), jnp.nan), frames=jnp.zeros((), jnp.int32))


def begin(test: RunningTest, start, policy: jax.Array, shared) -> RunningTest:
    """Where ``start`` (traced bool), a new test of ``policy`` on ``shared``; otherwise ``test`` as it is. A new
    test's episodes start from the rollout's own resets of its slots (``rollout(..., carried_fresh=...)``), the
    ones a synchronous test would play from."""
    pick = lambda new, old: jnp.where(jnp.reshape(start, (1,) * jnp.ndim(old)), new, old)
    return test.replace(
        policy=pick(policy, test.policy), shared=jax.tree.map(pick, shared, test.shared),
        running=pick(jnp.ones_like(test.running), test.running),
        returns=pick(jnp.zeros_like(test.returns), test.returns),
        success=pick(jnp.zeros_like(test.success), test.success),
        distance=pick(jnp.full_like(test.distance, jnp.nan), test.distance))


def advance(test: RunningTest, traj, members: slice, start, row_frames) -> tuple[RunningTest, jax.Array]:
    """The test after this generation's window of its episodes (``members`` of ``traj``), and whether its last
    episode ended in it (its metrics are due on this generation's row)."""
    ended = test.running & traj.ended[members]
    running = test.running & jnp.logical_not(traj.ended[members])
    after = test.replace(
        carried=Carried.at_end(traj, members), running=running,
        returns=jnp.where(ended, traj.completed_return[members], test.returns),
        success=test.success | (test.running & traj.success[members]),
        distance=jnp.where(ended, traj.final_distance[members], test.distance),
        frames=jnp.where(start, row_frames, test.frames))
    return after, jnp.any(test.running) & jnp.logical_not(jnp.any(running))


def metrics(test: RunningTest, done, goal_info, prefix: str = "rl_test") -> dict:
    """The finished test's mean return (and, on goal-reaching tasks, success rate and final distance) and the
    frames of the row it tests; NaN on the rows of generations where no test finished."""
    out = {f"{prefix}_return": test.returns.mean(), f"{prefix}_frames": test.frames.astype(jnp.float32)}
    if "success" in goal_info:
        out[f"{prefix}_success"] = test.success.mean(dtype=jnp.float32)
    if "distance" in goal_info:
        out[f"{prefix}_distance"] = test.distance.mean()
    return {k: jnp.where(done, v, jnp.nan) for k, v in out.items()}
