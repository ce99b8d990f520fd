"""One generation of an ERL algorithm, as one pure function of explicit state.

Every preset of ``jerl.presets`` (EvoRainbow, EvoRainbow-Exp, the ERL family, CEM-RL, and plain TD3, SAC and
DQN) is this step with different static structure (``Config``) and numbers (``HParams``): the three interaction
modes (Parallel, EA-Master, RL-Master), the EAs, learners and surrogates are parts of it, and TD3 is the step with
no population. ``ERL.step`` calls the phases of a generation in the paper's order, each a method that owns its
branches; the parts supply their own behaviour: the interaction mode its hooks (``jerl.mechanisms.interaction``),
the surrogate its value and fitness (``jerl.mechanisms.surrogate.Surrogate``), the learners and EAs what their
protocols declare (``jerl.learners.Learner``, ``jerl.ea.EA``). The step reads in the order of the release
(see ``docs``/README for the one deliberate difference: the RL actor's exploration episode is played in the
same batched rollout as the population's evaluation, so it uses the actor from before this generation's
genetic soft update).

Batch layout of the one rollout per generation, B = N + E + 2 * n_test (+ N) (without population: E + n_test):
    [ population (N) | RL explorers (E) | last generation's champion (n_test) | RL actor, greedy (n_test)
      | population again, full episodes (N, only with ``surrogate_check_every``) ]
Population and explorer transitions are stored and counted; test and check episodes are neither. The RL actor's
test is skipped (limit 0, metrics NaN) in warm-up generations after the first, the champion's until there is one,
and both outside every ``test_every``-th generation. Persistent explorers (``explore_window``) play a window of
the episodes carried in ``State.explorers`` instead of a fresh episode; with ``persistent_tests`` the RL actor's
test slots likewise play a window of the test carried in ``State.test`` (``jerl.running_test``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

import envs
from jerl import population, running_test
from jerl.architectures import make_architecture
from jerl.config import Config, HParams, validate
from jerl.ea import make_ea
from jerl.ea.cem import SepCEM
from jerl.ea.pdga import PDContext
from jerl.learners import PopulationSignals, make_learner
from jerl.mechanisms.diagnostics import surrogate_quality
from jerl.mechanisms.influence import genetic_soft_update
from jerl.mechanisms.injection import place_rl
from jerl.mechanisms.interaction import make_interaction
from jerl.mechanisms.surrogate import Surrogate, generation_control, individual_control, top_k_mask
from jerl.replay import ReplayState, replay_add, replay_init
from jerl.rollout import Carried, rollout


@struct.dataclass
class State:
    key: jax.Array
    hp: HParams
    learner: Any            # the RL learner's state (TD3State, SACState, ...): .shared and .actor at least
    buffer: ReplayState
    ea: Any                 # CEMState, or () without population
    rl_slot: jax.Array      # int32: population slot holding the RL copy this generation, -1 if none
    champion: jax.Array     # flat genome of last generation's elite (tested this generation)
    has_champion: jax.Array  # bool
    frames: jax.Array       # int32: stored (counted) frames so far
    rl_frames: jax.Array    # int32: frames of the RL explorers so far
    last_frames: jax.Array  # int32: frames stored by the previous generation (EA-Master's gradient budget)
    generation: jax.Array   # int32
    visits: Any             # int32 [2, x bins, y bins]: steps the population (0) and RL explorers (1) spent in
                            # each bin since the start (() when config.visit_bins = 0)
    explorers: Any = ()     # Carried: the RL explorers' episodes in progress (() unless config.explore_window)
    test: Any = ()          # RunningTest: the RL actor's test under way (() unless config.persistent_tests)


@dataclasses.dataclass(frozen=True)
class Generation:
    """What the phases of one generation hand on to the next (a Python record, traced values inside: it never
    leaves the step). Defaults are the values of a phase that does not apply (no population, no surrogate)."""
    warm: Any                     # the RL warm-up is not over: the population does not play yet
    rl_flat: Any                  # the RL actor as a flat genome, before this generation
    learner: Any                  # the learner's state as the phases leave it
    samples: Any = None           # [N, genome] this generation's population (the RL copy in its slot)
    use_surrogate: Any = None     # the fitness is the surrogate's this generation
    pop_limit: Any = 0            # steps the population plays (T, H, or 0)
    check: Any = None             # the population also plays full episodes to check the surrogate
    ea_state: Any = None          # the EA's state the population was asked from
    master_losses: dict = dataclasses.field(default_factory=dict)   # EA-Master's gradient phase
    traj: Any = None              # the rollout
    tested: Any = None            # the RL actor's test episodes were played (persistent tests: a test was due)
    running_test: Any = None      # persistent tests: the test after this generation's window of it
    test_done: Any = False        # persistent tests: its last episode ended this generation
    test_due: Any = True          # this generation plays tests at all (config.test_every)
    fitness: Any = None
    quality: dict = dataclasses.field(default_factory=dict)         # the surrogate's checked quality
    pop_genomes: Any = None       # the population unravelled
    buffer: Any = None
    stored: Any = None            # which rollout rows entered the buffer
    visits: Any = None
    new_frames: Any = None        # frames counted this generation
    rl_frames: Any = None         # the RL explorers' frames so far
    ea: Any = None                # the EA's next state
    elite: Any = None             # the elite's slot (-1 without population)
    rl_is_elite: Any = None
    elite_genome: Any = None
    soft: Any = None              # the genetic soft update was applied
    guide_on: Any = False         # the Elite Policy Guide is on
    n_updates: Any = 0
    losses: dict = dataclasses.field(default_factory=dict)
    rl_slot: Any = None           # where the RL actor is injected next generation

    def replace(self, **kw) -> "Generation":
        return dataclasses.replace(self, **kw)


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


class ERL:
    """Static structure of one run of any preset (the env, the architecture, the learner, the EA); ``init`` and
    ``step`` are pure and jit/vmap-safe."""

    def __init__(self, config: Config):
        self.config = config
        self.env = envs.make(config.env, **config.env_kwargs)
        spec = self.env.spec
        validate(config, episode_length=spec.episode_length)
        if spec.discrete != (config.learner.name == "dqn"):
            raise ValueError(f"env {config.env!r} has {'discrete' if spec.discrete else 'continuous'} actions: "
                             f"config.learner.name = {config.learner.name!r} is not allowed (learner.name must be "
                             f"{'dqn' if spec.discrete else 'td3 or sac'})")
        self.arch = make_architecture(config.learner.architecture, spec.observation_size, spec.action_size,
                                      config.learner.hidden, spec.observation_shape, spec.discrete)
        self.learner = make_learner(config, self.arch)
        template = self.arch.init_genome(jax.random.PRNGKey(0))
        flat, self.unravel = population.flatten(template)
        self.genome_size = flat.shape[0]
        self.n_pop = config.ea.pop_size
        self.n_explore = config.num_envs
        self.n_test = config.num_test_episodes
        # Goal-reaching tasks report these in ``info``; their tests then log success rates and final distances.
        self.goal_info = {k for k in ("success", "distance")
                          if k in jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).info}
        # The EA: init / ask / tell over flat genomes (None without population).
        self.ea = make_ea(config, template, self.arch)
        # The surrogate (source, form, usage) and the interaction mode, each supplying its part of the step.
        self.surrogate = Surrogate.from_config(config.surrogate)
        self.mode = make_interaction(config, self.learner, self.unravel)
        # Individual Control asks twice the population from the same distribution, then keeps the best half.
        self.cem_wide = SepCEM(self.genome_size, 2 * self.n_pop) if self.surrogate.per_individual else None
        self.visit_grid = None
        if config.visit_bins:
            if not hasattr(self.env, "position"):
                raise ValueError(f"config.visit_bins = {config.visit_bins} is not allowed for env {config.env!r}: "
                                 "it has no position to count (visit_bins must be 0)")
            x0, x1, y0, y1 = self.env.position_extent
            b = config.visit_bins
            self.visit_grid = (x0, y0, b, int(math.ceil((x1 - x0) * b)), int(math.ceil((y1 - y0) * b)))
        rows = self.env.spec.episode_length * (self.n_pop + self.n_explore)
        if rows > config.buffer_size:
            raise ValueError(f"config.buffer_size = {config.buffer_size} is too small: one generation can store "
                             f"up to {rows} rows (episode_length x (ea.pop_size + num_envs))")

    @property
    def batch_size(self) -> int:
        tests = 2 * self.n_test if self.n_pop else self.n_test
        checks = self.n_pop if self.config.surrogate.check_every else 0
        return self.n_pop + self.n_explore + tests + checks

    def default_hparams(self) -> HParams:
        return HParams()

    def rl_hparams(self, hp: HParams):
        """The hyperparameter group of this run's learner (``hp.td3``, ``hp.sac``, ...)."""
        return getattr(hp, self.config.learner.name)

    # ---- init --------------------------------------------------------------------------------------------------
    def init(self, key, hp: HParams) -> State:
        k_learner, k_mean, k_run = jax.random.split(key, 3)
        learner = self.learner.init(k_learner, self.rl_hparams(hp))
        obs = jnp.zeros(self.env.spec.observation_shape)
        action = (jnp.zeros((), jnp.int32) if self.env.spec.discrete
                  else jnp.zeros((self.env.spec.action_size,)))
        example = {"obs": obs, "action": action, "reward": jnp.zeros(()),
                   "next_obs": obs, "terminated": jnp.zeros((), bool)}
        narrow = self.env.spec.observation_storage
        buffer = replay_init(example, self.config.buffer_size,
                             store_as={"obs": narrow, "next_obs": narrow} if narrow else None)
        # The EA's first state, drawn its own way (CEM: one random genome as its mean; a GA: N of them).
        random_genome = lambda k: population.flatten(self.arch.init_genome(k))[0]
        ea = self.ea.start(k_mean, random_genome, getattr(hp, self.ea.params_group)) if self.n_pop else ()
        zero = jnp.zeros((), jnp.int32)
        # Persistent explorers start their first episodes here (a stream of their own: k_run stays the run's key).
        explorers = ()
        if self.config.explore_window:
            starts = jax.vmap(self.env.reset)(jax.random.split(jax.random.fold_in(k_run, 1), self.n_explore))
            explorers = Carried(states=starts, returns=jnp.zeros((self.n_explore,)))
        return State(key=k_run, hp=hp, learner=learner, buffer=buffer, ea=ea, rl_slot=zero - 1,
                     champion=jnp.zeros((self.genome_size,)), has_champion=jnp.zeros((), bool),
                     frames=zero, rl_frames=zero, last_frames=zero, generation=zero,
                     # () when off: no leaf at all (checkpointers refuse zero-size arrays)
                     visits=jnp.zeros((2,) + self.visit_grid[3:], jnp.int32) if self.visit_grid else (),
                     explorers=explorers,
                     test=running_test.idle(self.env, self.genome_size, self.n_test, learner.shared)
                     if self.config.persistent_tests else ())

    # ---- one generation ------------------------------------------------------------------------------------------
    def step(self, s: State, active=True):
        """One generation, in the paper's order: ask -> play (the one batched rollout) -> fitness -> store ->
        evolve -> influence (genetic soft update) -> learn -> inject. ``active`` False (traced) plays no step and
        trains no update, so a run that has reached its frame budget costs almost nothing while the others in its
        batch go on (the run loop discards the result: see ``jerl.train.make_train``)."""
        key, k_ask, k_coin, k_roll, k_train, k_states = jax.random.split(s.key, 6)
        g = Generation(warm=s.rl_frames < self.config.warmup_frames,   # the population plays after RL warm-up
                       rl_flat=population.flatten(s.learner.actor)[0], learner=s.learner)
        g = self._ask(s, g, k_ask, k_coin)
        g = self._improve_before_play(s, g, k_train, active)
        g = self._play(s, g, k_roll, active)
        g = self._fitness(s, g, k_states)
        g = self._store(s, g)
        g = self._evolve(s, g)
        g = self._influence(s, g)
        g = self._learn(s, g, k_train, active)
        g = self._inject(s, g)
        return self._next_state(s, g, key), self._metrics(s, g)

    # ---- the phases: each reads the state and what the earlier phases left in ``g``, and adds its own part ------
    def _ask(self, s: State, g: "Generation", k_ask, k_coin) -> "Generation":
        """1. Ask the EA (with Individual Control: twice as many, the surrogate's best half kept); the slot holding
        last generation's RL injection gets the RL weights. Decide whether this generation's fitness is the
        surrogate's (probability 1 - theta), and so how far the population plays."""
        cfg, hp, N, T = self.config, s.hp, self.n_pop, self.env.spec.episode_length
        if not N:
            return g.replace(samples=jnp.zeros((0, self.genome_size)), use_surrogate=jnp.bool_(False), pop_limit=0,
                             check=jnp.bool_(False), ea_state=s.ea)
        sur, ea_params = self.surrogate, getattr(hp, self.ea.params_group)
        ea_state = self.mode.centre(self.ea, s.ea, g.rl_flat)   # RL-Master: the EA searches around the RL actor
        if sur.per_individual:
            value = sur.value_fn(self.learner, self.arch, s.learner)
            score = lambda flat: sur.fitness(value, jax.vmap(self.unravel)(flat), self.rl_hparams(hp).gamma,
                                             buffer=s.buffer, key=k_coin, form="buffer")
            samples = individual_control(k_ask, self.cem_wide, ea_state, score, N)
        else:
            samples = self.ea.ask(k_ask, ea_state, ea_params)
        samples = place_rl(samples, g.rl_flat, s.rl_slot)
        use_surrogate = generation_control(k_coin, hp.theta) if sur.per_generation else jnp.bool_(False)
        use_surrogate = jnp.logical_and(use_surrogate, jnp.logical_not(g.warm))
        pop_limit = jnp.where(g.warm, 0, jnp.where(use_surrogate, sur.play_steps, T))
        check = use_surrogate & (s.generation % max(cfg.surrogate.check_every, 1) == 0)
        return g.replace(samples=samples, use_surrogate=use_surrogate, pop_limit=pop_limit, check=check,
                         ea_state=ea_state)

    def _improve_before_play(self, s: State, g: "Generation", k_train, active) -> "Generation":
        """1b. The interaction mode's work before the rollout: in EA-Master (CEM-RL) the first n_grad individuals
        take gradient steps from the shared critic (as many as the frames of the previous generation) and return
        to the population; the other modes do nothing here."""
        learner, samples, losses = self.mode.before_play(s.learner, g.samples, s.buffer, k_train, s.last_frames,
                                                         active, self.rl_hparams(s.hp))
        return g.replace(learner=learner, samples=samples, master_losses=losses)

    def _play(self, s: State, g: "Generation", k_roll, active) -> "Generation":
        """2. One batched rollout: population evaluation, RL exploration and the uncounted test episodes. The
        algorithm's own policy is tested beside the champion: the RL actor, or EA-Master's CEM mean."""
        cfg, N, E, n_test, T = self.config, self.n_pop, self.n_explore, self.n_test, self.env.spec.episode_length
        # Persistent explorers play a window of their carried episodes; the others a whole episode (or T steps).
        groups = [(g.samples, g.pop_limit), (jnp.tile(g.rl_flat, (E, 1)), cfg.explore_window or T)]
        test_due = s.generation % cfg.test_every == 0
        if N:
            groups.append((jnp.tile(s.champion, (n_test, 1)), jnp.where(s.has_champion & test_due, T, 0)))
        # While the RL warm-up lasts the actor is not trained, so its test is played in the first generation only:
        # on a task whose random explorer falls early (Ant) each test would cost a whole episode of sequential
        # steps for a few dozen frames of progress. Tests are never counted or stored, so nothing else changes.
        tested = (jnp.logical_not(g.warm) | (s.generation == 0)) & test_due
        carried = s.explorers if cfg.explore_window else None
        test = start = fresh = None
        if cfg.persistent_tests:
            # A due test begins unless one is under way, from the rollout's own resets of its slots (below), as a
            # synchronous test's episodes would.
            start = tested & jnp.logical_not(jnp.any(s.test.running))
            test = running_test.begin(s.test, start, self._own_policy(s), s.learner.shared)
            groups.append((jnp.tile(test.policy, (n_test, 1)), jnp.where(test.running, cfg.explore_window, 0)))
            carried = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), s.explorers, test.carried)
            fresh = jnp.concatenate([jnp.zeros((E,), bool), jnp.full((n_test,), start)])
        else:
            groups.append((jnp.tile(self._own_policy(s), (n_test, 1)), jnp.where(tested, T, 0)))
        if N and cfg.surrogate.check_every:
            groups.append((g.samples, jnp.where(g.check, T, 0)))
        flat_genomes = jnp.concatenate([genomes for genomes, _ in groups])
        limits = jnp.concatenate([jnp.broadcast_to(jnp.asarray(lim, jnp.int32), (genomes.shape[0],))
                                  for genomes, lim in groups])
        limits = jnp.where(active, limits, 0)
        is_explorer = (jnp.arange(self.batch_size) >= N) & (jnp.arange(self.batch_size) < N + E)
        # Only the population's and explorers' steps are stored; the test and check episodes keep just their sums.
        tests_on = (slice(N + E, N + E + n_test), test.shared) if cfg.persistent_tests else None
        traj = rollout(self.env, self._policy(s, flat_genomes, g.warm, tests_on=tests_on), k_roll, limits, T,
                       self.rl_hparams(s.hp).gamma, restart=is_explorer & cfg.restart_explorers, record=N + E,
                       carried=carried, carried_from=N, carried_fresh=fresh)
        test_done = False
        if cfg.persistent_tests:
            row_frames = s.frames + traj.valid[:, :N + E].sum().astype(jnp.int32)   # this generation's row's
            test, test_done = running_test.advance(test, traj, slice(N + E, N + E + n_test), start, row_frames)
        learner = g.learner
        # A learner portfolio (CERL) learns from its explorers' returns which learner should explore next.
        if self.learner.observes:
            observed = self.learner.observe(learner, traj.returns[N:N + E])
            learner = jax.tree.map(lambda a, b: jnp.where(active & jnp.logical_not(g.warm), a, b), observed, learner)
        return g.replace(traj=traj, tested=tested, test_due=test_due, learner=learner, running_test=test,
                         test_done=test_done)

    def _fitness(self, s: State, g: "Generation", k_states) -> "Generation":
        """3. Fitness: real returns, or the surrogate (with ``surrogate_check_every``, also its quality against
        the real returns played beside it)."""
        cfg, N = self.config, self.n_pop
        if not N:
            return g.replace(fitness=jnp.zeros((N,)))
        pop_genomes = jax.vmap(self.unravel)(g.samples)
        fitness, quality = g.traj.returns[:N], {}
        if self.surrogate.per_generation:
            value = self.surrogate.value_fn(self.learner, self.arch, s.learner)
            surrogate = self.surrogate.fitness(value, pop_genomes, self.rl_hparams(s.hp).gamma, traj=g.traj,
                                               buffer=s.buffer, key=k_states)
            fitness = jnp.where(g.use_surrogate, surrogate, fitness)
            if cfg.surrogate.check_every:
                true = g.traj.returns[-N:]
                quality = jax.tree.map(lambda q: jnp.where(g.check, q, jnp.nan), surrogate_quality(true, surrogate))
                quality = {f"surrogate_{k}": v for k, v in quality.items()}
        return g.replace(fitness=jnp.where(g.warm, 0.0, fitness), quality=quality, pop_genomes=pop_genomes)

    def _store(self, s: State, g: "Generation") -> "Generation":
        """4. Shared replay: every population and explorer frame is counted, and stored unless the Experience
        Filter keeps only the best individuals' (the RL explorers' frames are always stored)."""
        N, E = self.n_pop, self.n_explore
        keep = jnp.concatenate([top_k_mask(g.fitness, s.hp.keep_fraction), jnp.ones((E,), bool)]) if N else None
        rows, stored = g.traj.transitions(N + E, keep)
        visits = self._count_visits(s.visits, g.traj) if self.visit_grid else s.visits
        return g.replace(buffer=replay_add(s.buffer, rows, stored), stored=stored, visits=visits,
                         new_frames=g.traj.valid[:, :N + E].sum().astype(jnp.int32),
                         rl_frames=s.rl_frames + g.traj.valid[:, N:N + E].sum().astype(jnp.int32))

    def _evolve(self, s: State, g: "Generation") -> "Generation":
        """5. The EA's update from this generation's fitness, and its elite."""
        N, hp = self.n_pop, s.hp
        if not N:
            return g.replace(ea=s.ea, elite=jnp.int32(-1), rl_is_elite=jnp.bool_(False))
        # PD-GA's operators read the critic and what each individual played; the other EAs need no context.
        context = self._pd_context(s.learner, g.traj) if self.ea.uses_context else None
        k_tell = jax.random.fold_in(s.key, 1)    # unused by today's EAs (CEM is deterministic, a GA keeps its own)
        ea = self.ea.tell(k_tell, g.samples, g.fitness, g.ea_state, getattr(hp, self.ea.params_group), context)
        elite = jnp.argmax(g.fitness).astype(jnp.int32)
        return g.replace(ea=ea, elite=elite, rl_is_elite=elite == s.rl_slot,
                         elite_genome=jax.tree.map(lambda x: x[elite], g.pop_genomes))

    def _influence(self, s: State, g: "Generation") -> "Generation":
        """6. The population's influence on the RL actor: the genetic soft update toward the elite (unless the
        elite is the RL copy itself), and the switch of the Elite Policy Guide (applied by the learner)."""
        if not self.n_pop:
            return g.replace(soft=jnp.bool_(False))
        guide_on = jnp.logical_not(g.warm) & jnp.logical_not(g.rl_is_elite)
        if not self.config.interaction.soft_update:
            return g.replace(guide_on=guide_on, soft=jnp.bool_(False))
        soft = (s.rl_slot >= 0) & jnp.logical_not(g.rl_is_elite) & (s.hp.tau_ea > 0)
        # The actor and, for learners that keep one (TD3, DQN), its target network.
        moved = {name: genetic_soft_update(getattr(g.learner, name), g.elite_genome, s.hp.tau_ea, soft)
                 for name in self.learner.soft_updated}
        return g.replace(learner=g.learner.replace(**moved), soft=soft, guide_on=guide_on)

    def _learn(self, s: State, g: "Generation", k_train, active) -> "Generation":
        """7. The RL learner: as many gradient iterations as frames played this generation (EA-Master's critic
        was trained in 1b)."""
        cfg, N = self.config, self.n_pop
        can_train = (g.buffer.size >= cfg.learning_starts) & (g.rl_frames >= cfg.warmup_frames)
        n_updates = jnp.where(can_train & active, g.new_frames, 0)
        if not self.mode.learns_after_play:          # EA-Master: the critic learnt in the gradient phase
            losses = dict(g.master_losses)
            return g.replace(n_updates=losses.pop("n_updates"), losses=losses)
        heads = None
        if N and cfg.learner.use_pevfa:
            heads = jnp.concatenate([jax.vmap(self.arch.head)(g.pop_genomes), self.arch.head(g.learner.actor)[None]])
        # Elite Policy Guide: the actor also imitates this generation's elite (unless that is the RL copy).
        guide = dict(guide=g.elite_genome, guide_on=g.guide_on) if cfg.interaction.policy_guide else {}
        signals = PopulationSignals(heads=heads, ea_active=s.generation > 0, **guide)
        learner, losses = self.learner.train(g.learner, g.buffer, k_train, n_updates, self.rl_hparams(s.hp), signals)
        return g.replace(learner=learner, n_updates=n_updates, losses=losses)

    def _inject(self, s: State, g: "Generation") -> "Generation":
        """8. Inject the RL actor where the EA's own rule puts it (CEM: the worst sample's slot; a GA: a slot that
        never holds an elite); it appears there next generation. In RL-Master it holds the first (the elite) slot
        every generation."""
        cfg, N = self.config, self.n_pop
        if not N:
            return g.replace(rl_slot=s.rl_slot)
        every = cfg.interaction.inject_every
        inject = (every > 0) & (s.generation % max(every, 1) == 0)
        rl_slot = self.mode.rl_slot(self.ea, g.fitness, inject)
        return g.replace(rl_slot=rl_slot)

    def _next_state(self, s: State, g: "Generation", key) -> State:
        N = self.n_pop
        return s.replace(key=key, learner=g.learner, buffer=g.buffer, ea=g.ea, rl_slot=g.rl_slot,
                         champion=g.samples[g.elite] if N else s.champion,
                         has_champion=jnp.logical_not(g.warm) if N else s.has_champion,
                         frames=s.frames + g.new_frames, rl_frames=g.rl_frames, last_frames=g.new_frames,
                         generation=s.generation + 1, visits=g.visits,
                         explorers=Carried.at_end(g.traj, slice(N, N + self.n_explore)) if self.config.explore_window
                         else (),
                         test=g.running_test if self.config.persistent_tests else s.test)

    def _metrics(self, s: State, g: "Generation") -> dict:
        N, E, n_test = self.n_pop, self.n_explore, self.n_test
        nan = jnp.float32(jnp.nan)
        tests = {}
        if n_test:
            rl_tests = slice(N + E + (n_test if N else 0), N + E + (2 * n_test if N else n_test))
            tests = (running_test.metrics(g.running_test, g.test_done, self.goal_info) if self.config.persistent_tests
                     else self._test_metrics(g.traj, rl_tests, "rl_test", valid=g.tested))
            if N:
                tests.update(self._test_metrics(g.traj, slice(N + E, N + E + n_test), "champion_test",
                                                valid=s.has_champion & g.test_due))
        return {
            "generation": s.generation, "frames": s.frames + g.new_frames, "rl_frames": g.rl_frames,
            "fitness": g.fitness, "used_surrogate": g.use_surrogate, "elite": g.elite, "rl_is_elite": g.rl_is_elite,
            "soft_update": g.soft, "n_updates": g.n_updates,
            "explore_return": self._explore_return(g.traj),
            "champion_test_return": nan, "rl_test_return": nan, **tests,
            "params_finite": _all_finite((g.learner, g.ea)),
            "stored_frames": g.stored.sum().astype(jnp.int32),
            # The sequential steps the rollout played (its longest member, the uncounted tests included) and those
            # its stored members alone would have needed: what a generation costs, and how much of it the tests add.
            "rollout_steps": g.traj.length.max(),
            "train_rollout_steps": g.traj.length[:N + E].max() if N + E else jnp.int32(0),
            **g.quality,
            **g.losses,
        }

    def _explore_return(self, traj) -> jax.Array:
        """The explorers' mean return over the episodes that ended this generation. Persistent explorers
        (explore_window) often end none: NaN then, as their window's partial sum is no episode's return."""
        explorers = slice(self.n_pop, self.n_pop + self.n_explore)
        mean = traj.episode_return(explorers)
        if self.config.explore_window:
            mean = jnp.where(traj.completed[explorers].sum() > 0, mean, jnp.nan)
        return mean

    def _own_policy(self, s: State) -> jax.Array:
        """The flat genome of the policy the algorithm reports beside its champion: the RL actor, or in EA-Master
        mode (no RL actor) the CEM mean, as CEM-RL reports."""
        return self.mode.own_policy(s.ea, population.flatten(s.learner.actor)[0])

    def _pd_context(self, learner, traj) -> PDContext:
        N = self.n_pop
        return PDContext(act=lambda flat, obs: self.arch.act(learner.shared, self.unravel(flat), obs),
                         q=lambda obs, a: self.learner.q_value(learner, obs, a),
                         states=jnp.swapaxes(traj.obs[:, :N], 0, 1).astype(jnp.float32),
                         valid=traj.valid[:, :N].T)

    def _count_visits(self, visits, traj):
        """Add the stored steps of the population and the RL explorers to their visitation histograms."""
        x0, y0, b, nx, ny = self.visit_grid
        members = self.n_pop + self.n_explore
        pos = self.env.position(traj.obs[:, :members])                     # [T, members, 2]
        ix = jnp.clip(jnp.floor((pos[..., 0] - x0) * b).astype(jnp.int32), 0, nx - 1)
        iy = jnp.clip(jnp.floor((pos[..., 1] - y0) * b).astype(jnp.int32), 0, ny - 1)
        who = jnp.broadcast_to((jnp.arange(members) >= self.n_pop).astype(jnp.int32), ix.shape)
        return visits.at[who, ix, iy].add(traj.valid[:, :members].astype(jnp.int32))

    def _policy(self, s: State, flat_genomes, warm, explorers: bool = True, tests_on=None):
        """Every member plays its genome greedily, except the explorer rows [N, N + E), which play the learner's
        exploration policy (uniform random during warm-up). ``tests_on`` (rows, shared): those rows play on that
        shared representation (a persistent test's, as it was when the test began) instead of today's."""
        genomes = jax.vmap(self.unravel)(flat_genomes)
        act = jax.vmap(self.arch.act, (None, 0, 0))
        lo, hi = self.env.spec.action_low, self.env.spec.action_high
        first, last = (self.n_pop, self.n_pop + self.n_explore) if explorers else (0, 0)
        rl_hp = self.rl_hparams(s.hp)

        discrete, n_actions = self.env.spec.discrete, self.env.spec.action_size

        def policy(obs, key):
            k_explore, k_uniform = jax.random.split(key)
            a = act(s.learner.shared, genomes, obs)
            if tests_on is not None:
                rows, shared = tests_on
                a = a.at[rows].set(act(shared, jax.tree.map(lambda x: x[rows], genomes), obs[rows]))
            if last > first:
                e = self.learner.explore(s.learner, obs[first:last], k_explore, rl_hp, s.rl_frames)
                if discrete:
                    e = jnp.where(warm, jax.random.randint(k_uniform, e.shape, 0, n_actions, jnp.int32), e)
                else:
                    uniform = jax.random.uniform(k_uniform, e.shape, minval=lo, maxval=hi)
                    e = jnp.clip(jnp.where(warm, uniform, e), lo, hi)
                a = a.at[first:last].set(e)
            return a
        return policy

    # ---- evaluation outside the training loop ----------------------------------------------------------------------
    def evaluate(self, s: State, key, episodes: int = 10):
        """Greedy returns of the RL actor (EA-Master: the CEM mean) and (with a population) of the last champion,
        ``episodes`` each (with success rates and final distances on goal-reaching tasks)."""
        flats = [jnp.tile(self._own_policy(s), (episodes, 1))]
        if self.n_pop:
            flats.append(jnp.tile(s.champion, (episodes, 1)))
        flat = jnp.concatenate(flats)
        T = self.env.spec.episode_length
        traj = rollout(self.env, self._policy(s, flat, jnp.bool_(False), explorers=False), key,
                       jnp.full((flat.shape[0],), T, jnp.int32), T, record=0)
        out = self._test_metrics(traj, slice(0, episodes), "rl")
        if self.n_pop:
            out.update(self._test_metrics(traj, slice(episodes, 2 * episodes), "champion", valid=s.has_champion))
        return out

    def _test_metrics(self, traj, members: slice, prefix: str, valid=True) -> dict:
        """Mean return of the test episodes in ``members`` and, on goal-reaching tasks (their ``info`` has
        ``success`` / ``distance``), the fraction that reached the goal at some step and the mean final distance.
        All NaN where ``valid`` is false (the champion before any generation has found one)."""
        out = {f"{prefix}_return": traj.returns[members].mean()}
        if "success" in self.goal_info:
            out[f"{prefix}_success"] = traj.success[members].mean(dtype=jnp.float32)
        if "distance" in self.goal_info:
            out[f"{prefix}_distance"] = traj.final_distance[members].mean()
        return {k: jnp.where(valid, v, jnp.nan) for k, v in out.items()}
