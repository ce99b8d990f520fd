"""The small pieces of a generation, each against a reference computed by hand: the batched rollout engine, the
H-step critic surrogate, the generation-control coin, the genetic soft update and RL injection."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import Env, EnvSpec
from jerl.mechanisms.influence import genetic_soft_update
from jerl.mechanisms.injection import place_rl, worst_slot
from jerl.mechanisms.surrogate import generation_control, hstep_bootstrap
from jerl.rollout import Carried, rollout


class CounterEnv(Env):
    """Deterministic test task. ``inner`` = t; obs after step t is [t, a]; the reward of step t (0-based) is
    t + 1 + a; an action a > 0.5 makes the episode terminate on reaching ``terminate_at`` steps."""

    def __init__(self, episode_length=8, terminate_at=5):
        self.spec = EnvSpec("test-counter", (2,), 1, episode_length)
        self.terminate_at = terminate_at

    def _reset(self, key):
        return jnp.zeros((), jnp.int32), jnp.zeros(2), {}

    def _step(self, t, action):
        t = t + 1
        a = action[0]
        obs = jnp.stack([t.astype(jnp.float32), a])
        return t, obs, t.astype(jnp.float32) + a, (a > 0.5) & (t >= self.terminate_at), {}


def constant_policy(actions):
    actions = jnp.asarray(actions, jnp.float32)[:, None]
    return lambda obs, key: actions


def reference(a, length, gamma):
    """Return and discounted return of a member playing ``length`` steps with the constant action ``a``."""
    r = np.array([t + 1 + a for t in range(length)], np.float64)
    return r.sum(), (gamma ** np.arange(length) * r).sum()


# ---- rollout ---------------------------------------------------------------------------------------------------
def test_rollout_limits_termination_and_masks():
    T, K, gamma = 8, 5, 0.9
    env = CounterEnv(T, K)
    #            limit 0  limit 3  full     full, terminates at K  limit 3 < K (terminating a)  limit 6
    actions = [0.0, 0.0, 0.0, 0.75, 0.75, 0.25]
    limits = [0, 3, T, T, 3, 6]
    lengths = [0, 3, T, K, 3, 6]
    ended = [False, False, True, True, False, False]     # full episode: truncated at T; member 3: terminated
    traj = jax.jit(lambda k: rollout(env, constant_policy(actions), k, jnp.asarray(limits, jnp.int32), T, gamma))(
        jax.random.PRNGKey(0))
    B = len(limits)
    assert traj.valid.shape == (T, B) and traj.obs.shape == (T, B, 2) and traj.action.shape == (T, B, 1)

    np.testing.assert_array_equal(traj.length, lengths)
    np.testing.assert_array_equal(traj.ended, ended)
    for b in range(B):
        ret, disc = reference(actions[b], lengths[b], gamma)
        np.testing.assert_allclose(traj.returns[b], ret, rtol=1e-6, err_msg=f"member {b}")
        np.testing.assert_allclose(traj.discounted[b], disc, rtol=1e-6, err_msg=f"member {b}")
        # s_L: the observation after the last valid step (the reset observation if it never moved)
        expected_final = [lengths[b], actions[b]] if lengths[b] else [0.0, 0.0]
        np.testing.assert_allclose(traj.final_obs[b], expected_final, err_msg=f"member {b}")
        # the mask is exactly the first L steps
        np.testing.assert_array_equal(traj.valid[:, b], np.arange(T) < lengths[b])
        # the valid rows are the transitions the member really made
        L = lengths[b]
        np.testing.assert_allclose(traj.obs[:L, b, 0], np.arange(L))
        np.testing.assert_allclose(traj.next_obs[:L, b, 0], np.arange(1, L + 1))
        np.testing.assert_allclose(traj.reward[:L, b], np.arange(1, L + 1) + actions[b], rtol=1e-6)
        np.testing.assert_allclose(traj.action[:L, b, 0], actions[b])

    # terminated vs truncated flags on the last valid step
    assert bool(traj.terminated[K - 1, 3]) and not bool(traj.truncated[K - 1, 3])
    assert bool(traj.truncated[T - 1, 2]) and not bool(traj.terminated[T - 1, 2])
    assert not np.asarray(traj.terminated[:, [0, 1, 2, 4, 5]] & traj.valid[:, [0, 1, 2, 4, 5]]).any()

    # frames: exactly the valid steps
    assert int(traj.valid.sum()) == int(traj.length.sum()) == sum(lengths) == 25
    rows, stored = traj.transitions(B)
    assert int(stored.sum()) == 25
    np.testing.assert_allclose(np.asarray(rows["reward"])[np.asarray(stored)].sum(),
                               sum(reference(a, L, gamma)[0] for a, L in zip(actions, lengths)), rtol=1e-6)
    # only the first `members` members are exported
    rows2, stored2 = traj.transitions(2)
    assert stored2.shape == (T * 2,) and int(stored2.sum()) == 3


def test_restarting_members_play_their_whole_limit_in_episodes():
    """A restarting member begins again from its first state when its episode ends: with T = 8 and termination at
    step K = 3 (action 0.75), it plays episodes of 3, 3 and a cut 2 steps; a member that never terminates is
    truncated at T and plays one episode; a non-restarting terminating member stops after one."""
    T, K = 8, 3
    env = CounterEnv(T, K)
    actions, restart = [0.75, 0.25, 0.75], [True, True, False]
    traj = jax.jit(lambda k: rollout(env, constant_policy(actions), k, jnp.full((3,), T, jnp.int32), T, 1.0,
                                     restart=jnp.asarray(restart)))(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(traj.length, [T, T, K])
    np.testing.assert_array_equal(traj.ended, [False, False, True])
    np.testing.assert_array_equal(traj.completed, [2, 1, 1])
    # member 0's steps count t = 0,1,2 | 0,1,2 | 0,1 within episodes; rewards t + 1 + a
    t0 = np.array([0, 1, 2, 0, 1, 2, 0, 1])
    np.testing.assert_allclose(traj.obs[:, 0, 0], t0)
    np.testing.assert_allclose(traj.reward[:, 0], t0 + 1.75, rtol=1e-6)
    np.testing.assert_array_equal(traj.terminated[:, 0], [0, 0, 1, 0, 0, 1, 0, 0])
    np.testing.assert_allclose(traj.next_obs[2, 0, 0], 3.0)      # the terminal transition keeps its real s'
    episode = sum(t + 1.75 for t in range(K))
    np.testing.assert_allclose(traj.completed_return, [2 * episode, sum(t + 1.25 for t in range(T)), episode],
                               rtol=1e-6)
    np.testing.assert_allclose(traj.episode_return(slice(0, 1)), episode, rtol=1e-6)
    np.testing.assert_allclose(traj.episode_return(slice(0, 3)), (3 * episode + 36 + 2) / 4, rtol=1e-6)
    # no episode ended: the running return
    short = rollout(env, constant_policy([0.25]), jax.random.PRNGKey(0), jnp.full((1,), 2, jnp.int32), T,
                    restart=jnp.array([True]))
    np.testing.assert_allclose(short.episode_return(slice(0, 1)), 1.25 + 2.25, rtol=1e-6)


def test_carried_windows_continue_the_episodes_one_long_rollout_plays():
    """Persistent explorers: four windows of 3 steps, each continuing where the last stopped (``Carried``), play
    the same transitions as one restarting rollout of 12 steps. Member 0 terminates at step 5 and starts again
    mid-window; member 1 never terminates and is truncated at T = 8 by the step count carried in its state; an
    episode's return spans the windows it was played in."""
    T, K, W = 8, 5, 3
    env = CounterEnv(T, K)
    actions = [0.75, 0.25]
    pi = constant_policy(actions)
    restart = jnp.array([True, True])
    limits = jnp.full((2,), W, jnp.int32)
    window = jax.jit(lambda k, c: rollout(env, pi, k, limits, W, restart=restart, carried=c))
    carried = Carried(states=jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(9), 2)), returns=jnp.zeros(2))
    windows = []
    for w in range(4):
        traj = window(jax.random.PRNGKey(w), carried)
        windows.append(traj)
        carried = Carried.at_end(traj, slice(0, 2))
    long = rollout(env, pi, jax.random.PRNGKey(0), jnp.full((2,), 4 * W, jnp.int32), 4 * W, restart=restart)
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "valid"):
        np.testing.assert_array_equal(np.concatenate([getattr(t, name) for t in windows]), getattr(long, name),
                                      err_msg=name)
    # by hand: member 0's in-episode step counts 0-4 | 0-4 | 0-1, member 1's 0-7 | 0-3
    np.testing.assert_allclose(long.obs[:, 0, 0], [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1])
    np.testing.assert_allclose(long.obs[:, 1, 0], [0, 1, 2, 3, 4, 5, 6, 7, 0, 1, 2, 3])
    assert bool(windows[2].truncated[1, 1])                     # member 1's 8th step is row 1 of window 2
    ep0, ep1 = sum(t + 1.75 for t in range(K)), sum(t + 1.25 for t in range(T))
    # member 0's episodes end in windows 1 (step 5) and 3 (step 10); member 1's in window 2 (step 8)
    np.testing.assert_array_equal([list(map(int, t.completed)) for t in windows], [[0, 0], [1, 0], [0, 1], [1, 0]])
    np.testing.assert_allclose(windows[1].completed_return[0], ep0, rtol=1e-6)
    np.testing.assert_allclose(windows[3].completed_return[0], ep0, rtol=1e-6)
    np.testing.assert_allclose(windows[2].completed_return[1], ep1, rtol=1e-6)
    np.testing.assert_allclose(windows[0].open_return, [1.75 + 2.75 + 3.75, 1.25 + 2.25 + 3.25], rtol=1e-6)
    np.testing.assert_array_equal(windows[0].last_states.t, [3, 3])
    np.testing.assert_array_equal(windows[3].last_states.t, [2, 4])
    # the window sums are each window's own steps; the step counts of all windows add up to the long one's
    np.testing.assert_allclose(sum(np.asarray(t.returns) for t in windows), long.returns, rtol=1e-6)
    with pytest.raises(ValueError, match=r"carried members \[1, 3\) must lie in \[0, 2\]"):
        rollout(env, pi, jax.random.PRNGKey(0), limits, T, restart=restart, carried=carried, carried_from=1)


def test_rollout_all_limits_zero_is_empty():
    env = CounterEnv()
    traj = rollout(env, constant_policy([0.0, 0.75]), jax.random.PRNGKey(1), jnp.zeros(2, jnp.int32), 8, 0.5)
    assert int(traj.valid.sum()) == 0
    np.testing.assert_array_equal(traj.returns, 0.0)
    np.testing.assert_array_equal(traj.final_obs, 0.0)
    assert not np.asarray(traj.ended).any()


def test_rollout_records_rows_of_the_first_members_only():
    """record=k keeps the per-step rows of members [0, k) (identical to a full recording's), and the sums of all."""
    T, K = 8, 5
    env = CounterEnv(T, K)
    actions, limits = [0.75, 0.25, 0.0, 0.75], jnp.asarray([T, 3, T, 2], jnp.int32)
    full = rollout(env, constant_policy(actions), jax.random.PRNGKey(3), limits, T, 0.9)
    part = rollout(env, constant_policy(actions), jax.random.PRNGKey(3), limits, T, 0.9, record=2)
    assert part.obs.shape == (T, 2, 2) and part.valid.shape == (T, 2) and part.returns.shape == (4,)
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "valid"):
        np.testing.assert_array_equal(getattr(part, name), getattr(full, name)[:, :2], err_msg=name)
    for name in ("returns", "discounted", "length", "ended", "completed", "final_obs"):
        np.testing.assert_array_equal(getattr(part, name), getattr(full, name), err_msg=name)
    none = rollout(env, constant_policy(actions), jax.random.PRNGKey(3), limits, T, record=0)
    assert none.obs.shape == (T, 0, 2)
    np.testing.assert_array_equal(none.returns, full.returns)
    with pytest.raises(ValueError, match="record must be in"):
        rollout(env, constant_policy(actions), jax.random.PRNGKey(3), limits, T, record=5)


class BinaryObsEnv(CounterEnv):
    """CounterEnv whose observations are 0/1 planes, declared storable as uint8."""

    def __init__(self):
        super().__init__()
        self.spec = EnvSpec("test-binary", (2,), 1, 8, observation_storage="uint8")

    def _step(self, t, action):
        t, obs, reward, done, info = super()._step(t, action)
        return t, (obs > 2.5).astype(jnp.float32), reward, done, info


def test_rollout_keeps_observations_in_the_storage_dtype():
    traj = rollout(BinaryObsEnv(), constant_policy([0.0]), jax.random.PRNGKey(0), jnp.array([8]), 8)
    assert traj.obs.dtype == jnp.uint8 and traj.next_obs.dtype == jnp.uint8
    np.testing.assert_array_equal(traj.next_obs[:, 0, 0], [0, 0, 1, 1, 1, 1, 1, 1])   # t + 1 > 2.5 from t = 2
    assert traj.final_obs.dtype == jnp.float32                                       # what a critic reads


# ---- H-step surrogate ------------------------------------------------------------------------------------------
def test_hstep_bootstrap_numbers():
    disc = jnp.array([1.0, 2.0, 3.0])
    q = jnp.array([10.0, 20.0, 30.0])
    ended = jnp.array([False, True, False])
    out = hstep_bootstrap(disc, q, ended, 0.5, 3)
    np.testing.assert_allclose(out, [1.0 + 0.125 * 10, 2.0, 3.0 + 0.125 * 30])


def test_hstep_surrogate_full_path():
    """rollout(limits = H) + a known critic: sum_{t<H} g^t r_t + g^H Q(s_H, pi(s_H)), no bootstrap for an
    episode that ends inside the window."""
    T, K, H, gamma = 8, 3, 4, 0.9
    env = CounterEnv(T, K)
    actions = [0.0, 0.75, 0.25]          # member 1 terminates at step K = 3 < H
    pi = constant_policy(actions)

    def q_fn(obs, act):                  # a known "critic": Q(s, a) = 100 + 10 * t(s) + a
        return 100.0 + 10.0 * obs[:, 0] + act[:, 0]

    @jax.jit
    def fitness(key):
        traj = rollout(env, pi, key, jnp.full((3,), H, jnp.int32), T, gamma)
        q = q_fn(traj.final_obs, pi(traj.final_obs, key))
        return hstep_bootstrap(traj.discounted, q, traj.ended, gamma, H), traj

    fit, traj = fitness(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(traj.length, [H, K, H])
    expected = []
    for a, L, ends in zip(actions, [H, K, H], [False, True, False]):
        disc = sum(gamma ** t * (t + 1 + a) for t in range(L))
        expected.append(disc if ends else disc + gamma ** H * (100.0 + 10.0 * H + a))
    np.testing.assert_allclose(fit, expected, rtol=1e-6)
    # by hand for member 0: 1 + .9*2 + .81*3 + .729*4 + .6561*140
    np.testing.assert_allclose(fit[0], 1 + 1.8 + 2.43 + 2.916 + 0.6561 * 140, rtol=1e-6)
    np.testing.assert_allclose(fit[1], 1.75 + 0.9 * 2.75 + 0.81 * 3.75, rtol=1e-6)


def test_hstep_window_equal_to_episode_length_has_no_bootstrap():
    """H = T: the time limit ends the episode inside the window, so (as in the release, whose `done` includes the
    time limit) there is no bootstrap term."""
    T, gamma = 4, 0.9
    traj = rollout(CounterEnv(T, 100), constant_policy([0.0]), jax.random.PRNGKey(0), jnp.array([T]), T, gamma)
    assert bool(traj.ended[0])
    out = hstep_bootstrap(traj.discounted, jnp.array([1e3]), traj.ended, gamma, T)
    np.testing.assert_allclose(out, [1 + 1.8 + 2.43 + 2.916], rtol=1e-6)


# ---- generation control ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.2, 0.8])
def test_generation_control_frequency(theta):
    n = 20_000
    keys = jax.random.split(jax.random.PRNGKey(int(theta * 10)), n)
    use = np.asarray(jax.jit(jax.vmap(generation_control, (0, None)))(keys, theta))
    assert use.dtype == bool and use.shape == (n,)
    # theta = P(real evaluation), so P(surrogate) = 1 - theta; 5 standard errors
    assert abs(use.mean() - (1 - theta)) < 5 * np.sqrt(theta * (1 - theta) / n)


def test_generation_control_extremes_and_determinism():
    keys = jax.random.split(jax.random.PRNGKey(3), 5_000)
    coin = jax.jit(jax.vmap(generation_control, (0, None)))
    assert not np.asarray(coin(keys, 1.0)).any()     # theta = 1: always the real evaluation
    assert np.asarray(coin(keys, 0.0)).all()         # theta = 0: always the surrogate
    np.testing.assert_array_equal(coin(keys, 0.5), coin(keys, 0.5))


# ---- genetic soft update ---------------------------------------------------------------------------------------
def test_genetic_soft_update_arrays():
    rl, target, elite = jnp.array([1.0, 2.0]), jnp.array([0.0, 10.0]), jnp.array([11.0, -8.0])
    new_rl, new_target = genetic_soft_update(rl, elite, 0.3, True), genetic_soft_update(target, elite, 0.3, True)
    np.testing.assert_allclose(new_rl, [0.3 * 11 + 0.7 * 1, 0.3 * -8 + 0.7 * 2], rtol=1e-6)   # [4.0, -1.0]
    np.testing.assert_allclose(new_target, [3.3, 4.6], rtol=1e-6)


def test_genetic_soft_update_pytree_and_off_is_bit_exact():
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    tree = lambda a, b, c: {"head": jax.random.normal(a, (3, 2)), "torso": {"w": jax.random.normal(b, (2, 3)),
                                                                              "ln": jax.random.normal(c, (3,))}}
    rl, target, elite = tree(*k[:3]), tree(*k[1:4]), tree(*k[3:6])
    gsu = jax.jit(genetic_soft_update)
    step = lambda rl, target, elite, tau, apply: (gsu(rl, elite, tau, apply), gsu(target, elite, tau, apply))
    new_rl, new_target = step(rl, target, elite, 0.3, jnp.bool_(True))
    for got, base in ((new_rl, rl), (new_target, target)):
        assert jax.tree.structure(got) == jax.tree.structure(base)
        for g, b, e in zip(jax.tree.leaves(got), jax.tree.leaves(base), jax.tree.leaves(elite)):
            np.testing.assert_allclose(g, 0.3 * np.asarray(e) + 0.7 * np.asarray(b), rtol=1e-6, atol=1e-7)
    # apply = False (traced): both unchanged, bit for bit
    off_rl, off_target = step(rl, target, elite, 0.3, jnp.bool_(False))
    for got, base in ((off_rl, rl), (off_target, target)):
        for g, b in zip(jax.tree.leaves(got), jax.tree.leaves(base)):
            assert g.dtype == b.dtype
            np.testing.assert_array_equal(g, b)
    # tau = 0 blends nothing in either
    z_rl, _ = step(rl, target, elite, 0.0, jnp.bool_(True))
    for g, b in zip(jax.tree.leaves(z_rl), jax.tree.leaves(rl)):
        np.testing.assert_array_equal(g, b)


# ---- injection -------------------------------------------------------------------------------------------------
def test_place_rl_overwrites_exactly_the_slot():
    samples = jnp.arange(12.0).reshape(4, 3)
    rl = jnp.array([-1.0, -2.0, -3.0])
    place = jax.jit(place_rl)
    for slot in range(4):
        out = np.asarray(place(samples, rl, jnp.int32(slot)))
        expected = np.asarray(samples).copy()
        expected[slot] = [-1.0, -2.0, -3.0]
        np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(place(samples, rl, jnp.int32(-1)), samples)   # -1: no injection


def test_worst_slot():
    fitness = jnp.array([3.0, -1.0, 5.0, -1.0, 0.0])
    ws = jax.jit(worst_slot)
    assert int(ws(fitness, True)) == 1               # argmin (first of tied minima)
    assert int(ws(fitness, False)) == -1
    assert ws(fitness, True).dtype == jnp.int32
    assert int(ws(jnp.array([2.0, 1.0, 0.5]), jnp.bool_(True))) == 2


# ---- Buffer surrogates and the Experience Filter ----------------------------------------------------------------
def test_buffer_fitness_is_the_mean_value_over_states():
    from jerl.mechanisms.surrogate import buffer_fitness
    genomes = jnp.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    states = jnp.array([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5], [2.0, 2.0]])
    value = lambda g, obs: obs @ g                          # a known "Q(s, pi_g(s))"
    got = jax.jit(lambda g, s: buffer_fitness(value, g, s))(genomes, states)
    np.testing.assert_allclose(got, (np.asarray(states) @ np.asarray(genomes).T).mean(0), rtol=1e-6)


def test_top_k_mask_keeps_the_stated_fraction_of_the_best():
    from jerl.mechanisms.surrogate import top_k_mask
    f = jnp.array([3.0, -1.0, 7.0, 7.0, 0.5])
    np.testing.assert_array_equal(top_k_mask(f, 0.4), [False, False, True, True, False])     # ceil(2.0) = 2
    np.testing.assert_array_equal(top_k_mask(f, 0.5), [True, False, True, True, False])      # ceil(2.5) = 3
    np.testing.assert_array_equal(top_k_mask(f, 1.0), [True] * 5)
    np.testing.assert_array_equal(top_k_mask(f, 0.0), [False] * 5)
    keep = jax.jit(jax.vmap(top_k_mask, (None, 0)))(f, jnp.array([0.2, 0.6]))          # traced fractions
    assert keep.sum(1).tolist() == [1, 3] and bool(keep[0, 2])                            # ties: first index
