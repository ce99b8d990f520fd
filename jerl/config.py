"""What a run is: static structure in a frozen ``Config``, numbers that may be swept in a traced ``HParams``.

``Config`` fields decide shapes and which mechanisms exist (they are compiled in); ``HParams`` are leaves of the
training state, so ``vmap`` over a batch of them runs a whole sweep in one compiled program.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

from flax import struct

from jerl.component import need, need_bools, need_ints
from jerl.ea import EAConfig
from jerl.ea.cem import CEMParams
from jerl.ea.ga import PROB_FIELDS as GA_PROB_FIELDS, GAParams
from jerl.learners import LearnerConfig
from jerl.learners.dqn.learner import DQNParams
from jerl.learners.sac.learner import SACParams
from jerl.learners.td3 import TD3Params
from jerl.mechanisms.interaction import InteractionConfig
from jerl.mechanisms.surrogate import SurrogateConfig

COMPONENTS = {"learner": LearnerConfig, "ea": EAConfig, "surrogate": SurrogateConfig,
              "interaction": InteractionConfig}


@dataclasses.dataclass(frozen=True)
class Config:
    """A run's static structure: the task, the four components (each checks its own fields) and the run's own
    sizes. Making one checks the rules between components, so an invalid Config cannot exist. A component may
    be given as a dict of its fields (``Config(ea={"pop_size": 10})``: the rest keep their defaults; in
    ``replace`` the rest keep this config's values)."""
    # task
    env: str = "pendulum"
    env_options: tuple = ()          # ((name, value), ...) passed to envs.make; a tuple keeps Config hashable
    algo: str = "evorainbow"         # the preset this config came from (for the record)
    # the components
    learner: LearnerConfig = LearnerConfig()
    ea: EAConfig = EAConfig()
    surrogate: SurrogateConfig = SurrogateConfig()
    interaction: InteractionConfig = InteractionConfig()
    # the RL explorers and the replay
    num_envs: int = 1                # RL explorers per generation (each plays one episode, or see below)
    restart_explorers: bool = False  # explorers start a new episode when theirs ends, so each plays exactly
                                     # episode_length frames per generation (frame-driven, as TD3/SAC/DQN are
                                     # usually run) instead of one episode (as the ERL family's RL actor does)
    explore_window: int = 0          # > 0 (with restart_explorers): each explorer plays this many steps per
                                     # generation and carries its episode on into the next (state.explorers),
                                     # so the exploring policy changes every explore_window x num_envs frames,
                                     # not every episode (Brax's SAC and rejax's TD3 update every num_envs frames)
    warmup_frames: int = 10_000      # RL frames of uniform random actions; the population plays only after
    learning_starts: int = 5_000     # replay size before the learner trains
    buffer_size: int = 1_000_000
    # the run
    num_test_episodes: int = 10      # uncounted test episodes for the champion and for the RL actor
    test_every: int = 1              # generations between those tests (NaN in between): each costs a whole
                                     # episode of sequential steps, which short explore windows would pay often
    persistent_tests: bool = False   # (explore windows, no population) a test episode is played window by
                                     # window beside the explorers, by the actor as it was when the test began,
                                     # so it costs no sequential steps of its own; its metrics come on the row
                                     # of the generation where its episodes ended, with rl_test_frames naming
                                     # the row it tests (jerl.scores puts it back there; float32, exact below
                                     # 2^24 frames). A test due while one is still going, or ends in that
                                     # generation, is skipped: none is with test_every > episode / window
    frames: int = 1_000_000          # stop at the first generation that reaches this many stored frames
    gens_per_chunk: int = 10         # generations per compiled chunk (logging happens between chunks)
    visit_bins: int = 0              # > 0: count where the population and RL explorers went, this many bins
                                     # per unit of length (tasks with a position: the mazes), in state.visits

    def __post_init__(self):
        for name, cls in COMPONENTS.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, cls().replace(**v))
            elif not isinstance(v, cls):
                need(False, name, v, f"a {cls.__name__} or a dict of its fields (e.g. {name}=dict("
                     f"{dataclasses.fields(cls)[0].name}=...))")
        _check_run(self)
        _check_between_components(self)

    def replace(self, **kw) -> "Config":
        """A copy with ``kw`` replaced; a component given as a dict updates this config's component."""
        unknown = sorted(set(kw) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown config field(s) {', '.join(unknown)}: {_fields_help()}")
        kw = {k: getattr(self, k).replace(**v) if k in COMPONENTS and isinstance(v, dict) else v
              for k, v in kw.items()}
        return dataclasses.replace(self, **kw)

    def override(self, dotted: dict[str, Any]) -> "Config":
        """A copy with ``{"ea.pop_size": 10, "surrogate.form": "buffer", "frames": 10_000}``-style overrides
        (the CLI's ``--cfg``), all applied at once so that no half-changed config is checked."""
        return self.replace(**_nest(dotted))

    @property
    def env_kwargs(self) -> dict:
        return dict(self.env_options)

    @property
    def has_population(self) -> bool:
        return self.ea.has_population

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d.update({name: getattr(self, name).to_dict() for name in COMPONENTS})
        d["env_options"] = dict(self.env_options)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        """From ``to_dict``'s form, or from the flat form of runs saved before the components (converted)."""
        d = dict(d)
        if any(k in FLAT_FIELDS for k in d) or isinstance(d.get("ea"), str):
            d = _unflatten(d)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config field(s) {', '.join(unknown)}: {_fields_help()}")
        for name, comp in COMPONENTS.items():
            if name in d:
                d[name] = comp.from_dict(d[name])
        if "env_options" in d:
            d["env_options"] = tuple(sorted(dict(d["env_options"]).items()))
        return cls(**d)


def field_names() -> list[str]:
    """Every settable field, components' as dotted paths (``ea.pop_size``)."""
    out = []
    for f in dataclasses.fields(Config):
        if f.name in COMPONENTS:
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(COMPONENTS[f.name])]
        else:
            out.append(f.name)
    return out


def field_default(path: str):
    """The default of a dotted field (for reading a ``--cfg`` value as its field's type)."""
    head, _, tail = path.partition(".")
    if head in COMPONENTS and tail:
        return getattr(COMPONENTS[head](), tail)
    return getattr(Config, head)


def _fields_help() -> str:
    return "fields are " + ", ".join(field_names())


def _nest(dotted: dict) -> dict:
    """``{"ea.pop_size": 10, "frames": 5}`` -> ``{"ea": {"pop_size": 10}, "frames": 5}``; a flat name of the
    old layout is refused with its new path."""
    for key in dotted:
        head, dot, _ = key.partition(".")
        if key in FLAT_FIELDS:
            raise ValueError(f"config field {key!r} is now {FLAT_FIELDS[key]!r} (the components' fields are dotted)")
        if dot and head not in COMPONENTS:
            raise ValueError(f"unknown config field {key!r}: {_fields_help()}")
    return _group(dotted)


def _group(dotted: dict) -> dict:
    """Dotted component paths gathered into one dict per component; other keys as they are."""
    out: dict = {}
    for key, value in dotted.items():
        head, dot, tail = key.partition(".")
        if dot and head in COMPONENTS:
            out.setdefault(head, {})[tail] = value
        else:
            out[key] = value
    return out


# The flat layout of runs saved before the components (config.json): old name -> dotted path.
FLAT_FIELDS = {
    "learner": "learner.name", "architecture": "learner.architecture", "use_pevfa": "learner.use_pevfa",
    "portfolio_gammas": "learner.portfolio_gammas", "hidden": "learner.hidden",
    "critic_hidden": "learner.critic_hidden", "batch_size": "learner.batch_size",
    "ea": "ea.name", "pop_size": "ea.pop_size", "antithetic": "ea.antithetic",
    "surrogate": "surrogate.source and surrogate.form", "surrogate_usage": "surrogate.usage",
    "horizon": "surrogate.horizon", "surrogate_states": "surrogate.states",
    "surrogate_check_every": "surrogate.check_every",
    "interaction": "interaction.mode", "n_grad": "interaction.n_grad", "inject_every": "interaction.inject_every",
    "soft_update": "interaction.soft_update", "policy_guide": "interaction.policy_guide",
}


def _unflatten(d: dict) -> dict:
    """A saved flat config (``surrogate: "critic_hstep"``, ``pop_size: 5``) in the nested form."""
    dotted = {}
    for key, value in d.items():
        if key == "surrogate" and isinstance(value, str):
            source, _, form = value.partition("_")
            dotted["surrogate.source"] = source
            if form:
                dotted["surrogate.form"] = form
        elif key in FLAT_FIELDS and not (key in COMPONENTS and isinstance(value, dict)):
            dotted[FLAT_FIELDS[key]] = value
        else:
            dotted[key] = value
    return _group(dotted)


def _check_run(c: Config) -> None:
    need(isinstance(c.env, str), "env", c.env, "a task name (a string)")
    need(isinstance(c.env_options, tuple) and all(isinstance(o, tuple) and len(o) == 2 and isinstance(o[0], str)
                                                  for o in c.env_options),
         "env_options", c.env_options, "a tuple of (name, value) pairs")
    need_ints(c, "", ("buffer_size", "frames", "gens_per_chunk", "test_every"), 1)
    need_ints(c, "", ("num_envs", "num_test_episodes", "warmup_frames", "learning_starts", "visit_bins",
                      "explore_window"), 0)
    need_bools(c, "", ("restart_explorers", "persistent_tests"))
    # A persistent test goes on in the explorers' windows; with a population the rollout plays whole episodes
    # anyway, so its tests already cost nothing beyond them.
    need(not c.persistent_tests or (c.explore_window > 0 and c.ea.pop_size == 0 and c.num_test_episodes > 0),
         "persistent_tests", c.persistent_tests, "False unless explore_window > 0, ea.pop_size = 0 and "
         "num_test_episodes > 0 (a learner with explore windows and no population, and tests to play)")
    # A window ends mid-episode; only a restarting explorer can carry on from there (a one-episode explorer's
    # generation ends with its episode).
    need(not c.explore_window or c.restart_explorers, "explore_window", c.explore_window,
         "0 unless restart_explorers=True (a carried episode goes on across generations)")
    # Learning waits for learning_starts rows in the buffer, which never holds more than buffer_size: a larger
    # value would run to the end without a single update.
    need(c.learning_starts <= c.buffer_size, "learning_starts", c.learning_starts,
         f"<= buffer_size ({c.buffer_size}): the replay buffer never holds more rows, so learning would never "
         "start")


def _check_between_components(c: Config) -> None:
    """The rules that tie one component to another or to the run's sizes (each component checked its own)."""
    lc, ea, sur, mode = c.learner, c.ea, c.surrogate, c.interaction
    need(lc.batch_size <= c.buffer_size, "learner.batch_size", lc.batch_size, f"<= buffer_size ({c.buffer_size})")
    if sur.source != "none":
        need(ea.has_population, "surrogate.source", sur.source, "'none' when there is no population (ea.name='none')")
    if sur.source == "pevfa":
        need(lc.use_pevfa, "surrogate.source", sur.source, "'critic' or 'none' unless learner.use_pevfa=True "
             "(a PeVFA surrogate reads the PeVFA)")
    if sur.usage == "individual":
        need(ea.name == "cem", "surrogate.usage", sur.usage, "'generation' unless ea.name='cem' (Individual Control "
             "samples 2N candidates from CEM's distribution)")
    if ea.name == "pdga":
        need(lc.name in ("td3", "sac"), "ea.name", ea.name, "not 'pdga' with discrete actions (PD-GA distils and "
             "mutates through the policy's continuous actions): use ga, bga or cem")
    if ea.name == "bga":
        need(lc.architecture == "shared", "ea.name", ea.name, "not 'bga' unless learner.architecture='shared' (the "
             "behaviour-level GA recombines the action columns of linear heads)")
    if mode.policy_guide:
        need(lc.name == "td3" and ea.has_population, "interaction.policy_guide", mode.policy_guide,
             "False unless learner.name='td3' with a population")
    if lc.portfolio_gammas:
        for name, want in (("soft_update", False), ("policy_guide", False), ("mode", "parallel")):
            need(getattr(mode, name) == want, f"interaction.{name}", getattr(mode, name),
                 f"{want!r} with a learner portfolio (learner.portfolio_gammas)")
    if mode.mode == "ea_master":
        # CEM-RL: whole actors improved by a TD3 critic; there is no RL actor to explore.
        for field, value, want, why in (
                ("learner.name", lc.name, "td3", "the gradient phase is TD3's"),
                ("learner.architecture", lc.architecture, "private", "CEM-RL improves whole actors"),
                ("ea.name", ea.name, "cem", "CEM-RL's EA"),
                ("num_envs", c.num_envs, 0, "there is no RL actor to explore"),
                ("warmup_frames", c.warmup_frames, 0, "the population plays from the first frame")):
            need(value == want, field, value, f"{want!r} with interaction.mode='ea_master' ({why})")
        need(mode.n_grad <= ea.pop_size, "interaction.n_grad", mode.n_grad,
             f"an integer in [1, ea.pop_size={ea.pop_size}]")
    else:
        need(c.num_envs >= 1, "num_envs", c.num_envs, f">= 1 with interaction.mode={mode.mode!r}")
    if mode.mode == "rl_master":
        need(ea.has_population, "ea.name", ea.name, "not 'none' with interaction.mode='rl_master' (the RL actor "
             "and the individuals searched around it)")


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
    """What a Config cannot check alone: against its task's episode length, and the hyperparameters."""
    if episode_length is not None:
        need(config.surrogate.horizon <= episode_length, "surrogate.horizon", config.surrogate.horizon,
             f"<= the episode length ({episode_length})")
        need(config.explore_window <= episode_length, "explore_window", config.explore_window,
             f"<= the episode length ({episode_length}); 0 plays whole episodes")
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
