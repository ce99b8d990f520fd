"""DQN learner (MinAtar's reference): Huber loss, TD target, centered RMSProp, the argmax policy of a head,
epsilon-greedy exploration and its schedule, the hard target copy under a traced update count, vmap over seeds,
and a short learning check on a tiny image-observation corridor defined here.

The references are independent of the library: the conv torso is re-implemented with explicit loops in NumPy (and
in jnp for jax.grad), PyTorch's smooth_l1_loss and RMSprop(centered=True) are transcribed from PyTorch's
documented update, and the schedules from MinAtar's examples/dqn.py.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import Env, EnvSpec
from jerl.architectures import make_architecture
from jerl.learners.dqn import DQN, DQNParams, DQNState, epsilon, losses, updates_for_frames
from jerl.replay import replay_add, replay_init
from jerl.rollout import rollout


# ---- independent references ----------------------------------------------------------------------------------


def make_dqn(obs_shape, n_actions, channels=16, hidden=128, batch_size=32, private=False):
    """DQN over the architecture jerl's step would build for these observations and actions."""
    arch = make_architecture("private" if private else "shared", int(np.prod(obs_shape)), n_actions, (hidden,),
                             obs_shape, discrete=True, channels=channels)
    return DQN(arch, batch_size)

def torso_np(shared, obs, xp=np):
    """Valid 3x3 cross-correlation (PyTorch's Conv2d) -> ReLU -> flatten (h, w, f) -> linear -> ReLU."""
    p = shared["params"]
    k, b = xp.asarray(p["Conv_0"]["kernel"]), xp.asarray(p["Conv_0"]["bias"])
    H, W = obs.shape[-3] - 2, obs.shape[-2] - 2
    rows = []
    for i in range(H):
        for j in range(W):
            patch = obs[..., i:i + 3, j:j + 3, :]                        # [..., 3, 3, C]
            rows.append((patch[..., None] * k).sum(axis=(-4, -3, -2)) + b)   # [..., F]
    y = xp.stack(rows, axis=-2)                                          # [..., H*W, F], (h, w) row-major
    y = xp.maximum(y, 0.0).reshape(y.shape[:-2] + (-1,))
    lin = p["Linear_0"]
    return xp.maximum(y @ xp.asarray(lin["kernel"]) + xp.asarray(lin["bias"]), 0.0)


def q_np(shared, head, obs, xp=np):
    head = xp.asarray(head)
    return torso_np(shared, obs, xp) @ head[:-1] + head[-1]


def smooth_l1_np(x):
    a = np.abs(x)
    return np.where(a < 1.0, 0.5 * x ** 2, a - 0.5)


def np64(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def tiny_params():
    """A DQN with obs (4, 3, 1) (a 2x1 conv output), 2 filters, 3 hidden units and 2 actions, with fixed,
    hand-chosen parameters."""
    dqn = make_dqn((4, 3, 1), 2, channels=2, hidden=3, batch_size=3)
    kernel = np.zeros((3, 3, 1, 2), np.float32)
    kernel[:, :, 0, 0] = [[0.5, 0.0, -0.5], [1.0, 0.0, 0.0], [0.0, 0.25, 0.0]]
    kernel[:, :, 0, 1] = [[0.0, 1.0, 0.0], [-1.0, 0.5, 0.0], [0.0, 0.0, 1.0]]
    shared = {"params": {
        "Conv_0": {"kernel": kernel, "bias": np.array([0.1, -0.2], np.float32)},
        "Linear_0": {"kernel": np.array([[1.0, -0.5, 0.2], [0.3, 0.8, -1.0], [-0.4, 0.6, 0.5], [0.7, -0.3, 0.9]],
                                        np.float32),
                     "bias": np.array([0.05, 0.1, -0.05], np.float32)}}}
    head = np.array([[1.0, -0.5], [0.5, 2.0], [-1.0, 0.3], [0.2, 0.1]], np.float32)            # [F + 1, A]
    shared_t = jax.tree.map(lambda x: (0.9 * x).astype(np.float32), shared)
    head_t = np.array([[0.8, -0.2], [0.1, 1.5], [-0.6, 0.9], [-0.1, 0.3]], np.float32)
    obs = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]],
                    [[0, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                    [[1, 1, 1], [0, 0, 0], [1, 0, 1], [0, 1, 0]]], np.float32)[..., None]      # [3, 4, 3, 1]
    next_obs = obs[[1, 2, 0]]
    batch = {"obs": obs, "action": np.array([1, 0, 1], np.int32), "reward": np.array([0.5, -1.0, 2.0], np.float32),
             "next_obs": next_obs, "terminated": np.array([False, True, False])}
    return dqn, (shared, head), (shared_t, head_t), batch


# ---- losses --------------------------------------------------------------------------------------------------

def test_huber_matches_smooth_l1():
    x = np.concatenate([np.linspace(-3, 3, 61), np.random.default_rng(0).normal(0, 2, 200)]).astype(np.float32)
    np.testing.assert_allclose(losses.huber(jnp.asarray(x)), smooth_l1_np(x.astype(np.float64)), rtol=1e-6,
                               atol=1e-6)
    # delta other than 1: delta * (|x| - delta / 2) beyond delta
    np.testing.assert_allclose(losses.huber(jnp.asarray([0.5, 3.0]), 2.0), [0.125, 4.0], rtol=1e-6)


def test_q_learning_target_and_loss_on_known_numbers():
    dqn, (shared, head), (shared_t, head_t), batch = tiny_params()
    b = np64(batch)
    q = q_np(np64(shared), np64(head), b["obs"])
    q_next = q_np(np64(shared_t), np64(head_t), b["next_obs"])
    # the network itself, against the loop reference
    np.testing.assert_allclose(dqn.q_values(shared, head, batch["obs"]), q, rtol=1e-5, atol=1e-6)
    y = b["reward"] + 0.99 * (1.0 - b["terminated"]) * q_next.max(axis=1)
    assert y[1] == -1.0                                   # terminal: no bootstrap
    np.testing.assert_allclose(losses.td_target(jnp.asarray(batch["reward"]), jnp.asarray(batch["terminated"]),
                                                0.99, jnp.asarray(q_next, jnp.float32)), y, rtol=1e-5)
    expected = smooth_l1_np(q[np.arange(3), b["action"].astype(int)] - y).mean()
    got = losses.q_loss((shared, head), (shared_t, head_t), batch, 0.99, dqn.q_values)
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    # the max is over the *target* network's values, not the online one's
    wrong = b["reward"] + 0.99 * (1.0 - b["terminated"]) * q_np(np64(shared), np64(head), b["next_obs"]).max(1)
    assert not np.allclose(wrong, y)


def test_update_is_centered_rmsprop_with_eps_outside_the_sqrt_and_hard_copies_on_schedule():
    dqn, (shared, head), (shared_t, head_t), batch = tiny_params()
    hp = DQNParams(lr_shared=0.01, lr_actor=0.02, target_period=2)
    state = jax.jit(dqn.init)(jax.random.PRNGKey(0))
    state = state.replace(shared=shared, actor=head, shared_target=shared_t, actor_target=head_t)
    state = jax.tree.map(jnp.asarray, state)

    def ref_loss(params, target):
        (s, h), (st, ht) = params, target
        q = q_np(s, h, jnp.asarray(batch["obs"]), jnp)
        y = jnp.asarray(batch["reward"]) + 0.99 * (1.0 - jnp.asarray(batch["terminated"], jnp.float32)) * \
            q_np(st, ht, jnp.asarray(batch["next_obs"]), jnp).max(1)
        d = q[jnp.arange(3), batch["action"]] - jax.lax.stop_gradient(y)
        return jnp.mean(jnp.where(jnp.abs(d) < 1, 0.5 * d ** 2, jnp.abs(d) - 0.5))

    # PyTorch RMSprop(alpha=0.95, eps=0.01, centered=True), state zero-initialised
    params = np64((shared, head))
    target = np64((shared_t, head_t))
    v = jax.tree.map(np.zeros_like, params)
    g_avg = jax.tree.map(np.zeros_like, params)
    lrs = (0.01, 0.02)
    step = jax.jit(dqn.update)
    ref_value_and_grad = jax.jit(jax.value_and_grad(ref_loss))
    for it in range(3):
        loss_before, g = ref_value_and_grad(jax.tree.map(jnp.asarray, params), jax.tree.map(jnp.asarray, target))
        g = np64(g)
        v = jax.tree.map(lambda v_, g_: 0.95 * v_ + 0.05 * g_ ** 2, v, g)
        g_avg = jax.tree.map(lambda m, g_: 0.95 * m + 0.05 * g_, g_avg, g)
        params = tuple(jax.tree.map(lambda p, g_, v_, m: p - lr * g_ / (np.sqrt(v_ - m ** 2) + 0.01),
                                    params[k], g[k], v[k], g_avg[k]) for k, lr in enumerate(lrs))
        state, m = step(state, batch, jax.random.PRNGKey(it), hp)
        np.testing.assert_allclose(m["q_loss"], loss_before, rtol=1e-4)
        for got, want in zip(jax.tree.leaves((state.shared, state.actor)), jax.tree.leaves(params)):
            np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-6)
        if it == 1:                                       # after update 2 (period 2) the target is the online net
            target = params
        for got, want in zip(jax.tree.leaves((state.shared_target, state.actor_target)), jax.tree.leaves(target)):
            np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-6)
    assert int(state.updates) == 3


# ---- acting --------------------------------------------------------------------------------------------------

def test_greedy_policy_is_the_argmax_of_the_head():
    dqn, (shared, head), _, batch = tiny_params()
    feats = torso_np(np64(shared), np64(batch)["obs"])
    rng = np.random.default_rng(1)
    for _ in range(5):
        h = rng.normal(size=head.shape).astype(np.float32)
        want = np.argmax(feats @ h[:-1] + h[-1], axis=1)
        np.testing.assert_array_equal(dqn.greedy(shared, h, batch["obs"]), want)
    # ties go to the first maximum; a single observation gives a scalar
    tie = np.zeros((4, 2), np.float32)
    assert int(dqn.greedy(shared, tie, batch["obs"][0])) == 0
    state = DQNState(shared, shared, head, head, {}, jnp.zeros((), jnp.int32))
    np.testing.assert_array_equal(dqn.act(state, batch["obs"]),
                                  np.argmax(feats @ head[:-1] + head[-1], axis=1))


def test_explore_is_epsilon_greedy():
    dqn = make_dqn((3, 3, 1), 4, channels=2, hidden=4)
    state = dqn.init(jax.random.PRNGKey(0))
    obs = jnp.zeros((20000, 3, 3, 1))
    greedy = int(dqn.act(state, obs[0]))
    for eps in (0.0, 0.3, 1.0):
        a = np.asarray(dqn.epsilon_greedy(state, obs, jax.random.PRNGKey(1), eps))
        # a random action is uniform over all 4, so it differs from the greedy one with probability 3/4
        p = eps * 3 / 4
        n = a.size
        assert abs(np.mean(a != greedy) - p) <= 4.5 * np.sqrt(p * (1 - p) / n) + 1e-12, eps
        if eps == 1.0:
            counts = np.bincount(a, minlength=4) / n
            assert np.all(np.abs(counts - 0.25) < 4.5 * np.sqrt(0.25 * 0.75 / n)), counts


def test_epsilon_schedule_and_update_count_follow_the_reference():
    hp = DQNParams()

    def ref_eps(t):                                       # examples/dqn.py, world_dynamics
        if t < 5000:
            return 1.0
        return 0.1 if t - 5000 >= 100_000 else (0.1 - 1.0) / 100_000 * (t - 5000) + 1.0

    ts = np.array([0, 1, 4999, 5000, 5001, 30_000, 55_000, 104_999, 105_000, 105_001, 2_000_000])
    np.testing.assert_allclose(jax.vmap(lambda t: epsilon(t, hp))(jnp.asarray(ts)), [ref_eps(t) for t in ts],
                               rtol=1e-6, atol=1e-6)
    # one update per frame t > REPLAY_START_SIZE
    for frames, new in [(0, 5001), (0, 5002), (4990, 20), (5001, 7), (10_000, 0), (0, 0), (6000, 300)]:
        want = sum(1 for t in range(frames, frames + new) if t > 5000)
        assert int(updates_for_frames(frames, new, hp)) == want, (frames, new)


def test_bad_static_settings_are_named():
    for kwargs, name in [(dict(obs_shape=(10, 10)), "obs_shape"), (dict(obs_shape=(2, 10, 4)), "obs_shape"),
                         (dict(n_actions=0), "n_actions"), (dict(channels=0), "channels"),
                         (dict(hidden=1.5), "hidden"), (dict(batch_size=0), "batch_size")]:
        args = dict(obs_shape=(10, 10, 4), n_actions=3) | kwargs
        with pytest.raises(ValueError, match=name):
            make_dqn(**args)


# ---- train: traced count, hard copy, vmap --------------------------------------------------------------------

@functools.partial(jax.jit, static_argnums=(0, 1, 3, 4))
def random_buffer(obs_shape, n_actions, key, rows=64, capacity=128):
    ko, ka, kr, kt = jax.random.split(key, 4)
    obs = jax.random.bernoulli(ko, 0.3, (rows + 1,) + obs_shape).astype(jnp.float32)
    data = {"obs": obs[:-1], "action": jax.random.randint(ka, (rows,), 0, n_actions),
            "reward": jax.random.normal(kr, (rows,)), "next_obs": obs[1:],
            "terminated": jax.random.bernoulli(kt, 0.1, (rows,))}
    example = jax.tree.map(lambda x: x[0], data)
    return replay_add(replay_init(example, capacity), data, jnp.ones(rows, bool))


def test_hard_target_copy_happens_exactly_every_k_updates_under_a_traced_count():
    dqn = make_dqn((5, 5, 2), 3, channels=3, hidden=8, batch_size=8)
    hp = DQNParams(lr_shared=1e-2, lr_actor=1e-2, target_period=3)
    buffer = random_buffer((5, 5, 2), 3, jax.random.PRNGKey(0))
    state0 = jax.jit(dqn.init)(jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)
    traces = []

    @jax.jit
    def train(state, n):
        traces.append(1)
        return dqn.train(state, buffer, key, n, hp)

    leaves = lambda s, target=False: jax.tree.leaves((s.shared_target, s.actor_target) if target else
                                                     (s.shared, s.actor))
    runs = [train(state0, jnp.int32(n))[0] for n in range(8)]
    assert len(traces) == 1                              # one compile for every count
    for n, s in enumerate(runs):
        assert int(s.updates) == n
        last_copy = runs[3 * (n // 3)] if n >= 3 else state0
        for got, want in zip(leaves(s, target=True), leaves(last_copy)):
            np.testing.assert_array_equal(got, want)
        if n >= 1:                                       # the online net moves every update
            assert not all(np.array_equal(a, b) for a, b in zip(leaves(s), leaves(runs[n - 1])))
    # the count carries over calls: 2 updates, then 1 more reaches the 3rd update, and the copy happens there
    s2 = train(state0, jnp.int32(2))[0]
    s3 = train(s2, jnp.int32(1))[0]
    assert int(s3.updates) == 3
    for got, want in zip(leaves(s3, target=True), leaves(s3)):
        np.testing.assert_array_equal(got, want)
    assert len(traces) == 1


def test_train_vmaps_over_seeds_with_their_own_counts_and_compiles_once():
    dqn = make_dqn((5, 5, 2), 3, channels=3, hidden=8, batch_size=8)
    hp = DQNParams(lr_shared=1e-2, lr_actor=1e-2, target_period=4)
    seeds = 3
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    buffers = jax.jit(jax.vmap(lambda k: random_buffer((5, 5, 2), 3, k)))(keys)
    states = jax.jit(jax.vmap(dqn.init))(keys)
    traces = []

    @jax.jit
    def train(states, buffers, keys, counts):
        traces.append(1)
        return jax.vmap(lambda s, b, k, n: dqn.train(s, b, k, n, hp))(states, buffers, keys, counts)

    counts = jnp.array([5, 2, 0], jnp.int32)
    out, losses_ = train(states, buffers, keys, counts)
    out2, _ = train(out, buffers, keys, jnp.array([1, 7, 3], jnp.int32))
    assert len(traces) == 1
    np.testing.assert_array_equal(out.updates, [5, 2, 0])
    np.testing.assert_array_equal(out2.updates, [6, 9, 3])
    assert float(losses_["q_loss"][2]) == 0.0 and float(losses_["q_loss"][0]) > 0.0
    # seed 2 did nothing; each vmapped seed equals its own unvmapped run
    for got, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[2], out)), jax.tree.leaves(
            jax.tree.map(lambda x: x[2], states))):
        np.testing.assert_array_equal(got, want)
    take = lambda t, i: jax.tree.map(lambda x: x[i], t)
    single, _ = jax.jit(dqn.train)(take(states, 0), take(buffers, 0), keys[0], jnp.int32(5), hp)
    for got, want in zip(jax.tree.leaves(take(out, 0)), jax.tree.leaves(single)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # different seeds learn different things
    assert not np.allclose(out.actor[0], out.actor[1])


# ---- learning on a tiny discrete task ------------------------------------------------------------------------

class Corridor(Env):
    """A 1-D corridor drawn as a [3, L, 1] image (the agent's cell lit in the middle row). Start at the left end
    (or, with ``random_start``, anywhere but the goal); actions left / right / stay; reaching the right end gives
    +1 and ends the episode."""

    def __init__(self, length=8, episode_length=20, random_start=False):
        self.length, self.random_start = length, random_start
        self.spec = EnvSpec("corridor", (3, length, 1), 3, episode_length, discrete=True)

    def _obs(self, pos):
        return jnp.zeros((3, self.length, 1)).at[1, pos, 0].set(1.0)

    def _reset(self, key):
        pos = jax.random.randint(key, (), 0, self.length - 1) if self.random_start else jnp.zeros((), jnp.int32)
        return pos, self._obs(pos), {}

    def _step(self, pos, action):
        pos = jnp.clip(pos + jnp.where(action == 0, -1, jnp.where(action == 1, 1, 0)), 0, self.length - 1)
        goal = pos == self.length - 1
        return pos, self._obs(pos), goal.astype(jnp.float32), goal, {}


def test_dqn_learns_the_corridor():
    """Trained from random starts (exploration data reach the goal often enough), tested from the left end."""
    env, test_env = Corridor(random_start=True), Corridor()
    dqn = make_dqn(env.spec.observation_shape, env.spec.action_size, channels=4, hidden=32, batch_size=32)
    hp = DQNParams(gamma=0.9, lr_shared=2e-3, lr_actor=2e-3, target_period=50, eps_decay_frames=1500,
                   learning_starts=300)
    E, T, G = 4, env.spec.episode_length, 100
    obs0 = jnp.zeros(env.spec.observation_shape)
    example = {"obs": obs0, "action": jnp.zeros((), jnp.int32), "reward": jnp.zeros(()), "next_obs": obs0,
               "terminated": jnp.zeros((), bool)}

    def generation(carry, _):
        state, buffer, key, frames = carry
        key, k_roll, k_train = jax.random.split(key, 3)
        eps = epsilon(frames, hp)
        policy = lambda obs, k: dqn.epsilon_greedy(state, obs, k, eps)
        traj = rollout(env, policy, k_roll, jnp.full((E,), T), T)
        rows, valid = traj.transitions(E)
        buffer = replay_add(buffer, rows, valid)
        new = jnp.sum(valid, dtype=jnp.int32)
        state, m = dqn.train(state, buffer, k_train, updates_for_frames(frames, new, hp), hp)
        return (state, buffer, key, frames + new), (traj.returns.mean(), m["q_loss"])

    @jax.jit
    def run(key):
        k_init, k_run = jax.random.split(key)
        carry = (dqn.init(k_init), replay_init(example, 10_000), k_run, jnp.zeros((), jnp.int32))
        (state, _, _, frames), (returns, loss) = jax.lax.scan(generation, carry, None, length=G)
        greedy = rollout(test_env, lambda obs, k: dqn.act(state, obs), jax.random.PRNGKey(9), jnp.full((4,), T), T)
        rand = rollout(test_env, lambda obs, k: jax.random.randint(k, obs.shape[:1], 0, 3), jax.random.PRNGKey(10),
                       jnp.full((200,), T), T)
        return state, frames, returns, greedy.returns, rand.returns, greedy.length

    state, frames, returns, greedy, rand, length = run(jax.random.PRNGKey(0))
    assert int(state.updates) == int(updates_for_frames(0, frames, hp)) > 1000
    # the greedy policy walks straight to the goal (7 steps); a uniformly random one rarely gets there in 20
    assert float(rand.mean()) < 0.3, float(rand.mean())
    np.testing.assert_array_equal(greedy, np.ones(4))
    np.testing.assert_array_equal(length, np.full(4, env.length - 1))


def test_reference_sized_dqn_plays_and_trains_on_minatar_through_the_rollout():
    """The reference network (16 filters, 128 units) on Breakout's [10, 10, 4] frames and 6 actions, fed by jerl's
    batched rollout and replay: shapes, dtypes and a finite loss end to end."""
    import envs
    import envs.minatar  # noqa: F401

    env = envs.make("breakout", episode_length=50)
    dqn = make_dqn(env.spec.observation_shape, env.spec.action_size)
    hp = DQNParams()
    obs0 = jnp.zeros(env.spec.observation_shape)
    example = {"obs": obs0, "action": jnp.zeros((), jnp.int32), "reward": jnp.zeros(()), "next_obs": obs0,
               "terminated": jnp.zeros((), bool)}

    @jax.jit
    def run(key):
        k_init, k_roll, k_train = jax.random.split(key, 3)
        state = dqn.init(k_init)
        traj = rollout(env, lambda obs, k: dqn.epsilon_greedy(state, obs, k, epsilon(0, hp)), k_roll, jnp.full((3,), 50), 50)
        rows, valid = traj.transitions(3)
        buffer = replay_add(replay_init(example, 1000), rows, valid)
        new, m = dqn.train(state, buffer, k_train, jnp.int32(20), hp)
        return state, new, traj, buffer, m

    state, new, traj, buffer, m = run(jax.random.PRNGKey(0))
    assert state.shared["params"]["Conv_0"]["kernel"].shape == (3, 3, 4, 16)
    assert state.shared["params"]["Linear_0"]["kernel"].shape == (8 * 8 * 16, 128)
    assert state.actor.shape == (129, 6)
    assert traj.action.dtype == jnp.int32 and int(buffer.size) == int(traj.length.sum()) > 0
    assert np.isfinite(float(m["q_loss"])) and int(new.updates) == 20
