"""Fitness surrogates and how they are used (the paper's Section 3.5).

A surrogate is a value source (the RL ``critic`` Q(s, a), or the ``pevfa`` Q(s, a, W) that reads the
individual's head) applied in one of two forms: ``hstep`` (H real steps, then the value at s_H) or ``buffer``
(the mean value of the individual's actions on states drawn from the replay buffer, no steps at all), and used
either per generation (a coin: this generation's fitness is the surrogate's) or per individual (Individual
Control: 2N candidates ranked before any plays, the best N evaluated for real)."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jerl.component import Component, need, need_choice, need_ints
from jerl.replay import replay_sample

SOURCES = ("none", "critic", "pevfa")
FORMS = ("hstep", "buffer")
USAGES = ("generation", "individual")


@dataclasses.dataclass(frozen=True)
class SurrogateConfig(Component):
    """Which surrogate fitness a run may use, and how (static structure; the probability of the real evaluation
    per generation is the traced ``HParams.theta``)."""
    key = "surrogate"
    source: str = "critic"           # none, critic (the RL critic's Q) or pevfa (the PeVFA's Q(s, a, W))
    form: str = "hstep"              # hstep: H real steps, then the value at s_H; buffer: no steps, the mean value
                                     # over stored states
    usage: str = "generation"        # generation: a coin per generation (theta); individual: ask 2N, keep the
                                     # surrogate's best N for the real evaluation (Individual Control)
    horizon: int = 200               # H of the H-step form
    states: int = 256                # buffer states the Buffer form averages over
    check_every: int = 0             # > 0: every this many generations in which the surrogate is used, also play
                                     # the population's full episodes (uncounted) and log the surrogate's Spearman
                                     # rho and error against them (the paper's Figure 8)

    def __post_init__(self):
        need_choice(self, "surrogate", "source", SOURCES)
        need_choice(self, "surrogate", "form", FORMS)
        need_choice(self, "surrogate", "usage", USAGES)
        need_ints(self, "surrogate", ("horizon", "states"), 1)
        need_ints(self, "surrogate", ("check_every",), 0)
        if self.usage == "individual":
            need(self.form == "buffer", "surrogate.usage", self.usage, "'generation' unless surrogate.form="
                 "'buffer' (Individual Control ranks 2N candidates before any of them plays)")


@dataclasses.dataclass(frozen=True)
class Surrogate:
    """One run's surrogate, as static structure: ``source`` critic | pevfa | none, ``form`` hstep | buffer,
    ``usage`` generation | individual, the H of the H-step form and the buffer states the Buffer form averages
    over."""
    source: str
    form: str
    usage: str
    horizon: int
    n_states: int

    @classmethod
    def from_config(cls, config: SurrogateConfig) -> "Surrogate":
        return cls(config.source, config.form, config.usage, config.horizon, config.states)

    @property
    def per_generation(self) -> bool:
        """A coin per generation decides whether the fitness is the surrogate's."""
        return self.source != "none" and self.usage == "generation"

    @property
    def per_individual(self) -> bool:
        return self.source != "none" and self.usage == "individual"

    @property
    def play_steps(self) -> int:
        """How far the population plays in a generation that uses the surrogate: H steps for the H-step form,
        none at all for a Buffer one (it reads stored states only)."""
        return self.horizon if self.form == "hstep" else 0

    def value_fn(self, rl, arch, learner_state):
        """``value(genome, obs [k, ...]) -> [k]``: the critic's (or PeVFA's) value of the genome's actions."""
        def value(genome, obs):
            a = arch.act(learner_state.shared, genome, obs)
            if self.source == "pevfa":
                return rl.pevfa_value(learner_state, obs, a, arch.head(genome))
            return rl.q_value(learner_state, obs, a)
        return value

    def fitness(self, value, genomes, gamma, *, traj=None, buffer=None, key=None, form: str | None = None):
        """[N] surrogate fitness of the stacked ``genomes``: from the H-step window ``traj`` played (its first N
        rows), or from ``n_states`` states of ``buffer`` drawn with ``key``. ``form`` overrides the run's (the
        Individual Control ranks with the Buffer form)."""
        if (form or self.form) == "hstep":
            n = jax.tree.leaves(genomes)[0].shape[0]
            q_h = jax.vmap(lambda g, o: value(g, o[None])[0])(genomes, traj.final_obs[:n])
            return hstep_bootstrap(traj.discounted[:n], q_h, traj.ended[:n], gamma, self.horizon)
        return buffer_fitness(value, genomes, replay_sample(buffer, key, self.n_states)["obs"])


def individual_control(key, wide_ea, ea_state, score, n: int) -> jax.Array:
    """Individual Control: ask the EA's distribution for 2N candidates and keep the N that ``score`` (the
    surrogate, flat genomes [2N, ...] -> [2N]) ranks best (ties by index)."""
    candidates = wide_ea.ask(key, ea_state)
    return candidates[jnp.argsort(-score(candidates), stable=True)[:n]]


def generation_control(key, theta) -> jax.Array:
    """One coin per generation: True = use the surrogate. ``theta`` is the probability of the REAL evaluation
    (the release's convention), so the surrogate is used with probability 1 - theta."""
    return jax.random.uniform(key) >= theta


def hstep_bootstrap(discounted, bootstrap_q, ended, gamma, horizon) -> jax.Array:
    """Critic (H-step bootstrap): sum_{t<H} gamma^t r_t + gamma^H Q(s_H, pi(s_H)), with no bootstrap term for an
    episode that ended inside the window."""
    return discounted + jnp.where(ended, 0.0, gamma ** horizon * bootstrap_q)


def buffer_fitness(value, genomes, states) -> jax.Array:
    """Critic/PeVFA (Buffer): per individual, mean_j value(genome_i, s_j) over buffer states ``states`` [k, ...].
    ``value(genome, obs [k, ...]) -> [k]`` (vmapped here over the stacked ``genomes``)."""
    return jax.vmap(lambda g: jnp.mean(value(g, states)))(genomes)


def top_k_mask(fitness, fraction) -> jax.Array:
    """Experience Filter: True for the individuals ranked in the top ``ceil(fraction * N)`` by fitness (ties by
    index). ``fraction`` may be traced; 1 keeps everybody."""
    n = fitness.shape[0]
    order = jnp.argsort(-fitness, stable=True)
    rank = jnp.zeros((n,), jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))
    return rank < jnp.ceil(fraction * n - 1e-6)
