"""ERL-Re2's PeVFA and the population's term in the shared representation's loss, for any learner whose policies
are deterministic heads on one representation (TD3's and SAC's shared architecture).

With the shared architecture a genome is only a linear head on the learner's representation, so what the
representation learns decides what every member can do. ERL-Re2 (and the release of EvoRainbow, on MuJoCo) train it
for the population as well as for the RL actor: a PeVFA, the policy-extended value function Q(s, a; W) that reads
a head's weights W (``jerl.networks.PeVFA``), is regressed each iteration onto one randomly drawn head's TD target,
and the representation's loss adds ``ea_actor_alpha * -PeVFA.Q1(s, pi_k(s); W_k)`` for another drawn head k to the
RL actor's own term. Nothing here depends on how the learner trains its actor, so TD3 and SAC share it: a head's
policy is the deterministic ``arch.act(shared, head, obs)`` that the members play (for SAC, tanh of the mean).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jerl.learners.optim import adam_step
from jerl.learners.td import td_target


def check_architecture(use_pevfa: bool, arch):
    """A PeVFA reads linear heads: only the shared architecture has them."""
    if use_pevfa and not arch.has_shared:
        raise ValueError("use_pevfa needs the shared architecture (a PeVFA reads linear heads)")


def draw_head(heads, key):
    """One of ``heads`` [K, ...] (the population's and the RL actor's), uniformly."""
    return heads[jax.random.randint(key, (), 0, heads.shape[0])]


@jax.named_scope("pevfa_loss")
def pevfa_loss(pevfa_params, pevfa_target, shared, head, batch, gamma, arch, pevfa):
    """TD regression of Q(s, a, W) for one head W, bootstrapping with that head's own action (as the release:
    online representation, target PeVFA, no smoothing noise)."""
    next_action = arch.act(shared, head, batch["next_obs"])
    q1_t, q2_t = pevfa.apply(pevfa_target, batch["next_obs"], next_action, head)
    y = td_target(batch["reward"], batch["terminated"], gamma, jnp.minimum(q1_t, q2_t))
    q1, q2 = pevfa.apply(pevfa_params, batch["obs"], batch["action"], head)
    return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)


def regress(pevfa, pevfa_params, pevfa_target, opt, shared, heads, key, batch, gamma, lr, max_grad_norm, arch):
    """One PeVFA step on a head drawn from ``heads`` with ``key``: (new params, new Adam state, loss)."""
    loss, g = jax.value_and_grad(pevfa_loss)(pevfa_params, pevfa_target, shared, draw_head(heads, key), batch,
                                             gamma, arch, pevfa)
    params, opt = adam_step(pevfa_params, g, opt, lr, max_grad_norm)
    return params, opt, loss


def population_term(shared, pevfa_params, head, obs, arch, pevfa):
    """-mean PeVFA.Q1(s, pi_k(s); W_k): what the representation's loss adds for the population's head W_k (its
    gradient reaches the representation through the head's action; the head itself is held fixed)."""
    q1, _ = pevfa.apply(pevfa_params, obs, arch.act(shared, head, obs), head)
    return -jnp.mean(q1)


@jax.custom_vjp
def scale_gradient(tree, c):
    """The identity on ``tree``, whose gradient is multiplied by ``c`` on the way back."""
    return tree


scale_gradient.defvjp(lambda tree, c: (tree, c),
                      lambda c, g: (jax.tree.map(lambda t: t * c, g), jnp.zeros_like(c)))
