"""Evolutionary algorithms as init / ask / tell over flat genomes: sepCEM, the vanilla GA, the behaviour-level GA
and PD-GA. Every EA has the one signature ``EA`` declares (evosax's), so the generation step never asks which EA
it holds."""
from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import jax

from jerl.ea.cem import CEMParams, CEMState, SepCEM
from jerl.ea.ga import GA, BehaviourGA, GAParams, GAState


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

    size, n = population.flatten(template)[0].shape[0], config.pop_size
    if config.ea == "cem":
        return SepCEM(size, n, antithetic=config.antithetic)
    if config.ea == "ga":
        return GA(size, n, layout=layout_from_tree(template))
    if config.ea == "pdga":
        return PDGA(size, n, layout=layout_from_tree(template))
    if config.ea == "bga":
        if arch.name != "shared":
            raise ValueError("config.ea = 'bga' is not allowed with architecture='private': the behaviour-"
                             "level GA recombines the action columns of linear heads (architecture='shared')")
        return BehaviourGA(arch.hidden[-1], arch.action_size, n)
    return None


__all__ = ["EA", "make_ea", "CEMParams", "CEMState", "SepCEM", "GA", "BehaviourGA", "GAParams", "GAState"]
