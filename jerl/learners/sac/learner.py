"""SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications": twin critics, learned temperature)
over explicit state, interchangeable with jerl's TD3 as the RL half of EvoRainbow / EvoRainbow-Exp: it offers the
learner protocol of ``jerl.learners`` (``init``, ``train``, ``explore``, ``q_value``).

**The actor is split for ERL.** ``state.actor`` is a genome in exactly the architecture's format
(``arch.init_genome``): it is the policy's MEAN network, so the population can receive it by injection, the genetic
soft update can blend it, and CEM can search over it like any other genome. The deterministic policy, the one the
population's members and the greedy tests play, is ``tanh(mean) = arch.act(shared, actor, obs)``.

**The log-std is the learner's own.** ``state.log_std`` is a separate linear head ``[F + 1, A]``
(``jerl.networks.init_head`` / ``apply_head``) on the same features as the mean, ``arch.genome_features(shared,
actor, obs)`` (the shared representation for ``Shared``, the actor's own torso for ``Private``). It is trained by
the actor loss with its own Adam state, never evolved, injected or blended: a genome that the genetic soft update
moved, or one injected back from the population, is explored with the learner's current log-std head on top of that
genome's features. Its output is hard-clipped to ``[-5, 2]`` (``losses.LOG_STD_MIN/MAX``), so the gradient is zero
for rows outside that range. Exploration samples ``tanh(mean + std * eps)``, ``eps ~ N(0, I)`` (``explore``).

One ``update`` is, in order: the critic on the soft clipped double-Q target, with the next action and its log
density drawn from the CURRENT policy (there is no actor target) and only ``terminated`` (not truncation) stopping
the bootstrap; the actor (mean genome, log-std head and, with the shared architecture, the shared representation,
as TD3's non-PeVFA path) on ``alpha * log pi - min Q`` with the just-updated critic; the temperature on
``-alpha (log pi + target_entropy)`` with the log densities of the actor step's (pre-step) sample; the soft (Polyak)
update of the critic target and the shared target. ``update(state, batch, key, hp)`` splits ``key`` as
``k_critic, k_actor = jax.random.split(key)``; each draws its noise as ``jax.random.normal(k, [B, A])``.

**With the shared architecture and ``use_pevfa``** the representation is trained for the population too, as
ERL-Re2 and EvoRainbow's release train TD3's (``jerl.learners.pevfa``): the update first splits
``key, k_pv, k_rep = jax.random.split(key, 3)``, regresses the PeVFA for a head drawn with ``k_pv`` from the
population's and the RL actor's heads, then, in the actor step, the representation's gradient is
``actor_alpha`` times the actor loss's plus ``ea_actor_alpha * -PeVFA.Q1(s, pi_k(s); W_k)``'s for a head drawn
with ``k_rep`` (once the population has played), ``pi_k`` the head's deterministic policy tanh(mean) that the
members play; the PeVFA target is soft-updated with the critic's. The mean genome and the log-std head get the
actor loss's gradients alone. The paper says EvoRainbow's shared architecture "follows the implementation of
ERL-Re2" on every task; the release, which has no maze or Meta-World code, shows it with TD3 only.

Every parameter group (shared, actor, log_std, critic, log_alpha) has its own Adam with global-norm clipping on one
flattened vector (``jerl.learners.optim``); learning rates and the clipping norm are applied outside optax, so every
field of ``SACParams`` can be traced (a vmapped sweep compiles once). SAC's critic does not read the shared
representation (as TD3's critic), and ``shared_target`` is unused by the losses; it is soft-updated only so that
the learner state has TD3's layout.
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from jerl.learners import PopulationSignals
from jerl.learners import pevfa as pevfa_lib
from jerl.learners.iterate import mean_over_updates
from jerl.learners.optim import adam, adam_step
from jerl.learners.sac import losses
from jerl.networks import PeVFA, TwinQ, init_head
from jerl.population import blend
from jerl.replay import ReplayState

METRICS = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy")


@struct.dataclass
class SACParams:
    """Numeric hyperparameters; all traced, so a vmapped sweep over any of them compiles once."""
    gamma: float = 0.99
    lr_actor: float = 3e-4              # the mean genome and the log-std head
    lr_critic: float = 3e-4
    lr_shared: float = 3e-4             # the shared representation (shared architecture only)
    lr_alpha: float = 3e-4
    tau: float = 0.005
    init_alpha: float = 1.0             # read by ``SAC.init`` only: log_alpha starts at log(init_alpha)
    target_entropy_scale: float = 1.0   # target entropy = scale * -action_size
    max_grad_norm: float = 10.0
    lr_pevfa: float = 3e-4              # the PeVFA (use_pevfa)
    actor_alpha: float = 1.0            # weight of the actor's term in the representation's loss (use_pevfa)
    ea_actor_alpha: float = 1.0         # weight of the population's PeVFA term there (use_pevfa)


@struct.dataclass
class SACState:
    shared: Any
    shared_target: Any
    actor: Any          # the mean network: a genome in the architecture's format
    log_std: Any        # linear head [F + 1, A] on the actor's features; the learner's own
    critic: Any
    critic_target: Any
    log_alpha: jax.Array
    opt: dict
    updates: jax.Array
    pevfa: Any = struct.field(default_factory=dict)          # {} without use_pevfa
    pevfa_target: Any = struct.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class SAC:
    # Declared capabilities (jerl.learners.Learner): SAC keeps no target actor, so the soft update moves the actor
    # (its mean network) alone.
    observes: ClassVar[bool] = False
    soft_updated: ClassVar[tuple] = ("actor",)
    arch: Any                       # jerl.architectures.Shared | Private
    critic_hidden: tuple = (256, 256)
    batch_size: int = 256
    use_pevfa: bool = False         # ERL-Re2's PeVFA and the population's representation term (shared only)
    pevfa_embed: int = 64

    def __post_init__(self):
        pevfa_lib.check_architecture(self.use_pevfa, self.arch)

    @property
    def critic(self):
        return TwinQ(tuple(self.critic_hidden))

    @property
    def pevfa(self):
        return PeVFA(tuple(self.critic_hidden), self.pevfa_embed)

    def init(self, key, hp: SACParams | None = None) -> SACState:
        """``hp`` (default ``SACParams()``) gives the initial temperature ``init_alpha`` (> 0); it may be traced.
        Nothing else in ``hp`` is read here."""
        hp = SACParams() if hp is None else hp
        k_shared, k_actor, k_log_std, k_critic = jax.random.split(key, 4)
        k_pevfa = jax.random.fold_in(key, 4)    # not a fifth split: the keys above stay what they were
        obs = jnp.zeros((self.arch.obs_size,))
        act = jnp.zeros((self.arch.action_size,))
        shared = self.arch.init_shared(k_shared)
        actor = self.arch.init_genome(k_actor, scale=0.1)   # as TD3: the RL head's init scaled by 0.1
        # small weights: the initial log-std is near 0 (std near 1) and well inside the clipping range
        log_std = init_head(k_log_std, self.arch.hidden[-1], self.arch.action_size, 0.1)
        critic = self.critic.init(k_critic, obs, act)
        log_alpha = jnp.log(jnp.asarray(hp.init_alpha, jnp.float32))
        groups = dict(shared=shared, actor=actor, log_std=log_std, critic=critic, log_alpha=log_alpha)
        pevfa = {}
        if self.use_pevfa:
            pevfa = groups["pevfa"] = self.pevfa.init(k_pevfa, obs, act, self.arch.head(actor))
        opt = {name: adam().init(p) if jax.tree.leaves(p) else () for name, p in groups.items()}
        return SACState(shared, shared, actor, log_std, critic, critic, log_alpha, opt, jnp.zeros((), jnp.int32),
                        pevfa, pevfa)

    # ---- acting ------------------------------------------------------------------------------------------------
    def act(self, state: SACState, obs):
        """The deterministic policy tanh(mean), i.e. ``arch.act(shared, actor, obs)``."""
        return self.arch.act(state.shared, state.actor, obs)

    def sample(self, shared, actor, log_std, obs, key):
        """tanh(mean + std * eps) for any genome ``actor`` with the learner's log-std head (obs [..., obs])."""
        return losses.sample_action(self.arch, shared, actor, log_std, obs, key)[0]

    def explore(self, state: SACState, obs, key, hp: SACParams | None = None, frames=None):
        """A stochastic action tanh(mean + std * eps) of the current policy (``hp`` is accepted for the learner
        protocol of ``jerl.learners`` and unused: SAC's exploration is its own policy's)."""
        return self.sample(state.shared, state.actor, state.log_std, obs, key)

    def q_value(self, state: SACState, obs, action):
        """The first online critic Q1(s, a) [B] (what the fitness surrogate bootstraps with, as TD3's). It is the
        soft Q: it includes the entropy bonus of the steps after (s, a)."""
        q1, _ = self.critic.apply(state.critic, obs, action)
        return q1

    def pevfa_value(self, state: SACState, obs, action, head):
        """min(Q1, Q2) of the PeVFA for the policy with linear head ``head`` (ERL-Re2's surrogate value)."""
        q1, q2 = self.pevfa.apply(state.pevfa, obs, action, head)
        return jnp.minimum(q1, q2)

    def target_entropy(self, hp: SACParams):
        return -hp.target_entropy_scale * self.arch.action_size

    # ---- one gradient iteration ----------------------------------------------------------------------------------
    def update(self, state: SACState, batch, key, hp: SACParams, heads=None, ea_active=False):
        """One SAC iteration on ``batch`` (see the module docstring for the order and the use of ``key``).
        ``heads`` [K, ...]: the population's and the RL actor's heads, which the PeVFA learns about (use_pevfa;
        None: the actor's own); ``ea_active``: the population has played, so its term trains the representation."""
        metrics = {}
        if self.use_pevfa:
            key, k_pv, k_rep = jax.random.split(key, 3)
            heads = self.arch.head(state.actor)[None] if heads is None else heads
            pevfa, opt_pevfa, metrics["pevfa_loss"] = pevfa_lib.regress(
                self.pevfa, state.pevfa, state.pevfa_target, state.opt["pevfa"], state.shared, heads, k_pv, batch,
                hp.gamma, hp.lr_pevfa, hp.max_grad_norm, self.arch)
            state = state.replace(pevfa=pevfa, opt={**state.opt, "pevfa": opt_pevfa})
        k_critic, k_actor = jax.random.split(key)
        opt = dict(state.opt)

        c_loss, g = jax.value_and_grad(losses.critic_loss)(
            state.critic, state, batch, k_critic, hp, self.arch, self.critic)
        critic, opt["critic"] = adam_step(state.critic, g, opt["critic"], hp.lr_critic, hp.max_grad_norm)

        if self.use_pevfa:
            (_, (logp, a_loss)), (g_actor, g_log_std, g_shared) = jax.value_and_grad(
                losses.actor_and_representation_loss, has_aux=True)(
                (state.actor, state.log_std, state.shared), critic, state.log_alpha, batch, k_actor, self.arch,
                self.critic, state.pevfa, pevfa_lib.draw_head(heads, k_rep), jnp.asarray(ea_active, jnp.float32),
                hp.actor_alpha, hp.ea_actor_alpha, self.pevfa)
        else:
            (a_loss, logp), (g_actor, g_log_std, g_shared) = jax.value_and_grad(losses.actor_loss, has_aux=True)(
                (state.actor, state.log_std, state.shared), critic, state.log_alpha, batch, k_actor, self.arch,
                self.critic)
        actor, opt["actor"] = adam_step(state.actor, g_actor, opt["actor"], hp.lr_actor, hp.max_grad_norm)
        log_std, opt["log_std"] = adam_step(state.log_std, g_log_std, opt["log_std"], hp.lr_actor,
                                            hp.max_grad_norm)
        shared = state.shared
        if self.arch.has_shared:
            shared, opt["shared"] = adam_step(state.shared, g_shared, opt["shared"], hp.lr_shared,
                                              hp.max_grad_norm)

        target_entropy = self.target_entropy(hp)
        t_loss, g = jax.value_and_grad(losses.temperature_loss)(state.log_alpha, logp, target_entropy)
        log_alpha, opt["log_alpha"] = adam_step(state.log_alpha, g, opt["log_alpha"], hp.lr_alpha,
                                                hp.max_grad_norm)

        state = state.replace(
            shared=shared, actor=actor, log_std=log_std, critic=critic, log_alpha=log_alpha, opt=opt,
            shared_target=blend(shared, state.shared_target, hp.tau),
            critic_target=blend(critic, state.critic_target, hp.tau),
            updates=state.updates + 1,
        )
        if self.use_pevfa:
            state = state.replace(pevfa_target=blend(state.pevfa, state.pevfa_target, hp.tau))
        metrics.update({"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": t_loss,
                        "alpha": jnp.exp(log_alpha), "entropy": -jnp.mean(logp)})
        return state, metrics

    # ---- many iterations, a traced count -------------------------------------------------------------------------
    def train(self, state: SACState, buffer: ReplayState, key, num_updates, hp: SACParams, population=None):
        """``num_updates`` iterations (a traced count); iteration i samples its batch and updates with
        ``k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))``. Returns the state and the mean of
        each metric over the iterations (zeros for none); ``alpha`` is the temperature after each iteration and
        ``entropy`` the actor step's estimate -mean log pi. ``population`` (``PopulationSignals``): the heads the
        PeVFA learns about and whether the population has played (use_pevfa; ignored without it)."""
        p = PopulationSignals() if population is None else population
        zero = {k: jnp.zeros((), jnp.float32) for k in METRICS + (("pevfa_loss",) if self.use_pevfa else ())}
        return mean_over_updates(lambda st, batch, k: self.update(st, batch, k, hp, p.heads, p.ea_active), state,
                                 buffer, key, num_updates, self.batch_size, zero)
