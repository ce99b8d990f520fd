"""TD3 (Fujimoto et al. 2018) as the release of EvoRainbow runs it, over explicit state.

With the shared architecture the learner also owns the shared representation and a PeVFA, and trains them as
ERL-Re2 does (see ``losses.py``). With the private architecture it is plain TD3.
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from jerl.learners import PopulationSignals
from jerl.learners import pevfa as pevfa_lib
from jerl.learners.optim import adam, adam_step
from jerl.learners.td3 import losses
from jerl.networks import PeVFA, TwinQ
from jerl.population import blend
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
    guide_weight: float = 1.0       # Elite Policy Guide: weight of the imitation term (with TD3(policy_guide=True))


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


@dataclasses.dataclass(frozen=True)
class TD3:
    # Declared capabilities (jerl.learners.Learner): no portfolio to tell; the genetic soft update moves the actor
    # and its target network.
    observes: ClassVar[bool] = False
    soft_updated: ClassVar[tuple] = ("actor", "actor_target")
    arch: Any                       # jerl.architectures.Shared | Private
    critic_hidden: tuple = (400, 300)
    batch_size: int = 128
    policy_delay: int = 2
    use_pevfa: bool = False         # ERL-Re2's PeVFA + representation loss (shared architecture only)
    pevfa_embed: int = 64
    policy_guide: bool = False      # Elite Policy Guide: the actor also imitates the population's elite

    def __post_init__(self):
        pevfa_lib.check_architecture(self.use_pevfa, self.arch)

    @property
    def critic(self):
        return TwinQ(tuple(self.critic_hidden))

    @property
    def pevfa(self):
        return PeVFA(tuple(self.critic_hidden), self.pevfa_embed)

    def init(self, key, hp: TD3Params | None = None) -> TD3State:
        k_shared, k_actor, k_critic, k_pevfa = jax.random.split(key, 4)
        obs = jnp.zeros((self.arch.obs_size,))
        act = jnp.zeros((self.arch.action_size,))
        shared = self.arch.init_shared(k_shared)
        actor = self.arch.init_genome(k_actor, scale=0.1)   # the release scales the RL head's init by 0.1
        critic = self.critic.init(k_critic, obs, act)
        pevfa = self.pevfa.init(k_pevfa, obs, act, self.arch.head(actor)) if self.use_pevfa else {}
        opt = {name: adam().init(p) if jax.tree.leaves(p) else () for name, p in
               dict(shared=shared, actor=actor, critic=critic, pevfa=pevfa).items()}
        return TD3State(shared, shared, actor, actor, critic, critic, pevfa, pevfa, opt, jnp.zeros((), jnp.int32))

    def act(self, state: TD3State, obs):
        return self.arch.act(state.shared, state.actor, obs)

    def explore(self, state: TD3State, obs, key, hp: TD3Params, frames=None):
        """The actor plus Gaussian noise (the caller clips to the action box)."""
        a = self.act(state, obs)
        return a + hp.expl_noise * jax.random.normal(key, a.shape)

    def q_value(self, state: TD3State, obs, action):
        q1, _ = self.critic.apply(state.critic, obs, action)
        return q1

    def pevfa_value(self, state: TD3State, obs, action, head):
        """min(Q1, Q2) of the PeVFA for the policy with linear head ``head`` (ERL-Re2's surrogate value)."""
        q1, q2 = self.pevfa.apply(state.pevfa, obs, action, head)
        return jnp.minimum(q1, q2)

    # ---- one gradient iteration ------------------------------------------------------------------------------
    def update(self, state: TD3State, batch, key, policy_step: bool, hp: TD3Params, heads, ea_active,
               guide=None, guide_on=False):
        """One iteration of the release's loop: PeVFA, critic, then (if ``policy_step``, a static flag) actor,
        representation and all target networks. ``heads`` [K, ...] are the population's and RL's heads the PeVFA
        learns about."""
        k_pv, k_noise, k_rep = jax.random.split(key, 3)
        metrics = {}
        if self.use_pevfa:
            pevfa, pevfa_opt, pv_loss = pevfa_lib.regress(
                self.pevfa, state.pevfa, state.pevfa_target, state.opt["pevfa"], state.shared, heads, k_pv, batch,
                hp.gamma, hp.lr_pevfa, hp.max_grad_norm, self.arch)
            state = state.replace(pevfa=pevfa, opt={**state.opt, "pevfa": pevfa_opt})
            metrics["pevfa_loss"] = pv_loss

        c_loss, g = jax.value_and_grad(losses.critic_loss)(
            state.critic, state, batch, k_noise, hp, self.arch, self.critic)
        critic, critic_opt = adam_step(state.critic, g, state.opt["critic"], hp.lr_critic, hp.max_grad_norm)
        state = state.replace(critic=critic, opt={**state.opt, "critic": critic_opt})
        metrics["critic_loss"] = c_loss

        def policy_update(state):
            opt = dict(state.opt)
            new = {}
            head = pevfa_lib.draw_head(heads, k_rep) if self.use_pevfa else None
            rep_args = (state, head, ea_active.astype(jnp.float32), batch, hp, self.arch, self.critic, self.pevfa)
            if self.arch.has_shared and not self.policy_guide:
                # The actor's and the representation's gradients from one forward and backward pass.
                (_, a_loss), (g_actor, g_shared) = jax.value_and_grad(
                    losses.policy_and_representation_loss, has_aux=True)((state.actor, state.shared), *rep_args)
            else:
                if self.policy_guide:
                    weight = hp.guide_weight * jnp.asarray(guide_on, jnp.float32)
                    a_loss, g_actor = jax.value_and_grad(losses.guided_actor_loss)(
                        state.actor, state.shared, state.critic, batch, self.arch, self.critic, guide, weight)
                else:
                    a_loss, g_actor = jax.value_and_grad(losses.actor_loss)(
                        state.actor, state.shared, state.critic, batch, self.arch, self.critic)
                if self.arch.has_shared:    # guided: the representation does not follow the imitation term
                    g_shared = jax.grad(lambda shared: losses.policy_and_representation_loss(
                        (state.actor, shared), *rep_args)[0])(state.shared)
            if self.arch.has_shared:
                new["shared"], opt["shared"] = adam_step(state.shared, g_shared, opt["shared"], hp.lr_shared,
                                                         hp.max_grad_norm)
            new["actor"], opt["actor"] = adam_step(state.actor, g_actor, opt["actor"], hp.lr_actor,
                                                   hp.max_grad_norm)
            state = state.replace(**new, opt=opt)
            state = state.replace(
                shared_target=blend(state.shared, state.shared_target, hp.tau),
                actor_target=blend(state.actor, state.actor_target, hp.tau),
                critic_target=blend(state.critic, state.critic_target, hp.tau),
                pevfa_target=blend(state.pevfa, state.pevfa_target, hp.tau),
            )
            return state, a_loss

        a_loss = jnp.zeros(())
        if policy_step:
            state, a_loss = policy_update(state)
        metrics["actor_loss"] = a_loss
        return state.replace(updates=state.updates + 1), metrics

    # ---- EA-Master (CEM-RL): improve one individual with the shared critic ----------------------------------
    def improve(self, state: TD3State, genome, buffer: ReplayState, key, critic_steps, actor_steps, hp: TD3Params):
        """CEM-RL's gradient phase for one individual (Pourchot & Sigaud 2019, ``es_grad.py``): the actor and its
        target become ``genome`` with a fresh Adam; ``critic_steps`` TD3 critic iterations (clipped double-Q,
        smoothed target actions from that genome, critic target soft-updated every iteration); then
        ``actor_steps`` iterations of -Q1(s, pi(s)) on the actor alone (no policy delay). Both counts are traced.
        Returns the state (its critic trained) and the improved genome. CEM-RL also soft-updates an actor target
        during the actor phase that nothing reads afterwards (the next individual resets it): jerl skips it."""
        state = state.replace(actor=genome, actor_target=genome,
                              opt={**state.opt, "actor": adam().init(genome)})
        k_critic, k_actor = jax.random.split(key)

        def critic_iteration(i, carry):
            state, total = carry
            k_batch, k_noise = jax.random.split(jax.random.fold_in(k_critic, i))
            batch = replay_sample(buffer, k_batch, self.batch_size)
            loss, g = jax.value_and_grad(losses.critic_loss)(state.critic, state, batch, k_noise, hp, self.arch,
                                                              self.critic)
            critic, opt = adam_step(state.critic, g, state.opt["critic"], hp.lr_critic, hp.max_grad_norm)
            state = state.replace(critic=critic, critic_target=blend(critic, state.critic_target, hp.tau),
                                  opt={**state.opt, "critic": opt})
            return state, total + loss

        def actor_iteration(i, carry):
            state, total = carry
            batch = replay_sample(buffer, jax.random.fold_in(k_actor, i), self.batch_size)
            loss, g = jax.value_and_grad(losses.actor_loss)(state.actor, state.shared, state.critic, batch,
                                                             self.arch, self.critic)
            actor, opt = adam_step(state.actor, g, state.opt["actor"], hp.lr_actor, hp.max_grad_norm)
            return state.replace(actor=actor, opt={**state.opt, "actor": opt}), total + loss

        zero = jnp.zeros((), jnp.float32)
        state, c_sum = jax.lax.fori_loop(0, critic_steps, critic_iteration, (state, zero))
        state, a_sum = jax.lax.fori_loop(0, actor_steps, actor_iteration, (state, zero))
        metrics = {"critic_loss": c_sum / jnp.maximum(critic_steps, 1), "actor_loss": a_sum / jnp.maximum(actor_steps, 1)}
        return state.replace(updates=state.updates + critic_steps + actor_steps), state.actor, metrics

    # ---- many iterations, a traced count ---------------------------------------------------------------------
    def train(self, state: TD3State, buffer: ReplayState, key, num_updates, hp: TD3Params,
              population: PopulationSignals | None = None):
        """``num_updates`` gradient iterations (a traced count: as many as frames stored this generation).
        Returns the state and the mean of each loss over the iterations (actor loss over policy steps).
        ``population``: the PeVFA's heads, whether the EA is active (the representation term) and, with
        ``policy_guide``, the elite genome the actor imitates and whether to; None is plain TD3's view."""
        p = PopulationSignals() if population is None else population
        guide, guide_on = p.guide, p.guide_on
        if self.policy_guide and guide is None:
            guide, guide_on = state.actor, False
        heads = self.arch.head(state.actor)[None] if p.heads is None else p.heads
        ea_active = jnp.asarray(p.ea_active)
        D = self.policy_delay

        def iteration(state, i, policy_step: bool):
            k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))
            batch = replay_sample(buffer, k_batch, self.batch_size)
            return self.update(state, batch, k_update, policy_step, hp, heads, ea_active, guide, guide_on)

        def group(g, carry):
            # The release counts iterations from 0 in every call and trains the policy when i % D == 0. Running
            # D iterations per loop trip makes that static structure rather than a branch per iteration (an
            # un-vmapped branch costs a device->host round trip per iteration on a GPU).
            state, sums = carry
            for j in range(D):
                state, m = iteration(state, g * D + j, j == 0)
                sums = jax.tree.map(jnp.add, sums, m)
            return state, sums

        zero = {"critic_loss": 0.0, "actor_loss": 0.0, **({"pevfa_loss": 0.0} if self.use_pevfa else {})}
        zero = jax.tree.map(lambda x: jnp.zeros((), jnp.float32), zero)
        full = num_updates // D
        with jax.named_scope("learner_updates"):      # names the update loop in profiles and HLO
            state, sums = jax.lax.fori_loop(0, full, group, (state, zero))
        # The leftover iterations (fewer than D; with D = 2 at most one, a policy iteration) run masked.
        for j in range(D - 1):
            i = full * D + j
            new, m = iteration(state, i, j == 0)
            live = i < num_updates
            state = jax.tree.map(lambda a, b: jnp.where(live, a, b), new, state)
            sums = jax.tree.map(lambda t, x: t + jnp.where(live, x, 0.0), sums, m)
        n = jnp.maximum(num_updates, 1).astype(jnp.float32)
        n_policy = jnp.maximum((num_updates + D - 1) // D, 1).astype(jnp.float32)
        means = {k: v / (n_policy if k == "actor_loss" else n) for k, v in sums.items()}
        return state, means
