"""What a run is: static structure in a frozen ``Config``, numbers that may be swept in a traced ``HParams``.

``Config`` fields decide shapes and which mechanisms exist (they are compiled in); ``HParams`` are leaves of the
training state, so ``vmap`` over a batch of them runs a whole sweep in one compiled program.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from flax import struct

from jerl.ea.cem import CEMParams
from jerl.ea.ga import PROB_FIELDS as GA_PROB_FIELDS, GAParams
from jerl.learners import LEARNERS
from jerl.learners.dqn.learner import DQNParams
from jerl.learners.sac.learner import SACParams
from jerl.learners.td3 import TD3Params

ARCHITECTURES = ("shared", "private")
EAS = ("cem", "ga", "bga", "pdga", "none")
SURROGATES = ("none", "critic_hstep", "critic_buffer", "pevfa_hstep", "pevfa_buffer")
SURROGATE_USAGES = ("generation", "individual")
INTERACTIONS = ("parallel", "ea_master", "rl_master")


@dataclasses.dataclass(frozen=True)
class Config:
    # task
    env: str = "pendulum"
    env_options: tuple = ()          # ((name, value), ...) passed to envs.make; a tuple keeps Config hashable
    # mechanisms (static)
    algo: str = "evorainbow"         # the preset this config came from (for the record)
    learner: str = "td3"             # the RL part: td3, sac or dqn (jerl.learners)
    architecture: str = "shared"
    interaction: str = "parallel"    # parallel: an RL actor learns beside the population and is injected into it
                                     # (EvoRainbow); ea_master: no RL actor, the first n_grad individuals take
                                     # gradient steps from one shared critic before they play (CEM-RL);
                                     # rl_master: the population is searched around the RL actor, which holds
                                     # the first (elite) slot every generation (Supe-RL)
    n_grad: int = 5                  # ea_master: individuals improved by gradient each generation
    portfolio_gammas: tuple = ()     # CERL: a portfolio of TD3 learners with these discounts sharing the buffer,
                                     # the explorers allocated among them by UCB (jerl.learners.portfolio)
    antithetic: bool = False         # CEM samples mirrored pairs mu +- e (CEM-RL); EvoRainbow does not
    ea: str = "cem"
    pop_size: int = 5
    surrogate: str = "critic_hstep"
    horizon: int = 200               # H of the H-step surrogate
    surrogate_states: int = 256      # buffer states the Buffer surrogates average over
    surrogate_check_every: int = 0   # > 0: every this many generations in which the surrogate is used, also play
                                     # the population's full episodes (uncounted) and log the surrogate's Spearman
                                     # rho and error against them (the paper's Figure 8)
    soft_update: bool = True         # genetic soft update of the RL actor toward the elite
    inject_every: int = 1            # generations between RL->population injections (0 = never)
    use_pevfa: bool = True           # ERL-Re2's PeVFA and representation loss (shared architecture)
    policy_guide: bool = False       # Elite Policy Guide: the RL actor also imitates the elite (td3.guide_weight)
    surrogate_usage: str = "generation"  # generation: a coin per generation (theta); individual: ask 2N, keep
                                         # the surrogate's best N for the real evaluation (Buffer surrogates)
    # sizes
    hidden: tuple = (400, 300)
    critic_hidden: tuple = (400, 300)
    batch_size: int = 128
    buffer_size: int = 1_000_000
    num_envs: int = 1                # RL explorers per generation (each plays one episode, or see below)
    restart_explorers: bool = False  # explorers start a new episode when theirs ends, so each plays exactly
                                     # episode_length frames per generation (frame-driven, as TD3/SAC/DQN are
                                     # usually run) instead of one episode (as the ERL family's RL actor does)
    num_test_episodes: int = 10      # uncounted test episodes for the champion and for the RL actor
    warmup_frames: int = 10_000      # RL frames of uniform random actions; the population plays only after
    learning_starts: int = 5_000     # replay size before TD3 trains
    frames: int = 1_000_000          # stop at the first generation that reaches this many stored frames
    gens_per_chunk: int = 10         # generations per compiled chunk (logging happens between chunks)
    visit_bins: int = 0              # > 0: count where the population and RL explorers went, this many bins
                                     # per unit of length (tasks with a position: the mazes), in state.visits

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    @property
    def env_kwargs(self) -> dict:
        return dict(self.env_options)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_options"] = dict(self.env_options)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config field(s) {', '.join(unknown)}: fields are {', '.join(sorted(names))}")
        d = dict(d)
        for name in ("hidden", "critic_hidden", "portfolio_gammas"):
            if name in d:
                d[name] = tuple(d[name])
        if "env_options" in d:
            d["env_options"] = tuple(sorted(dict(d["env_options"]).items()))
        return cls(**d)


@struct.dataclass
class HParams:
    """Traced numeric hyperparameters of one run (one seed, one point of a sweep). Each learner and the EA own a
    group (``td3.gamma``, ``cem.damp_init``); a run reads only its own learner's group."""
    td3: TD3Params = TD3Params()
    sac: SACParams = SACParams()
    dqn: DQNParams = DQNParams()
    cem: CEMParams = CEMParams()
    ga: GAParams = GAParams()
    theta: float = 1.0               # probability of the REAL (full-episode) evaluation in a generation
    tau_ea: float = 0.0              # genetic soft update coefficient (0 = off)
    keep_fraction: float = 1.0       # Experience Filter: only the top fraction of the population (by fitness)
                                     # enters the replay buffer (1 = everybody; the RL explorers always do)

    @classmethod
    def groups(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.name not in _SCALARS)

    def to_dict(self) -> dict:
        return {**{g: _floats(getattr(self, g)) for g in self.groups()},
                **{k: float(getattr(self, k)) for k in _SCALARS}}

    @classmethod
    def from_dict(cls, d: dict) -> "HParams":
        # A group missing from ``d`` (a run saved before that learner existed) keeps its defaults.
        flat = {k: v for k, v in d.items() if k in _SCALARS}
        for group in cls.groups():
            flat.update({f"{group}.{k}": v for k, v in d.get(group, {}).items()})
        return replace_hparams(cls(), flat)


_SCALARS = ("theta", "tau_ea", "keep_fraction")
# Fields that are probabilities or rates, in any group.
_UNIT_INTERVAL = ("theta", "tau_ea", "keep_fraction", "tau", "gamma", "damp_decay", "eps_start", "eps_end",
                  "rms_decay", *GA_PROB_FIELDS)
_POSITIVE = ("init_alpha",)          # a temperature starts at log(init_alpha)


def _floats(dc) -> dict:
    return {f.name: float(getattr(dc, f.name)) for f in dataclasses.fields(dc)}


def replace_hparams(hp: HParams, overrides: dict[str, Any]) -> HParams:
    """Apply ``{"theta": 0.2, "td3.gamma": 0.999, "cem.damp_init": 1e-4}``-style overrides, naming bad keys."""
    groups = HParams.groups()
    allowed = ", ".join([*_SCALARS, *(f"{g}.<field>" for g in groups)])
    for key, value in overrides.items():
        group, _, name = key.rpartition(".")
        if group == "":
            if name not in _SCALARS:
                raise ValueError(f"unknown hyperparameter {key!r}: use {allowed}")
            hp = hp.replace(**{name: value})
        elif group in groups:
            sub = getattr(hp, group)
            names = [f.name for f in dataclasses.fields(sub)]
            if name not in names:
                raise ValueError(f"unknown hyperparameter {key!r}: {group} has {', '.join(names)}")
            hp = hp.replace(**{group: sub.replace(**{name: value})})
        else:
            raise ValueError(f"unknown hyperparameter group in {key!r}: use {allowed}")
    return hp


def validate(config: Config, hp: HParams | None = None, episode_length: int | None = None) -> None:
    """Check every field, naming the field, the value and what is allowed."""
    def need(ok, field, value, allowed):
        if not ok:
            raise ValueError(f"config.{field} = {value!r} is not allowed: {field} must be {allowed}")

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    need(isinstance(config.env, str), "env", config.env, "a task name (a string)")
    need(config.learner in LEARNERS, "learner", config.learner, f"one of {LEARNERS}")
    need(config.architecture in ARCHITECTURES, "architecture", config.architecture, f"one of {ARCHITECTURES}")
    need(config.ea in EAS, "ea", config.ea, f"one of {EAS}")
    need(config.surrogate in SURROGATES, "surrogate", config.surrogate, f"one of {SURROGATES}")
    for name in ("batch_size", "buffer_size", "horizon", "frames", "gens_per_chunk", "surrogate_states"):
        v = getattr(config, name)
        need(is_int(v) and v >= 1, name, v, "an integer >= 1")
    for name in ("num_envs", "pop_size", "num_test_episodes", "warmup_frames", "learning_starts", "inject_every",
                 "visit_bins", "surrogate_check_every"):
        v = getattr(config, name)
        need(is_int(v) and v >= 0, name, v, "an integer >= 0")
    for name in ("soft_update", "use_pevfa", "policy_guide", "restart_explorers", "antithetic"):
        need(isinstance(getattr(config, name), bool), name, getattr(config, name), "True or False")
    for name in ("hidden", "critic_hidden"):
        v = getattr(config, name)
        need(isinstance(v, tuple) and len(v) >= 1 and all(is_int(w) and w >= 1 for w in v), name, v,
             "a non-empty tuple of integers >= 1")
    need(isinstance(config.env_options, tuple) and all(isinstance(o, tuple) and len(o) == 2 and
                                                       isinstance(o[0], str) for o in config.env_options),
         "env_options", config.env_options, "a tuple of (name, value) pairs")
    need(config.batch_size <= config.buffer_size, "batch_size", config.batch_size,
         f"<= buffer_size ({config.buffer_size})")
    # Learning waits for learning_starts rows in the buffer, which never holds more than buffer_size: a larger
    # value would run to the end without a single update.
    need(config.learning_starts <= config.buffer_size, "learning_starts", config.learning_starts,
         f"<= buffer_size ({config.buffer_size}): the replay buffer never holds more rows, so learning would "
         "never start")
    if config.ea != "none":
        need(config.pop_size >= 2, "pop_size", config.pop_size, f">= 2 with ea={config.ea!r}")
    else:
        need(config.pop_size == 0, "pop_size", config.pop_size, "0 when ea='none' (no population)")
    if config.use_pevfa:
        need(config.learner == "td3", "use_pevfa", config.use_pevfa,
             f"False with learner={config.learner!r} (jerl's PeVFA and representation loss are TD3's)")
        need(config.architecture == "shared", "use_pevfa", config.use_pevfa,
             "False unless architecture='shared' (a PeVFA reads linear heads)")
    if config.surrogate != "none":
        need(config.pop_size >= 1, "surrogate", config.surrogate, "'none' when there is no population")
    need(config.interaction in INTERACTIONS, "interaction", config.interaction, f"one of {INTERACTIONS}")
    if config.interaction == "ea_master":
        # CEM-RL: whole actors improved by a TD3 critic; there is no RL actor to explore, inject or soft-update.
        for name, want, why in (("learner", "td3", "the gradient phase is TD3's"),
                                ("architecture", "private", "CEM-RL improves whole actors"),
                                ("ea", "cem", "CEM-RL's EA"), ("num_envs", 0, "there is no RL actor to explore"),
                                ("warmup_frames", 0, "the population plays from the first frame"),
                                ("inject_every", 0, "there is no RL actor to inject"),
                                ("soft_update", False, "there is no RL actor to soft-update"),
                                ("policy_guide", False, "there is no RL actor to guide")):
            need(getattr(config, name) == want, name, getattr(config, name), f"{want!r} with interaction="
                 f"'ea_master' ({why})")
        need(is_int(config.n_grad) and 1 <= config.n_grad <= config.pop_size, "n_grad", config.n_grad,
             f"an integer in [1, pop_size={config.pop_size}]")
    else:
        need(config.num_envs >= 1, "num_envs", config.num_envs, f">= 1 with interaction={config.interaction!r}")
    if config.interaction == "rl_master":
        need(config.pop_size >= 2, "pop_size", config.pop_size, ">= 2 with interaction='rl_master' (the RL "
             "actor and the individuals searched around it)")
    if config.ea == "pdga":
        need(config.learner in ("td3", "sac"), "ea", config.ea, "not 'pdga' with discrete actions (PD-GA "
             "distils and mutates through the policy's continuous actions): use ga, bga or cem")
    if config.portfolio_gammas:
        g = config.portfolio_gammas
        need(isinstance(g, tuple) and len(g) >= 2 and all(isinstance(x, float) and 0 < x < 1 for x in g),
             "portfolio_gammas", g, "() or a tuple of at least 2 discounts in (0, 1)")
        for name, want in (("learner", "td3"), ("architecture", "private"), ("use_pevfa", False),
                           ("soft_update", False), ("policy_guide", False), ("interaction", "parallel")):
            need(getattr(config, name) == want, name, getattr(config, name),
                 f"{want!r} with a learner portfolio (portfolio_gammas)")
    if config.antithetic:
        need(config.ea == "cem" and config.pop_size % 2 == 0, "antithetic", config.antithetic,
             "False unless ea='cem' with an even pop_size (mirrored pairs)")
    need(config.surrogate_usage in SURROGATE_USAGES, "surrogate_usage", config.surrogate_usage,
         f"one of {SURROGATE_USAGES}")
    if config.surrogate_usage == "individual":
        need(config.ea == "cem", "surrogate_usage", config.surrogate_usage,
             "'generation' unless ea='cem' (Individual Control samples 2N candidates from CEM's distribution)")
        need(config.surrogate.endswith("_buffer"), "surrogate_usage", config.surrogate_usage,
             "'generation' unless surrogate is critic_buffer or pevfa_buffer (Individual Control ranks 2N "
             "candidates before any of them plays)")
    if config.policy_guide:
        need(config.learner == "td3" and config.pop_size > 0, "policy_guide", config.policy_guide,
             "False unless learner='td3' with a population")
    if config.surrogate.startswith("pevfa"):
        need(config.use_pevfa, "surrogate", config.surrogate, "a critic_* surrogate unless use_pevfa=True "
             "(a PeVFA surrogate reads the PeVFA)")
    if episode_length is not None:
        need(config.horizon <= episode_length, "horizon", config.horizon,
             f"<= the episode length ({episode_length})")
    if hp is not None:
        validate_hparams(hp)


def validate_hparams(hp: HParams) -> None:
    """Probabilities and rates in [0, 1], everything else finite and >= 0; the error names the field."""
    def number(name, v):
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"hparam {name} = {v!r} is not allowed: {name} must be a number") from None
        return v

    values = {k: getattr(hp, k) for k in _SCALARS}
    for g in HParams.groups():
        sub = getattr(hp, g)
        values.update({f"{g}.{f.name}": getattr(sub, f.name) for f in dataclasses.fields(sub)})
    for name, v in values.items():
        v = number(name, v)
        if name.rpartition(".")[2] in _UNIT_INTERVAL:
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"hparam {name} = {v!r} is not allowed: {name} must be a number in [0, 1]")
        elif name.rpartition(".")[2] in _POSITIVE and not (math.isfinite(v) and v > 0):
            raise ValueError(f"hparam {name} = {v!r} is not allowed: {name} must be a finite number > 0")
        elif not (math.isfinite(v) and v >= 0):
            raise ValueError(f"hparam {name} = {v!r} is not allowed: {name} must be a finite number >= 0")
