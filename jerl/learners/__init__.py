"""Gradient learners (the "RL" half of ERL). Each is init / train over explicit state, and offers the ERL step
what ``Learner`` below declares. Learners are imported lazily so that a run pays only for its own."""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Protocol, runtime_checkable

from flax import struct

from jerl.component import Component, need, need_bools, need_choice, need_ints, need_widths

LEARNERS = ("td3", "sac", "dqn")
ARCHITECTURES = ("shared", "private")


@dataclasses.dataclass(frozen=True)
class LearnerConfig(Component):
    """The RL learner and the networks it shares with the population (static structure; its numbers are
    ``HParams.td3``, ``.sac`` or ``.dqn``)."""
    key = "learner"
    name: str = "td3"                # td3, sac or dqn
    architecture: str = "shared"     # shared: one representation, genomes are linear heads (ERL-Re2, EvoRainbow);
                                     # private: a genome is a whole actor
    use_pevfa: bool = True           # ERL-Re2's PeVFA and representation loss (TD3 or SAC, shared architecture)
    portfolio_gammas: tuple = ()     # CERL: a portfolio of TD3 learners with these discounts sharing the buffer,
                                     # the explorers allocated among them by UCB (jerl.learners.portfolio)
    hidden: tuple = (400, 300)       # the actor's (shared: the representation's) widths
    critic_hidden: tuple = (400, 300)
    batch_size: int = 128

    def __post_init__(self):
        need_choice(self, "learner", "name", LEARNERS)
        need_choice(self, "learner", "architecture", ARCHITECTURES)
        need_bools(self, "learner", ("use_pevfa",))
        need_widths(self, "learner", ("hidden", "critic_hidden"))
        need_ints(self, "learner", ("batch_size",), 1)
        if self.use_pevfa:
            # A discrete head's policy is an argmax, through which the population's term sends the
            # representation no gradient: DQN has no PeVFA here.
            need(self.name in ("td3", "sac"), "learner.use_pevfa", self.use_pevfa,
                 f"False with learner.name={self.name!r} (the PeVFA's representation term needs a deterministic "
                 "continuous policy: td3 or sac)")
            need(self.architecture == "shared", "learner.use_pevfa", self.use_pevfa,
                 "False unless learner.architecture='shared' (a PeVFA reads linear heads)")
        g = self.portfolio_gammas
        if g:
            need(isinstance(g, tuple) and len(g) >= 2 and all(isinstance(x, float) and 0 < x < 1 for x in g),
                 "learner.portfolio_gammas", g, "() or a tuple of at least 2 discounts in (0, 1)")
            for name, want in (("name", "td3"), ("architecture", "private"), ("use_pevfa", False)):
                need(getattr(self, name) == want, f"learner.{name}", getattr(self, name),
                     f"{want!r} with a learner portfolio (learner.portfolio_gammas)")


@struct.dataclass
class PopulationSignals:
    """What the population hands the learner in a generation, as one optional pytree. TD3 reads it (ERL-Re2's
    PeVFA and representation term, the Elite Policy Guide), SAC its PeVFA fields; DQN learns from the shared
    buffer alone and ignores it. Every field defaults to "no population"."""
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
    ``improve`` (EA-Master's gradient phase, TD3) and ``pevfa_value`` (the PeVFA surrogate, TD3 or SAC with
    use_pevfa).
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
    """The run's learner over ``arch`` (``config``: the whole ``Config``; the Elite Policy Guide is the
    interaction's and a portfolio allocates the run's explorers)."""
    lc = config.learner
    if lc.name == "td3":
        from jerl.learners.td3 import TD3
        td3 = TD3(arch, lc.critic_hidden, lc.batch_size, use_pevfa=lc.use_pevfa,
                  policy_guide=config.interaction.policy_guide)
        if lc.portfolio_gammas:
            from jerl.learners.portfolio import Portfolio
            return Portfolio(td3, lc.portfolio_gammas, config.num_envs)
        return td3
    if lc.name == "sac":
        from jerl.learners.sac import SAC
        return SAC(arch, lc.critic_hidden, lc.batch_size, use_pevfa=lc.use_pevfa)
    from jerl.learners.dqn import DQN
    if not arch.discrete or len(arch.obs_shape) != 3:
        raise ValueError(f"config.learner.name = 'dqn' needs image observations and discrete actions (MinAtar); "
                         f"got observation shape {arch.obs_shape or (arch.obs_size,)}, discrete={arch.discrete}")
    return DQN(arch, lc.batch_size)
