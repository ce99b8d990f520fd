"""DQN's loss as MinAtar's reference (``examples/dqn.py``) computes it: Q(s, a) regressed with the Huber loss
(PyTorch's ``smooth_l1_loss``, beta = 1, mean over the batch) onto r + gamma * max_a' Q_target(s', a'), with no
bootstrap from terminal states. Time-limit truncation is not terminal, so it bootstraps (jerl's replay rows carry
only ``terminated``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def huber(x, delta: float = 1.0):
    """0.5 x^2 for |x| <= delta, delta (|x| - 0.5 delta) beyond: smooth_l1 for delta = 1."""
    a = jnp.abs(x)
    quad = jnp.minimum(a, delta)
    return 0.5 * quad ** 2 + delta * (a - quad)


def td_target(reward, terminated, gamma, next_q):
    """r + gamma * (1 - terminated) * max_a' Q_target(s', a'), no gradient."""
    bootstrap = (1.0 - terminated.astype(jnp.float32)) * jnp.max(next_q, axis=-1)
    return jax.lax.stop_gradient(reward + gamma * bootstrap)


@jax.named_scope("q_loss")
def q_loss(online, target, batch, gamma, q_values):
    """``online`` and ``target`` are ``(shared, head)`` pairs; ``q_values(shared, head, obs) -> [B, A]``."""
    next_q = q_values(*target, batch["next_obs"])
    y = td_target(batch["reward"], batch["terminated"], gamma, next_q)
    q = q_values(*online, batch["obs"])
    action = batch["action"].astype(jnp.int32).reshape(q.shape[:-1])
    q_sa = jnp.take_along_axis(q, action[..., None], axis=-1)[..., 0]
    return jnp.mean(huber(q_sa - y))
