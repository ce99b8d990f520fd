"""The generation step (``jerl.algorithm.ERL``) and the run loop (``jerl.train``): determinism, one compilation,
vmap over seeds and over a hyperparameter sweep, the semantics of a generation, and that it learns.

Compiling a generation step is what costs time on a CPU, so every test here shares one of a few compiled
programs (module-scoped fixtures):
* ``point``: EvoRainbow on ``point`` with the preset's small settings (pop 5, H 10, warm-up 500 frames);
* ``counter``: EvoRainbow on a deterministic test task whose returns are known exactly and where TD3 starts
  late, so frame counts, surrogate fitness and the genetic soft update can be checked number for number;
* ``counter_vmapped``: the run loop's vmapped program for that task, shared by the seed and the sweep tests.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import Env, EnvSpec
from envs.registry import _REGISTRY
from jerl import population, presets
from jerl import train as jtrain
from jerl.algorithm import ERL
from jerl.mechanisms.injection import place_rl
from jerl.replay import replay_sample
from jerl.rollout import rollout

# ---- a deterministic test-only task ------------------------------------------------------------------------------
COUNTER = "jerl-test-counter"
COUNTER_T = 20


class CounterTask(Env):
    """Fixed start, never terminates, reward of step t (0-based) = 1 + 0.1 t whatever the action; the observation
    after t steps is [t / T, cos t, 1]. Every episode lasts exactly T steps, so every frame count is known."""

    def __init__(self, episode_length: int = COUNTER_T):
        self.spec = EnvSpec(COUNTER, (3,), 2, episode_length)

    @staticmethod
    def obs_at(t, T=COUNTER_T):
        t = jnp.asarray(t, jnp.float32)
        return jnp.stack([t / T, jnp.cos(t), jnp.ones(())])

    def _reset(self, key):
        return jnp.zeros((), jnp.int32), self.obs_at(0, self.spec.episode_length), {}

    def _step(self, t, action):
        reward = 1.0 + 0.1 * t.astype(jnp.float32)
        t = t + 1
        return t, self.obs_at(t, self.spec.episode_length), reward, False, {}


COUNTER_RETURN = sum(1.0 + 0.1 * t for t in range(COUNTER_T))   # 39.0


# ---- helpers ------------------------------------------------------------------------------------------------------
def leaves_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def leaves_close(a, b, tol=1e-5):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol)
        else:
            np.testing.assert_array_equal(x, y)


def take(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def any_leaf_differs(a, b):
    return any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def expected_samples(algo, s):
    """The population a generation plays from state ``s``: the EA's ask (recomputed with the step's key split)
    with the slot of last generation's injection holding the RL actor's flat genome. Returned as (ask, played)."""
    _, k_ask, _, _, _ = jax.random.split(s.key, 5)
    raw = np.asarray(algo.ea.ask(k_ask, s.ea))
    played = raw.copy()
    if int(s.rl_slot) >= 0:
        played[int(s.rl_slot)] = np.asarray(population.flatten(s.learner.actor)[0])
    return raw, played


class Compiled:
    """One ERL and its jitted step, with a Python counter of how often the step is traced."""

    def __init__(self, config, hp):
        self.config, self.hp = config, hp
        self.algo = ERL(config)
        self.traces = 0

        def counted(s):
            self.traces += 1
            return self.algo.step(s)
        self.step = jax.jit(counted)
        # Eager: a jitted init spends ~5 s of XLA compile on its ~40 threefry parameter draws; eagerly it is
        # cheaper, and its small kernels are shared between the configs of this file. (Python-number leaves
        # become arrays, as the step returns them, so that the step's dispatch cache sees one signature.)
        self.init = lambda key, hp: jax.tree.map(jnp.asarray, self.algo.init(key, hp))

    def run(self, seed, gens, hp=None):
        s = self.init(jax.random.PRNGKey(seed), self.hp if hp is None else hp)
        states, metrics = [s], []
        for _ in range(gens):
            s, m = self.step(s)
            states.append(s)
            metrics.append(jax.device_get(m))
        return states, metrics


POINT_KW = dict(ea=dict(pop_size=5), num_test_episodes=2)     # otherwise the preset's small settings for point
POINT_GENS = 20                                       # warm-up (500 frames) ends after generation 9


@pytest.fixture(scope="module")
def point():
    config, hp = presets.make("evorainbow", "point", **POINT_KW)
    assert config.warmup_frames == 500 and config.surrogate.horizon == 10 and config.learner.hidden == (32, 32)
    return Compiled(config, hp)


@pytest.fixture(scope="module")
def point_run(point):
    return point.run(0, POINT_GENS)


@pytest.fixture(scope="module")
def counter_registered():
    """The counter task under a test-only name, registered only while this module's tests run (other modules
    list every registered task)."""
    mp = pytest.MonkeyPatch()
    mp.setitem(_REGISTRY, COUNTER, lambda **kw: CounterTask(**kw))
    yield
    mp.undo()


@pytest.fixture(scope="module")
def counter(counter_registered):
    # TD3 starts late (after 700 stored frames: generation 10 at the earliest, later the more often the surrogate
    # is used), so the generations before it check the soft update exactly, a run trains for at most 160
    # iterations in 12 generations (see the vmap tests for why that matters), and in one vmapped batch some runs
    # train while others do not.
    config, hp = presets.make("evorainbow", COUNTER,
                              learner=dict(hidden=(8, 8), critic_hidden=(8, 8), batch_size=16), ea=dict(pop_size=3),
                              surrogate=dict(horizon=5), warmup_frames=2 * COUNTER_T, learning_starts=700,
                              num_test_episodes=2, buffer_size=2_000)
    return Compiled(config, hp)


# ---- 1. determinism -------------------------------------------------------------------------------------------------
def test_same_key_bit_identical_different_key_differs(point, point_run):
    states, metrics = point_run
    again, again_metrics = point.run(0, POINT_GENS)
    leaves_equal(again[-1], states[-1])
    for m, m2 in zip(metrics, again_metrics):
        leaves_equal(m, m2)
    # also after exactly 3 generations
    leaves_equal(again[3], states[3])
    other, _ = point.run(1, 3)
    assert any_leaf_differs(other[3].learner.actor, states[3].learner.actor)
    assert any_leaf_differs(other[3].buffer.data, states[3].buffer.data)
    assert any_leaf_differs(other[3].ea.mean, states[3].ea.mean)


# ---- 2. compiles once ----------------------------------------------------------------------------------------------
def test_tests_cost_time_but_change_no_training_number(point, point_run):
    """The uncounted test episodes only add sequential steps to a generation: testing every 3rd generation gives
    the same training, bit for bit (frames, updates, losses, fitness, the final state), and NaN test metrics in
    between. So ``test_every`` is a pure cost lever for runs whose tests outlast their training episodes; the
    steps it saves show in ``rollout_steps``."""
    config = point.config.replace(test_every=3)
    states, metrics = Compiled(config, point.hp).run(0, POINT_GENS)
    ref_states, ref_metrics = point_run
    leaves_equal(states[-1], ref_states[-1])
    for g, (m, ref) in enumerate(zip(metrics, ref_metrics)):
        # What the tests cost: a generation without them is as long as its stored members' rollout (on this task
        # an H-step window of 10 where the tests play whole episodes).
        assert int(m["rollout_steps"]) == (int(ref["rollout_steps"]) if g % 3 == 0 else int(m["train_rollout_steps"]))
        for key in sorted(set(ref) - {"rollout_steps"}):
            if "_test_" in key:
                if g % 3:
                    assert np.isnan(np.asarray(m[key], np.float64)).all(), (g, key)
                else:
                    np.testing.assert_array_equal(m[key], ref[key], err_msg=f"generation {g}: {key}")
            else:
                np.testing.assert_array_equal(m[key], ref[key], err_msg=f"generation {g}: {key}")


def test_step_traces_once(point, point_run):
    states, _ = point_run
    s = states[-1]
    for _ in range(3):
        s, _ = point.step(s)
    assert point.traces == 1
    assert point.step._cache_size() == 1


# ---- 4. semantics of a generation ----------------------------------------------------------------------------------
def test_frames_warmup_and_surrogate_budget(point, point_run):
    states, metrics = point_run
    cfg = point.config
    N, H, T = cfg.ea.pop_size, cfg.surrogate.horizon, point.algo.env.spec.episode_length
    seen = {"warm": 0, "surrogate": 0, "real": 0}
    for g, m in enumerate(metrics):
        s, s1 = states[g], states[g + 1]
        frames = int(s1.frames) - int(s.frames)
        rl = int(s1.rl_frames) - int(s.rl_frames)
        assert int(m["frames"]) == int(s1.frames) and int(m["rl_frames"]) == int(s1.rl_frames)
        assert int(s1.buffer.size) - int(s.buffer.size) == frames          # every counted frame is stored
        assert int(s1.buffer.position) == int(s1.buffer.size)              # (no wrap in this run)
        assert 1 <= rl <= T
        can_train = int(s1.buffer.size) >= cfg.learning_starts and int(s1.rl_frames) >= cfg.warmup_frames
        assert int(m["n_updates"]) == (frames if can_train else 0)
        assert int(m["generation"]) == g and int(s1.generation) == g + 1
        if int(s.rl_frames) < cfg.warmup_frames:
            seen["warm"] += 1
            np.testing.assert_array_equal(m["fitness"], 0.0)
            assert not m["used_surrogate"]
            # the population plays nothing and the RL test episodes are not stored: only the explorer's frames
            assert frames == rl
            assert np.isnan(m["champion_test_return"])
        else:
            pop = frames - rl
            if m["used_surrogate"]:
                seen["surrogate"] += 1
                assert N <= pop <= N * H
            else:
                seen["real"] += 1
                assert N <= pop <= N * T
                # a real evaluation: an undiscounted return of at most T steps, each -distance (<= 1.5 sqrt 2
                # inside the box) and at most one +10 bonus
                assert np.all(m["fitness"] <= 10.0) and np.all(m["fitness"] >= -1.5 * np.sqrt(2) * T)
        # last generation's champion is tested (uncounted) once there is one, i.e. from the 2nd generation after warm-up
        assert bool(s1.has_champion) == (int(s.rl_frames) >= cfg.warmup_frames)
        assert np.isfinite(m["champion_test_return"]) == bool(s.has_champion)
    assert seen["warm"] == 10 and seen["surrogate"] > 0 and seen["real"] > 0, seen


def test_warmup_explorer_acts_uniformly_at_random(point, point_run):
    states, _ = point_run
    cfg = point.config
    end = next(s for s in states if int(s.rl_frames) >= cfg.warmup_frames)
    rows = int(end.buffer.size)
    assert rows == int(end.rl_frames) >= cfg.warmup_frames        # only explorer rows so far
    a = np.asarray(end.buffer.data["action"][:rows]).reshape(-1)
    assert a.min() >= -1.0 and a.max() <= 1.0
    # U(-1, 1): mean 0, std 1/sqrt(3), quartiles -0.5 / 0 / 0.5 (the untrained actor + N(0, 0.1) has std ~0.1)
    assert abs(a.mean()) < 0.08
    assert abs(a.std() - 1 / np.sqrt(3)) < 0.04
    np.testing.assert_allclose(np.quantile(a, [0.25, 0.5, 0.75]), [-0.5, 0.0, 0.5], atol=0.1)
    assert (np.abs(a) > 0.9).mean() > 0.05


def test_injection_slot_and_cem_sees_rl_copy(point, point_run):
    states, metrics = point_run
    algo = point.algo
    rl_parent_gens = rl_elite_gens = 0
    for g, m in enumerate(metrics):
        s, s1 = states[g], states[g + 1]
        # injected every generation into the worst slot
        assert int(s1.rl_slot) == int(np.argmin(m["fitness"]))
        raw, played = expected_samples(algo, s)
        # the population that was played: its elite is the champion, and CEM's update was computed from it
        # (the ask is recomputed outside the step's program, so it may differ from it in the last bit)
        np.testing.assert_allclose(np.asarray(s1.champion), played[int(m["elite"])], rtol=1e-6, atol=1e-8)
        told = algo.ea.tell(None, jnp.asarray(played), jnp.asarray(m["fitness"]), s.ea, s.hp.cem)
        np.testing.assert_allclose(told.mean, s1.ea.mean, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(told.var, s1.ea.var, rtol=1e-6, atol=1e-9)
        if g == 0:
            assert int(s.rl_slot) == -1
            continue
        slot = int(s.rl_slot)
        assert slot >= 0
        # the slot holds the RL actor's genome (the one that came out of last generation's training) ...
        rl_flat = np.asarray(population.flatten(s.learner.actor)[0])
        assert not np.allclose(raw[slot], rl_flat, rtol=1e-3, atol=1e-5)
        if int(m["elite"]) == slot:       # the RL copy won: the champion is the RL genome, bit for bit
            rl_elite_gens += 1
            np.testing.assert_array_equal(np.asarray(s1.champion), rl_flat)
        # ... and when it is a parent, CEM's update differs from the one the raw ask would have given
        parents = np.argsort(-np.asarray(m["fitness"]), kind="stable")[: algo.ea.parents]
        if slot in parents:
            rl_parent_gens += 1
            raw_told = algo.ea.tell(None, jnp.asarray(raw), jnp.asarray(m["fitness"]), s.ea, s.hp.cem)
            assert not np.allclose(raw_told.mean, s1.ea.mean, rtol=1e-6, atol=1e-7)
    assert rl_parent_gens > 0 and rl_elite_gens > 0


def check_soft_update_flags(states, metrics, tau):
    flags = []
    for g, m in enumerate(metrics):
        s = states[g]
        elite, slot = int(m["elite"]), int(s.rl_slot)
        assert elite == int(np.argmax(m["fitness"]))
        assert bool(m["rl_is_elite"]) == (elite == slot)
        expected = slot >= 0 and elite != slot and tau > 0
        assert bool(m["soft_update"]) == expected, (g, elite, slot)
        flags.append(expected)
    return flags


def test_soft_update_only_when_elite_is_not_rl(point, point_run):
    states, metrics = point_run
    flags = check_soft_update_flags(states, metrics, float(point.hp.tau_ea))
    assert any(flags) and not all(flags)
    # tau_EA = 0: never
    states0, metrics0 = point.run(0, POINT_GENS, point.hp.replace(tau_ea=0.0))
    assert not any(check_soft_update_flags(states0, metrics0, 0.0))
    assert not any(bool(m["soft_update"]) for m in metrics0)


# ---- 4b. exact numbers on the deterministic counter task ------------------------------------------------------------
COUNTER_GENS = 16


@pytest.fixture(scope="module")
def counter_run(counter):
    return counter.run(0, COUNTER_GENS)


def test_counter_exact_frames_fitness_and_tests(counter, counter_run):
    states, metrics = counter_run
    algo, cfg = counter.algo, counter.config
    N, H, T, E = cfg.ea.pop_size, cfg.surrogate.horizon, COUNTER_T, cfg.num_envs
    gamma = float(counter.hp.td3.gamma)
    window = sum(gamma ** t * (1.0 + 0.1 * t) for t in range(H))
    s_h = CounterTask.obs_at(H)
    kinds = []
    for g, m in enumerate(metrics):
        s, s1 = states[g], states[g + 1]
        frames = int(s1.frames) - int(s.frames)
        assert int(s1.buffer.size) - int(s.buffer.size) == frames
        assert int(s1.rl_frames) - int(s.rl_frames) == E * T
        can_train = int(s1.buffer.size) >= cfg.learning_starts
        assert int(m["n_updates"]) == (frames if can_train else 0)
        # the RL actor's greedy test episodes are never stored, nor counted; their return is known exactly. During
        # the warm-up (untrained actor) they are played in the first generation only.
        if g > 0 and int(s.rl_frames) < cfg.warmup_frames:
            assert np.isnan(m["rl_test_return"])
        else:
            np.testing.assert_allclose(m["rl_test_return"], COUNTER_RETURN, rtol=1e-6)
        if not bool(s.has_champion):
            assert np.isnan(m["champion_test_return"])
        else:
            np.testing.assert_allclose(m["champion_test_return"], COUNTER_RETURN, rtol=1e-6)
        if int(s.rl_frames) < cfg.warmup_frames:
            kinds.append("warm")
            assert frames == E * T                                  # population plays nothing
            np.testing.assert_array_equal(m["fitness"], 0.0)
        elif m["used_surrogate"]:
            kinds.append("surrogate")
            assert frames == N * H + E * T                          # H steps each, tests not stored
            # fitness = sum_{t<H} g^t r_t + g^H Q1(s_H, pi_i(s_H)) with the online critic before this generation
            _, played = expected_samples(algo, s)
            genomes = jax.vmap(algo.unravel)(jnp.asarray(played))
            a_h = jax.vmap(algo.arch.act, (None, 0, None))(s.learner.shared, genomes, s_h)
            q1, _ = algo.learner.critic.apply(s.learner.critic, jnp.tile(s_h, (N, 1)), a_h)
            np.testing.assert_allclose(m["fitness"], window + gamma ** H * np.asarray(q1), rtol=1e-5, atol=1e-5)
            assert len(set(np.asarray(m["fitness"]).tolist())) == N  # the critic tells the members apart
        else:
            kinds.append("real")
            assert frames == N * T + E * T                          # full episodes, tests not stored
            np.testing.assert_allclose(m["fitness"], COUNTER_RETURN, rtol=1e-6)
        assert int(s1.frames) == sum({"warm": E * T, "surrogate": N * H + E * T, "real": (N + E) * T}[k]
                                     for k in kinds)
    assert kinds[:2] == ["warm", "warm"] and "surrogate" in kinds and "real" in kinds, kinds


def test_counter_soft_update_blends_actor_and_target(counter, counter_run):
    states, metrics = counter_run
    algo, tau = counter.algo, float(counter.hp.tau_ea)
    flags = check_soft_update_flags(states, metrics, tau)
    untrained = [int(m["n_updates"]) == 0 for m in metrics]
    assert any(f and u for f, u in zip(flags, untrained)), "no generation exercised the soft update"
    assert not all(untrained)
    for g, m in enumerate(metrics):
        s, s1 = states[g], states[g + 1]
        if not untrained[g]:
            continue                  # TD3 moved the actor too
        if bool(m["soft_update"]):
            _, played = expected_samples(algo, s)
            elite = algo.unravel(jnp.asarray(played[int(m["elite"])]))
            for new, old in ((s1.learner.actor, s.learner.actor), (s1.learner.actor_target, s.learner.actor_target)):
                expected = jax.tree.map(lambda o, e: tau * e + (1 - tau) * o, old, elite)
                leaves_close(new, expected, tol=1e-6)
        else:
            # no TD3 training this generation: without a soft update the actor and its target stay bit for bit
            leaves_equal(s1.learner.actor, s.learner.actor)
            leaves_equal(s1.learner.actor_target, s.learner.actor_target)


def test_counter_theta_extremes(counter):
    for theta, surrogate in ((0.0, True), (1.0, False)):
        states, metrics = counter.run(0, 6, counter.hp.replace(theta=theta))
        post = [bool(m["used_surrogate"]) for s, m in zip(states, metrics)
                if int(s.rl_frames) >= counter.config.warmup_frames]
        assert len(post) == 4 and all(u == surrogate for u in post), (theta, post)
    assert counter.traces == 1


# ---- 3 and 5. vmap over seeds, and a vmapped 2 x 2 sweep, compile once -------------------------------------------------
# One vmapped program (``make_train``: jit(vmap(scan(step)))) on the counter task, for 4 runs side by side.
# TD3 amplifies float rounding: a 1e-7 relative nudge of the critic (same program, no vmap) moves the PeVFA of
# the point config by ~1e-4 within ~200 gradient iterations (a leaky-ReLU pre-activation crossing zero flips a
# gradient), and a vmapped program rounds differently from the unvmapped one, so a vmapped run matches its
# separate run to 1e-5 only for the first couple of hundred iterations (measured: <= 2.4e-6 after 160 here, 1e-5
# to 2e-4 after 320-400). The counter config trains at most 160 iterations in these 12 generations, and some runs
# of a batch train (80 per generation) while others do not, which the vmapped loop must mask.
SWEEP_CHUNK, SWEEP_CHUNKS = 4, 3


@pytest.fixture(scope="module")
def counter_vmapped(counter, counter_registered):
    traces = []

    class CountingERL(ERL):
        def step(self, s, active=True):
            traces.append(1)
            return super().step(s, active)

    mp = pytest.MonkeyPatch()
    mp.setattr(jtrain, "ERL", CountingERL)
    try:
        _, init, run_chunk = jtrain.make_train(counter.config.replace(gens_per_chunk=SWEEP_CHUNK))
    finally:
        mp.undo()

    def run(seeds, hps):
        states = init(jnp.stack([jax.random.PRNGKey(k) for k in seeds]), jtrain.stack_hparams(hps))
        metrics = []
        for _ in range(SWEEP_CHUNKS):
            states, m = run_chunk(states)
            metrics.append(jax.device_get(m))
        assert np.asarray(metrics[-1]["active"]).all()
        metrics = {k: np.concatenate([m[k] for m in metrics], axis=1) for k in metrics[0] if k != "active"}
        return states, metrics          # metrics[name][run, generation]
    return run, run_chunk, traces


def check_matches_separate_runs(counter, states, metrics, seeds, hps):
    gens = SWEEP_CHUNK * SWEEP_CHUNKS
    for i, (seed, hp_i) in enumerate(zip(seeds, hps)):
        ref_states, ref_metrics = counter.run(seed, gens, hp_i)
        leaves_close(take(states, i), ref_states[gens])
        for g in range(gens):
            leaves_close({k: v[i, g] for k, v in metrics.items()}, ref_metrics[g])


def test_vmap_over_seeds_equals_separate_runs(counter, counter_vmapped):
    run, run_chunk, traces = counter_vmapped
    seeds = [0, 1, 2, 3]
    states, metrics = run(seeds, [counter.hp] * 4)
    check_matches_separate_runs(counter, states, metrics, seeds, [counter.hp] * 4)
    trained = metrics["n_updates"].sum(axis=1)
    assert trained.max() > 0 and trained.min() == 0, trained                # unequal iteration counts in one batch
    assert any_leaf_differs(take(states, 0).learner.critic, take(states, 1).learner.critic)
    assert len(traces) == 1 and run_chunk._cache_size() == 1


def test_sweep_2x2_compiles_once_and_matches_separate_runs(counter, counter_vmapped):
    run, run_chunk, traces = counter_vmapped
    grid = [counter.hp.replace(theta=th, tau_ea=tau) for th in (0.1, 0.9) for tau in (0.0, 0.5)]
    seeds = [0, 0, 0, 0]
    states, metrics = run(seeds, grid)
    check_matches_separate_runs(counter, states, metrics, seeds, grid)
    assert len(traces) == 1 and run_chunk._cache_size() == 1               # one program for seeds and sweeps
    # the four points really are different runs: theta changes how often the surrogate is used, tau_EA the actor
    surrogate_gens = metrics["used_surrogate"].sum(axis=1)
    assert surrogate_gens[0] > surrogate_gens[2], surrogate_gens
    assert not metrics["soft_update"][[0, 2]].any() and metrics["soft_update"][1].any()
    assert any_leaf_differs(take(states, 0).learner.actor, take(states, 1).learner.actor)
    assert any_leaf_differs(take(states, 0).learner.critic, take(states, 2).learner.critic)


# ---- 6. learning -----------------------------------------------------------------------------------------------------
# Baseline: the untrained RL actor's greedy test return in generation 0 of the same run (it barely moves: about -75,
# 50 steps ~1.4 from the goal). Reaching the goal makes a return > 0 (+10 on arrival minus the distances on the way).
# Seeds 0-3 reach RL / champion returns of about +3.5 to +4 by 4,000 frames with either algorithm.
LEARN_FRAMES = 5_000


def learn(compiled, seed=0):
    """Run until LEARN_FRAMES; return (initial RL test return, RL and champion test returns of the last 5
    generations, 2 greedy episodes each), frames."""
    s = compiled.init(jax.random.PRNGKey(seed), compiled.hp)
    metrics = []
    while int(s.frames) < LEARN_FRAMES:
        s, m = compiled.step(s)
        metrics.append(jax.device_get(m))
    last = metrics[-5:]
    return (float(metrics[0]["rl_test_return"]), float(np.mean([m["rl_test_return"] for m in last])),
            float(np.mean([m["champion_test_return"] for m in last])), int(s.frames))


def assert_learns(compiled, label, rl_above_zero=True):
    before, rl, champion, frames = learn(compiled)
    print(f"{label} point: initial RL test return {before:.1f} -> RL {rl:.1f}, champion {champion:.1f} "
          f"(last 5 generations) after {frames} frames")
    assert before < -40
    assert rl > before + 40 and champion > before + 40
    if rl_above_zero:
        assert rl > 0.0


def test_evorainbow_learns_point(point):
    assert_learns(point, "evorainbow")


def test_evorainbow_exp_learns_point():
    config, hp = presets.make("evorainbow-exp", "point", num_test_episodes=2)
    assert config.learner.architecture == "private" and config.surrogate.source == "none" and float(hp.theta) == 1.0
    assert_learns(Compiled(config, hp), "evorainbow-exp")


def test_evorainbow_exp_with_sac_learns_point():
    # SAC as the RL part (the mazes' learner): the same step, with the learner protocol's SAC behind it.
    config, hp = presets.make("evorainbow-exp", "point", learner=dict(name="sac"), num_test_episodes=2)
    compiled = Compiled(config, hp)
    assert not hasattr(compiled.init(jax.random.PRNGKey(0), hp).learner, "actor_target")
    assert_learns(compiled, "evorainbow-exp + SAC", rl_above_zero=False)


def test_visit_counts_cover_every_stored_step_and_no_wall():
    import envs as envs_
    config, hp = presets.make("evorainbow-exp", "trap-maze",
                              learner=dict(hidden=(8, 8), critic_hidden=(8, 8), batch_size=16),
                              surrogate=dict(horizon=5), frames=1, visit_bins=2,
                              env_options=(("episode_length", 30),), warmup_frames=60, learning_starts=30,
                              num_test_episodes=1, buffer_size=2_000)
    compiled = Compiled(config, hp)
    s = compiled.init(jax.random.PRNGKey(0), hp)
    for _ in range(4):       # two warm-up generations (RL only), then the population plays too
        s, _ = compiled.step(s)
    visits = np.asarray(s.visits)
    assert visits.shape == (2, 18, 14)                       # 9 x 7 cells, 2 bins per unit
    assert visits.sum() == int(s.frames)                     # every stored step, once
    assert visits[0].sum() == int(s.frames) - int(s.rl_frames) > 0 and visits[1].sum() == int(s.rl_frames)
    env = envs_.make("trap-maze")
    xs, ys = np.nonzero(visits.sum(0))
    centres = np.stack([(xs + 0.5) / 2 - 0.5, (ys + 0.5) / 2 - 0.5], 1)
    for x, y in centres:                                     # a visited bin's centre is in a free cell
        r, c = env.layout.cell_of(x, y)
        assert (r, c) in env.layout.free_cells()
    with pytest.raises(ValueError, match="visit_bins"):
        ERL(presets.make("td3", "pendulum", visit_bins=2)[0])


def test_discrete_evorainbow_on_minatar_runs_vmapped_with_integer_actions():
    # The discrete EvoRainbow: conv torso shared, Q heads as genomes, CEM over heads, DQN as the RL part.
    config, hp = presets.make("evorainbow", "breakout", learner=dict(hidden=(8,), batch_size=8), ea=dict(pop_size=3),
                              surrogate=dict(horizon=5), warmup_frames=40, learning_starts=20, num_test_episodes=1,
                              buffer_size=2_000, env_options=(("episode_length", 40),))
    hp = hp.replace(theta=jnp.float32(0.0))              # always the surrogate once warm-up is over
    algo = ERL(config)
    assert algo.arch.discrete and algo.arch.obs_shape == (10, 10, 4) and algo.genome_size == 9 * 6
    init = jax.jit(jax.vmap(algo.init))
    step = jax.jit(jax.vmap(algo.step))
    s = init(jax.random.split(jax.random.PRNGKey(0), 2), jax.tree.map(lambda x: jnp.stack([x, x]), hp))
    before = s.learner.actor
    for _ in range(40):      # breakout's first episodes are short: run until both seeds have trained a while
        s, m = step(s)
        if int(np.min(s.learner.updates)) > 50:
            break
    m = jax.device_get(m)
    actions = np.asarray(s.buffer.data["action"])
    assert actions.dtype == np.int32 and actions.shape == (2, 2_000)
    # the 0/1 frames are stored as uint8 (a quarter of the memory), exactly: every stored one is a real frame
    frames = np.asarray(s.buffer.data["obs"][:, : int(np.min(s.buffer.size))])
    assert frames.dtype == np.uint8 and frames.max() == 1 and (frames[..., 0].sum(axis=(2, 3)) == 1).all()
    filled = actions[:, : int(np.min(s.buffer.size))]
    assert filled.min() >= 0 and filled.max() < 6 and len(np.unique(filled)) > 1
    assert m["used_surrogate"].any() and np.isfinite(m["fitness"]).all()     # once a seed's warm-up is over
    assert int(np.min(s.learner.updates)) > 0 and np.isfinite(m["q_loss"]).all()
    assert not np.allclose(np.asarray(before), np.asarray(s.learner.actor))
    with pytest.raises(ValueError, match="learner.name must be dqn"):
        ERL(presets.make("td3", "breakout")[0])


def test_discrete_evorainbow_exp_evolves_whole_q_networks_on_minatar():
    # EvoRainbow-Exp on MinAtar: nothing shared, each genome a whole Q-network (conv + dense + head), CEM over the
    # flattened network, DQN training the RL one; its injection and soft update move whole networks.
    config, hp = presets.make("evorainbow-exp", "breakout", learner=dict(hidden=(8,), batch_size=8),
                              ea=dict(pop_size=3), surrogate=dict(horizon=5), warmup_frames=40, learning_starts=20,
                              num_test_episodes=1, buffer_size=2_000, env_options=(("episode_length", 40),))
    assert config.learner.architecture == "private" and config.learner.name == "dqn"
    assert config.interaction.inject_every == 10
    algo = ERL(config)
    conv = 3 * 3 * 4 * 16 + 16
    assert algo.genome_size == conv + (8 * 8 * 16 + 1) * 8 + 9 * 6          # conv, dense 128->8 here, head
    assert jax.tree.structure(algo.learner.init(jax.random.PRNGKey(0)).actor) == \
        jax.tree.structure(algo.arch.init_genome(jax.random.PRNGKey(0)))
    init = jax.jit(jax.vmap(algo.init))
    step = jax.jit(jax.vmap(algo.step))
    s = init(jax.random.split(jax.random.PRNGKey(1), 2), jax.tree.map(lambda x: jnp.stack([x, x]), hp))
    before = s.learner.actor
    for _ in range(40):
        s, m = step(s)
        if int(np.min(s.learner.updates)) > 50:
            break
    m = jax.device_get(m)
    assert int(np.min(s.learner.updates)) > 0 and np.isfinite(m["q_loss"]).all()
    assert np.isfinite(m["fitness"]).all() and np.isfinite(m["rl_test_return"]).all()
    assert any_leaf_differs(before["torso"], s.learner.actor["torso"])      # the whole network learns
    assert s.learner.shared == {}


def _warm_point(**kw):
    config, hp = presets.make("evorainbow", "point", ea=dict(pop_size=5), num_test_episodes=2, **kw)
    return config, hp


def test_experience_filter_stores_only_the_best_individuals_but_counts_every_frame():
    config, hp = _warm_point(surrogate=dict(source="none"))
    hp = hp.replace(keep_fraction=jnp.float32(0.4), theta=jnp.float32(1.0))
    compiled = Compiled(config, hp)
    s = compiled.init(jax.random.PRNGKey(1), hp)
    stored_total, played_total, filtered = 0, 0, False
    for _ in range(14):
        size_before, frames_before = int(s.buffer.size), int(s.frames)
        s, m = compiled.step(s)
        stored, played = int(s.buffer.size) - size_before, int(s.frames) - frames_before
        assert stored == int(m["stored_frames"]) and played == int(m["frames"]) - frames_before
        filtered |= stored < played
        stored_total, played_total = stored_total + stored, played_total + played
    assert filtered and stored_total < played_total      # once the population plays, 3 of its 5 are left out


def test_critic_buffer_surrogate_plays_no_population_steps_and_is_checked_against_real_returns():
    config, hp = _warm_point(surrogate=dict(source="critic", form="buffer", states=32, check_every=1))
    hp = hp.replace(theta=jnp.float32(0.0))                 # always the surrogate after warm-up
    compiled = Compiled(config, hp)
    assert compiled.algo.batch_size == 5 + 1 + 2 + 2 + 5
    s = compiled.init(jax.random.PRNGKey(2), hp)
    seen = 0
    for _ in range(16):
        rl_before, frames_before = int(s.rl_frames), int(s.frames)
        s, m = compiled.step(s)
        if bool(m["used_surrogate"]):
            seen += 1
            # only the RL explorer played counted steps: the Buffer surrogate reads stored states
            assert int(s.frames) - frames_before == int(s.rl_frames) - rl_before
            assert np.isfinite(float(m["surrogate_spearman"])) or np.ptp(np.asarray(m["fitness"])) == 0
            assert np.isfinite(float(m["surrogate_abs_error"]))
            assert len(np.unique(np.asarray(m["fitness"]))) > 1
        else:
            assert np.isnan(float(m["surrogate_abs_error"]))
    assert seen >= 3


def test_pevfa_surrogate_needs_the_pevfa():
    with pytest.raises(ValueError, match="use_pevfa"):
        ERL(presets.make("evorainbow-exp", "point", surrogate=dict(source="pevfa", form="hstep"))[0])
    config, hp = _warm_point(surrogate=dict(source="pevfa", form="hstep"))
    compiled = Compiled(config, hp.replace(theta=jnp.float32(0.0)))
    s = compiled.init(jax.random.PRNGKey(3), compiled.hp)
    for _ in range(12):
        s, m = compiled.step(s)
    assert bool(m["used_surrogate"]) and np.isfinite(np.asarray(m["fitness"])).all()


def test_individual_control_keeps_the_surrogates_best_half_for_the_real_evaluation():
    config, hp = _warm_point(surrogate=dict(source="critic", form="buffer", usage="individual", states=32))
    compiled = Compiled(config, hp)
    algo = compiled.algo
    s = compiled.init(jax.random.PRNGKey(4), hp)
    for _ in range(12):
        s, m = compiled.step(s)
    assert not bool(m["used_surrogate"]) and int(s.learner.updates) > 0   # the kept half plays real episodes
    # The kept half is the best by the critic's buffer value among 2N candidates, recomputed here: CEM's update
    # from exactly those samples (RL copy placed) and the real returns the step reports must be the step's.
    key, k_ask, k_coin, *_ = jax.random.split(s.key, 6)
    candidates = algo.cem_wide.ask(k_ask, s.ea)
    states = replay_sample(s.buffer, k_coin, 32)["obs"]
    q = jax.vmap(lambda g: jnp.mean(algo.learner.q_value(
        s.learner, states, algo.arch.act(s.learner.shared, g, states))))(jax.vmap(algo.unravel)(candidates))
    expected = candidates[np.argsort(-np.asarray(q), kind="stable")[:5]]
    expected = place_rl(expected, population.flatten(s.learner.actor)[0], s.rl_slot)
    nxt, m = compiled.step(s)
    want = algo.ea.tell(None, expected, jnp.asarray(m["fitness"]), s.ea, s.hp.cem)
    np.testing.assert_allclose(np.asarray(nxt.ea.mean), np.asarray(want.mean), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(nxt.ea.var), np.asarray(want.var), rtol=1e-4, atol=1e-9)
    with pytest.raises(ValueError, match="surrogate.usage"):
        ERL(presets.make("evorainbow", "point", surrogate=dict(usage="individual"))[0])   # H-step cannot rank 2N


def test_elite_policy_guide_pulls_the_actor_toward_the_elite():
    from jerl.learners.td3 import losses as td3_losses
    config, hp = _warm_point(interaction=dict(policy_guide=True, soft_update=False))
    algo = ERL(config)
    s = algo.init(jax.random.PRNGKey(5), hp)
    obs = jax.random.normal(jax.random.PRNGKey(6), (64, algo.env.spec.observation_size))
    batch = {"obs": obs}
    elite = algo.arch.init_genome(jax.random.PRNGKey(7))
    loss = lambda w: td3_losses.guided_actor_loss(s.learner.actor, s.learner.shared, s.learner.critic, batch,
                                                  algo.arch, algo.learner.critic, elite, w)
    plain = td3_losses.actor_loss(s.learner.actor, s.learner.shared, s.learner.critic, batch, algo.arch,
                                  algo.learner.critic)
    diff = algo.arch.act(s.learner.shared, s.learner.actor, obs) - algo.arch.act(s.learner.shared, elite, obs)
    np.testing.assert_allclose(loss(2.0), plain + 2.0 * np.mean(np.sum(np.asarray(diff) ** 2, -1)), rtol=1e-5)
    np.testing.assert_allclose(loss(0.0), plain, rtol=1e-6)
    compiled = Compiled(config, hp)
    s = compiled.init(jax.random.PRNGKey(5), hp)
    for _ in range(14):
        s, m = compiled.step(s)
    assert np.isfinite(float(m["actor_loss"])) and int(s.learner.updates) > 0
    with pytest.raises(ValueError, match="policy_guide"):
        ERL(presets.make("td3", "point", interaction=dict(policy_guide=True))[0])


@pytest.mark.parametrize("algo_name", ["erl", "erl-re2"])
def test_ga_presets_keep_their_elite_and_inject_into_a_non_elite_slot(algo_name):
    config, hp = presets.make(algo_name, "point", num_test_episodes=1)
    compiled = Compiled(config, hp)
    algo = compiled.algo
    s = compiled.init(jax.random.PRNGKey(8), hp)
    for g in range(14):
        samples = place_rl(algo.ea.ask(None, s.ea), population.flatten(s.learner.actor)[0], s.rl_slot)
        nxt, m = compiled.step(s)
        if not np.all(np.asarray(m["fitness"]) == 0):          # the population has played (warm-up is over)
            best = int(np.argmax(np.asarray(m["fitness"])))
            # the GA's elite survives unchanged into slot 0 of the next population
            np.testing.assert_array_equal(np.asarray(algo.ea.ask(None, nxt.ea))[0], np.asarray(samples[best]))
            if int(nxt.rl_slot) >= 0:
                assert int(nxt.rl_slot) == config.ea.pop_size - 1
        s = nxt
    assert int(s.learner.updates) > 0 and int(s.generation) == 14
    step = jax.jit(jax.vmap(algo.step))
    states = jax.jit(jax.vmap(algo.init))(jax.random.split(jax.random.PRNGKey(0), 2),
                                          jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), hp))
    states, m = step(states)
    assert np.asarray(m["generation"]).tolist() == [0, 0]
    with pytest.raises(ValueError, match="bga"):
        ERL(presets.make("erl-re2", "point", learner=dict(architecture="private", use_pevfa=False),
                         surrogate=dict(source="none"))[0])


def test_an_inactive_generation_plays_and_trains_nothing(point, point_run):
    states, _ = point_run
    s = states[-1]                                   # past warm-up: an active generation would play and train
    new, m = jax.jit(point.algo.step)(s, jnp.bool_(False))
    assert int(new.frames) == int(s.frames) and int(m["n_updates"]) == 0
    assert int(new.learner.updates) == int(s.learner.updates) and int(new.buffer.size) == int(s.buffer.size)


# ---- EA-Master (CEM-RL) ------------------------------------------------------------------------------------------
def test_ea_master_improves_the_first_n_grad_samples_before_they_play():
    """The second generation of CEM-RL on point: its mirrored CEM samples, the first two improved in turn by
    TD3.improve with the previous generation's frame count (critic steps = frames // 2, actor steps = frames),
    are what CEM is told about; the learner keeps the critic trained along the way."""
    G = 2
    config, hp = presets.make("cem-rl", "point", ea=dict(pop_size=4), interaction=dict(n_grad=G),
                              num_test_episodes=2, learning_starts=100)
    compiled = Compiled(config, hp)
    algo = compiled.algo
    assert algo.batch_size == 4 + 0 + 2 + 2 and algo.ea.antithetic
    s0 = compiled.init(jax.random.PRNGKey(3), hp)
    s1, m1 = compiled.step(s0)                  # empty buffer: no gradient phase, the population plays at once
    assert int(m1["n_updates"]) == 0 and int(s1.last_frames) == int(m1["frames"]) == 4 * 50
    s2, m2 = compiled.step(s1)

    _, k_ask, _, _, k_train, _ = jax.random.split(s1.key, 6)
    raw = algo.ea.ask(k_ask, s1.ea)
    frames = int(s1.last_frames)
    improve = jax.jit(algo.learner.improve)
    learner, better = s1.learner, []
    for flat, k in zip(raw[:G], jax.random.split(k_train, G)):
        learner, genome, _ = improve(learner, algo.unravel(flat), s1.buffer, k, jnp.int32(frames // G),
                                     jnp.int32(frames), algo.rl_hparams(hp))
        better.append(population.flatten(genome)[0])
    played = raw.at[:G].set(jnp.stack(better))
    assert float(jnp.abs(played[:G] - raw[:G]).max()) > 1e-3
    leaves_close(s2.ea, algo.ea.tell(None, played, jnp.asarray(m2["fitness"]), s1.ea, hp.cem), tol=1e-4)
    leaves_close(s2.learner.critic, learner.critic, tol=1e-4)
    assert int(m2["n_updates"]) == G * (frames // G + frames)
    assert np.isfinite(float(m2["rl_test_return"]))           # the CEM mean's test


@pytest.mark.parametrize("override,field", [(dict(num_envs=1), "num_envs"),
                                            (dict(interaction=dict(n_grad=11)), "interaction.n_grad"),
                                            (dict(learner=dict(architecture="shared")), "learner.architecture"),
                                            (dict(interaction=dict(mode="rl-first")), "interaction.mode")])
def test_ea_master_refuses_what_it_cannot_mean(override, field):
    with pytest.raises(ValueError, match=field):
        ERL(presets.make("cem-rl", "point", **override)[0])


# ---- RL-Master (Supe-RL) -----------------------------------------------------------------------------------------
def test_rl_master_samples_around_the_rl_actor_which_holds_the_first_slot():
    """After warm-up, RL-Master's CEM is recentred on the RL actor before it asks, the actor plays in slot 0 and
    CEM is told from the recentred state; the actor is soft-updated only when someone else was the elite."""
    config, hp = _warm_point(interaction=dict(mode="rl_master"))
    compiled = Compiled(config, hp)
    algo = compiled.algo
    s = compiled.init(jax.random.PRNGKey(4), hp)
    checked = soft_seen = 0
    for g in range(14):
        s_next, m = compiled.step(s)
        if g >= 1:
            assert int(s.rl_slot) == 0
        if bool(s.rl_frames >= config.warmup_frames) and int(s.rl_slot) == 0:
            rl_flat = population.flatten(s.learner.actor)[0]
            _, k_ask, _, _, _, _ = jax.random.split(s.key, 6)
            recentred = s.ea.replace(mean=rl_flat)
            played = algo.ea.ask(k_ask, recentred).at[0].set(rl_flat)
            leaves_close(s_next.ea, algo.ea.tell(None, played, jnp.asarray(m["fitness"]), recentred, hp.cem), tol=1e-5)
            assert bool(m["soft_update"]) == (int(m["elite"]) != 0)
            soft_seen += bool(m["soft_update"])
            checked += 1
        s = s_next
    assert checked >= 3 and soft_seen >= 1


def test_supe_rl_preset_runs_vmapped():
    config, hp = presets.make("supe-rl", "point", ea=dict(pop_size=4), num_test_episodes=2, frames=1_500)
    _, summary = jtrain.train(config, hp, [0, 1], out_dir=None, progress=None)
    assert np.all(np.isfinite(summary["rl_return"])) and np.all(np.isfinite(summary["champion_return"]))


def test_test_returns_are_read_from_the_test_slots_when_surrogate_checks_follow_them(counter_registered):
    # With surrogate_check_every the batch ends with N check episodes; in generations that check nothing they play
    # no step (return 0). The RL actor's and the champion's test returns must still be their own: exactly the
    # counter's return.
    config, hp = presets.make("evorainbow", COUNTER,
                              learner=dict(hidden=(8, 8), critic_hidden=(8, 8), batch_size=16), ea=dict(pop_size=3),
                              surrogate=dict(horizon=5, check_every=1000), warmup_frames=COUNTER_T,
                              learning_starts=2_000, num_test_episodes=2, buffer_size=2_000)   # no update in 4 gens
    compiled = Compiled(config, hp.replace(theta=jnp.float32(1.0)))       # never the surrogate: never a check
    assert compiled.algo.batch_size == 3 + 1 + 2 + 2 + 3
    _, metrics = compiled.run(0, 4)
    for m in metrics:
        np.testing.assert_allclose(m["rl_test_return"], COUNTER_RETURN, rtol=1e-6)
    np.testing.assert_allclose(metrics[-1]["champion_test_return"], COUNTER_RETURN, rtol=1e-6)
    assert "rl_test_success" not in metrics[0]           # the counter reports no goal


class GoalLine(Env):
    """A 1-D walk toward a goal: x_t = t whatever the action, goal at 3 (success while x == 3 only),
    distance |3 - x|; never terminates, T = 6."""

    def __init__(self):
        self.spec = EnvSpec("goal-line", (1,), 1, 6)

    def _info(self, x):
        return {"success": (x == 3).astype(jnp.float32), "distance": jnp.abs(3.0 - x.astype(jnp.float32))}

    def _reset(self, key):
        x = jnp.zeros((), jnp.int32)
        return x, x[None].astype(jnp.float32), self._info(x)

    def _step(self, x, action):
        x = x + 1
        return x, x[None].astype(jnp.float32), 0.0, False, self._info(x)


def test_rollout_success_is_any_step_at_the_goal_and_distance_is_after_the_last_step():
    limits = jnp.array([2, 3, 5, 6, 0])
    traj = rollout(GoalLine(), lambda obs, key: jnp.zeros((obs.shape[0], 1)), jax.random.PRNGKey(0), limits, 6)
    # member k plays limits[k] steps and ends at x = limits[k]; it succeeded iff it passed x = 3
    np.testing.assert_array_equal(traj.success, [False, True, True, True, False])
    np.testing.assert_allclose(traj.final_distance, [1.0, 0.0, 2.0, 3.0, 3.0])
    # a task without them: never a success, distance NaN
    plain = rollout(CounterTask(), lambda obs, key: jnp.zeros((obs.shape[0], 2)), jax.random.PRNGKey(0),
                    jnp.array([3, 20]), 20)
    assert not np.asarray(plain.success).any() and np.isnan(np.asarray(plain.final_distance)).all()


def test_persistent_explorers_carry_their_episodes_and_tests_come_every_test_every(counter_registered):
    """explore_window = 5 on the counter (T = 20): each of the 2 explorers plays 5 steps per generation, going on
    with its episode where the last generation left it, so an episode (return exactly 39) ends every 4th
    generation and the learner trains 10 updates per generation; the RL actor is tested every 3rd generation."""
    E, W, every = 2, 5, 3
    config, hp = presets.make("td3", COUNTER, learner=dict(hidden=(8, 8), critic_hidden=(8, 8), batch_size=16),
                              num_envs=E, restart_explorers=True, explore_window=W, test_every=every,
                              surrogate=dict(horizon=W), warmup_frames=2 * E * W, learning_starts=3 * E * W,
                              num_test_episodes=2,
                              buffer_size=2_000)
    compiled = Compiled(config, hp)
    gens = 9
    states, metrics = compiled.run(0, gens)
    for g, m in enumerate(metrics):
        assert int(states[g + 1].frames) - int(states[g].frames) == E * W
        np.testing.assert_array_equal(states[g + 1].explorers.states.t, [(W * (g + 1)) % COUNTER_T] * E)
        if (W * (g + 1)) % COUNTER_T == 0:
            np.testing.assert_allclose(m["explore_return"], COUNTER_RETURN, rtol=1e-6)
        else:
            assert np.isnan(m["explore_return"]), g       # no episode ended: a window's sum is no return
        warm = g < 2                                      # rl_frames before the generation < 20
        tested = g % every == 0 and (not warm or g == 0)
        if tested:
            np.testing.assert_allclose(m["rl_test_return"], COUNTER_RETURN, rtol=1e-6)
        else:
            assert np.isnan(m["rl_test_return"]), g
        assert int(m["n_updates"]) == (E * W if g >= 2 else 0)
        # A generation plays its window, or a whole test episode when it tests: the steps the tests add.
        assert int(m["train_rollout_steps"]) == W and int(m["rollout_steps"]) == (COUNTER_T if tested else W), g
    # The stored steps are consecutive steps of one long episode per explorer: step k of the run at t = k mod T.
    obs = np.asarray(states[-1].buffer.data["obs"][:gens * E * W, 0]).reshape(gens * W, E) * COUNTER_T
    np.testing.assert_allclose(obs, np.tile((np.arange(gens * W) % COUNTER_T)[:, None], (1, E)), atol=1e-4)


def _persistent_pair(env, gens, **kw):
    """The same frame-driven TD3 run with synchronous and with persistent tests: (metrics, states) of each."""
    runs = []
    for persistent in (False, True):
        config, hp = presets.make("td3", env, persistent_tests=persistent, **kw)
        states, metrics = Compiled(config, hp).run(0, gens)
        runs.append((metrics, states))
    return runs


def test_persistent_tests_cost_no_steps_change_no_training_number_and_name_the_row_they_test(counter_registered):
    """explore_window = 5 on the counter (T = 20), a test due every 4th generation: a persistent test plays its
    episodes 5 steps a generation, so it ends 3 generations after it began (its return exactly 39), on that row,
    with rl_test_frames naming the row it began on; no generation plays more than its window. Everything else is
    the synchronous run's, bit for bit, and so is the final state apart from the test's own."""
    E, W, every, gens = 2, 5, 4, 12
    (sync, sync_states), (pers, pers_states) = _persistent_pair(
        COUNTER, gens, learner=dict(hidden=(8, 8), critic_hidden=(8, 8), batch_size=16), num_envs=E,
        restart_explorers=True, explore_window=W, test_every=every, surrogate=dict(horizon=W),
        warmup_frames=2 * E * W, learning_starts=3 * E * W, num_test_episodes=2, buffer_size=2_000)
    for g, (m, ref) in enumerate(zip(pers, sync)):
        assert int(m["rollout_steps"]) == W and int(ref["rollout_steps"]) == (COUNTER_T if g % every == 0 else W)
        if g % every == every - 1:                      # the test begun at generation g - 3 ends here
            np.testing.assert_allclose(m["rl_test_return"], COUNTER_RETURN, rtol=1e-6)
            assert float(m["rl_test_frames"]) == float(sync[g - every + 1]["frames"]) == (g - every + 2) * E * W
        else:
            assert np.isnan(m["rl_test_return"]) and np.isnan(m["rl_test_frames"]), g
        for key in sorted(set(ref) - {"rollout_steps", "rl_test_return"}):
            np.testing.assert_array_equal(m[key], ref[key], err_msg=f"generation {g}: {key}")
    leaves_equal(pers_states[-1].replace(test=()), sync_states[-1])
    # The test's slots are not the explorers': the explorers' carried episodes are the synchronous run's.
    np.testing.assert_array_equal(pers_states[-1].explorers.states.t, sync_states[-1].explorers.states.t)


@pytest.mark.parametrize("architecture", ["private", "shared"])
def test_persistent_tests_play_the_episodes_a_synchronous_test_would(architecture):
    """On a task whose return depends on the policy (the point mass, T = 50) and a learning TD3 (windows of 10, a
    test every 5th generation): each persistent test's episodes start from the resets a synchronous test in the
    same generation draws and are played by the same actor, so its mean return and final distance are the
    synchronous test's of the row it names, to float32 rounding at most. With the shared architecture the actor is
    a head on a representation that trains on while the test goes on (DQN's lines): the test keeps the one it
    began with."""
    E, W, every, gens = 2, 10, 5, 26
    (sync, _), (pers, _) = _persistent_pair(
        "point", gens, learner=dict(hidden=(16, 16), critic_hidden=(16, 16), batch_size=32,
                                    architecture=architecture), num_envs=E,
        restart_explorers=True, explore_window=W, test_every=every, warmup_frames=100, learning_starts=100,
        num_test_episodes=3, buffer_size=5_000)
    frames = [float(m["frames"]) for m in sync]
    checked = 0
    for m in pers:
        if not np.isnan(m["rl_test_return"]):
            ref = sync[frames.index(float(m["rl_test_frames"]))]
            np.testing.assert_allclose(m["rl_test_return"], ref["rl_test_return"], rtol=1e-5)
            np.testing.assert_allclose(m["rl_test_distance"], ref["rl_test_distance"], rtol=1e-5)
            checked += 1
    returns = [float(m["rl_test_return"]) for m in pers if not np.isnan(m["rl_test_return"])]
    assert checked == 5 and len(set(returns)) > 1, returns     # tests at generations 0, 5, ... 20, of a changing actor
