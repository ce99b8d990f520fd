"""TD3 (Fujimoto et al. 2018) as the release of EvoRainbow runs it, over explicit state.

With the shared architecture the learner also owns the shared representation and a PeVFA, and trains them as
ERL-Re2 does (see ``losses.py``). With the private architecture it is plain TD3.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jerl.learners.td3 import losses
from jerl.networks import PeVFA, TwinQ
from jerl.replay import ReplayState, replay_sample


@struct.dataclass
class TD3Params:
    """Numeric hyperparameters; all traced, so a vmapped sweep over any of them compiles once."""
    gamma: float = 0.99
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    lr_shared: float = 1e-3
    lr_pevfa: float = 1e-3
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    expl_noise: float = 0.1
    max_grad_norm: float = 10.0
    actor_alpha: float = 1.0
    ea_actor_alpha: float = 1.0


@struct.dataclass
class TD3State:
    shared: Any
    shared_target: Any
    actor: Any
    actor_target: Any
    critic: Any
    critic_target: Any
    pevfa: Any
    pevfa_target: Any
    opt: dict
    updates: jax.Array


def _optimizer(max_norm=1.0):
    # lr is applied outside so that it can be a traced hyperparameter; clipping norm likewise is rebuilt per call.
    return optax.chain(optax.clip_by_global_norm(max_norm), optax.scale_by_adam(eps=1e-8))


def _adam_step(params, grads, opt_state, lr, max_norm):
    updates, opt_state = _optimizer(max_norm).update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state


def polyak(target, online, tau):
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


@dataclasses.dataclass(frozen=True)
class TD3:
    arch: Any                       # jerl.architectures.Shared | Private
    critic_hidden: tuple = (400, 300)
    batch_size: int = 128
    policy_delay: int = 2
    use_pevfa: bool = False         # ERL-Re2's PeVFA + representation loss (shared architecture only)
    pevfa_embed: int = 64

    def __post_init__(self):
        if self.use_pevfa and not self.arch.has_shared:
            raise ValueError("use_pevfa needs the shared architecture (a PeVFA reads linear heads)")

    @property
    def critic(self):
        return TwinQ(tuple(self.critic_hidden))

    @property
    def pevfa(self):
        return PeVFA(tuple(self.critic_hidden), self.pevfa_embed)

    def init(self, key) -> TD3State:
        k_shared, k_actor, k_critic, k_pevfa = jax.random.split(key, 4)
        obs = jnp.zeros((self.arch.obs_size,))
        act = jnp.zeros((self.arch.action_size,))
        shared = self.arch.init_shared(k_shared)
        actor = self.arch.init_genome(k_actor, scale=0.1)   # the release scales the RL head's init by 0.1
        critic = self.critic.init(k_critic, obs, act)
        pevfa = self.pevfa.init(k_pevfa, obs, act, self.arch.head(actor)) if self.use_pevfa else {}
        opt = {name: _optimizer().init(p) for name, p in
               dict(shared=shared, actor=actor, critic=critic, pevfa=pevfa).items()}
        return TD3State(shared, shared, actor, actor, critic, critic, pevfa, pevfa, opt, jnp.zeros((), jnp.int32))

    def act(self, state: TD3State, obs):
        return self.arch.act(state.shared, state.actor, obs)

    # ---- one gradient iteration ------------------------------------------------------------------------------
    def update(self, state: TD3State, batch, key, iteration, hp: TD3Params, heads, ea_active):
        """One iteration of the release's loop: PeVFA, critic, then (every ``policy_delay``) actor, representation
        and all target networks. ``heads`` [K, ...] are the population's and RL's heads the PeVFA learns about."""
        k_pv, k_noise, k_rep = jax.random.split(key, 3)
        metrics = {}
        if self.use_pevfa:
            head = heads[jax.random.randint(k_pv, (), 0, heads.shape[0])]
            pv_loss, g = jax.value_and_grad(losses.pevfa_loss)(
                state.pevfa, state, head, batch, hp, self.arch, self.pevfa)
            pevfa, pevfa_opt = _adam_step(state.pevfa, g, state.opt["pevfa"], hp.lr_pevfa, hp.max_grad_norm)
            state = state.replace(pevfa=pevfa, opt={**state.opt, "pevfa": pevfa_opt})
            metrics["pevfa_loss"] = pv_loss

        c_loss, g = jax.value_and_grad(losses.critic_loss)(
            state.critic, state, batch, k_noise, hp, self.arch, self.critic)
        critic, critic_opt = _adam_step(state.critic, g, state.opt["critic"], hp.lr_critic, hp.max_grad_norm)
        state = state.replace(critic=critic, opt={**state.opt, "critic": critic_opt})
        metrics["critic_loss"] = c_loss

        def policy_step(state):
            a_loss, g_actor = jax.value_and_grad(losses.actor_loss)(
                state.actor, state.shared, state.critic, batch, self.arch, self.critic)
            opt = dict(state.opt)
            new = {}
            if self.arch.has_shared:
                if self.use_pevfa:
                    head = heads[jax.random.randint(k_rep, (), 0, heads.shape[0])]
                    g_shared = jax.grad(losses.representation_loss)(
                        state.shared, state, head, ea_active.astype(jnp.float32), batch, hp,
                        self.arch, self.critic, self.pevfa)
                else:
                    g_shared = jax.grad(lambda s: hp.actor_alpha * losses.actor_loss(
                        state.actor, s, state.critic, batch, self.arch, self.critic))(state.shared)
                new["shared"], opt["shared"] = _adam_step(state.shared, g_shared, opt["shared"], hp.lr_shared,
                                                          hp.max_grad_norm)
            new["actor"], opt["actor"] = _adam_step(state.actor, g_actor, opt["actor"], hp.lr_actor,
                                                    hp.max_grad_norm)
            state = state.replace(**new, opt=opt)
            state = state.replace(
                shared_target=polyak(state.shared_target, state.shared, hp.tau),
                actor_target=polyak(state.actor_target, state.actor, hp.tau),
                critic_target=polyak(state.critic_target, state.critic, hp.tau),
                pevfa_target=polyak(state.pevfa_target, state.pevfa, hp.tau),
            )
            return state, a_loss

        state, a_loss = jax.lax.cond(iteration % self.policy_delay == 0, policy_step,
                                     lambda s: (s, jnp.zeros(())), state)
        metrics["actor_loss"] = a_loss
        return state.replace(updates=state.updates + 1), metrics

    # ---- many iterations, a traced count ---------------------------------------------------------------------
    def train(self, state: TD3State, buffer: ReplayState, key, num_updates, hp: TD3Params, heads=None,
              ea_active=False):
        """``num_updates`` gradient iterations (a traced count: as many as frames stored this generation).
        Returns the state and the mean of each loss over the iterations (actor loss over policy steps)."""
        if heads is None:
            heads = self.arch.head(state.actor)[None]
        ea_active = jnp.asarray(ea_active)
        zero = {"critic_loss": 0.0, "actor_loss": 0.0, **({"pevfa_loss": 0.0} if self.use_pevfa else {})}
        zero = jax.tree.map(lambda x: jnp.zeros((), jnp.float32), zero)

        def body(i, carry):
            state, sums = carry
            k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))
            batch = replay_sample(buffer, k_batch, self.batch_size)
            state, m = self.update(state, batch, k_update, i, hp, heads, ea_active)
            return state, jax.tree.map(jnp.add, sums, m)

        state, sums = jax.lax.fori_loop(0, num_updates, body, (state, zero))
        n = jnp.maximum(num_updates, 1).astype(jnp.float32)
        n_policy = jnp.maximum((num_updates + self.policy_delay - 1) // self.policy_delay, 1).astype(jnp.float32)
        means = {k: v / (n_policy if k == "actor_loss" else n) for k, v in sums.items()}
        return state, means
