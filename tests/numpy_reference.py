"""NumPy (or jnp) re-implementations the learner tests check against: forward passes of jerl's networks written
out by hand, and Adam with global-norm clipping as optax computes it. Shared by tests/test_td3.py and
tests/test_sac.py; nothing here imports the code under test's internals."""
from __future__ import annotations

import jax
import numpy as np


def leaky_relu(x, xp):
    return xp.where(x >= 0, x, 0.01 * x)


def torso_fwd(p, x, act, xp):
    """Linear -> LayerNorm(eps=1e-6) -> act per layer; p is a Torso's params dict."""
    i = 0
    while f"Linear_{i}" in p:
        lin, ln = p[f"Linear_{i}"], p[f"LayerNorm_{i}"]
        x = x @ xp.asarray(lin["kernel"]) + xp.asarray(lin["bias"])
        mu = x.mean(-1, keepdims=True)
        var = ((x - mu) ** 2).mean(-1, keepdims=True)
        x = (x - mu) / xp.sqrt(var + 1e-6) * xp.asarray(ln["scale"]) + xp.asarray(ln["bias"])
        x = act(x)
        i += 1
    return x


def twinq_fwd(critic, obs, action, xp):
    """The twin's parameters are stacked on a leading axis of 2 (one batched network)."""
    x = xp.concatenate([obs, action], axis=-1)
    qs = []
    for k in range(2):
        p = jax.tree.map(lambda v: v[k], critic["params"]["twin"])
        h = torso_fwd(p["Torso_0"], x, lambda z: leaky_relu(z, xp), xp)
        out = p["Linear_0"]
        qs.append((h @ xp.asarray(out["kernel"]) + xp.asarray(out["bias"]))[..., 0])
    return qs


def np64(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


class RefAdam:
    """optax.chain(clip_by_global_norm(c), scale_by_adam(eps=1e-8)) then p - lr * u, over one parameter tree."""

    def __init__(self, params):
        self.m = jax.tree.map(lambda p: np.zeros(np.shape(p)), params)
        self.v = jax.tree.map(lambda p: np.zeros(np.shape(p)), params)
        self.t = 0

    def step(self, params, grads, lr, max_norm, b1=0.9, b2=0.999, eps=1e-8):
        g = np64(grads)
        norm = np.sqrt(sum(np.sum(x ** 2) for x in jax.tree.leaves(g)))
        if not norm < max_norm:
            g = jax.tree.map(lambda x: x / norm * max_norm, g)
        self.t += 1
        self.m = jax.tree.map(lambda m, x: b1 * m + (1 - b1) * x, self.m, g)
        self.v = jax.tree.map(lambda v, x: b2 * v + (1 - b2) * x ** 2, self.v, g)
        mhat = jax.tree.map(lambda m: m / (1 - b1 ** self.t), self.m)
        vhat = jax.tree.map(lambda v: v / (1 - b2 ** self.t), self.v)
        return jax.tree.map(lambda p, m, v: np.asarray(p, np.float64) - lr * m / (np.sqrt(v) + eps),
                            params, mhat, vhat), norm


def assert_trees_close(a, b, rtol=1e-5, atol=1e-6):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def trees_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def perturb(tree, key, scale):
    leaves, treedef = jax.tree.flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return jax.tree.unflatten(treedef, [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
