"""DQN as MinAtar's reference (Young & Tian 2019, ``examples/dqn.py``), over explicit state.

The Q-network is split the way jerl's architectures split a policy, so that the discrete EvoRainbow and
EvoRainbow-Exp can reuse it. Shared (``private=False``): the conv torso and its 128 ReLU units are the shared
representation (``shared``, ``shared_target``), the last linear layer is a head ``[F + 1, A]`` (``actor``,
``actor_target``), the genome the EA evolves. Private (``private=True``): nothing is shared and the genome is
the whole Q-network ``{"torso", "head"}``. A policy is ``argmax_a Q(shared, genome, obs)``.

Reference settings (the defaults of ``DQNParams`` and ``DQN``): batch 32, gamma 0.99, Huber loss, centered
RMSProp (lr 2.5e-4, squared-gradient decay 0.95, eps 0.01 added outside the square root as PyTorch's
``RMSprop(centered=True)`` does), hard target copy every 1000 updates, one update per frame once more than
5000 frames have been played, a uniform random policy for the first 5000 frames, then epsilon from 1.0 to 0.1
linearly over the next 100k frames. RMSProp is elementwise, so one optimiser state per part (shared, actor)
is the reference's single optimiser exactly; the two learning rates exist so EvoRainbow can set them apart.
"""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jerl.learners.dqn import losses
from jerl.learners.iterate import mean_over_updates
from jerl.replay import ReplayState


@struct.dataclass
class DQNParams:
    """Numeric hyperparameters; all traced, so a vmapped sweep over any of them compiles once."""
    gamma: float = 0.99
    lr_shared: float = 2.5e-4          # STEP_SIZE
    lr_actor: float = 2.5e-4
    rms_decay: float = 0.95            # SQUARED_GRAD_MOMENTUM (PyTorch's alpha)
    rms_eps: float = 0.01              # MIN_SQUARED_GRAD (PyTorch's eps, outside the square root)
    target_period: int = 1000          # TARGET_NETWORK_UPDATE_FREQ, in updates
    eps_start: float = 1.0             # EPSILON
    eps_end: float = 0.1               # END_EPSILON
    eps_decay_frames: int = 100_000    # FIRST_N_FRAMES
    learning_starts: int = 5000        # REPLAY_START_SIZE, in frames


@struct.dataclass
class DQNState:
    shared: Any          # conv torso + 128-unit layer (flax params); {} with the private architecture
    shared_target: Any
    actor: Any           # head [F + 1, A]; the whole Q-network with the private architecture
    actor_target: jax.Array
    opt: dict            # {"shared": RMSProp state, "actor": RMSProp state}
    updates: jax.Array   # int32: gradient updates so far (drives the target copy)


def epsilon(frames, hp: DQNParams):
    """The reference's behaviour-policy epsilon at frame ``frames`` (0-based count of frames played so far):
    1 (uniform random) before ``learning_starts``, then linear from ``eps_start`` to ``eps_end`` over
    ``eps_decay_frames``, then ``eps_end``."""
    frames = jnp.asarray(frames, jnp.float32)
    frac = jnp.clip((frames - hp.learning_starts) / jnp.maximum(hp.eps_decay_frames, 1), 0.0, 1.0)
    eps = hp.eps_start + (hp.eps_end - hp.eps_start) * frac
    return jnp.where(frames < hp.learning_starts, 1.0, eps)


def updates_for_frames(frames, new_frames, hp: DQNParams):
    """How many updates the reference makes while frames ``frames .. frames + new_frames - 1`` are played: one
    per frame whose 0-based index exceeds ``learning_starts`` (``if t > REPLAY_START_SIZE``)."""
    lo = jnp.maximum(frames, hp.learning_starts + 1)
    return jnp.maximum(frames + new_frames - lo, 0).astype(jnp.int32)


def _optimizer(decay, eps):
    # Rebuilt per call so that decay and eps can be traced; lr is applied outside for the same reason.
    # optax.flatten: one concatenated vector, a few kernels per step instead of a few per leaf (as TD3).
    return optax.flatten(optax.scale_by_stddev(decay=decay, eps=eps, eps_in_sqrt=False))


def _rmsprop_step(params, grads, opt_state, lr, hp: DQNParams):
    if not jax.tree.leaves(params):          # the private architecture shares nothing
        return params, opt_state
    updates, opt_state = _optimizer(hp.rms_decay, hp.rms_eps).update(grads, opt_state, params)
    return jax.tree.map(lambda p, u: p - lr * u, params, updates), opt_state


def _hard_copy(copy, online, target):
    return jax.tree.map(lambda o, t: jnp.where(copy, o, t), online, target)


@dataclasses.dataclass(frozen=True)
class DQN:
    """``arch``: the architecture over image observations and discrete actions (``jerl.architectures``), as
    TD3 and SAC take theirs. Shared: the conv torso and its ReLU units are the shared representation and the Q
    head [F + 1, A] is the genome; private: the whole Q-network ``{"torso", "head"}`` is the genome (the
    reference's network either way: ``arch.channels`` filters, ``arch.hidden[-1]`` units)."""
    # Declared capabilities (jerl.learners.Learner): the soft update moves the Q head (or network) and its target.
    observes: ClassVar[bool] = False
    soft_updated: ClassVar[tuple] = ("actor", "actor_target")
    arch: Any
    batch_size: int = 32

    def __post_init__(self):
        shape = tuple(self.arch.obs_shape)
        if not self.arch.discrete:
            raise ValueError("DQN needs an architecture with discrete actions (arch.discrete = True)")
        if len(shape) != 3 or any(not isinstance(d, int) or d < 1 for d in shape) or min(shape[:2]) < 3:
            raise ValueError(f"obs_shape must be (H, W, C) with H, W >= 3 (a 3x3 convolution), got "
                             f"{self.arch.obs_shape or (self.arch.obs_size,)!r}")
        for name, v in (("n_actions", self.arch.action_size), ("channels", self.arch.channels),
                        ("hidden", self.arch.hidden[-1]), ("batch_size", self.batch_size)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")

    @property
    def n_actions(self) -> int:
        return self.arch.action_size

    @property
    def private(self) -> bool:
        return not self.arch.has_shared

    def q_values(self, shared, head, obs):
        """Q(obs, .) [..., A] for the representation ``shared`` and the genome ``head``."""
        return self.arch.outputs(shared, head, obs)

    def greedy(self, shared, head, obs):
        """The policy of a genome: argmax_a Q (the first maximum on ties), int32 [...]."""
        return self.arch.act(shared, head, obs)

    # ---- state and acting -------------------------------------------------------------------------------------
    def init(self, key, hp: DQNParams | None = None) -> DQNState:
        k_shared, k_actor = jax.random.split(key)
        shared = self.arch.init_shared(k_shared)
        actor = self.arch.init_genome(k_actor)
        opt = {name: _optimizer(0.95, 0.01).init(p) if jax.tree.leaves(p) else ()
               for name, p in (("shared", shared), ("actor", actor))}
        return DQNState(shared, shared, actor, actor, opt, jnp.zeros((), jnp.int32))

    def act(self, state: DQNState, obs):
        return self.greedy(state.shared, state.actor, obs)

    def explore(self, state: DQNState, obs, key, hp: DQNParams, frames):
        """The learner protocol's exploration (``jerl.learners``): epsilon-greedy with the reference schedule's
        epsilon after ``frames`` RL frames."""
        return self.epsilon_greedy(state, obs, key, epsilon(frames, hp))

    def q_value(self, state: DQNState, obs, action):
        """Q(s, a) of the RL network for integer actions [B] (the fitness surrogate's bootstrap)."""
        q = self.q_values(state.shared, state.actor, obs)
        return jnp.take_along_axis(q, action[..., None].astype(jnp.int32), axis=-1)[..., 0]

    def epsilon_greedy(self, state: DQNState, obs, key, epsilon):
        """With probability ``epsilon`` a uniform action (any of the A), else greedy."""
        greedy = self.act(state, obs)
        k_coin, k_action = jax.random.split(key)
        coin = jax.random.uniform(k_coin, greedy.shape) < epsilon
        rand = jax.random.randint(k_action, greedy.shape, 0, self.n_actions, jnp.int32)
        return jnp.where(coin, rand, greedy)

    # ---- one gradient update ----------------------------------------------------------------------------------
    def update(self, state: DQNState, batch, key, hp: DQNParams):
        """One reference update on ``batch`` (rows obs, action, reward, next_obs, terminated), then the hard
        target copy if the update count has reached a multiple of ``target_period``. ``key`` is unused (DQN's
        update is deterministic given the batch) and kept for the learners' common contract."""
        del key
        loss, (g_shared, g_actor) = jax.value_and_grad(losses.q_loss)(
            (state.shared, state.actor), (state.shared_target, state.actor_target), batch, hp.gamma, self.q_values)
        shared, opt_shared = _rmsprop_step(state.shared, g_shared, state.opt["shared"], hp.lr_shared, hp)
        actor, opt_actor = _rmsprop_step(state.actor, g_actor, state.opt["actor"], hp.lr_actor, hp)
        updates = state.updates + 1
        copy = updates % jnp.maximum(jnp.asarray(hp.target_period).astype(jnp.int32), 1) == 0
        state = DQNState(shared=shared, shared_target=_hard_copy(copy, shared, state.shared_target),
                         actor=actor, actor_target=_hard_copy(copy, actor, state.actor_target),
                         opt={"shared": opt_shared, "actor": opt_actor}, updates=updates)
        return state, {"q_loss": loss}

    # ---- many updates, a traced count -------------------------------------------------------------------------
    def train(self, state: DQNState, buffer: ReplayState, key, num_updates, hp: DQNParams, population=None):
        """``num_updates`` updates (a traced count), each on a fresh uniform batch from ``buffer``. Returns the
        state and the mean loss over the updates (0 when there were none). ``population``
        (``PopulationSignals``, which only TD3 reads) is accepted for the learners' one signature and ignored."""
        return mean_over_updates(lambda st, batch, k: self.update(st, batch, k, hp), state, buffer, key,
                                 num_updates, self.batch_size, {"q_loss": jnp.zeros((), jnp.float32)})
