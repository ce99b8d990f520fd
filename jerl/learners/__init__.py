"""Gradient learners (the "RL" half of ERL). Each is init / train over explicit state, and offers the ERL step
what ``Learner`` below declares. Learners are imported lazily so that a run pays only for its own."""
from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

from flax import struct

LEARNERS = ("td3", "sac", "dqn")


@struct.dataclass
class PopulationSignals:
    """What the population hands the learner in a generation, as one optional pytree. Only TD3 reads it (ERL-Re2's
    PeVFA and representation term, the Elite Policy Guide); SAC and DQN learn from the shared buffer alone and
    ignore it. Every field defaults to "no population"."""
    heads: Any = None        # [K, ...] the population's linear heads and the RL actor's (the PeVFA's inputs);
                             # None: the RL actor's own head only
    ea_active: Any = False   # the population has played: the representation also follows the PeVFA's term
    guide: Any = None        # the elite genome the actor imitates (Elite Policy Guide); None: no guide
    guide_on: Any = False    # whether it imitates this generation (not when the elite is the RL copy)


@runtime_checkable
class Learner(Protocol):
    """What the generation step needs from an RL learner. Optional capabilities are declared as class
    attributes, so the step reads them instead of probing the learner or its state:

    * ``observes``: the learner has ``observe(state, explorer_returns) -> state``, told the explorers' returns
      after each rollout (CERL's portfolio allocates its explorers with it).
    * ``soft_updated``: the fields of its state that the genetic soft update moves toward the elite (the actor,
      and its target network where the learner keeps one); () where nothing may be moved.

    Capabilities that only some presets use are methods the step calls only where the config asks for them:
    ``improve`` (EA-Master's gradient phase, TD3) and ``pevfa_value`` (the PeVFA surrogate, TD3 with use_pevfa).
    """
    observes: ClassVar[bool]
    soft_updated: ClassVar[tuple]

    def init(self, key, hp=None) -> Any:
        """The learner's state: ``state.shared`` and ``state.actor`` (a genome in the architecture's format)."""

    def train(self, state, buffer, key, num_updates, hp,
              population: PopulationSignals | None = None) -> tuple[Any, dict]:
        """``num_updates`` (traced) gradient iterations on ``buffer``; (state, mean losses). ``population``: what
        the population tells the learner this generation (None: nothing, as for plain RL)."""

    def explore(self, state, obs, key, hp, frames=None) -> Any:
        """The RL actor's exploration actions for ``obs`` (``frames``: RL frames so far, for schedules)."""

    def q_value(self, state, obs, action) -> Any:
        """[B] the critic's value, which the fitness surrogates bootstrap with."""


def make_learner(config, arch):
    if config.learner == "td3":
        from jerl.learners.td3 import TD3
        td3 = TD3(arch, tuple(config.critic_hidden), config.batch_size, use_pevfa=config.use_pevfa,
                  policy_guide=config.policy_guide)
        if config.portfolio_gammas:
            from jerl.learners.portfolio import Portfolio
            return Portfolio(td3, tuple(config.portfolio_gammas), config.num_envs)
        return td3
    if config.learner == "sac":
        from jerl.learners.sac import SAC
        return SAC(arch, tuple(config.critic_hidden), config.batch_size)
    if config.learner == "dqn":
        from jerl.learners.dqn import DQN
        if not arch.discrete or len(arch.obs_shape) != 3:
            raise ValueError(f"config.learner = 'dqn' needs image observations and discrete actions (MinAtar); "
                             f"got observation shape {arch.obs_shape or (arch.obs_size,)}, discrete={arch.discrete}")
        return DQN(arch, config.batch_size)
    raise ValueError(f"config.learner = {config.learner!r} is not allowed: learner must be one of {LEARNERS}")
