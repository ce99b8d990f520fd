"""Evolutionary algorithms as init / ask / tell over flat genomes: sepCEM, the vanilla GA, the behaviour-level GA."""
from jerl.ea.cem import CEMParams, CEMState, SepCEM
from jerl.ea.ga import GA, BehaviourGA, GAParams, GAState

__all__ = ["CEMParams", "CEMState", "SepCEM", "GA", "BehaviourGA", "GAParams", "GAState"]
