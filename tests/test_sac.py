"""SAC learner: the tanh-Gaussian density, the soft critic target, one whole update by hand (critic, actor, log-std
head, shared representation, temperature, targets), the temperature's direction, the soft target update, the
traced iteration count, vmap over seeds, determinism, and learning Pendulum.

The references are written independently of the library: the tiny networks are re-implemented in NumPy / jnp, the
densities from the change-of-variables formula, and Adam with global-norm clipping from optax's documented
semantics. The one thing shared with the library is its documented use of keys: ``update`` splits its key into
``k_critic, k_actor`` and each draws ``jax.random.normal(k, [B, A])``.
"""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from jerl.architectures import Private, Shared
from jerl.learners import PopulationSignals
from jerl.learners.sac import SAC, SACParams, SACState, losses
from jerl.replay import replay_add, replay_init, replay_sample
from jerl.rollout import rollout
from numpy_reference import RefAdam, assert_trees_close, np64, perturb, torso_fwd, trees_equal, twinq_fwd


# ---- independent forward passes (xp = np or jnp) -------------------------------------------------------------

def policy_fwd(shared_arch, shared, actor, log_std_head, obs, xp):
    """Pre-tanh mean and clipped log-std; a shared-architecture genome is a head on the shared torso, a private one
    is {torso, head}."""
    if shared_arch:
        f, head = torso_fwd(shared["params"], obs, xp.tanh, xp), xp.asarray(actor)
    else:
        f, head = torso_fwd(actor["torso"]["params"], obs, xp.tanh, xp), xp.asarray(actor["head"])
    L = xp.asarray(log_std_head)
    return f @ head[:-1] + head[-1], xp.clip(f @ L[:-1] + L[-1], -5.0, 2.0)


def ref_sample(mean, log_std, eps, xp, sech=False):
    """Change of variables: log N(u; mean, std) - log(1 - tanh(u)^2), summed over actions. The naive form by
    default; ``sech``: 1 - tanh(u)^2 = sech(u)^2 = 4 / (e^u + e^-u)^2, whose log is
    log 4 - 2|u| - 2 log1p(e^(-2|u|)), finite in float32 for any u."""
    u = mean + xp.exp(log_std) * eps
    a = xp.tanh(u)
    log_normal = -0.5 * ((u - mean) / xp.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    if sech:
        log_det = math.log(4.0) - 2 * xp.abs(u) - 2 * xp.log1p(xp.exp(-2 * xp.abs(u)))
    else:
        log_det = xp.log(1.0 - a ** 2)
    return a, xp.sum(log_normal - log_det, axis=-1)


def f32(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)


# ---- fixtures ------------------------------------------------------------------------------------------------

OBS, ACT = 3, 2
PRIVATE = Private(obs_size=OBS, action_size=ACT, hidden=(4,))
SHARED = Shared(obs_size=OBS, action_size=ACT, hidden=(4,))


@functools.lru_cache(maxsize=None)
def tiny_sac(arch=PRIVATE):
    return SAC(arch, critic_hidden=(4,), batch_size=8)


@functools.lru_cache(maxsize=None)
def jit_update(sac):
    # one compiled update per learner configuration for the whole file (compiling dominates this file's time)
    return jax.jit(sac.update)


def fixed_batch(seed=0, rows=6):
    rng = np.random.default_rng(seed)
    return {
        "obs": jnp.asarray(rng.normal(size=(rows, OBS)), jnp.float32),
        "action": jnp.asarray(rng.uniform(-0.9, 0.9, size=(rows, ACT)), jnp.float32),
        "reward": jnp.asarray(rng.normal(size=rows), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(rows, OBS)), jnp.float32),
        "terminated": jnp.asarray([False, True] + [False] * (rows - 2)),
    }


def distinct_state(sac, seed=0):
    """Targets differ from the online networks, critics are large enough for the bootstrap to matter, and the
    log-std head is large enough that some rows hit the clipping range."""
    s = sac.init(jax.random.PRNGKey(seed))
    k = jax.random.split(jax.random.PRNGKey(100 + seed), 4)
    return s.replace(critic=perturb(s.critic, k[0], 0.5), critic_target=perturb(s.critic_target, k[1], 0.5),
                     log_std=perturb(s.log_std, k[2], 1.5), shared_target=perturb(s.shared_target, k[3], 0.5),
                     log_alpha=jnp.log(jnp.float32(0.3)))


def small_buffer(rows=40, seed=0):
    rng = np.random.default_rng(seed)
    example = {"obs": jnp.zeros(OBS), "action": jnp.zeros(ACT), "reward": jnp.zeros(()),
               "next_obs": jnp.zeros(OBS), "terminated": jnp.zeros((), bool)}
    data = {"obs": rng.normal(size=(rows, OBS)), "action": rng.uniform(-1, 1, size=(rows, ACT)),
            "reward": rng.normal(size=rows), "next_obs": rng.normal(size=(rows, OBS)),
            "terminated": rng.random(rows) < 0.2}
    data = {k: jnp.asarray(v, jnp.bool_ if k == "terminated" else jnp.float32) for k, v in data.items()}
    return replay_add(replay_init(example, 64), data, jnp.ones(rows, bool))


# ---- 1. the tanh-Gaussian --------------------------------------------------------------------------------------

def test_tanh_gaussian_log_prob_is_change_of_variables():
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(64, ACT)) * 2.0
    log_std = rng.uniform(-2.0, 1.0, size=(64, ACT))
    eps = rng.normal(size=(64, ACT))
    # rows whose pre-tanh value is far out, where tanh rounds to 1 in float32 and the naive formula gives -inf
    mean[:4] = [[9.0, -8.5], [-9.0, 0.0], [7.0, 8.0], [-8.0, -7.5]]
    log_std[:4], eps[:4] = -3.0, 0.5
    u = mean + np.exp(log_std) * eps
    a_ref, logp_ref = ref_sample(mean, log_std, eps, np)          # float64: fine up to |u| ~ 18
    a, logp = losses.tanh_gaussian_sample(*f32((mean, log_std, eps)))
    np.testing.assert_allclose(np.asarray(a), a_ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(logp), logp_ref, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(np.asarray(losses.tanh_gaussian_log_prob(*f32((u, mean, log_std)))), logp_ref,
                               rtol=1e-4, atol=1e-3)
    _, naive = ref_sample(*f32((mean[:4], log_std[:4], eps[:4])), jnp)
    assert not np.all(np.isfinite(np.asarray(naive)))           # the stable form is needed there

    # It is a density on (-1, 1): integrating exp(log p(a)) over a (u = atanh a) gives 1.
    a_grid = np.linspace(-1 + 1e-6, 1 - 1e-6, 200_001)
    u_grid = np.arctanh(a_grid)[:, None]
    for m, ls in ((0.3, np.log(0.5)), (-1.0, 0.0), (0.0, 1.0)):
        p = np.exp(np.asarray(losses.tanh_gaussian_log_prob(*f32((u_grid, np.full((1, 1), m),
                                                                 np.full((1, 1), ls)))), np.float64))
        np.testing.assert_allclose(np.trapezoid(p, a_grid), 1.0, atol=2e-3)


class LinearArch:
    """features = obs: a genome is a head [obs + 1, A] on the raw observation."""
    has_shared = False
    action_size = 1

    def genome_features(self, shared, genome, obs):
        return obs

    def head(self, genome):
        return genome


def test_log_std_is_clipped_and_act_is_tanh_mean():
    obs = jnp.asarray([[1.0], [-1.0], [0.0]])
    genome = jnp.asarray([[2.0], [0.5]])                 # mean = 2 obs + 0.5
    log_std_head = jnp.asarray([[10.0], [-1.0]])         # 10 obs - 1: 9 and -11 clip to 2 and -5
    mean, log_std = losses.gaussian_params(LinearArch(), {}, genome, log_std_head, obs)
    np.testing.assert_allclose(np.asarray(mean)[:, 0], [2.5, -1.5, 0.5])
    np.testing.assert_allclose(np.asarray(log_std)[:, 0], [2.0, -5.0, -1.0])
    # The deterministic action of both architectures is tanh of the Gaussian's mean, i.e. arch.act.
    o = jax.random.normal(jax.random.PRNGKey(0), (5, OBS))
    for arch in (PRIVATE, SHARED):
        s = tiny_sac(arch).init(jax.random.PRNGKey(1))
        m, _ = losses.gaussian_params(arch, s.shared, s.actor, s.log_std, o)
        np.testing.assert_allclose(np.asarray(tiny_sac(arch).act(s, o)), np.tanh(np.asarray(m)), rtol=1e-6)
        want, _ = policy_fwd(arch.has_shared, np64(s.shared), np64(s.actor), np64(s.log_std), np64(o), np)
        np.testing.assert_allclose(np.asarray(m), want, rtol=1e-5, atol=1e-6)


def test_explore_samples_the_tanh_gaussian():
    sac = tiny_sac(PRIVATE)
    s = sac.init(jax.random.PRNGKey(0))
    s = s.replace(log_std=jnp.zeros_like(s.log_std).at[-1].set(jnp.asarray([-1.0, -0.3])))   # std e^-1, e^-0.3
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(1, OBS)), jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(5), 20_000)
    a = np.asarray(jax.jit(jax.vmap(lambda k: sac.explore(s, obs, k)[0]))(keys), np.float64)
    assert np.all(np.abs(a) <= 1.0)
    mean, log_std = policy_fwd(False, np64(s.shared), np64(s.actor), np64(s.log_std), np64(obs), np)
    u = np.arctanh(np.clip(a, -1 + 1e-7, 1 - 1e-7))
    std = np.exp(log_std[0])
    np.testing.assert_allclose(std, np.exp([-1.0, -0.3]), rtol=1e-6)
    np.testing.assert_allclose(u.mean(0), mean[0], atol=4 * std.max() / np.sqrt(len(keys)))
    np.testing.assert_allclose(u.std(0), std, rtol=0.05)
    # explore is stochastic per key, act is not; the protocol's hp argument changes nothing
    assert not np.allclose(a[0], a[1])
    np.testing.assert_array_equal(np.asarray(sac.explore(s, obs, keys[0], SACParams(gamma=0.5))), a[:1])
    np.testing.assert_array_equal(np.asarray(sac.act(s, obs)), np.asarray(sac.act(s, obs)))
    # q_value is the first online critic
    action = jnp.asarray(a[:3], jnp.float32)
    obs3 = jnp.tile(obs, (3, 1))
    np.testing.assert_allclose(np.asarray(sac.q_value(s, obs3, action)),
                               twinq_fwd(np64(s.critic), np64(obs3), np64(action), np)[0], rtol=1e-5, atol=1e-6)


# ---- 2. the soft critic target on known numbers ------------------------------------------------------------

class LinearQ:
    """Q1(s, a) = w1 * a + s, Q2(s, a) = w2 * a (one action, one observation)."""

    def apply(self, params, obs, action):
        return params["w1"] * action[..., 0] + obs[..., 0], params["w2"] * action[..., 0]


def test_critic_target_by_hand():
    batch = {"obs": jnp.asarray([[0.2], [-0.4], [1.0], [0.0]]),
             "action": jnp.asarray([[0.5], [-0.3], [0.9], [0.1]]),
             "reward": jnp.asarray([1.0, -2.0, 0.5, 0.0]),
             "next_obs": jnp.asarray([[0.3], [-1.5], [2.0], [-0.7]]),
             "terminated": jnp.asarray([False, True, False, False])}
    # policy: mean 0.5 and std 0.5 everywhere; temperature 0.2
    state = SACState(shared={}, shared_target={}, actor=jnp.asarray([[0.0], [0.5]]),
                     log_std=jnp.asarray([[0.0], [math.log(0.5)]]), critic={"w1": 1.0, "w2": 2.0},
                     critic_target={"w1": 3.0, "w2": -1.0}, log_alpha=jnp.log(jnp.float32(0.2)), opt={},
                     updates=jnp.int32(0))
    key = jax.random.PRNGKey(3)
    hp = SACParams(gamma=0.9)
    got = losses.critic_loss(state.critic, state, batch, key, hp, LinearArch(), LinearQ())

    eps = np.asarray(jax.random.normal(key, (4, 1)), np.float64)[:, 0]   # the noise the loss draws
    u = 0.5 + 0.5 * eps
    a_next = np.tanh(u)
    logp = -0.5 * eps ** 2 - math.log(0.5) - 0.5 * math.log(2 * math.pi) - np.log(1 - a_next ** 2)
    s_next = np.array([0.3, -1.5, 2.0, -0.7])
    q_next = np.minimum(3.0 * a_next + s_next, -1.0 * a_next)    # target critic, not the online one
    assert np.any(q_next == -a_next) and np.any(q_next != -a_next)   # both twins are the minimum somewhere
    y = np.array([1.0, -2.0, 0.5, 0.0]) + 0.9 * np.array([1, 0, 1, 1]) * (q_next - 0.2 * logp)
    a, s = np.array([0.5, -0.3, 0.9, 0.1]), np.array([0.2, -0.4, 1.0, 0.0])
    want = np.mean((1.0 * a + s - y) ** 2) + np.mean((2.0 * a - y) ** 2)
    np.testing.assert_allclose(float(got), want, rtol=1e-5)
    # the terminated row's target is its reward alone: changing its next state changes nothing
    moved = {**batch, "next_obs": batch["next_obs"].at[1].set(50.0)}
    np.testing.assert_allclose(float(losses.critic_loss(state.critic, state, moved, key, hp, LinearArch(),
                                                        LinearQ())), want, rtol=1e-5)


# ---- 3. one whole update by hand -------------------------------------------------------------------------------

def ref_critic_loss(critic, critic_t, shared_arch, shared, actor, log_std, log_alpha, batch, eps, gamma):
    mean, ls = policy_fwd(shared_arch, shared, actor, log_std, batch["next_obs"], jnp)
    a_next, logp_next = ref_sample(mean, ls, eps, jnp, sech=True)
    q1t, q2t = twinq_fwd(critic_t, batch["next_obs"], a_next, jnp)
    y = jax.lax.stop_gradient(batch["reward"] + gamma * (1.0 - batch["terminated"].astype(jnp.float32))
                              * (jnp.minimum(q1t, q2t) - jnp.exp(log_alpha) * logp_next))
    q1, q2 = twinq_fwd(critic, batch["obs"], batch["action"], jnp)
    return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)


def ref_actor_loss(actor, log_std, shared, critic, shared_arch, log_alpha, batch, eps):
    mean, ls = policy_fwd(shared_arch, shared, actor, log_std, batch["obs"], jnp)
    a, logp = ref_sample(mean, ls, eps, jnp, sech=True)
    q1, q2 = twinq_fwd(critic, batch["obs"], a, jnp)
    return jnp.mean(jnp.exp(log_alpha) * logp - jnp.minimum(q1, q2)), logp


@pytest.mark.parametrize("arch", [PRIVATE, SHARED], ids=["private", "shared"])
def test_update_is_sac_by_hand(arch):
    sac = tiny_sac(arch)
    s = distinct_state(sac)
    hp = SACParams(gamma=0.9, lr_actor=0.01, lr_critic=0.02, lr_shared=0.03, lr_alpha=0.05, tau=0.1,
                   max_grad_norm=0.5, target_entropy_scale=0.7)
    sh = arch.has_shared
    ref = {name: np64(getattr(s, name)) for name in
           ("shared", "shared_target", "actor", "log_std", "critic", "critic_target", "log_alpha")}
    adam = {name: RefAdam(ref[name]) for name in ("shared", "actor", "log_std", "critic", "log_alpha")}
    c_grad = jax.jit(jax.value_and_grad(ref_critic_loss), static_argnums=2)
    a_grad = jax.jit(jax.value_and_grad(ref_actor_loss, argnums=(0, 1, 2), has_aux=True), static_argnums=4)
    state = s
    clipped = False
    for i in range(2):
        batch, key = fixed_batch(i), jax.random.PRNGKey(10 + i)
        state, m = jit_update(sac)(state, batch, key, hp)

        k_critic, k_actor = jax.random.split(key)
        B = batch["obs"].shape[0]
        eps_c, eps_a = jax.random.normal(k_critic, (B, ACT)), jax.random.normal(k_actor, (B, ACT))
        r = f32(ref)
        c_loss, g = c_grad(r["critic"], r["critic_target"], sh, r["shared"], r["actor"], r["log_std"],
                           r["log_alpha"], batch, eps_c, 0.9)
        clipped |= np.sqrt(sum(np.sum(np.asarray(x) ** 2) for x in jax.tree.leaves(g))) > 0.5
        ref["critic"] = adam["critic"].step(ref["critic"], g, 0.02, 0.5)[0]
        (a_loss, logp), (g_actor, g_log_std, g_shared) = a_grad(
            r["actor"], r["log_std"], r["shared"], f32(ref["critic"]), sh, r["log_alpha"], batch, eps_a)
        ref["actor"] = adam["actor"].step(ref["actor"], g_actor, 0.01, 0.5)[0]
        ref["log_std"] = adam["log_std"].step(ref["log_std"], g_log_std, 0.01, 0.5)[0]
        if sh:
            ref["shared"] = adam["shared"].step(ref["shared"], g_shared, 0.03, 0.5)[0]
        # temperature: d/d log_alpha of -mean(alpha (log pi + target)) with target = -0.7 * ACT
        logp = np.asarray(logp, np.float64)
        g_alpha = -np.exp(ref["log_alpha"]) * np.mean(logp - 0.7 * ACT)
        t_loss = -np.exp(ref["log_alpha"]) * np.mean(logp - 0.7 * ACT)
        ref["log_alpha"] = adam["log_alpha"].step(ref["log_alpha"], g_alpha, 0.05, 0.5)[0]
        for online in ("critic", "shared"):
            ref[online + "_target"] = jax.tree.map(lambda t, o: t + 0.1 * (o - t), ref[online + "_target"],
                                                   ref[online])

        np.testing.assert_allclose(float(m["critic_loss"]), float(c_loss), rtol=1e-5)
        np.testing.assert_allclose(float(m["actor_loss"]), float(a_loss), rtol=1e-5)
        np.testing.assert_allclose(float(m["alpha_loss"]), t_loss, rtol=1e-5)
        np.testing.assert_allclose(float(m["entropy"]), -np.mean(logp), rtol=1e-5)
        np.testing.assert_allclose(float(m["alpha"]), np.exp(ref["log_alpha"]), rtol=1e-5)
        for name, want in ref.items():
            assert_trees_close(getattr(state, name), want, rtol=1e-4, atol=2e-5)
        assert int(state.updates) == i + 1
    assert clipped                                          # the clipping was live at least once
    if sh:
        assert not trees_equal(state.shared, s.shared)     # the actor loss trains the representation
    else:
        assert state.opt["shared"] == () and trees_equal(state.shared, s.shared)
    assert not trees_equal(state.log_std, s.log_std)


def test_update_with_pevfa_adds_erl_re2s_terms_by_hand():
    # use_pevfa (shared architecture): first the PeVFA's TD regression for a head drawn with k_pv, then SAC's
    # critic and actor steps, with the representation's gradient actor_alpha * (the actor loss's) + ea_active *
    # ea_actor_alpha * (-PeVFA.Q1(s, tanh(mean_k(s)); W_k))'s for a head drawn with k_rep, the mean genome and
    # log-std head on the actor loss alone, and the PeVFA target soft-updated with the critic's. The PeVFA network
    # is the library's (its forward pass is TD3's, tested there); everything around it is written out here. Two
    # updates each: Adam's first step from a fresh state is lr * sign(g), blind to a gradient's scale.
    sac = SAC(SHARED, critic_hidden=(4,), batch_size=8, use_pevfa=True, pevfa_embed=3)
    s = distinct_state(sac)
    hp = SACParams(gamma=0.9, lr_actor=0.01, lr_critic=0.02, lr_shared=0.03, lr_alpha=0.05, lr_pevfa=0.04,
                   tau=0.1, max_grad_norm=0.5, actor_alpha=0.7, ea_actor_alpha=1.3)
    heads = jax.random.normal(jax.random.PRNGKey(7), (3,) + s.actor.shape)
    update = jax.jit(sac.update)

    def tanh_mean(shared, head, obs):
        return jnp.tanh(policy_fwd(True, shared, head, jnp.zeros((5, ACT)), obs, jnp)[0])

    def ref_pevfa_loss(pevfa, pevfa_target, shared, head, batch):
        q1t, q2t = sac.pevfa.apply(pevfa_target, batch["next_obs"], tanh_mean(shared, head, batch["next_obs"]), head)
        y = jax.lax.stop_gradient(batch["reward"] + 0.9 * (1.0 - batch["terminated"].astype(jnp.float32))
                                  * jnp.minimum(q1t, q2t))
        q1, q2 = sac.pevfa.apply(pevfa, batch["obs"], batch["action"], head)
        return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2)

    finals = {}
    for ea_active in (True, False):
        ref = {name: np64(getattr(s, name)) for name in
               ("shared", "actor", "log_std", "critic", "critic_target", "log_alpha", "pevfa", "pevfa_target")}
        adam = {name: RefAdam(ref[name]) for name in ("shared", "actor", "log_std", "critic", "pevfa")}
        state = s
        for i in range(2):
            batch, key = fixed_batch(i), jax.random.PRNGKey(10 + i)
            state, m = update(state, batch, key, hp, heads, ea_active)
            key2, k_pv, k_rep = jax.random.split(key, 3)
            k_critic, k_actor = jax.random.split(key2)
            h_pv = heads[jax.random.randint(k_pv, (), 0, 3)]
            h_rep = heads[jax.random.randint(k_rep, (), 0, 3)]
            r = f32(ref)
            pv_loss, g = jax.value_and_grad(ref_pevfa_loss)(r["pevfa"], r["pevfa_target"], r["shared"], h_pv, batch)
            ref["pevfa"] = adam["pevfa"].step(ref["pevfa"], g, 0.04, 0.5)[0]
            np.testing.assert_allclose(float(m["pevfa_loss"]), float(pv_loss), rtol=1e-5)

            eps_c, eps_a = jax.random.normal(k_critic, (6, ACT)), jax.random.normal(k_actor, (6, ACT))
            _, gc = jax.value_and_grad(ref_critic_loss)(r["critic"], r["critic_target"], True, r["shared"],
                                                        r["actor"], r["log_std"], r["log_alpha"], batch, eps_c, 0.9)
            ref["critic"] = adam["critic"].step(ref["critic"], gc, 0.02, 0.5)[0]
            (a_loss, logp), (g_actor, g_log_std, g_rl) = jax.value_and_grad(
                ref_actor_loss, argnums=(0, 1, 2), has_aux=True)(r["actor"], r["log_std"], r["shared"],
                                                                 f32(ref["critic"]), True, r["log_alpha"], batch, eps_a)
            pevfa = f32(ref["pevfa"])
            g_pop = jax.grad(lambda sh: -jnp.mean(sac.pevfa.apply(pevfa, batch["obs"],
                                                                  tanh_mean(sh, h_rep, batch["obs"]), h_rep)[0]))(
                r["shared"])
            w = 1.3 * float(ea_active)
            ref["actor"] = adam["actor"].step(ref["actor"], g_actor, 0.01, 0.5)[0]
            ref["log_std"] = adam["log_std"].step(ref["log_std"], g_log_std, 0.01, 0.5)[0]
            ref["shared"] = adam["shared"].step(ref["shared"], jax.tree.map(lambda a, b: 0.7 * a + w * b, g_rl,
                                                                            g_pop), 0.03, 0.5)[0]
            ref["log_alpha"] = state.log_alpha          # the temperature's step is test_update_is_sac_by_hand's
            for online in ("critic", "pevfa"):
                ref[online + "_target"] = jax.tree.map(lambda t, o: t + 0.1 * (o - t), ref[online + "_target"],
                                                       ref[online])
            np.testing.assert_allclose(float(m["actor_loss"]), float(a_loss), rtol=1e-5)
            for name in ("pevfa", "pevfa_target", "critic", "actor", "log_std", "shared"):
                assert_trees_close(getattr(state, name), ref[name], rtol=1e-4, atol=2e-5)
        finals[ea_active] = state
    # the population's term moves the representation
    assert not trees_equal(finals[True].shared, finals[False].shared)


def test_pevfa_needs_the_shared_architecture_and_a_continuous_learner():
    with pytest.raises(ValueError, match="use_pevfa needs the shared architecture"):
        SAC(PRIVATE, use_pevfa=True)
    from jerl.config import Config
    with pytest.raises(ValueError, match="learner.use_pevfa.*td3 or sac"):
        Config(learner=dict(name="dqn", architecture="shared", use_pevfa=True))
    Config(learner=dict(name="sac", architecture="shared", use_pevfa=True))


# ---- 4. temperature direction --------------------------------------------------------------------------------

def test_temperature_rises_when_entropy_is_below_target():
    sac = tiny_sac(PRIVATE)
    hp = SACParams(lr_alpha=0.01, lr_actor=0.0, lr_critic=0.0, init_alpha=0.5)
    s = sac.init(jax.random.PRNGKey(0), hp)
    np.testing.assert_allclose(float(s.log_alpha), math.log(0.5), rtol=1e-6)
    target = -1.0 * ACT
    update = jit_update(sac)
    bias_row = lambda v: jnp.zeros_like(s.log_std).at[-1].set(v)
    # log-std -5 (std 0.007): entropy far below -ACT; log-std 0 (std 1): above it
    for log_std, direction in ((-5.0, +1), (0.0, -1)):
        new, m = update(s.replace(log_std=bias_row(log_std)), fixed_batch(), jax.random.PRNGKey(1), hp)
        assert np.sign(float(m["entropy"]) - target) == -direction, float(m["entropy"])
        # Adam's first step is lr * sign(gradient)
        np.testing.assert_allclose(float(new.log_alpha) - float(s.log_alpha), direction * 0.01, rtol=1e-4)
    # The target is scale * -action_size: with the low-entropy policy and a scale that puts the target below
    # its entropy, alpha falls instead.
    new, m = update(s.replace(log_std=bias_row(-5.0)), fixed_batch(), jax.random.PRNGKey(1),
                    hp.replace(target_entropy_scale=10.0))
    assert float(m["entropy"]) > -10.0 * ACT and float(new.log_alpha) < float(s.log_alpha)


# ---- 5. soft target update on known numbers ------------------------------------------------------------------

def test_soft_target_update_by_hand():
    sac = tiny_sac(SHARED)
    s = sac.init(jax.random.PRNGKey(0))
    const = lambda tree, v: jax.tree.map(lambda x: jnp.full_like(x, v), tree)
    s = s.replace(critic=const(s.critic, 3.0), critic_target=const(s.critic, 1.0),
                  shared=const(s.shared, -2.0), shared_target=const(s.shared, 2.0))
    # with zero learning rates nothing online moves, so the targets are 0.25 * online + 0.75 * target
    hp = SACParams(lr_actor=0.0, lr_critic=0.0, lr_shared=0.0, lr_alpha=0.0, tau=0.25)
    new, _ = jit_update(sac)(s, fixed_batch(), jax.random.PRNGKey(0), hp)
    for name in ("critic", "shared", "actor", "log_std", "log_alpha"):
        assert trees_equal(getattr(new, name), getattr(s, name)), name
    for leaf in jax.tree.leaves(new.critic_target):
        np.testing.assert_allclose(np.asarray(leaf), 1.5, rtol=1e-6)
    for leaf in jax.tree.leaves(new.shared_target):
        np.testing.assert_allclose(np.asarray(leaf), 1.0, rtol=1e-6)
    # twice: 0.25 * 3 + 0.75 * 1.5 = 1.875
    new, _ = jit_update(sac)(new, fixed_batch(), jax.random.PRNGKey(1), hp)
    for leaf in jax.tree.leaves(new.critic_target):
        np.testing.assert_allclose(np.asarray(leaf), 1.875, rtol=1e-6)
    assert not hasattr(new, "actor_target")


# ---- 6. train: traced count, vmap, determinism ---------------------------------------------------------------

def manual_train(sac, state, buffer, key, n, hp):
    update = jit_update(sac)
    ms = []
    for i in range(n):
        k_batch, k_update = jax.random.split(jax.random.fold_in(key, i))
        state, m = update(state, replay_sample(buffer, k_batch, sac.batch_size), k_update, hp)
        ms.append(m)
    return state, {k: np.mean([float(m[k]) for m in ms]) for k in ms[0]}


def test_train_with_traced_count_is_that_many_updates():
    sac = tiny_sac(PRIVATE)
    s = distinct_state(sac)
    buffer = small_buffer()
    hp = SACParams(lr_actor=1e-2, lr_critic=1e-2, lr_alpha=1e-2, tau=0.1)
    key = jax.random.PRNGKey(3)
    traces = []

    def run(state, n):
        traces.append(1)
        return sac.train(state, buffer, key, n, hp, PopulationSignals(heads=jnp.zeros((2, 5, ACT)), ea_active=True))

    train = jax.jit(run)
    results = {n: train(s, jnp.int32(n)) for n in (0, 1, 3)}
    assert len(traces) == 1
    s0, m0 = results[0]
    assert trees_equal(s0, s) and jax.tree.structure(s0) == jax.tree.structure(s)
    assert all(float(v) == 0.0 for v in m0.values())
    for n in (1, 3):
        got, means = results[n]
        assert int(got.updates) == n and int(got.opt["critic"][1].count) == n
        want, want_means = manual_train(sac, s, buffer, key, n, hp)
        assert_trees_close(got, want, rtol=1e-5, atol=1e-6)
        assert set(means) == set(want_means)
        for k in means:
            np.testing.assert_allclose(float(means[k]), want_means[k], rtol=1e-5, atol=1e-7)


@functools.lru_cache(maxsize=None)
def vmapped_run():
    sac = tiny_sac(PRIVATE)
    buffer = small_buffer()
    traces = []

    def run(keys, counts, hp):
        traces.append(1)
        def one(key, n, hp):
            k_init, k_train = jax.random.split(key)
            return sac.train(sac.init(k_init, hp), buffer, k_train, n, hp)
        return jax.vmap(one)(keys, counts, hp)

    return jax.jit(run), traces


def test_train_vmaps_over_seeds_and_compiles_once():
    run, traces = vmapped_run()
    keys = jnp.stack([jax.random.PRNGKey(k) for k in range(3)])
    # a per-seed sweep of a hyperparameter and of the (traced) count
    hp = jax.tree.map(lambda *x: jnp.asarray(x, jnp.float32),
                      *[SACParams(lr_critic=lr, init_alpha=a) for lr, a in ((1e-2, 1.0), (3e-3, 0.5), (1e-3, 0.1))])
    counts = jnp.asarray([2, 3, 4], jnp.int32)
    state, means = run(keys, counts, hp)
    np.testing.assert_array_equal(np.asarray(state.updates), [2, 3, 4])
    state2, _ = run(keys, jnp.asarray([4, 2, 3], jnp.int32), hp)
    assert len(traces) == 1
    sac, buffer = tiny_sac(PRIVATE), small_buffer()
    for i in range(3):
        k_init, k_train = jax.random.split(keys[i])
        hp_i = jax.tree.map(lambda x: x[i], hp)
        alone, m_alone = manual_train(sac, sac.init(k_init, hp_i), buffer, k_train, int(counts[i]), hp_i)
        assert_trees_close(jax.tree.map(lambda x: x[i], state), alone, rtol=1e-5, atol=1e-6)
        for k in m_alone:
            np.testing.assert_allclose(float(means[k][i]), m_alone[k], rtol=1e-5, atol=1e-7)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        assert not trees_equal(jax.tree.map(lambda x: x[i], state.critic), jax.tree.map(lambda x: x[j], state.critic))


def test_deterministic_for_a_key():
    run, _ = vmapped_run()
    keys = jnp.stack([jax.random.PRNGKey(7)] * 2 + [jax.random.PRNGKey(8)])
    hp = jax.tree.map(lambda *x: jnp.asarray(x, jnp.float32), *[SACParams()] * 3)
    counts = jnp.full((3,), 3, jnp.int32)
    a, ma = run(keys, counts, hp)
    b, mb = run(keys, counts, hp)
    assert trees_equal(a, b) and trees_equal(ma, mb)
    first, second, other = (jax.tree.map(lambda x: x[i], a) for i in range(3))
    assert trees_equal(first, second) and not trees_equal(first, other)


# ---- 7. learning -------------------------------------------------------------------------------------------------

def test_sac_learns_pendulum():
    # Random actions score about -1200 to -1500 on pendulum (checked here). With these settings the greedy return
    # after 24 episodes was about -140 to -450 for seeds 0-3 (about 15-20 s on a 2-core CPU).
    env = envs.make("pendulum")
    T, warmup_episodes, episodes = 200, 5, 24
    sac = SAC(Private(3, 1, (64, 64)), critic_hidden=(64, 64), batch_size=128)
    hp = SACParams(lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3)
    example = {"obs": jnp.zeros(3), "action": jnp.zeros(1), "reward": jnp.zeros(()), "next_obs": jnp.zeros(3),
               "terminated": jnp.zeros((), bool)}

    def uniform(obs, key):
        return jax.random.uniform(key, (obs.shape[0], 1), minval=-1.0, maxval=1.0)

    @jax.jit
    def run(key):
        k_init, k_warm, k_loop, k_test = jax.random.split(key, 4)
        warm = rollout(env, uniform, k_warm, jnp.full((warmup_episodes,), T, jnp.int32), T)
        buffer = replay_add(replay_init(example, (warmup_episodes + episodes) * T), *warm.transitions(warmup_episodes))
        state = sac.init(k_init, hp)

        def episode(carry, k):
            state, buffer = carry
            k_play, k_train = jax.random.split(k)
            traj = rollout(env, lambda obs, key: sac.explore(state, obs, key), k_play, jnp.full((1,), T, jnp.int32), T)
            buffer = replay_add(buffer, *traj.transitions(1))
            state, m = sac.train(state, buffer, k_train, jnp.int32(T), hp)
            return (state, buffer), (traj.returns[0], m["alpha"])

        (state, buffer), (explore_returns, alphas) = jax.lax.scan(episode, (state, buffer),
                                                                  jax.random.split(k_loop, episodes))
        test = rollout(env, lambda obs, key: sac.act(state, obs), k_test, jnp.full((10,), T, jnp.int32), T)
        return warm.returns.mean(), test.returns.mean(), explore_returns, alphas, buffer.size, state.updates

    random_return, greedy, explore_returns, alphas, size, updates = jax.device_get(run(jax.random.PRNGKey(0)))
    assert -1800 < random_return < -800, random_return
    assert size == (warmup_episodes + episodes) * T and updates == episodes * T
    assert greedy > -600, (greedy, explore_returns)
    assert np.mean(explore_returns[-5:]) > np.mean(explore_returns[:5]) + 300, explore_returns
    assert alphas[-1] < 0.5 * alphas[0]       # the temperature fell from 1 as the policy sharpened
