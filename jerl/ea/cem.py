"""Separable cross-entropy method ("sepCEM") as used by CEM-RL and EvoRainbow.

Structure (sizes, recombination weights) lives on the `SepCEM` object so it is
static under jit; every numeric hyperparameter lives in `CEMParams`, a traced
pytree, so sweeping them with vmap compiles once.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jerl.mechanisms.injection import worst_slot


@struct.dataclass
class CEMParams:
    sigma_init: float = 1e-3  # initial VARIANCE per coordinate, not a std
    damp_init: float = 1e-3  # the paper's "noise magnitude"
    damp_limit: float = 1e-5
    damp_decay: float = 0.95  # damp <- decay * damp + (1 - decay) * damp_limit


@struct.dataclass
class CEMState:
    mean: jax.Array  # [num_params]
    var: jax.Array  # [num_params]
    damp: jax.Array  # scalar
    generation: jax.Array  # int32 scalar


class SepCEM:
    # What the generation step reads from every EA (jerl.ea): its group of the traced hyperparameters, and
    # whether ``tell`` needs a context (PD-GA's critic and states); CEM needs none.
    params_group: ClassVar[str] = "cem"
    uses_context: ClassVar[bool] = False

    def __init__(self, num_params: int, pop_size: int, parents: int | None = None, antithetic: bool = False):
        if num_params < 1:
            raise ValueError(f"num_params must be >= 1, got {num_params}")
        if pop_size < 2:
            raise ValueError(f"pop_size must be >= 2, got {pop_size}")
        if antithetic and pop_size % 2:
            raise ValueError(f"pop_size must be even with antithetic sampling, got {pop_size}")
        parents = pop_size // 2 if parents is None else parents
        if not 1 <= parents <= pop_size:
            raise ValueError(f"parents must be in [1, pop_size={pop_size}], got {parents}")
        self.num_params = int(num_params)
        self.pop_size = int(pop_size)
        self.parents = int(parents)
        # CEM-RL samples mirrored pairs (mu + e, mu - e) when its population is even; EvoRainbow does not.
        self.antithetic = bool(antithetic)
        # Log-rank weights of CEM-RL (and CMA-ES): better ranks count more.
        w = np.log((self.parents + 1) / np.arange(1, self.parents + 1))
        self.weights = w / w.sum()

    def default_params(self) -> CEMParams:
        return CEMParams()

    def init(self, key: jax.Array | None, mean: jax.Array, params: CEMParams) -> CEMState:
        """The distribution centred on ``mean`` (one genome, the template), every variance ``sigma_init``. The
        key is unused: the caller draws the mean (``start``)."""
        del key
        mean = jnp.asarray(mean)
        if mean.shape != (self.num_params,):
            raise ValueError(f"mean must have shape ({self.num_params},), got {mean.shape}")
        dtype = mean.dtype
        return CEMState(
            mean=mean,
            var=jnp.full_like(mean, params.sigma_init),
            damp=jnp.asarray(params.damp_init, dtype),
            generation=jnp.zeros((), jnp.int32),
        )

    def ask(self, key: jax.Array, state: CEMState, params: CEMParams | None = None) -> jax.Array:
        """``pop_size`` samples [pop, num_params] of N(mean, var) (mirrored pairs when antithetic); ``params``
        is unused (the variance lives in the state)."""
        if self.antithetic:
            half = jax.random.normal(key, (self.pop_size // 2, self.num_params), state.mean.dtype)
            eps = jnp.concatenate([half, -half])
        else:
            eps = jax.random.normal(key, (self.pop_size, self.num_params), state.mean.dtype)
        return state.mean + eps * jnp.sqrt(state.var)

    def start(self, key: jax.Array, random_genome, params: CEMParams) -> CEMState:
        """The first state, from ``random_genome(key)`` (a flat genome): CEM is centred on one freshly initialised
        genome, as CEM-RL centres it on a new actor's weights (``mu_init=actor.get_params()``). It is not the RL
        actor's own draw: jerl's comes from its own key and at the architecture's default scale, where the RL
        actor's head is scaled by 0.1 (the spec does not say how EvoRainbow's release draws CEM's first mean)."""
        return self.init(None, random_genome(key), params)

    def recentre(self, state: CEMState, genome: jax.Array) -> CEMState:
        """The distribution moved onto ``genome`` (RL-Master: the population is sampled around the RL actor), its
        variance kept."""
        return state.replace(mean=jnp.asarray(genome, state.mean.dtype))

    def rl_slot(self, fitness: jax.Array, inject) -> jax.Array:
        """Where the RL actor is injected (it appears there next generation), or -1: CEM samples afresh every
        generation, so it takes the slot of this generation's worst sample."""
        return worst_slot(fitness, inject)

    def tell(self, key: jax.Array | None, samples: jax.Array, fitness: jax.Array, state: CEMState,
             params: CEMParams, context: Any = None) -> CEMState:
        """The distribution refitted to the best ``parents`` samples (deterministic, so ``key`` is unused;
        ``context`` too: CEM reads only the fitness)."""
        if samples.shape != (self.pop_size, self.num_params):
            raise ValueError(f"samples must have shape ({self.pop_size}, {self.num_params}), "
                             f"got {samples.shape}")
        if fitness.shape != (self.pop_size,):
            raise ValueError(f"fitness must have shape ({self.pop_size},), got {fitness.shape}")
        # Negate rather than sort descending so that a stable sort keeps tied
        # individuals in index order.
        order = jnp.argsort(-fitness, stable=True)
        elite = samples[order[: self.parents]]
        w = jnp.asarray(self.weights, samples.dtype)
        # CEM-RL decays damp before using it, and spreads the new variance
        # around the OLD mean.
        damp = params.damp_decay * state.damp + (1 - params.damp_decay) * params.damp_limit
        z = elite - state.mean
        return CEMState(
            mean=w @ elite,
            var=(w @ (z * z)) / self.parents + damp,
            damp=jnp.asarray(damp, state.damp.dtype),
            generation=state.generation + 1,
        )
