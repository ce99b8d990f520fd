"""TD3 learner: losses, optimiser step, target networks, the traced iteration count, the PeVFA path, and TD3 as a
whole (learning, bad input, vmap over seeds).

The references here are written independently of the library: the tiny MLPs are re-implemented in NumPy (or in
jnp for jax.grad), and Adam with global-norm clipping is transcribed from optax's documented semantics.
"""
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import jerl.presets
import jerl.train
from jerl.algorithm import ERL
from jerl.architectures import Private, Shared
from jerl.config import HParams, replace_hparams
from jerl.learners.td3 import TD3, TD3Params, losses
from jerl.replay import replay_add, replay_init, replay_sample
from jerl.rollout import rollout
from numpy_reference import RefAdam, assert_trees_close, np64, perturb, torso_fwd, trees_equal, twinq_fwd


# ---- independent forward passes (xp = np or jnp) -------------------------------------------------------------

def actor_fwd(genome, obs, xp):
    """Private actor: tanh torso, linear head [W; b], tanh."""
    h = torso_fwd(genome["torso"]["params"], obs, xp.tanh, xp)
    head = xp.asarray(genome["head"])
    return xp.tanh(h @ head[:-1] + head[-1])


def shared_actor_fwd(shared, head, obs, xp):
    h = torso_fwd(shared["params"], obs, xp.tanh, xp)
    head = xp.asarray(head)
    return xp.tanh(h @ head[:-1] + head[-1])


def np_critic_loss(critic, critic_t, actor_t, batch, gamma, noise=0.0):
    b = np64(batch)
    next_a = np.clip(actor_fwd(np64(actor_t), b["next_obs"], np) + noise, -1.0, 1.0)
    q1t, q2t = twinq_fwd(np64(critic_t), b["next_obs"], next_a, np)
    y = b["reward"] + gamma * (1.0 - b["terminated"]) * np.minimum(q1t, q2t)
    q1, q2 = twinq_fwd(np64(critic), b["obs"], b["action"], np)
    return np.mean((q1 - y) ** 2) + np.mean((q2 - y) ** 2), y


# ---- fixtures ------------------------------------------------------------------------------------------------

ARCH = Private(obs_size=2, action_size=1, hidden=(3,))


def tiny_td3(**kw):
    return TD3(ARCH, critic_hidden=(3,), batch_size=4, **kw)


# losses.critic_loss for tiny_td3(), compiled once
critic_loss = jax.jit(lambda c, s, b, k, hp: losses.critic_loss(c, s, b, k, hp, ARCH, tiny_td3().critic))


def fixed_batch(seed=0):
    rng = np.random.default_rng(seed)
    return {
        "obs": jnp.asarray(rng.normal(size=(4, 2)), jnp.float32),
        "action": jnp.asarray(rng.uniform(-0.9, 0.9, size=(4, 1)), jnp.float32),
        "reward": jnp.asarray(rng.normal(size=4), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(4, 2)), jnp.float32),
        # row 1 terminated; row 2 is where a time limit cut the episode: truncation is not stored, so it is a
        # plain non-terminal row and must bootstrap.
        "terminated": jnp.asarray([False, True, False, False]),
    }


def distinct_state(td3, seed=0):
    """An initial state whose target networks differ from the online ones (so using the wrong one shows), and
    whose critics are large enough that bootstrapping matters numerically."""
    s = td3.init(jax.random.PRNGKey(seed))
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(100 + seed), 3)
    return s.replace(critic=perturb(s.critic, k1, 0.5), critic_target=perturb(s.critic_target, k2, 0.5),
                     actor_target=perturb(s.actor_target, k3, 0.5))


# ---- 1. critic target and loss by hand ------------------------------------------------------------------------

def test_truncation_is_not_stored_as_termination():
    env = envs.make("pendulum", episode_length=3)
    traj = rollout(env, lambda obs, key: jnp.zeros((obs.shape[0], 1)), jax.random.PRNGKey(0),
                   jnp.full((2,), 3, jnp.int32), 3)
    assert bool(traj.truncated[-1].all()) and not bool(traj.terminated.any())
    rows, valid = traj.transitions(2)
    assert "truncated" not in rows and not bool(rows["terminated"].any()) and bool(valid.all())


def test_critic_loss_matches_numpy_td_target():
    td3 = tiny_td3()
    s = distinct_state(td3)
    batch = fixed_batch()
    hp = TD3Params(gamma=0.9, policy_noise=0.0)
    got = critic_loss(s.critic, s, batch, jax.random.PRNGKey(1), hp)
    want, y = np_critic_loss(s.critic, s.critic_target, s.actor_target, batch, 0.9)
    np.testing.assert_allclose(float(got), want, rtol=1e-5)
    # Flax's networks agree with the hand-written ones (so the loss comparison checks the loss, not luck).
    q1, q2 = td3.critic.apply(s.critic, batch["obs"], batch["action"])
    r1, r2 = twinq_fwd(np64(s.critic), np64(batch["obs"]), np64(batch["action"]), np)
    np.testing.assert_allclose(np.asarray(q1), r1, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(q2), r2, rtol=1e-5, atol=1e-6)
    # The terminated row's target is its reward; the truncated row bootstraps, by an amount that matters here.
    assert y[1] == pytest.approx(float(batch["reward"][1]), abs=1e-7)
    assert abs(y[2] - float(batch["reward"][2])) > 1e-2
    all_terminal = {**batch, "terminated": jnp.ones(4, bool)}
    wrong, _ = np_critic_loss(s.critic, s.critic_target, s.actor_target, all_terminal, 0.9)
    assert abs(wrong - want) > 1e-3 * abs(want)
    # td_target itself, and its stop-gradient.
    nq = jnp.asarray([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(losses.td_target(batch["reward"], batch["terminated"], 0.9, nq),
                               np.asarray(batch["reward"]) + 0.9 * np.array([1, 0, 1, 1]) * np.asarray(nq),
                               rtol=1e-6)
    assert float(jax.grad(lambda q: losses.td_target(batch["reward"], batch["terminated"], 0.9, q).sum())(nq)
                 .sum()) == 0.0


def test_target_smoothing_noise_is_clipped():
    td3 = tiny_td3()
    s = distinct_state(td3)
    s = s.replace(actor_target=td3.init(jax.random.PRNGKey(9)).actor)   # a fresh actor: small actions
    batch = fixed_batch()
    clip = 0.1
    # The target actions sit well inside (-1, 1), so only noise_clip (not the action bounds) can clip the noise.
    a_t = actor_fwd(np64(s.actor_target), np64(batch["next_obs"]), np)
    assert np.all(np.abs(a_t) < 1 - 2 * clip)
    noiseless, _ = np_critic_loss(s.critic, s.critic_target, s.actor_target, batch, 0.9)
    # With huge policy noise every draw saturates: the noise is exactly +-noise_clip per entry.
    hp = TD3Params(gamma=0.9, policy_noise=1e4, noise_clip=clip)
    candidates = [np_critic_loss(s.critic, s.critic_target, s.actor_target, batch, 0.9,
                                 clip * np.array(signs)[:, None])[0]
                  for signs in itertools.product([-1.0, 1.0], repeat=4)]
    for seed in range(3):
        got = float(critic_loss(s.critic, s, batch, jax.random.PRNGKey(seed), hp))
        err = min(abs(got - c) / abs(c) for c in candidates)
        assert err < 1e-5, (got, candidates)
        assert abs(got - noiseless) > 1e-4 * abs(noiseless)   # the noise does reach the target
    # noise_clip = 0 turns smoothing off whatever policy_noise is.
    got = critic_loss(s.critic, s, batch, jax.random.PRNGKey(0), hp.replace(noise_clip=0.0))
    np.testing.assert_allclose(float(got), noiseless, rtol=1e-5)


# ---- 2. one full update, target networks, the iteration count --------------------------------------------------

@functools.lru_cache(maxsize=None)
def jit_update(td3):
    # one compiled update per learner configuration for the whole file (compiling dominates this file's time)
    return jax.jit(td3.update, static_argnums=3)


def jnp_critic_loss(critic, critic_t, actor_t, batch, gamma):
    next_a = jnp.clip(actor_fwd(actor_t, batch["next_obs"], jnp), -1.0, 1.0)
    q1t, q2t = twinq_fwd(critic_t, batch["next_obs"], next_a, jnp)
    y = jax.lax.stop_gradient(batch["reward"] + gamma * (1.0 - batch["terminated"].astype(jnp.float32))
                              * jnp.minimum(q1t, q2t))
    q1, q2 = twinq_fwd(critic, batch["obs"], batch["action"], jnp)
    return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)


def jnp_actor_loss(actor, critic, batch):
    q1, _ = twinq_fwd(critic, batch["obs"], actor_fwd(actor, batch["obs"], jnp), jnp)
    return -jnp.mean(q1)


def test_update_is_clipped_adam_and_polyak_by_hand():
    td3 = tiny_td3()
    s = distinct_state(td3)
    hp = TD3Params(gamma=0.9, policy_noise=0.0, lr_critic=0.01, lr_actor=0.02, tau=0.1, max_grad_norm=0.05)
    batches = [fixed_batch(1), fixed_batch(2)]
    f32 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), t)
    critic, actor = np64(s.critic), np64(s.actor)
    critic_t, actor_t = np64(s.critic_target), np64(s.actor_target)
    adam_c, adam_a, noclip_c = RefAdam(critic), RefAdam(actor), RefAdam(critic)
    noclip_critic = critic
    norms = []
    state = s
    heads = ARCH.head(s.actor)[None]
    update = jit_update(td3)
    for i, batch in enumerate(batches):
        state, metrics = update(state, batch, jax.random.PRNGKey(i), True, hp, heads, jnp.asarray(False))
        c_loss, g = jax.value_and_grad(jnp_critic_loss)(f32(critic), f32(critic_t), f32(actor_t), batch, 0.9)
        critic, norm = adam_c.step(critic, g, 0.01, 0.05)
        noclip_critic, _ = noclip_c.step(noclip_critic, g, 0.01, np.inf)
        norms.append(norm)
        a_loss, g = jax.value_and_grad(jnp_actor_loss)(f32(actor), f32(critic), batch)
        actor, _ = adam_a.step(actor, g, 0.02, 0.05)
        critic_t = jax.tree.map(lambda t, o: t + 0.1 * (o - t), critic_t, critic)
        actor_t = jax.tree.map(lambda t, o: t + 0.1 * (o - t), actor_t, actor)
        np.testing.assert_allclose(float(metrics["critic_loss"]), float(c_loss), rtol=1e-5)
        np.testing.assert_allclose(float(metrics["actor_loss"]), float(a_loss), rtol=1e-5)
        assert_trees_close(state.critic, critic)
        assert_trees_close(state.actor, actor)
        assert_trees_close(state.critic_target, critic_t)
        assert_trees_close(state.actor_target, actor_t)
        assert int(state.updates) == i + 1
    assert min(norms) > 0.05 and abs(norms[0] - norms[1]) > 0.1 * max(norms)   # clipping was live, unequally
    # ...and it matters: Adam without clipping lands elsewhere on the second step.
    diff = max(np.max(np.abs(np.asarray(a) - b)) for a, b in
               zip(jax.tree.leaves(state.critic), jax.tree.leaves(noclip_critic)))
    assert diff > 1e-4

    # A critic-only iteration leaves actor and all targets untouched.
    new, metrics = update(state, batches[0], jax.random.PRNGKey(5), False, hp, heads, jnp.asarray(False))
    assert not trees_equal(new.critic, state.critic)
    for name in ("actor", "actor_target", "critic_target", "shared", "shared_target"):
        assert trees_equal(getattr(new, name), getattr(state, name)), name
    assert float(metrics["actor_loss"]) == 0.0 and int(new.updates) == 3


def small_buffer(rows=32, seed=0):
    rng = np.random.default_rng(seed)
    example = {"obs": jnp.zeros(2), "action": jnp.zeros(1), "reward": jnp.zeros(()), "next_obs": jnp.zeros(2),
               "terminated": jnp.zeros((), bool)}
    data = {"obs": rng.normal(size=(rows, 2)), "action": rng.uniform(-1, 1, size=(rows, 1)),
            "reward": rng.normal(size=rows), "next_obs": rng.normal(size=(rows, 2)),
            "terminated": rng.random(rows) < 0.2}
    data = {k: jnp.asarray(v, jnp.bool_ if k == "terminated" else jnp.float32) for k, v in data.items()}
    return replay_add(replay_init(example, 64), data, jnp.ones(rows, bool))


def manual_train(td3, state, buffer, key, n, hp, update=None):
    """The release's loop written out: iteration i samples with fold_in(key, i) and trains the policy iff i % 2 == 0."""
    update = update or jit_update(td3)
    heads = ARCH.head(state.actor)[None]
    crit, act = [], []
    for i in range(n):
        k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))
        batch = replay_sample(buffer, k_batch, td3.batch_size)
        state, m = update(state, batch, k_update, i % td3.policy_delay == 0, hp, heads, jnp.asarray(False))
        crit.append(float(m["critic_loss"]))
        if i % td3.policy_delay == 0:
            act.append(float(m["actor_loss"]))
    return state, {"critic_loss": np.mean(crit), "actor_loss": np.mean(act)}


def test_train_iteration_count_targets_and_traced_count():
    td3 = tiny_td3()
    s = distinct_state(td3)
    buffer = small_buffer()
    hp = TD3Params(tau=0.1)
    key = jax.random.PRNGKey(3)

    # The count is traced: one compilation serves every count (a Python side effect counts the traces).
    traces = []

    def run(state, n):
        traces.append(1)
        return td3.train(state, buffer, key, n, hp)

    train = jax.jit(run)
    results = {n: train(s, jnp.int32(n)) for n in (0, 1, 2, 3, 5)}
    assert len(traces) == 1
    for n, (st, _) in results.items():
        assert int(st.updates) == n
        assert int(st.opt["critic"][1].count) == n and int(st.opt["actor"][1].count) == (n + 1) // 2

    s0, m0 = results[0]
    assert trees_equal(s0, s) and jax.tree.structure(s0) == jax.tree.structure(s)
    assert float(m0["critic_loss"]) == 0.0 and float(m0["actor_loss"]) == 0.0

    s1, _ = results[1]
    for online, target in (("critic", "critic_target"), ("actor", "actor_target")):
        # polyak: target' - target = tau * (online' - target), from the pre-update target
        moved = jax.tree.map(lambda a, b: np.asarray(a) - np.asarray(b), getattr(s1, target), getattr(s, target))
        want = jax.tree.map(lambda o, t: 0.1 * (np.asarray(o) - np.asarray(t)), getattr(s1, online),
                            getattr(s, target))
        assert_trees_close(moved, want, rtol=1e-4, atol=1e-6)
        assert not trees_equal(getattr(s1, target), getattr(s, target))

    s2, _ = results[2]
    # iteration 1 is a critic-only iteration: actor and every target are as after iteration 0
    for name in ("actor", "actor_target", "critic_target"):
        assert_trees_close(getattr(s2, name), getattr(s1, name), rtol=1e-6, atol=1e-7)
    assert not trees_equal(s2.critic, s1.critic)

    # train(n) is exactly the release's loop (both the fori_loop groups and the masked leftover iteration);
    # the mean losses are over all iterations (critic) and over policy iterations (actor).
    update = jit_update(td3)
    for n in (1, 2, 3, 5):
        got, means = results[n]
        want, want_means = manual_train(td3, s, buffer, key, n, hp, update)
        assert_trees_close(got, want, rtol=1e-5, atol=1e-6)
        for k in ("critic_loss", "actor_loss"):
            np.testing.assert_allclose(float(means[k]), want_means[k], rtol=1e-5)


def test_ea_master_improve_is_cem_rl_gradient_phase_by_hand():
    """CEM-RL's phase for one individual: actor and actor target := genome, a fresh Adam for the actor (whatever
    the learner's was), C critic iterations with the genome as target policy and a polyak step each, then A actor
    iterations on -Q1 alone."""
    td3 = tiny_td3()
    s = distinct_state(td3)
    hp = TD3Params(gamma=0.9, policy_noise=0.0, lr_critic=0.01, lr_actor=0.02, tau=0.1, max_grad_norm=1e9)
    # a used actor optimiser, so that a missing reset would show
    stepped, _ = jit_update(td3)(s, fixed_batch(3), jax.random.PRNGKey(0), True, hp, ARCH.head(s.actor)[None],
                                 jnp.asarray(False))
    s = s.replace(opt={**s.opt, "actor": stepped.opt["actor"]})
    genome = perturb(s.actor, jax.random.PRNGKey(11), 0.3)
    buffer, key, C, A = small_buffer(), jax.random.PRNGKey(7), 2, 3
    new, better, m = jax.jit(td3.improve)(s, genome, buffer, key, jnp.int32(C), jnp.int32(A), hp)

    f32 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), t)
    k_critic, k_actor = jax.random.split(key)
    critic, critic_t, adam_c = np64(s.critic), np64(s.critic_target), RefAdam(s.critic)
    c_losses = []
    for i in range(C):
        k_batch, _ = jax.random.split(jax.random.fold_in(k_critic, i))
        batch = replay_sample(buffer, k_batch, td3.batch_size)
        loss, g = jax.value_and_grad(jnp_critic_loss)(f32(critic), f32(critic_t), f32(genome), batch, 0.9)
        critic, _ = adam_c.step(critic, g, 0.01, np.inf)
        critic_t = jax.tree.map(lambda t, o: t + 0.1 * (o - t), critic_t, critic)
        c_losses.append(float(loss))
    actor, adam_a, a_losses = np64(genome), RefAdam(genome), []
    for i in range(A):
        batch = replay_sample(buffer, jax.random.fold_in(k_actor, i), td3.batch_size)
        loss, g = jax.value_and_grad(jnp_actor_loss)(f32(actor), f32(critic), batch)
        actor, _ = adam_a.step(actor, g, 0.02, np.inf)
        a_losses.append(float(loss))
    assert_trees_close(better, actor, rtol=1e-4, atol=1e-6)
    assert_trees_close(new.critic, critic, rtol=1e-4, atol=1e-6)
    assert_trees_close(new.critic_target, critic_t, rtol=1e-4, atol=1e-6)
    assert trees_equal(new.actor_target, genome)
    np.testing.assert_allclose(float(m["critic_loss"]), np.mean(c_losses), rtol=1e-4)
    np.testing.assert_allclose(float(m["actor_loss"]), np.mean(a_losses), rtol=1e-4)
    assert int(new.updates) == int(s.updates) + C + A
    # no steps: the genome comes back exactly, the critic untouched
    same, back, _ = jax.jit(td3.improve)(s, genome, buffer, key, jnp.int32(0), jnp.int32(0), hp)
    assert trees_equal(back, genome) and trees_equal(same.critic, s.critic)


# ---- 3. shared architecture with PeVFA ----------------------------------------------------------------------

SHARED = Shared(obs_size=2, action_size=1, hidden=(3,))


def test_pevfa_needs_shared_architecture():
    with pytest.raises(ValueError, match="shared"):
        TD3(Private(2, 1, (3,)), use_pevfa=True)


def test_pevfa_representation_term_only_when_ea_active():
    td3 = TD3(SHARED, critic_hidden=(3,), batch_size=4, use_pevfa=True, pevfa_embed=4)
    s = td3.init(jax.random.PRNGKey(0))
    heads = jnp.stack([SHARED.init_genome(jax.random.PRNGKey(k)) for k in range(1, 3)] + [SHARED.head(s.actor)])
    batch = fixed_batch()
    key = jax.random.PRNGKey(7)
    # a tiny clipping norm makes Adam's first step proportional to the gradient (not just its sign)
    hp = TD3Params(max_grad_norm=1e-8, lr_shared=1.0)
    update = jit_update(td3)
    upd = lambda st, hp, ea, policy=True, key=key: update(st, batch, key, policy, hp, heads, jnp.asarray(ea))

    (off, m_off), (on, m_on) = upd(s, hp, False), upd(s, hp, True)
    assert not trees_equal(on.shared, off.shared)
    assert not trees_equal(on.shared_target, off.shared_target)
    for name in ("actor", "critic", "pevfa", "pevfa_target", "critic_target"):
        assert trees_equal(getattr(on, name), getattr(off, name)), name   # only the representation differs
    on0, _ = upd(s, hp.replace(ea_actor_alpha=0.0), True)
    assert trees_equal(on0.shared, off.shared)

    # The representation's step follows actor_alpha * -Q1(s, pi_RL(s)) + w * ea_actor_alpha * -PeVFA.Q1(s, pi_k(s); W_k)
    # for one of the heads k, with w = ea_active, the critic and PeVFA of this iteration (already updated) and the
    # pre-step RL actor.
    @jax.jit
    def rep_grad(shared, head, w):
        def loss(shared):
            a_rl = shared_actor_fwd(shared, s.actor, batch["obs"], jnp)
            rl = -jnp.mean(twinq_fwd(on.critic, batch["obs"], a_rl, jnp)[0])
            q1, _ = td3.pevfa.apply(on.pevfa, batch["obs"], shared_actor_fwd(shared, head, batch["obs"], jnp), head)
            return rl - w * jnp.mean(q1)
        return jax.grad(loss)(shared)

    def ref_step(head, w):
        return RefAdam(s.shared).step(s.shared, rep_grad(s.shared, head, w), 1.0, 1e-8)[0]

    def max_err(a, b):
        return max(np.max(np.abs(np.asarray(x) - y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    errs = [max_err(on.shared, ref_step(h, 1.0)) for h in heads]
    assert min(errs) < 1e-4, errs
    assert max(errs) > 1e-2, errs     # the heads give different steps, so the match identifies the PeVFA term
    assert max_err(off.shared, ref_step(heads[0], 0.0)) < 1e-4
    assert max_err(off.shared, ref_step(heads[0], 1.0)) > 1e-2

    # The PeVFA trains every iteration; its target moves only on policy iterations.
    crit_only, m_crit = upd(s, hp, True, policy=False)
    assert not trees_equal(crit_only.pevfa, s.pevfa) and trees_equal(crit_only.pevfa_target, s.pevfa_target)
    assert trees_equal(crit_only.shared, s.shared)
    assert not trees_equal(on.pevfa, s.pevfa) and not trees_equal(on.pevfa_target, s.pevfa_target)
    twice, _ = upd(crit_only, hp, True, policy=False, key=jax.random.PRNGKey(8))
    assert not trees_equal(twice.pevfa, crit_only.pevfa)
    for m in (m_off, m_on, m_crit):
        assert np.isfinite(float(m["pevfa_loss"])) and float(m["pevfa_loss"]) > 0


# ---- 4. learning -------------------------------------------------------------------------------------------------

def test_one_pass_actor_and_representation_gradients_match_separate_losses():
    # One differentiation gives the actor TD3's actor gradient and the representation
    # actor_alpha * d(-Q1(s, pi_RL(s))) + w * ea_actor_alpha * d(-PeVFA.Q1(s, pi_k(s); W_k)), against plain jnp forwards.
    td3 = TD3(SHARED, critic_hidden=(3,), batch_size=4, use_pevfa=True, pevfa_embed=4)
    s = td3.init(jax.random.PRNGKey(0))
    s = s.replace(actor=SHARED.init_genome(jax.random.PRNGKey(1)))      # a head of normal size, not 0.1 x
    head = SHARED.init_genome(jax.random.PRNGKey(2))
    batch = fixed_batch()
    obs = batch["obs"]

    def actor_ref(actor, shared):
        return -jnp.mean(twinq_fwd(s.critic, obs, shared_actor_fwd(shared, actor, obs, jnp), jnp)[0])

    def pevfa_ref(shared):
        return -jnp.mean(td3.pevfa.apply(s.pevfa, obs, shared_actor_fwd(shared, head, obs, jnp), head)[0])

    grads = jax.jit(jax.value_and_grad(losses.policy_and_representation_loss, has_aux=True),
                    static_argnums=(6, 7, 8))
    for alpha, ea_alpha, w, h in [(0.5, 0.7, 0.9, head), (0.0, 1.0, 1.0, head), (2.0, 1.0, 1.0, None),
                                  (1.0, 1.0, 0.0, head)]:
        hp = TD3Params(actor_alpha=alpha, ea_actor_alpha=ea_alpha)
        (_, a_loss), (g_actor, g_shared) = grads((s.actor, s.shared), s, h, jnp.float32(w), batch, hp,
                                                  SHARED, td3.critic, td3.pevfa)
        np.testing.assert_allclose(float(a_loss), float(actor_ref(s.actor, s.shared)), rtol=1e-6)
        assert_trees_close(g_actor, jax.grad(actor_ref)(s.actor, s.shared), rtol=1e-5, atol=1e-7)
        pevfa_w = w * ea_alpha if h is not None else 0.0
        want = jax.grad(lambda sh: alpha * actor_ref(s.actor, sh) + pevfa_w * pevfa_ref(sh))(s.shared)
        assert_trees_close(g_shared, want, rtol=1e-5, atol=1e-7)
    assert max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(g_shared)) > 1e-4   # not trivially zero


def test_td3_learns_pendulum():
    # A uniformly random policy scores about -1200 to -1500 on pendulum (checked here too); TD3 (32-32 networks)
    # after 8k frames reached -175, -115, -173, -232 for seeds 0-3 on a CPU.
    env = envs.make("pendulum")
    rand = rollout(env, lambda obs, key: jax.random.uniform(key, (obs.shape[0], 1), minval=-1.0, maxval=1.0),
                   jax.random.PRNGKey(0), jnp.full((16,), 200, jnp.int32), 200)
    assert float(rand.returns.mean()) < -900
    config, hp = jerl.presets.make("td3", "pendulum", learner=dict(hidden=(32, 32), critic_hidden=(32, 32)),
                                   frames=8_000, num_envs=1, warmup_frames=1_000, learning_starts=1_000)
    _, summary = jerl.train.train(config, hp, seeds=[0], out_dir=None, progress=None)
    assert summary["frames"] == [8_000]
    assert summary["rl_return_mean"] > -500, summary["rl_return_mean"]


# ---- 5. bad input -------------------------------------------------------------------------------------------------

def test_bad_input_is_named():
    # A Config refuses a bad field when it is made.
    with pytest.raises(ValueError, match="learner.batch_size"):
        jerl.presets.make("td3", "pendulum", learner=dict(batch_size=10 ** 7))
    with pytest.raises(ValueError, match="frames"):
        jerl.presets.make("td3", "pendulum", frames=-5)
    with pytest.raises(ValueError) as err:
        jerl.presets.make("nope", "pendulum")
    assert all(name in str(err.value) for name in jerl.presets.names()) and "nope" in str(err.value)
    config, _ = jerl.presets.make("td3", "no-such-env")
    with pytest.raises(ValueError) as err:
        ERL(config)
    assert "no-such-env" in str(err.value) and all(name in str(err.value) for name in envs.names())
    with pytest.raises(ValueError, match="td3.nope"):
        replace_hparams(HParams(), {"td3.nope": 1})
    with pytest.raises(ValueError, match="nope"):
        replace_hparams(HParams(), {"nope": 1})


# ---- 6. vmap over seeds --------------------------------------------------------------------------------------

def test_vmapped_seeds_match_single_runs():
    config, hp = jerl.presets.make("td3", "pendulum", learner=dict(hidden=(8,), critic_hidden=(8,), batch_size=16),
                                   surrogate=dict(horizon=10), env_options=(("episode_length", 20),),
                                   buffer_size=2_000, warmup_frames=40, learning_starts=40, num_test_episodes=2,
                                   num_envs=2, gens_per_chunk=3)
    _, init, run_chunk = jerl.train.make_train(config)
    seeds = [0, 1, 2]
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])

    def two_chunks(state):
        out = []
        for _ in range(2):
            state, m = run_chunk(state)
            out.append(jax.device_get(m))
        return jax.device_get(state), {k: np.concatenate([o[k] for o in out], axis=1) for k in out[0]}

    init_state = init(keys, jerl.train.stack_hparams([hp] * 3))
    # The single runs start from their slice of the batched init (init is a per-key map; the step is under test).
    singles = [jax.tree.map(lambda x: x[i:i + 1], init_state) for i in range(3)]
    state, metrics = two_chunks(init_state)
    assert np.all(metrics["n_updates"] == 40) and np.all(state.learner.updates == 240)
    for i in range(3):
        alone, m_alone = two_chunks(singles[i])
        assert_trees_close(jax.tree.map(lambda x: x[i], state.learner), jax.tree.map(lambda x: x[0], alone.learner),
                           rtol=1e-5, atol=1e-5)
        assert_trees_close(jax.tree.map(lambda x: x[i], state.buffer), jax.tree.map(lambda x: x[0], alone.buffer),
                           rtol=1e-5, atol=1e-5)
        for k in ("frames", "rl_test_return", "explore_return", "critic_loss", "actor_loss"):
            np.testing.assert_allclose(metrics[k][i], m_alone[k][0], rtol=1e-5, atol=1e-5)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert not np.allclose(metrics["rl_test_return"][i], metrics["rl_test_return"][j])
        assert not trees_equal(jax.tree.map(lambda x: x[i], state.learner.critic),
                               jax.tree.map(lambda x: x[j], state.learner.critic))
