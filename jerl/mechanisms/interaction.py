"""The three interaction modes between the population and the RL learner (the paper's Section 3.2), as small
objects that supply the generation step's hooks, so the step never asks which mode it runs.

* ``Parallel`` (ERL, ERL-Re2, EvoRainbow): an RL actor learns beside the population from the shared buffer and is
  injected where the EA's own rule puts it; the algorithm's own policy is that actor.
* ``RLMaster`` (Supe-RL): the EA searches around the RL actor, which holds the first (elite) slot every
  generation.
* ``EAMaster`` (CEM-RL): there is no RL actor; the first ``n_grad`` individuals take gradient steps from one
  shared critic before they play, and the algorithm's own policy is the CEM mean.

Hooks, in the order the step calls them:
  ``centre(ea, ea_state, rl_flat)``              the EA state the population is asked from
  ``before_play(learner, samples, buffer, key, last_frames, active, hp)``
                                                 (learner state, samples, losses) before the rollout
  ``learns_after_play``                          the learner trains after the rollout (EA-Master's critic
                                                 trained in ``before_play``)
  ``rl_slot(ea, fitness, inject)``               where the RL actor is injected next generation
  ``own_policy(ea_state, rl_flat)``              the policy tested beside the champion
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jerl import population
from jerl.component import Component, need, need_bools, need_choice, need_ints

MODES = ("parallel", "ea_master", "rl_master")


@dataclasses.dataclass(frozen=True)
class InteractionConfig(Component):
    """How the population and the RL learner work together (static structure; the genetic soft update's
    coefficient is the traced ``HParams.tau_ea``)."""
    key = "interaction"
    mode: str = "parallel"           # parallel: an RL actor learns beside the population and is injected into it
                                     # (EvoRainbow); ea_master: no RL actor, the first n_grad individuals take
                                     # gradient steps from one shared critic before they play (CEM-RL);
                                     # rl_master: the population is searched around the RL actor, which holds
                                     # the first (elite) slot every generation (Supe-RL)
    n_grad: int = 5                  # ea_master: individuals improved by gradient each generation
    inject_every: int = 1            # generations between RL->population injections (0 = never)
    soft_update: bool = True         # genetic soft update of the RL actor toward the elite
    policy_guide: bool = False       # Elite Policy Guide: the RL actor also imitates the elite (td3.guide_weight)

    def __post_init__(self):
        need_choice(self, "interaction", "mode", MODES)
        need_ints(self, "interaction", ("n_grad",), 1)
        need_ints(self, "interaction", ("inject_every",), 0)
        need_bools(self, "interaction", ("soft_update", "policy_guide"))
        if self.mode == "ea_master":
            # CEM-RL: whole actors improved by a TD3 critic; there is no RL actor to inject, soft-update or guide.
            for name, want, why in (("inject_every", 0, "there is no RL actor to inject"),
                                    ("soft_update", False, "there is no RL actor to soft-update"),
                                    ("policy_guide", False, "there is no RL actor to guide")):
                need(getattr(self, name) == want, f"interaction.{name}", getattr(self, name),
                     f"{want!r} with interaction.mode='ea_master' ({why})")


class Parallel:
    name = "parallel"
    learns_after_play = True

    def centre(self, ea, ea_state, rl_flat):
        return ea_state

    def before_play(self, learner, samples, buffer, key, last_frames, active, hp):
        return learner, samples, {}

    def rl_slot(self, ea, fitness, inject):
        return ea.rl_slot(fitness, inject)

    def own_policy(self, ea_state, rl_flat):
        return rl_flat


class RLMaster(Parallel):
    name = "rl_master"

    def centre(self, ea, ea_state, rl_flat):
        return ea.recentre(ea_state, rl_flat)

    def rl_slot(self, ea, fitness, inject):
        return jnp.int32(0)


class EAMaster:
    """CEM-RL's gradient phase (Pourchot & Sigaud 2019, ``es_grad.py``): individuals 0..n_grad-1 in turn, each
    with ``last_frames // n_grad`` critic iterations and ``last_frames`` actor iterations (CEM-RL's counts, from
    the frames of the previous generation), once the buffer holds ``learning_starts`` rows."""
    name = "ea_master"
    learns_after_play = False

    def __init__(self, rl, unravel, n_grad: int, learning_starts: int):
        self.rl, self.unravel = rl, unravel      # the learner (its ``improve``) and flat genome -> genome
        self.n_grad, self.learning_starts = int(n_grad), int(learning_starts)

    def centre(self, ea, ea_state, rl_flat):
        return ea_state

    def before_play(self, learner, samples, buffer, key, last_frames, active, hp):
        G = self.n_grad
        train = (buffer.size >= self.learning_starts) & active
        actor_steps = jnp.where(train, last_frames, 0)
        critic_steps = actor_steps // G

        def one(learner, xs):
            flat, k = xs
            learner, genome, m = self.rl.improve(learner, self.unravel(flat), buffer, k, critic_steps,
                                                 actor_steps, hp)
            return learner, (population.flatten(genome)[0], m)

        learner, (better, m) = jax.lax.scan(one, learner, (samples[:G], jax.random.split(key, G)))
        losses = {k: v.mean() for k, v in m.items()}
        return learner, samples.at[:G].set(better), {**losses, "n_updates": G * (critic_steps + actor_steps)}

    def rl_slot(self, ea, fitness, inject):
        return ea.rl_slot(fitness, inject)      # never used: EA-Master injects nothing (inject_every = 0)

    def own_policy(self, ea_state, rl_flat):
        return ea_state.mean


def make_interaction(config, rl, unravel):
    """The run's mode (``config``: the whole ``Config``; EA-Master's gradient phase waits for learning_starts)."""
    mode = config.interaction.mode
    if mode == "parallel":
        return Parallel()
    if mode == "rl_master":
        return RLMaster()
    return EAMaster(rl, unravel, config.interaction.n_grad, config.learning_starts)
