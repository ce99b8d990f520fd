"""PD-GA: PDERL's genetic operators (Bodnar, Day and Lio 2020) on jerl's vanilla GA.

Selection is the vanilla GA's (``GA`` with ERL's epoch: elites, tournament winners, refilled slots); the two
operators are replaced by PDERL's (``crisbodnar/pderl``, ``core/mod_neuro_evo.py``; what its code does is
summarised in ``docs/baselines-reference.md``):

* **Q-filtered distillation crossover.** The child starts as a copy of the less fit parent and is trained by
  behaviour cloning on the states both parents visited: on each state the target action is the action of the
  parent whose action the RL critic values more. Loss ``sum over batch and action dims (pi(s) - a*)^2 +
  mean(pi(s)^2)`` (PDERL's, a sum rather than a mean), Adam at ``distill_lr`` with a fresh state.
* **Proximal (safe) mutation.** Gaussian noise ``N(0, proximal_mag^2)`` on the weight matrices, divided entry
  by entry by the sensitivity of the actions to that entry, ``sqrt(sum_k (d sum_batch a_k / d w)^2)`` over a
  batch of the individual's states (a zero sensitivity counts as 1, any other is floored at 0.01).

Deliberate differences: PDERL keeps an 8,000-transition memory per individual and trains on the last 4,000 of
each parent for 12 epochs; here an individual's memory is what it played in the generation it was evaluated in
(``PDContext``: up to one episode) and ``distill_steps`` batches are drawn from it with replacement. PDERL
mutates weight matrices but not biases; jerl's head is one [features + 1, actions] matrix, so its bias row is
mutated with its weights.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, ClassVar

import jax
import jax.numpy as jnp
import optax

from jerl.ea.ga import GA, GAParams, GAState

Act = Callable[[jax.Array, jax.Array], jax.Array]      # (flat genome, obs [B, ...]) -> actions [B, A]
Q = Callable[[jax.Array, jax.Array], jax.Array]        # (obs [B, ...], actions [B, A]) -> values [B]


@dataclasses.dataclass(frozen=True)
class PDContext:
    """What PD-GA's operators need from the generation: the policy and critic functions (closures over the
    learner's current state) and, per individual, the states it visited."""
    act: Act
    q: Q
    states: jax.Array       # [pop, S, *obs]
    valid: jax.Array        # [pop, S] bool


def _sample(key, valid, n):
    """``n`` indices drawn uniformly among the True entries of ``valid`` (uniformly over all if none is)."""
    w = valid.astype(jnp.float32)
    w = jnp.where(w.sum() > 0, w, jnp.ones_like(w))
    return jax.random.choice(key, valid.shape[0], (n,), p=w / w.sum())


class PDGA(GA):
    """``GA`` whose crossover is Q-filtered distillation and whose mutation is proximal. ``tell`` takes a
    ``PDContext``. Static sizes: ``distill_steps`` (PDERL: 12 epochs of ~62 batches, ~750), ``distill_batch``
    (128), ``mutation_batch`` (256)."""

    def __init__(self, num_params: int, pop_size: int, *, distill_steps: int = 750, distill_batch: int = 128,
                 mutation_batch: int = 256, elite_fraction: float = 0.2, **ga_kwargs):
        super().__init__(num_params, pop_size, elite_fraction=elite_fraction, **ga_kwargs)
        for name, v in (("distill_steps", distill_steps), ("distill_batch", distill_batch),
                        ("mutation_batch", mutation_batch)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v}")
        self.distill_steps, self.distill_batch = int(distill_steps), int(distill_batch)
        self.mutation_batch = int(mutation_batch)
        mask = jnp.zeros((self.num_params,), bool)
        for b in self.layout:
            if len(b.shape) >= 2:
                mask = mask.at[b.offset:b.stop].set(True)
        self.matrix_mask = mask

    uses_context: ClassVar[bool] = True    # its operators read the critic, the policy and the states played

    def tell(self, key: jax.Array | None, population: jax.Array, fitness: jax.Array, state: GAState,
             params: GAParams, context: PDContext | None = None) -> GAState:
        if context is None:
            raise ValueError("PD-GA's tell needs a PDContext (the policy, the critic and the individuals' states)")
        return super().tell(key, population, fitness, state, params, context)

    def child(self, kc, km, base, donor, cross, mutate, population, fitness, params: GAParams,
              context: PDContext):
        """Distillation in place of crossover; the proximal mutation's sensitivities are measured on the
        states the child's parents visited."""
        x = population[base]
        x = jnp.where(cross, self.distill(kc, base, donor, population, fitness, context, params), x)
        donor_or_self = jnp.where(cross, donor, base)
        states = jnp.concatenate([context.states[base], context.states[donor_or_self]])
        valid = jnp.concatenate([context.valid[base], context.valid[donor_or_self]])
        return jnp.where(mutate, self.proximal_mutation(km, x, states, valid, context.act, params), x)

    def distill(self, key, a, b, population, fitness, context: PDContext, params: GAParams) -> jax.Array:
        """Q-filtered distillation of parents ``a`` and ``b`` (indices) into a copy of the less fit one."""
        x_a, x_b = population[a], population[b]
        states = jnp.concatenate([context.states[a], context.states[b]])
        valid = jnp.concatenate([context.valid[a], context.valid[b]])
        act_a, act_b = context.act(x_a, states), context.act(x_b, states)
        better_a = context.q(states, act_a) > context.q(states, act_b)       # ties: parent b's action
        target = jax.lax.stop_gradient(jnp.where(better_a[:, None], act_a, act_b))
        child0 = jnp.where(fitness[a] >= fitness[b], x_b, x_a)
        opt = optax.adam(params.distill_lr)

        def loss(x, idx):
            pi = context.act(x, states[idx])
            return jnp.sum((pi - target[idx]) ** 2) + jnp.mean(pi ** 2)

        def step(i, carry):
            x, opt_state = carry
            idx = _sample(jax.random.fold_in(key, i), valid, self.distill_batch)
            g = jax.grad(loss)(x, idx)
            updates, opt_state = opt.update(g, opt_state, x)
            return optax.apply_updates(x, updates), opt_state

        child, _ = jax.lax.fori_loop(0, self.distill_steps, step, (child0, opt.init(child0)))
        return jnp.where(valid.any(), child, child0)

    def proximal_mutation(self, key, x, states, valid, act: Act, params: GAParams) -> jax.Array:
        """x + N(0, proximal_mag^2) / sensitivity on the weight matrices."""
        k_idx, k_noise = jax.random.split(key)
        obs = states[_sample(k_idx, valid, self.mutation_batch)]
        jac = jax.jacrev(lambda g: act(g, obs).sum(axis=0))(x)             # [A, num_params]
        sens = jnp.sqrt(jnp.sum(jac ** 2, axis=0))
        sens = jnp.where(sens == 0, 1.0, jnp.maximum(sens, 0.01))
        delta = params.proximal_mag * jax.random.normal(k_noise, x.shape, x.dtype)
        return x + jnp.where(self.matrix_mask, delta / sens, 0.0)
