"""ONE batched rollout engine: B policies in B environments, stepped together.

Full episodes, H-step surrogate windows and test episodes are the same code: each member has its own step
limit, and a member stops (is masked out) when its episode ends or its limit is reached. The loop is a
``lax.while_loop`` that stops as soon as no member is active, so a generation whose agents all fall over early
costs only as many sequential environment steps as its longest episode.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import Env


@struct.dataclass
class Trajectory:
    # per-step rows of the first R (``record``) members; obs in the env's observation_storage dtype where set
    obs: jax.Array          # [T, R, *obs]
    action: jax.Array       # [T, R, A]
    reward: jax.Array       # [T, R]
    next_obs: jax.Array     # [T, R, *obs]
    terminated: jax.Array   # [T, R] bool
    truncated: jax.Array    # [T, R] bool
    valid: jax.Array        # [T, R] bool: this transition happened (and counts as a frame)
    # per-member sums of all B members
    returns: jax.Array      # [B] undiscounted return over the valid steps
    discounted: jax.Array   # [B] sum_t gamma^t r_t over the valid steps
    length: jax.Array       # [B] int32 valid steps
    ended: jax.Array        # [B] bool: the episode terminated or was truncated inside the window (never for a
                            # restarting member: it plays on until its limit)
    completed: jax.Array    # [B] int32 episodes that ended inside the window
    completed_return: jax.Array  # [B] sum of those episodes' returns
    final_obs: jax.Array    # [B, *obs] the observation after the last valid step (s_H for a surrogate)
    success: jax.Array      # [B] bool: info["success"] was set on some valid step (False where the task has none)
    final_distance: jax.Array  # [B] info["distance"] (to the goal) after the last valid step (NaN where none)
    # where each member stands at the end: what a later rollout continues from (``Carried``)
    last_states: EnvState   # [B] env states after the last valid step (a restarting member's first state again
                            # if its episode ended on that step)
    open_return: jax.Array  # [B] return so far of the episode in progress at the end (0 if it just ended)

    def transitions(self, members: int, keep: jax.Array | None = None) -> tuple[dict, jax.Array]:
        """Rows [T*members, ...] of the first ``members`` members, and the mask of the rows that happened (and, with
        ``keep`` [members], belong to a member flagged there)."""
        flat = lambda x: x[:, :members].reshape((-1,) + x.shape[2:])
        rows = {"obs": flat(self.obs), "action": flat(self.action), "reward": flat(self.reward),
                "next_obs": flat(self.next_obs), "terminated": flat(self.terminated)}
        mask = self.valid[:, :members] if keep is None else self.valid[:, :members] & keep[None, :]
        return rows, mask.reshape(-1)

    def episode_return(self, members: slice) -> jax.Array:
        """Mean return of the episodes that ended inside the window among ``members``; the mean return so far of
        those members when none ended."""
        n, total = self.completed[members].sum(), self.completed_return[members].sum()
        return jnp.where(n > 0, total / jnp.maximum(n, 1), self.returns[members].mean())


@struct.dataclass
class Carried:
    """Episodes in progress that a rollout continues instead of starting afresh (persistent explorers: see
    ``Config.explore_window``): the env states and the returns so far of some consecutive members."""
    states: EnvState        # [k] where each member stands
    returns: jax.Array      # [k] the return of its episode so far (so an episode's return spans rollouts)

    @classmethod
    def at_end(cls, traj: Trajectory, members: slice) -> "Carried":
        """Where ``members`` of ``traj`` stand at its end, to be continued by the next rollout."""
        return cls(states=jax.tree.map(lambda x: x[members], traj.last_states),
                   returns=traj.open_return[members])


Policy = Callable[[jax.Array, jax.Array], jax.Array]   # (obs [B, *obs], key) -> actions [B, A]


def rollout(env: Env, policy: Policy, key: jax.Array, limits: jax.Array, max_steps: int,
            gamma: jax.Array | float = 1.0, restart: jax.Array | None = None,
            record: int | None = None, carried: Carried | None = None, carried_from: int = 0,
            carried_fresh: jax.Array | None = None) -> Trajectory:
    """Play B members (``limits`` has shape [B]) from fresh resets for at most ``max_steps`` steps each; with
    ``carried``, members [carried_from, carried_from + k) instead continue the episodes it holds.

    Only the first ``record`` members (all by default) keep their per-step rows (``obs`` ... ``valid``, shaped
    [max_steps, record, ...]); the rest keep only the per-member sums. Test episodes need no rows, and the rows
    are the rollout's memory: [max_steps, B] observations, twice, zeroed every generation (with MinAtar's
    10,000-step limit, 20 test episodes' float32 rows would be 0.64 GB that nothing reads). Observations are kept
    in the env's ``observation_storage`` dtype where it names one (exact by that field's contract), since they go
    to the replay buffer in that dtype anyway.

    Members flagged in ``restart`` [B] start a new episode whenever theirs ends, so they play exactly their limit
    in steps (frame-driven exploration, for learners without a population). The new episode starts from the
    member's first state of this rollout, as Brax's AutoResetWrapper does: a fresh reset per episode would cost a
    batched reset every step (under vmap a conditional one runs both branches). A carried member's new episodes
    start from a fresh reset drawn in this rollout, not from where it was carried in (mid-episode).
    ``carried_fresh`` [k] flags carried members that start a new episode from this rollout's own reset instead
    (a persistent test beginning: ``jerl.running_test``)."""
    batch = limits.shape[0]
    record = batch if record is None else record
    if not 0 <= record <= batch:
        raise ValueError(f"record must be in [0, {batch}] (the number of members), got {record}")
    restart = jnp.zeros((batch,), bool) if restart is None else jnp.asarray(restart, bool)
    k_reset, k_loop = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, batch))
    first = states
    open_return = jnp.zeros(batch)
    if carried is not None:
        cont = slice(carried_from, carried_from + carried.returns.shape[0])
        if not 0 <= carried_from <= cont.stop <= batch:
            raise ValueError(f"carried members [{carried_from}, {cont.stop}) must lie in [0, {batch}]")
        cs, cr = carried.states, carried.returns
        if carried_fresh is not None:
            keep = jnp.logical_not(carried_fresh)
            cs = jax.tree.map(lambda s, c: jnp.where(keep.reshape((-1,) + (1,) * (c.ndim - 1)), c.astype(s.dtype),
                                                     s[cont]), states, cs)
            cr = jnp.where(keep, cr, 0.0)
        states = jax.tree.map(lambda s, c: s.at[cont].set(c.astype(s.dtype)), states, cs)
        open_return = open_return.at[cont].set(cr)
    obs_shape = states.obs.shape[1:]
    a_size = env.spec.action_size
    a_shape = () if env.spec.discrete else (a_size,)
    a_dtype = jnp.int32 if env.spec.discrete else jnp.float32
    o_dtype = env.spec.observation_storage or states.obs.dtype
    zeros = lambda shape, dtype=jnp.float32: jnp.zeros((max_steps, record) + shape, dtype)
    buf = dict(obs=zeros(obs_shape, o_dtype), action=zeros(a_shape, a_dtype), reward=zeros(()),
               next_obs=zeros(obs_shape, o_dtype),
               terminated=zeros((), bool), truncated=zeros((), bool), valid=zeros((), bool))
    acc = dict(returns=jnp.zeros(batch), discounted=jnp.zeros(batch), length=jnp.zeros(batch, jnp.int32),
               ended=jnp.zeros(batch, bool), final_obs=states.obs, completed=jnp.zeros(batch, jnp.int32),
               completed_return=jnp.zeros(batch), episode_return=open_return,
               success=jnp.zeros(batch, bool), final_distance=_distance(states.info, batch))
    gamma = jnp.asarray(gamma, jnp.float32)

    def active(t, acc):
        return jnp.logical_and(t < limits, jnp.logical_not(acc["ended"]))

    def cond(carry):
        t, _, _, acc, _ = carry
        return jnp.logical_and(t < max_steps, jnp.any(active(t, acc)))

    def body(carry):
        t, states, buf, acc, key = carry
        # The scopes name the parts of a step in profiles and HLO (benchmarks/kernels.py counts by them); metadata only.
        key, k_act = jax.random.split(key)
        live = active(t, acc)
        with jax.named_scope("policy"):
            action = policy(states.obs, k_act)
        with jax.named_scope("env_step"):
            nxt = jax.vmap(env.step)(states, action)
        row = dict(obs=states.obs, action=action, reward=nxt.reward, next_obs=nxt.obs,
                   terminated=nxt.terminated, truncated=nxt.truncated, valid=live)
        with jax.named_scope("record"):
            buf = jax.tree.map(lambda b, r: b.at[t].set(r[:record].astype(b.dtype)), buf, row)
        r = jnp.where(live, nxt.reward, 0.0)
        rows = lambda mask: (lambda x: mask.reshape((-1,) + (1,) * (x.ndim - 1)))
        finished = live & nxt.done
        episode_return = acc["episode_return"] + r
        with jax.named_scope("episode_sums"):
            acc = dict(
                returns=acc["returns"] + r,
                discounted=acc["discounted"] + gamma ** t * r,
                length=acc["length"] + live.astype(jnp.int32),
                ended=acc["ended"] | (finished & ~restart),
                final_obs=jnp.where(rows(live)(nxt.obs), nxt.obs, acc["final_obs"]),
                completed=acc["completed"] + finished.astype(jnp.int32),
                completed_return=acc["completed_return"] + jnp.where(finished, episode_return, 0.0),
                episode_return=jnp.where(finished, 0.0, episode_return),
                success=acc["success"] | ((live & (nxt.info["success"] > 0)) if "success" in nxt.info else False),
                final_distance=jnp.where(live, _distance(nxt.info, batch), acc["final_distance"]),
            )
        # Members that are done keep their last state (stepping a fallen robot on can only produce garbage),
        # except restarting ones, which go back to their first state.
        with jax.named_scope("mask_states"):
            nxt = jax.tree.map(lambda f, n: jnp.where(rows(finished & restart)(n), f, n), first, nxt)
            states = jax.tree.map(lambda n, o: jnp.where(rows(live)(n), n, o), nxt, states)
        return t + 1, states, buf, acc, key

    with jax.named_scope("rollout"):      # names the step loop in profiles and HLO (benchmarks/kernels.py)
        _, states, buf, acc, _ = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), states, buf, acc,
                                                                 k_loop))
    open_return = acc.pop("episode_return")
    return Trajectory(**buf, **acc, last_states=states, open_return=open_return)


def _distance(info: dict, batch: int) -> jax.Array:
    """The task's distance to its goal (goal-reaching tasks report it in ``info``), NaN for tasks without one."""
    return jnp.asarray(info["distance"], jnp.float32) if "distance" in info else jnp.full((batch,), jnp.nan)

