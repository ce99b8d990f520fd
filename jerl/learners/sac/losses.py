"""SAC's policy distribution and losses, written for any architecture (``genome_features(shared, genome, obs)``).

The policy is a tanh-squashed diagonal Gaussian: ``a = tanh(u)``, ``u = mean + std * eps``, ``eps ~ N(0, I)``, where
``mean = apply_head(arch.head(actor), f)`` and ``log_std = clip(apply_head(log_std_head, f), -5, 2)`` read the same
features ``f = arch.genome_features(shared, actor, obs)``. The deterministic action is ``tanh(mean)``, which is
exactly ``arch.act(shared, actor, obs)``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jerl.learners.pevfa import population_term, scale_gradient
from jerl.learners.td import td_target
from jerl.networks import apply_head

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0
# A host constant: a jnp expression here would start JAX's backend at import, before a script can set XLA_FLAGS
# or the memory fraction (device_profile.py's command-buffer switch was read too late because of it). Rounded to
# float32 it is the value jnp.log gave.
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_params(arch, shared, actor, log_std_head, obs):
    """Pre-tanh mean and log-std ``[..., A]``. The log-std is clipped (hard, so its gradient is zero outside
    [LOG_STD_MIN, LOG_STD_MAX])."""
    features = arch.genome_features(shared, actor, obs)
    mean = apply_head(arch.head(actor), features)
    log_std = jnp.clip(apply_head(log_std_head, features), LOG_STD_MIN, LOG_STD_MAX)
    return mean, log_std


def log_det_tanh(u):
    """log |d tanh(u) / du| = log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), finite for any u (the naive form
    is log(0) = -inf once tanh(u) rounds to +-1)."""
    return 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def _log_prob(eps, u, log_std):
    gauss = -0.5 * eps ** 2 - log_std - _HALF_LOG_2PI
    return jnp.sum(gauss - log_det_tanh(u), axis=-1)


def tanh_gaussian_log_prob(u, mean, log_std):
    """log density of ``a = tanh(u)`` (u the pre-tanh value) under the tanh-Gaussian, summed over action dims."""
    return _log_prob((u - mean) * jnp.exp(-log_std), u, log_std)


def tanh_gaussian_sample(mean, log_std, eps):
    """Reparameterised sample: (tanh(mean + std * eps), its log density)."""
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u), _log_prob(eps, u, log_std)


def sample_action(arch, shared, actor, log_std_head, obs, key):
    """A stochastic action and its log density; the noise is ``jax.random.normal(key, mean.shape)``."""
    mean, log_std = gaussian_params(arch, shared, actor, log_std_head, obs)
    return tanh_gaussian_sample(mean, log_std, jax.random.normal(key, mean.shape))


@jax.named_scope("critic_loss")
def critic_loss(critic_params, state, batch, key, hp, arch, critic):
    """Twin-Q regression onto the soft clipped double-Q target
    ``y = r + gamma (1 - terminated) (min_i Q_target_i(s', a') - alpha log pi(a'|s'))`` with ``a' ~ pi(.|s')`` drawn
    from the CURRENT policy (SAC has no actor target) and the current temperature."""
    next_action, next_logp = sample_action(arch, state.shared, state.actor, state.log_std, batch["next_obs"], key)
    q1_t, q2_t = critic.apply(state.critic_target, batch["next_obs"], next_action)
    alpha = jnp.exp(state.log_alpha)
    y = td_target(batch["reward"], batch["terminated"], hp.gamma, jnp.minimum(q1_t, q2_t) - alpha * next_logp)
    q1, q2 = critic.apply(critic_params, batch["obs"], batch["action"])
    return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)


@jax.named_scope("actor_loss")
def actor_loss(policy, critic_params, log_alpha, batch, key, arch, critic):
    """``mean(alpha log pi(a|s) - min_i Q_i(s, a))``, a ~ pi(.|s) reparameterised; ``policy`` is
    ``(actor, log_std_head, shared)`` (differentiated together). The aux output is log pi(a|s) per row, for the
    temperature loss."""
    actor, log_std_head, shared = policy
    action, logp = sample_action(arch, shared, actor, log_std_head, batch["obs"], key)
    q1, q2 = critic.apply(critic_params, batch["obs"], action)
    alpha = jax.lax.stop_gradient(jnp.exp(log_alpha))
    return jnp.mean(alpha * logp - jnp.minimum(q1, q2)), logp


@jax.named_scope("policy_and_representation_loss")
def actor_and_representation_loss(policy, critic_params, log_alpha, batch, key, arch, critic, pevfa_params, head,
                                  ea_weight, actor_alpha, ea_actor_alpha, pevfa):
    """``actor_loss`` whose gradient reaches the shared representation scaled by ``actor_alpha``, plus the
    population's term ``ea_weight * ea_actor_alpha * -PeVFA.Q1(s, pi_k(s); W_k)`` for the head W_k, which reaches
    only the representation (``jerl.learners.pevfa``): the mean genome and the log-std head get the actor loss's
    gradients alone. The aux output is (``actor_loss``'s log pi(a|s), the actor loss itself)."""
    actor, log_std_head, shared = policy
    rl, logp = actor_loss((actor, log_std_head, scale_gradient(shared, actor_alpha)), critic_params, log_alpha,
                          batch, key, arch, critic)
    return rl + ea_weight * ea_actor_alpha * population_term(shared, pevfa_params, head, batch["obs"], arch,
                                                             pevfa), (logp, rl)


@jax.named_scope("temperature_loss")
def temperature_loss(log_alpha, logp, target_entropy):
    """``mean(-alpha (log pi + target_entropy))``: its gradient raises alpha while the policy's entropy estimate
    ``-log pi`` is below ``target_entropy`` and lowers it while above."""
    return -jnp.mean(jnp.exp(log_alpha) * jax.lax.stop_gradient(logp + target_entropy))
