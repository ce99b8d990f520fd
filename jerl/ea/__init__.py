"""Evolutionary algorithms as init / ask / tell over flat genomes: sepCEM, the vanilla GA, the behaviour-level GA
and PD-GA. Every EA has the one signature ``EA`` declares (evosax's), so the generation step never asks which EA
it holds."""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Protocol, runtime_checkable

import jax

from jerl.component import Component, is_int, need, need_bools, need_choice
from jerl.ea.cem import CEMParams, CEMState, SepCEM
from jerl.ea.ga import GA, BehaviourGA, GAParams, GAState

EAS = ("cem", "ga", "bga", "pdga", "none")


@dataclasses.dataclass(frozen=True)
class EAConfig(Component):
    """Which EA searches the population, and its size (static structure; its numbers are ``HParams.cem`` or
    ``HParams.ga``). ``name`` none: no population (plain RL)."""
    key = "ea"
    name: str = "cem"                # cem (sepCEM), ga (vanilla GA), bga (behaviour-level GA), pdga (PD-GA), none
    pop_size: int = 5
    antithetic: bool = False         # CEM samples mirrored pairs mu +- e (CEM-RL); EvoRainbow does not

    def __post_init__(self):
        need_choice(self, "ea", "name", EAS)
        need_bools(self, "ea", ("antithetic",))
        if self.name == "none":
            need(self.pop_size == 0, "ea.pop_size", self.pop_size, "0 when ea.name='none' (no population)")
        else:
            need(is_int(self.pop_size) and self.pop_size >= 2, "ea.pop_size", self.pop_size,
                 f"an integer >= 2 with ea.name={self.name!r}")
        if self.antithetic:
            need(self.name == "cem" and self.pop_size % 2 == 0, "ea.antithetic", self.antithetic,
                 "False unless ea.name='cem' with an even pop_size (mirrored pairs)")

    @property
    def has_population(self) -> bool:
        return self.name != "none"


@runtime_checkable
class EA(Protocol):
    """What the generation step needs from an EA. Static structure (sizes, operators) lives on the object; the
    numbers live in a traced ``Params`` pytree, ``hp.<params_group>`` of the run's ``HParams``.

    * ``params_group``: the name of its group of the traced hyperparameters (``"cem"``, ``"ga"``).
    * ``uses_context``: ``tell`` reads a context besides the fitness (PD-GA: the critic and the states each
      individual visited); the step builds one only then.
    """
    params_group: ClassVar[str]
    uses_context: ClassVar[bool]
    pop_size: int
    num_params: int

    def init(self, key: jax.Array, template_or_population: jax.Array, params: Any) -> Any:
        """The EA's state: from one genome (CEM's mean) or a whole population [pop, num_params] (the GAs)."""

    def start(self, key: jax.Array, random_genome, params: Any) -> Any:
        """The first state of a run, drawing what ``init`` needs from ``random_genome(key) -> flat genome`` (CEM:
        one mean; a GA: a whole population)."""

    def ask(self, key: jax.Array, state: Any, params: Any = None) -> jax.Array:
        """This generation's genomes [pop, num_params]."""

    def tell(self, key: jax.Array, population: jax.Array, fitness: jax.Array, state: Any, params: Any,
             context: Any = None) -> Any:
        """The next state from the evaluated ``population`` (the RL copy in its slot) and its fitness (higher
        is better)."""

    def recentre(self, state: Any, genome: jax.Array) -> Any:
        """The search moved onto ``genome`` (RL-Master: the population is searched around the RL actor)."""

    def rl_slot(self, fitness: jax.Array, inject) -> jax.Array:
        """The EA's own injection rule: the slot the RL actor takes next generation (-1 for none)."""


def make_ea(config, template, arch):
    """The run's EA over flat genomes of ``template`` (one genome of ``arch``), or None without population. CEM
    samples afresh every generation; the GAs keep a population (their elites first, the last slot never an
    elite: where the RL actor is injected)."""
    from jerl import population
    from jerl.ea.ga import layout_from_tree
    from jerl.ea.pdga import PDGA

    ea = config.ea
    size, n = population.flatten(template)[0].shape[0], ea.pop_size
    if ea.name == "cem":
        return SepCEM(size, n, antithetic=ea.antithetic)
    if ea.name == "ga":
        return GA(size, n, layout=layout_from_tree(template))
    if ea.name == "pdga":
        return PDGA(size, n, layout=layout_from_tree(template))
    if ea.name == "bga":
        return BehaviourGA(arch.hidden[-1], arch.action_size, n)
    return None


__all__ = ["EA", "EAConfig", "EAS", "make_ea", "CEMParams", "CEMState", "SepCEM", "GA", "BehaviourGA", "GAParams",
           "GAState"]
