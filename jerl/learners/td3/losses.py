"""TD3's losses, written for any architecture (``act(shared, genome, obs)``) and, for the shared
architecture, the representation loss of ERL-Re2 / EvoRainbow with the actor's loss in one differentiation (the
PeVFA's own regression is ``jerl.learners.pevfa``'s, which SAC shares)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jerl.learners.pevfa import population_term, scale_gradient
from jerl.learners.td import td_target


@jax.named_scope("critic_loss")
def critic_loss(critic_params, state, batch, key, hp, arch, critic):
    """Twin-Q regression onto the clipped double-Q target with target policy smoothing."""
    noise = jnp.clip(hp.policy_noise * jax.random.normal(key, batch["action"].shape),
                     -hp.noise_clip, hp.noise_clip)
    next_action = jnp.clip(arch.act(state.shared_target, state.actor_target, batch["next_obs"]) + noise, -1.0, 1.0)
    q1_t, q2_t = critic.apply(state.critic_target, batch["next_obs"], next_action)
    y = td_target(batch["reward"], batch["terminated"], hp.gamma, jnp.minimum(q1_t, q2_t))
    q1, q2 = critic.apply(critic_params, batch["obs"], batch["action"])
    return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)


@jax.named_scope("actor_loss")
def actor_loss(actor_params, shared, critic_params, batch, arch, critic):
    q1, _ = critic.apply(critic_params, batch["obs"], arch.act(shared, actor_params, batch["obs"]))
    return -jnp.mean(q1)


@jax.named_scope("guided_actor_loss")
def guided_actor_loss(actor_params, shared, critic_params, batch, arch, critic, guide, weight):
    """Elite Policy Guide (PGPS-style imitation): the TD3 actor loss plus
    weight * mean ||pi_RL(s) - pi_elite(s)||^2, the elite's actions held fixed."""
    obs = batch["obs"]
    target = jax.lax.stop_gradient(arch.act(shared, guide, obs))
    imitation = jnp.mean(jnp.sum((arch.act(shared, actor_params, obs) - target) ** 2, axis=-1))
    return actor_loss(actor_params, shared, critic_params, batch, arch, critic) + weight * imitation


@jax.named_scope("policy_and_representation_loss")
def policy_and_representation_loss(actor_and_shared, state, head, ea_weight, batch, hp, arch, critic, pevfa):
    """The RL actor's loss and the shared representation's, differentiated in ONE pass (the actor term is computed
    once for both): its gradient with respect to the actor is TD3's actor loss -Q1(s, pi_RL(s)); with respect to the
    representation it is ERL-Re2's / EvoRainbow's representation loss
    actor_alpha * -Q1(s, pi_RL(s)) + ea_weight * ea_actor_alpha * -PeVFA.Q1(s, pi_k(s); W_k)
    for the head W_k (no PeVFA term where ``head`` is None). The aux value is the actor loss."""
    actor, shared = actor_and_shared
    rl = actor_loss(actor, scale_gradient(shared, hp.actor_alpha), state.critic, batch, arch, critic)
    if head is None:
        return rl, rl
    return rl + ea_weight * hp.ea_actor_alpha * population_term(shared, state.pevfa, head, batch["obs"], arch,
                                                                pevfa), rl
