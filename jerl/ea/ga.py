"""Genetic algorithms of the ERL family, as ``init / ask / tell`` over explicit state.

* ``GA``: the Vanilla GA the paper compares (V-GA), ERL's SSNE (Khadka & Tumer 2018): elitism, tournament
  selection (size 3, with replacement), ERL's neuron-wise crossover (or k-point crossover over the flat vector or
  over whole layers) and ERL's Gaussian mutation of a fraction of each weight matrix's entries.
* ``BehaviourGA``: ERL-Re2's behaviour-level GA (B-GA, Hao et al. 2023) for linear-head genomes: crossover swaps
  whole behaviours (the parameters that produce one action dimension) between parents, mutation perturbs
  entries of chosen behaviours only.

Unlike sepCEM the population persists across generations: ``ask`` returns ``state.population``; ``tell`` turns
the evaluated population (with, say, the RL actor's copy in its slot) into the next one. As in ``SepCEM``,
structure (sizes, operator kinds, the layout) lives on the object and is static under jit; every numeric
hyperparameter lives in ``GAParams``, a traced pytree, so a vmapped sweep compiles once. Randomness comes from a
key carried in the state (ERL's generator runs on across generations), so ``tell`` is a pure function of its
arguments and ignores the key that every EA's ``tell`` is given (the uniform signature of ``jerl.ea``).

Genomes are rows of a FLAT matrix [pop, num_params] (``jerl.population.flatten`` order). A *layout* (a tuple of
``Block``) says how a flat vector splits into the network's arrays, which the structured operators need:
``layout_from_tree(genome)`` builds it from one genome pytree, ``head_layout(F, A)`` for a linear head.

Numbers and behaviour of the releases (read, not copied):

ERL, github.com/ShawK91/Evolutionary-Reinforcement-Learning, the NeurIPS-2018 code ``core/mod_neuro_evo.py``
(class SSNE: selection_tournament, crossover_inplace, mutate_inplace, epoch) and ``run_erl.py`` (Parameters):
  pop_size 10; elite_fraction 0.1 (0.2 Reacher/Walker2d, 0.3 Hopper/Ant), num_elitists = int(fraction * pop)
  and at least 1; tournament size 3 over rank positions drawn with replacement (np.random.randint); crossover_prob
  0.0 (pairs of tournament winners); mutation_prob 0.9 per individual; per weight MATRIX (2-D tensors only:
  biases and LayerNorm are not mutated) a threshold 2*U(0,1), i.e. the matrix is mutated with probability 3/4;
  then pcg32bounded(ceil(0.1 * n)) entries (a count uniform in [0, ceil(0.1 n)), positions with replacement);
  each entry: with prob 0.05 super mutation w += N(0, (10 |w|)^2), with prob 0.05 reset w = N(0, 1), else
  w += N(0, (0.1 |w|)^2); mutated entries clipped to +-1e6. Crossover: per 2-D weight (PyTorch [out, in])
  pcg32bounded(2 * out) row copies, each to a random receiver (gene1 or gene2) of a random row (output neuron);
  per 1-D tensor (bias, LayerNorm) pcg32bounded(n) entry copies the same way.
  (The 2020 refactor ``algos/neuroevolution.py`` uses other numbers: mutation frac 0.05, reset prob 0.02 to
  N(0, 0.1^2), crossover of up to 30% of rows, elite_fraction 0.2 with at least 2 elites, crossover_prob 0.15,
  limit 1e7; not used here.)
ERL-Re2, github.com/yeshenpy/ERL-Re2 ``core/mod_neuro_evo.py`` (SSNE.crossover_inplace, mutate_inplace, epoch),
``parameters.py`` and ``run_re2.py``: the individual is one ``nn.Linear(ls, action_dim)`` over the shared
representation, so a behaviour is one action: PyTorch weight row W[a, :] plus bias b[a] = a COLUMN of jerl's
[F + 1, A] head. elite_fraction 0.2, crossover_prob 0.0, mutation_prob 0.9, -frac 0.1 (the paper tunes it in
{1.0, 0.7, 0.5, 0.2}), -prob_reset_and_sup 0.05 (super mutation 0.05, reset 0.05), strengths 0.1 and 10, reset
N(0, 1), clip +-1e6. Crossover: pcg32bounded(2 A) copies of a whole behaviour (weights and bias) to a random
receiver. Mutation: the weight matrix with probability 3/4 (2*U(0,1) again; the bias vector is never mutated);
then EVERY action row (``random_num_num < 1.0``) gets int(F * frac) distinct entries perturbed, with ONE draw per
row choosing super / reset / normal for all of them, and the row clipped to +-1e6.

Deliberate differences (none changes a law by more than the approximations named):
* ERL copies rows in place one after the other; the outcome per unit is decided by the FIRST copy that touches
  it (a later copy finds both parents equal). Here that first-touch rule is computed at once, with ERL's op
  count law (each child's law is exactly ERL's), and each slot takes child 1 of its own pair (the two children
  of a pair are not kept together).
* ERL's mutation count: a chosen matrix here has each entry mutated with probability u * mut_frac, u ~ U(0, 1)
  drawn per matrix (``mutation="erl"``: mean mut_frac / 2 of the entries, the count spread like ERL's uniform
  count, though not exactly ERL's law); ``mutation="binomial"`` mutates each entry with probability mut_frac.
  Entries are mutated at most once (ERL's positions are drawn with replacement).
* ``scheme="erl"`` follows ERL's epoch in population terms rather than slot bookkeeping: slots [0, e) get the
  elites (best first, never mutated); then (mutated) copies of the elites and of the distinct tournament winners,
  best rank first, as many as fit in the other N - e slots (ERL keeps them in place); every remaining slot is a
  crossover child of a uniformly chosen elite and a uniformly chosen winner, based on either with probability
  1/2 (ERL fills the discarded slots in pairs: an elite-based and a winner-based child), then mutated. A kept
  winner is crossed, with probability crossover_prob, with another random winner (ERL pairs the winners).
  ``scheme="tournament"`` is the textbook GA: each non-elite slot is a child of two tournament winners (crossed
  with probability crossover_prob), then mutated with probability mutation_prob.
* Ties in fitness are broken by index (lower first), as ``SepCEM``; ERL's reversed stable sort puts the later
  index first.

Elites sit in slots [0, num_elites) of the new population (slot 0 = the best); every other slot is a new
individual. To put the RL actor into the persistent population use ``replace(state, ga.injection_slot, genome)``
(a non-elite slot: the injected policy never replaces an elite), not the slot of the worst OLD fitness.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


# ---- layout of a flat genome ---------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Block:
    """One array of the genome: entries [offset, offset + size) of the flat vector, C order, with ``shape``.

    ``unit_axis``: the axis whose index is one crossover unit (an output neuron of a Flax kernel [in, out] is a
    column: -1; an action of a jerl head [F + 1, A]: 1). Vectors and scalars: every entry is a unit.
    ``mutate``: whether Gaussian mutation touches this array (ERL mutates weight matrices only).
    ``swaps_per_unit``: ERL's crossover makes pcg32bounded(swaps_per_unit * units) copies (2 for matrices,
    1 for vectors).
    """
    name: str
    offset: int
    shape: tuple
    unit_axis: int = -1
    mutate: bool = True
    swaps_per_unit: int = 2

    @property
    def size(self) -> int:
        return int(math.prod(self.shape))

    @property
    def stop(self) -> int:
        return self.offset + self.size

    @property
    def units(self) -> int:
        return int(self.shape[self.unit_axis]) if len(self.shape) else 1

    def unit_entries(self, unit_mask: jax.Array) -> jax.Array:
        """[units] -> [size]: every entry of the block takes its unit's value."""
        if len(self.shape) <= 1:
            return unit_mask.reshape(self.size)
        axis = self.unit_axis % len(self.shape)
        shape = [1] * len(self.shape)
        shape[axis] = self.units
        return jnp.broadcast_to(unit_mask.reshape(shape), self.shape).reshape(-1)


Layout = tuple  # tuple[Block, ...]


def flat_layout(num_params: int) -> Layout:
    """No structure: one mutable vector whose entries are the crossover units."""
    return (Block("genome", 0, (int(num_params),), 0, True, 1),)


def head_layout(features: int, actions: int) -> Layout:
    """A jerl linear head [features + 1, actions] (last row = bias); a unit = one action's column."""
    return (Block("head", 0, (int(features) + 1, int(actions)), 1, True, 2),)


def layout_from_tree(tree: Any, unit_axis: int = -1, mutate_vectors: bool = False) -> Layout:
    """The layout of ``jerl.population.flatten(tree)``: one block per leaf, in ravel order.

    Arrays of rank >= 2 are weight matrices (mutated, units along ``unit_axis``, the output features for Flax);
    vectors and scalars (biases, LayerNorm) are crossed entry-wise and, as in ERL, not mutated unless
    ``mutate_vectors``. A jerl head [F + 1, A] is one matrix here: an action's weights and bias cross together
    and its bias row is mutated (ERL's PyTorch head keeps the bias a separate, unmutated vector).
    """
    blocks, offset = [], 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        shape = tuple(int(s) for s in jnp.shape(leaf))
        name = jax.tree_util.keystr(path)
        if len(shape) >= 2:
            blocks.append(Block(name, offset, shape, unit_axis, True, 2))
        else:
            blocks.append(Block(name, offset, shape, 0, bool(mutate_vectors), 1))
        offset += blocks[-1].size
    return tuple(blocks)


def check_layout(layout: Sequence[Block], num_params: int) -> Layout:
    layout = tuple(layout)
    if not layout:
        raise ValueError("layout must hold at least one Block")
    offset = 0
    for b in layout:
        if not isinstance(b, Block):
            raise ValueError(f"layout entries must be Block, got {type(b).__name__}")
        if b.offset != offset:
            raise ValueError(f"layout block {b.name!r} starts at {b.offset}, expected {offset} (blocks must be "
                             "contiguous, in flatten order)")
        if b.size < 1:
            raise ValueError(f"layout block {b.name!r} has no entries (shape {b.shape})")
        if len(b.shape) and not -len(b.shape) <= b.unit_axis < len(b.shape):
            raise ValueError(f"layout block {b.name!r}: unit_axis {b.unit_axis} out of range for shape {b.shape}")
        if b.swaps_per_unit < 1:
            raise ValueError(f"layout block {b.name!r}: swaps_per_unit must be >= 1, got {b.swaps_per_unit}")
        offset = b.stop
    if offset != num_params:
        raise ValueError(f"layout covers {offset} entries but num_params is {num_params}")
    return layout


# ---- pure operators --------------------------------------------------------------------------------------------

def tournament(key: jax.Array, fitness: jax.Array, shape: tuple, size: int = 3) -> jax.Array:
    """Indices of tournament winners: ``size`` rank positions drawn uniformly WITH replacement, the best wins
    (ERL's ``np.min(np.random.randint(N, size=3))`` over the fitness ranking). Ties: lower index ranks first.
    P(winner has rank r, 0 = best) = ((N - r) / N)^size - ((N - r - 1) / N)^size."""
    order = jnp.argsort(-fitness, stable=True)
    return _tournament(jax.random.uniform(key, tuple(shape) + (size,)), order)


def _tournament(u, order):
    """Winners of tournaments whose rank positions are floor(u * N) (last axis: the entrants)."""
    return order[_below(u, order.shape[0]).min(axis=-1)]


def unit_swap_mask(key: jax.Array, units: int, max_ops: int) -> jax.Array:
    """Which units child 1 takes from parent 2 under ERL's in-place crossover.

    ERL draws n ~ U{0, ..., max_ops - 1} copies; copy k picks a unit a_k and a receiver (parent 1 or 2, 1/2
    each) and copies the unit from the other. The first copy touching a unit makes both parents equal there, so
    it alone decides: child 1 gets parent 2's unit iff that first copy's receiver is parent 1.
    """
    return _swap_mask(jax.random.uniform(key, (1 + 2 * max_ops,)), units, max_ops)


def _swap_mask(u, units, max_ops):
    """unit_swap_mask from 1 + 2 * max_ops uniforms (one PRNG call serves every block)."""
    n = _below(u[0], max_ops)
    a = _below(u[1:1 + max_ops], units)
    child1_receives = u[1 + max_ops:] < 0.5
    k = jnp.arange(max_ops, dtype=jnp.int32)
    first = jnp.full((units,), max_ops, jnp.int32).at[a].min(jnp.where(k < n, k, max_ops))
    return (first < max_ops) & child1_receives[jnp.minimum(first, max_ops - 1)]


def _below(u, m):
    """Uniform integers in [0, m) from uniforms in [0, 1)."""
    return jnp.minimum(jnp.floor(u * m).astype(jnp.int32), m - 1)


def _pick(u, mask):
    """A uniformly random True index of ``mask`` along the last axis (Gumbel-max from uniforms ``u``); 0 if
    none."""
    return jnp.argmax(jnp.where(mask, -jnp.log(-jnp.log(u)), -jnp.inf), axis=-1).astype(jnp.int32)


def kpoint_crossover(x: jax.Array, y: jax.Array, cuts: jax.Array) -> jax.Array:
    """Child of k-point crossover with cut positions ``cuts`` (each in (0, P)): entries [0, c_1) from x,
    [c_1, c_2) from y, [c_2, c_3) from x, ... (cuts in any order; a repeated cut cancels)."""
    pos = jnp.arange(x.shape[-1])
    segment = (pos[:, None] >= jnp.asarray(cuts)[None, :]).sum(axis=-1)
    return jnp.where(segment % 2 == 1, y, x)


# ---- state and hyperparameters -------------------------------------------------------------------------------

@struct.dataclass
class GAParams:
    """Numeric hyperparameters (traced). Defaults: ERL's ``core/mod_neuro_evo.py`` / ``run_erl.py``."""
    crossover_prob: float = 0.0      # scheme "erl": ERL's args.crossover_prob (pairs of winners); "tournament":
                                     # probability that a child is a crossover child (that scheme's default 1.0)
    mutation_prob: float = 0.9       # per non-elite individual
    matrix_prob: float = 0.75        # per weight matrix: ERL's random() < 2 * U(0, 1)
    mut_frac: float = 0.1            # ERL num_mutation_frac; ERL-Re2 -frac (share of a behaviour's weights)
    mut_strength: float = 0.1        # normal mutation: w += N(0, (mut_strength * |w|)^2)
    super_mut_prob: float = 0.05
    super_mut_strength: float = 10.0  # super mutation: w += N(0, (super_mut_strength * |w|)^2)
    reset_prob: float = 0.05         # ERL reset_prob - super_mut_prob: w = N(0, reset_std^2)
    reset_std: float = 1.0
    unit_prob: float = 1.0           # B-GA: probability that a behaviour is chosen (ERL-Re2: every one, 1.0)
    weight_limit: float = 1e6        # mutated entries are clipped to +-weight_limit
    proximal_mag: float = 0.05       # PD-GA: std of the proximal mutation before the sensitivity scaling
    distill_lr: float = 1e-3         # PD-GA: Adam's learning rate in the distillation crossover


PROB_FIELDS = ("crossover_prob", "mutation_prob", "matrix_prob", "mut_frac", "super_mut_prob", "reset_prob",
                "unit_prob")
_NONNEG_FIELDS = ("mut_strength", "super_mut_strength", "reset_std", "proximal_mag", "distill_lr")


@struct.dataclass
class GAState:
    population: jax.Array   # [pop, num_params]; after tell, slots [0, num_elites) hold the elites, best first
    key: jax.Array          # the GA's own PRNG key, split by every tell
    generation: jax.Array   # int32 scalar


@struct.dataclass
class Plan:
    """How tell builds each slot: child = crossover(pop[base], pop[donor]) if cross else pop[base]; then mutated
    if ``mutate``."""
    base: jax.Array
    donor: jax.Array
    cross: jax.Array
    mutate: jax.Array


# ---- the algorithms ------------------------------------------------------------------------------------------

class GA:
    """Vanilla GA (ERL's SSNE) over a flat genome matrix.

    Args (all static):
      num_params, pop_size: genome length and population size (>= 2).
      elite_fraction: in [0, 1); num_elites = max(1, int(elite_fraction * pop_size)).
      layout: how the flat vector splits into arrays (``layout_from_tree``); default: one flat vector.
      scheme: "erl" (ERL's epoch, see the module docstring) or "tournament".
      crossover: "neuron" (ERL: whole units of every block), "kpoint" (``k_points`` cuts anywhere in the flat
        vector) or "kpoint_layers" (``k_points`` cuts at block boundaries).
      mutation: "erl" or "binomial" (how many entries of a chosen matrix; see the module docstring).
      tournament_size: 3 in ERL.
    """
    params_group: ClassVar[str] = "ga"        # its group of the traced hyperparameters (hp.ga)
    uses_context: ClassVar[bool] = False      # tell reads the genomes and fitness only (PD-GA: more)


    SCHEMES = ("erl", "tournament")
    CROSSOVERS = ("neuron", "kpoint", "kpoint_layers")
    MUTATIONS = ("erl", "binomial")

    def __init__(self, num_params: int, pop_size: int, *, elite_fraction: float = 0.1,
                 layout: Sequence[Block] | None = None, scheme: str = "erl", crossover: str = "neuron",
                 k_points: int = 2, mutation: str = "erl", tournament_size: int = 3):
        if int(num_params) != num_params or num_params < 1:
            raise ValueError(f"num_params must be an integer >= 1, got {num_params}")
        if int(pop_size) != pop_size or pop_size < 2:
            raise ValueError(f"pop_size must be an integer >= 2, got {pop_size}")
        if not 0.0 <= elite_fraction < 1.0:
            raise ValueError(f"elite_fraction must be in [0, 1), got {elite_fraction}")
        self.num_params, self.pop_size = int(num_params), int(pop_size)
        # ERL: int(fraction * pop), at least 1; below pop_size since fraction < 1 and pop_size >= 2.
        self.num_elites = max(1, int(elite_fraction * pop_size))
        self.elite_fraction = float(elite_fraction)
        if scheme not in self.SCHEMES:
            raise ValueError(f"scheme must be one of {self.SCHEMES}, got {scheme!r}")
        if crossover not in self.CROSSOVERS:
            raise ValueError(f"crossover must be one of {self.CROSSOVERS}, got {crossover!r}")
        if mutation not in self.MUTATIONS:
            raise ValueError(f"mutation must be one of {self.MUTATIONS}, got {mutation!r}")
        if int(tournament_size) != tournament_size or tournament_size < 1:
            raise ValueError(f"tournament_size must be an integer >= 1, got {tournament_size}")
        self.scheme, self.crossover_kind, self.mutation_kind = scheme, crossover, mutation
        self.tournament_size = int(tournament_size)
        self.layout = check_layout(flat_layout(self.num_params) if layout is None else layout, self.num_params)
        self.k_points = int(k_points)
        if crossover == "kpoint":
            self._cut_candidates = None
            if not 1 <= self.k_points <= self.num_params - 1:
                raise ValueError(f"k_points must be in [1, num_params - 1 = {self.num_params - 1}] for kpoint "
                                 f"crossover, got {k_points}")
        elif crossover == "kpoint_layers":
            self._cut_candidates = np.array([b.offset for b in self.layout[1:]], np.int32)
            if not 1 <= self.k_points <= len(self._cut_candidates):
                raise ValueError(f"k_points must be in [1, blocks - 1 = {len(self._cut_candidates)}] for "
                                 f"kpoint_layers crossover, got {k_points}")

    # -- hyperparameters --

    def default_params(self) -> GAParams:
        return GAParams(crossover_prob=1.0) if self.scheme == "tournament" else GAParams()

    @staticmethod
    def check_params(params: GAParams) -> GAParams:
        """Raise ValueError naming the field for out-of-range concrete values (traced values are skipped)."""
        def concrete(name):
            try:
                return np.asarray(getattr(params, name), np.float64)
            except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
                return None
        for name in PROB_FIELDS:
            v = concrete(name)
            if v is not None and not np.all((v >= 0) & (v <= 1)):
                raise ValueError(f"GAParams.{name} must be in [0, 1], got {v}")
        for name in _NONNEG_FIELDS:
            v = concrete(name)
            if v is not None and not np.all(v >= 0):
                raise ValueError(f"GAParams.{name} must be >= 0, got {v}")
        v = concrete("weight_limit")
        if v is not None and not np.all(v > 0):
            raise ValueError(f"GAParams.weight_limit must be > 0, got {v}")
        s, r = concrete("super_mut_prob"), concrete("reset_prob")
        if s is not None and r is not None and not np.all(s + r <= 1):
            raise ValueError(f"GAParams.super_mut_prob + GAParams.reset_prob must be <= 1, got {s + r}")
        return params

    # -- init / ask / tell --

    def start(self, key: jax.Array, random_genome, params: GAParams) -> GAState:
        """The first state: ``pop_size`` genomes from ``random_genome`` (key -> flat genome), each with its own
        key, and the GA's own key stream split from the same ``key``."""
        k_pop, k_ga = jax.random.split(key)
        return self.init(k_ga, jax.vmap(random_genome)(jax.random.split(k_pop, self.pop_size)), params)

    def init(self, key: jax.Array, population: jax.Array, params: GAParams) -> GAState:
        population = jnp.asarray(population)
        if population.shape != (self.pop_size, self.num_params):
            raise ValueError(f"population must have shape ({self.pop_size}, {self.num_params}), "
                             f"got {population.shape}")
        self.check_params(params)
        return GAState(population=population, key=key, generation=jnp.zeros((), jnp.int32))

    def ask(self, key: jax.Array | None, state: GAState, params: GAParams | None = None) -> jax.Array:
        """The current population [pop, num_params] (the key and params are unused: the GA's population is
        its state)."""
        return state.population

    def tell(self, key: jax.Array | None, population: jax.Array, fitness: jax.Array, state: GAState,
             params: GAParams, context: Any = None) -> GAState:
        """Next generation from the evaluated ``population`` (which may differ from state.population where the
        step overwrote a slot) and its ``fitness`` (higher is better). The randomness is ``state.key``'s (see
        the module docstring), so ``key`` is unused. ``context`` is passed to ``child`` (a subclass's operators
        may need more than the genomes, e.g. PD-GA's critic and visited states)."""
        if population.shape != (self.pop_size, self.num_params):
            raise ValueError(f"population must have shape ({self.pop_size}, {self.num_params}), "
                             f"got {population.shape}")
        if fitness.shape != (self.pop_size,):
            raise ValueError(f"fitness must have shape ({self.pop_size},), got {fitness.shape}")
        keys = jax.random.split(state.key, 2 + 2 * self.pop_size)
        key, plan = keys[0], self.plan(keys[1], fitness, params)

        def child(kc, km, base, donor, cross, mutate):
            return self.child(kc, km, base, donor, cross, mutate, population, fitness, params, context)

        new = jax.vmap(child)(keys[2::2], keys[3::2], plan.base, plan.donor, plan.cross, plan.mutate)
        return GAState(population=new, key=key, generation=state.generation + 1)

    def child(self, kc, km, base, donor, cross, mutate, population, fitness, params: GAParams, context):
        """One slot of the next generation: parent ``base``, crossed with ``donor`` where ``cross``, then
        mutated where ``mutate`` (the flags and indices come from ``plan``)."""
        x = population[base]
        x = jnp.where(cross, self.crossover(kc, x, population[donor]), x)
        return jnp.where(mutate, self.mutate(km, x, params), x)

    def replace(self, state: GAState, index, genome: jax.Array) -> GAState:
        """``state.population[index] = genome`` (index may be traced; a negative index changes nothing)."""
        genome = jnp.asarray(genome)
        if genome.shape != (self.num_params,):
            raise ValueError(f"genome must have shape ({self.num_params},), got {genome.shape}")
        here = (jnp.arange(self.pop_size) == index)[:, None]
        return state.replace(population=jnp.where(here, genome[None].astype(state.population.dtype),
                                                  state.population))

    def recentre(self, state: GAState, genome: jax.Array) -> GAState:
        """``genome`` in the first (elite) slot (RL-Master: the RL actor always holds the elite position)."""
        return self.replace(state, 0, genome)

    @property
    def injection_slot(self) -> int:
        """A slot of the new population that never holds an elite (the last one)."""
        return self.pop_size - 1

    def rl_slot(self, fitness: jax.Array, inject) -> jax.Array:
        """Where the RL actor is injected, or -1: the next population is reordered (elites first), so it takes
        ``injection_slot``, which never holds an elite."""
        return jnp.where(inject, self.injection_slot, -1).astype(jnp.int32)

    # -- selection --

    def tournament(self, key: jax.Array, fitness: jax.Array, shape: tuple) -> jax.Array:
        return tournament(key, fitness, shape, self.tournament_size)

    def plan(self, key: jax.Array, fitness: jax.Array, params: GAParams) -> Plan:
        n, e = self.pop_size, self.num_elites
        order = jnp.argsort(-fitness, stable=True)
        slot = jnp.arange(n)
        elite_slot = slot < e
        t = self.tournament_size
        u = jax.random.uniform(key, (n, 4 + 2 * n + 2 * t))    # one PRNG call for every draw of the plan
        cross_coin = u[:, 0] < params.crossover_prob
        mutate = ~elite_slot & (u[:, 1] < params.mutation_prob)
        elites = order[jnp.minimum(slot, e - 1)]

        if self.scheme == "tournament":
            parents = _tournament(u[:, 4:4 + 2 * t].reshape(n, 2, t), order)
            base = jnp.where(elite_slot, elites, parents[:, 0])
            donor = jnp.where(elite_slot, elites, parents[:, 1])
            return Plan(base, donor, ~elite_slot & cross_coin, mutate)

        # ERL's epoch: N - e tournaments; elites and distinct winners survive (mutated), the rest is refilled by
        # crossover of an elite and a winner.
        rank = jnp.zeros((n,), jnp.int32).at[order].set(slot.astype(jnp.int32))
        winners = _tournament(u[:n - e, 4:4 + t], order)
        is_winner = jnp.zeros((n,), bool).at[winners].set(True)
        survives = is_winner | (rank < e)
        survivors = order[jnp.argsort(~survives[order], stable=True)]       # survivors first, by rank
        n_keep = jnp.minimum(survives.sum(), n - e)
        keep_slot = ~elite_slot & (slot < e + n_keep)
        refill_slot = slot >= e + n_keep
        kept = survivors[jnp.clip(slot - e, 0, n - 1)]

        # A kept winner's partner (crossover_prob): another winner if there is one.
        others = is_winner[None, :] & (slot[None, :] != kept[:, None])
        partner = jnp.where(others.any(axis=1), _pick(u[:, 4 + 2 * t:4 + 2 * t + n], others), kept)
        # Refill: a uniform elite and a uniform winner, the child based on either.
        elite_pick = order[_below(u[:, 2], e)]
        winner_pick = _pick(u[:, 4 + 2 * t + n:], is_winner[None, :])
        on_elite = u[:, 3] < 0.5
        refill_base = jnp.where(on_elite, elite_pick, winner_pick)
        refill_donor = jnp.where(on_elite, winner_pick, elite_pick)

        base = jnp.where(elite_slot, elites, jnp.where(keep_slot, kept, refill_base))
        donor = jnp.where(elite_slot, elites, jnp.where(keep_slot, partner, refill_donor))
        cross = refill_slot | (keep_slot & is_winner[kept] & cross_coin)
        return Plan(base, donor, cross, mutate)

    # -- variation --

    def crossover(self, key: jax.Array, x: jax.Array, y: jax.Array) -> jax.Array:
        """Child 1 of crossing ``x`` (receiver) with ``y``: every entry at its own position from x or y."""
        if self.crossover_kind == "neuron":
            ops = [b.swaps_per_unit * b.units for b in self.layout]
            u = jax.random.uniform(key, (sum(1 + 2 * m for m in ops),))
            parts, at = [], 0
            for b, m in zip(self.layout, ops):
                parts.append(b.unit_entries(_swap_mask(u[at:at + 1 + 2 * m], b.units, m)))
                at += 1 + 2 * m
            return jnp.where(jnp.concatenate(parts), y, x)
        return kpoint_crossover(x, y, self.sample_cuts(key))

    def sample_cuts(self, key: jax.Array) -> jax.Array:
        """``k_points`` distinct cut positions (anywhere, or at block boundaries for kpoint_layers)."""
        if self.crossover_kind == "kpoint":
            return jax.random.choice(key, self.num_params - 1, (self.k_points,), replace=False) + 1
        cands = jnp.asarray(self._cut_candidates)
        return cands[jax.random.choice(key, cands.shape[0], (self.k_points,), replace=False)]

    def mutate(self, key: jax.Array, x: jax.Array, params: GAParams) -> jax.Array:
        """ERL's mutation of every mutable block; other blocks are returned bit for bit."""
        p, nb = self.num_params, len(self.layout)
        r = jax.random.uniform(key, (3 * p + 2 * nb,))             # one PRNG call
        u = r[:2 * p].reshape(2, p)                                  # per entry: selection, kind
        z = _normal(r[2 * p:3 * p]).astype(x.dtype)                  # per entry: noise
        s = r[3 * p:].reshape(nb, 2)                                 # per block: matrix coin, count draw
        parts = []
        for i, b in enumerate(self.layout):
            w = x[b.offset:b.stop]
            if not b.mutate:
                parts.append(w)
                continue
            rate = params.mut_frac * (s[i, 1] if self.mutation_kind == "erl" else 1.0)
            selected = (s[i, 0] < params.matrix_prob) & (u[0, b.offset:b.stop] < rate)
            parts.append(jnp.where(selected, _perturb(w, u[1, b.offset:b.stop], z[b.offset:b.stop], params), w))
        return jnp.concatenate(parts)


def _normal(u):
    """Standard normals from uniforms in [0, 1), as jax.random.normal makes them (inverse error function)."""
    lo = np.nextafter(np.float32(-1), np.float32(0))
    return np.sqrt(2).astype(np.float32) * jax.lax.erf_inv(jnp.maximum(2 * u - 1, lo))


def _perturb(w, v, z, params):
    """ERL's three kinds by v ~ U(0, 1): super mutation, reset, normal mutation; clipped to +-weight_limit."""
    sup = v < params.super_mut_prob
    reset = ~sup & (v < params.super_mut_prob + params.reset_prob)
    new = jnp.where(sup, w + z * (params.super_mut_strength * jnp.abs(w)),
                    jnp.where(reset, z * params.reset_std, w + z * (params.mut_strength * jnp.abs(w))))
    return jnp.clip(new, -params.weight_limit, params.weight_limit).astype(w.dtype)


class BehaviourGA(GA):
    """ERL-Re2's behaviour-level GA over linear heads [features + 1, actions] (``jerl.networks.init_head``),
    flattened in C order. A behaviour (unit) is one action's column: its F weights and its bias.

    Crossover (ERL-Re2 crossover_inplace): pcg32bounded(2 A) copies of whole behaviours, first touch decides.
    Mutation (ERL-Re2 mutate_inplace): the head with probability matrix_prob; each behaviour with probability
    unit_prob (ERL-Re2: 1); in a chosen behaviour exactly int(F * mut_frac) distinct weights (F + 1 entries with
    ``mutate_bias``) get ONE kind (super / reset / normal) drawn for the behaviour; the behaviour's weights are
    clipped. Entries of behaviours not chosen are returned bit for bit.
    """

    def __init__(self, features: int, actions: int, pop_size: int, *, elite_fraction: float = 0.2,
                 scheme: str = "erl", mutate_bias: bool = False, tournament_size: int = 3):
        if int(features) != features or features < 1:
            raise ValueError(f"features must be an integer >= 1, got {features}")
        if int(actions) != actions or actions < 1:
            raise ValueError(f"actions must be an integer >= 1, got {actions}")
        self.features, self.actions, self.mutate_bias = int(features), int(actions), bool(mutate_bias)
        super().__init__((self.features + 1) * self.actions, pop_size, elite_fraction=elite_fraction,
                         layout=head_layout(features, actions), scheme=scheme, crossover="neuron",
                         mutation="erl", tournament_size=tournament_size)

    @property
    def head_shape(self) -> tuple:
        return (self.features + 1, self.actions)

    def mutate(self, key: jax.Array, x: jax.Array, params: GAParams) -> jax.Array:
        k_c, k_rest = jax.random.split(key)
        u = jax.random.uniform(k_c, (self.actions + 1,))
        chosen = (u[-1] < params.matrix_prob) & (u[:-1] < params.unit_prob)
        return self.mutate_units(k_rest, x, chosen, params)

    def entries_per_unit(self, params: GAParams) -> jax.Array:
        """int(n * mut_frac) with n = F (or F + 1), robust to float32 rounding (0.7 * 300 is 210, not 209)."""
        n = self.features + int(self.mutate_bias)
        return jnp.clip(jnp.floor(n * params.mut_frac + 1e-3), 0, n).astype(jnp.int32)

    def mutate_units(self, key: jax.Array, x: jax.Array, chosen: jax.Array, params: GAParams) -> jax.Array:
        """Mutate the behaviours flagged in ``chosen`` [actions]; the rest of ``x`` is returned bit for bit."""
        n = self.features + int(self.mutate_bias)
        rows = x.reshape(self.head_shape).T                 # [A, F + 1]: one behaviour per row
        cand = rows[:, :n]
        u = jax.random.uniform(key, (self.actions, 2 * n + 1))      # one PRNG call
        ranks = jnp.argsort(jnp.argsort(u[:, 1:n + 1], axis=1), axis=1)
        selected = chosen[:, None] & (ranks < self.entries_per_unit(params))
        v = jnp.broadcast_to(u[:, :1], cand.shape)                  # one kind per behaviour
        z = _normal(u[:, n + 1:]).astype(cand.dtype)
        new = jnp.where(selected, _perturb(cand, v, z, params), cand)
        new = jnp.where(chosen[:, None], jnp.clip(new, -params.weight_limit, params.weight_limit), new)
        return rows.at[:, :n].set(new.astype(rows.dtype)).T.reshape(-1)
