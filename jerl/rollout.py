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
    obs: jax.Array          # [T, B, *obs]
    action: jax.Array       # [T, B, A]
    reward: jax.Array       # [T, B]
    next_obs: jax.Array     # [T, B, *obs]
    terminated: jax.Array   # [T, B] bool
    truncated: jax.Array    # [T, B] bool
    valid: jax.Array        # [T, B] bool: this transition happened (and counts as a frame)
    returns: jax.Array      # [B] undiscounted return over the valid steps
    discounted: jax.Array   # [B] sum_t gamma^t r_t over the valid steps
    length: jax.Array       # [B] int32 valid steps
    ended: jax.Array        # [B] bool: the episode terminated or was truncated inside the window
    final_obs: jax.Array    # [B, *obs] the observation after the last valid step (s_H for a surrogate)

    def transitions(self, members: int, keep: jax.Array | None = None) -> tuple[dict, jax.Array]:
        """Rows [T*members, ...] of the first ``members`` members, and the mask of the rows that happened (and, with
        ``keep`` [members], belong to a member flagged there)."""
        flat = lambda x: x[:, :members].reshape((-1,) + x.shape[2:])
        rows = {"obs": flat(self.obs), "action": flat(self.action), "reward": flat(self.reward),
                "next_obs": flat(self.next_obs), "terminated": flat(self.terminated)}
        mask = self.valid[:, :members] if keep is None else self.valid[:, :members] & keep[None, :]
        return rows, mask.reshape(-1)


Policy = Callable[[jax.Array, jax.Array], jax.Array]   # (obs [B, *obs], key) -> actions [B, A]


def rollout(env: Env, policy: Policy, key: jax.Array, limits: jax.Array, max_steps: int,
            gamma: jax.Array | float = 1.0) -> Trajectory:
    """Play B members (``limits`` has shape [B]) from fresh resets for at most ``max_steps`` steps each."""
    batch = limits.shape[0]
    k_reset, k_loop = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, batch))
    obs_shape = states.obs.shape[1:]
    a_size = env.spec.action_size
    a_shape = () if env.spec.discrete else (a_size,)
    a_dtype = jnp.int32 if env.spec.discrete else jnp.float32
    zeros = lambda shape, dtype=jnp.float32: jnp.zeros((max_steps, batch) + shape, dtype)
    buf = dict(obs=zeros(obs_shape), action=zeros(a_shape, a_dtype), reward=zeros(()), next_obs=zeros(obs_shape),
               terminated=zeros((), bool), truncated=zeros((), bool), valid=zeros((), bool))
    acc = dict(returns=jnp.zeros(batch), discounted=jnp.zeros(batch), length=jnp.zeros(batch, jnp.int32),
               ended=jnp.zeros(batch, bool), final_obs=states.obs)
    gamma = jnp.asarray(gamma, jnp.float32)

    def active(t, acc):
        return jnp.logical_and(t < limits, jnp.logical_not(acc["ended"]))

    def cond(carry):
        t, _, _, acc, _ = carry
        return jnp.logical_and(t < max_steps, jnp.any(active(t, acc)))

    def body(carry):
        t, states, buf, acc, key = carry
        key, k_act = jax.random.split(key)
        live = active(t, acc)
        action = policy(states.obs, k_act)
        nxt = jax.vmap(env.step)(states, action)
        row = dict(obs=states.obs, action=action, reward=nxt.reward, next_obs=nxt.obs,
                   terminated=nxt.terminated, truncated=nxt.truncated, valid=live)
        buf = jax.tree.map(lambda b, r: b.at[t].set(r), buf, row)
        r = jnp.where(live, nxt.reward, 0.0)
        keep = lambda x: live.reshape((-1,) + (1,) * (x.ndim - 1))
        acc = dict(
            returns=acc["returns"] + r,
            discounted=acc["discounted"] + gamma ** t * r,
            length=acc["length"] + live.astype(jnp.int32),
            ended=jnp.logical_or(acc["ended"], jnp.logical_and(live, nxt.done)),
            final_obs=jnp.where(keep(nxt.obs), nxt.obs, acc["final_obs"]),
        )
        # Members that are done keep their last state: stepping a fallen robot on can only produce garbage.
        states = jax.tree.map(lambda n, o: jnp.where(keep(n), n, o), nxt, states)
        return t + 1, states, buf, acc, key

    _, _, buf, acc, _ = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), states, buf, acc, k_loop))
    return Trajectory(**buf, **acc)
