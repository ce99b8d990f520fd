import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jerl.replay import replay_add, replay_init, replay_sample


class ListRing:
    """Plain-Python ring buffer: the behaviour replay_add must reproduce."""

    def __init__(self, capacity):
        self.rows, self.capacity, self.position = [None] * capacity, capacity, 0

    def add(self, rows, mask):
        for i, keep in enumerate(mask):
            if keep:
                self.rows[self.position] = rows[i]
                self.position = (self.position + 1) % self.capacity

    @property
    def size(self):
        return sum(r is not None for r in self.rows)


EXAMPLE = dict(obs=jnp.zeros(3), action=jnp.zeros(2), reward=jnp.zeros(()), done=jnp.zeros((), bool))


def random_rows(rng, n):
    return dict(obs=rng.normal(size=(n, 3)).astype(np.float32),
                action=rng.normal(size=(n, 2)).astype(np.float32),
                reward=rng.normal(size=n).astype(np.float32), done=rng.random(n) < 0.5)


def split_rows(rows):
    return [{k: v[i] for k, v in rows.items()} for i in range(len(rows["reward"]))]


def assert_matches(state, ref):
    assert int(state.position) == ref.position and int(state.size) == ref.size
    for slot, row in enumerate(ref.rows):
        for k in EXAMPLE:
            got = np.asarray(state.data[k][slot])
            np.testing.assert_array_equal(got, np.zeros_like(got) if row is None else row[k])


def test_masked_adds_match_list_reference_with_wraparound():
    rng, capacity = np.random.default_rng(0), 10
    state, ref = replay_init(EXAMPLE, capacity), ListRing(capacity)
    add = jax.jit(replay_add)
    total = 0
    for step in range(30):
        n = [1, 4, 7, 10][step % 4]
        rows, mask = random_rows(rng, n), rng.random(n) < 0.6
        if step == 5:
            mask[:] = False
        state = add(state, rows, mask)
        ref.add(split_rows(rows), mask)
        total += mask.sum()
        assert_matches(state, ref)
    assert total > 3 * capacity  # the ring wrapped several times


def test_full_adds_overwrite_everything():
    rng = np.random.default_rng(1)
    state, ref = replay_init(EXAMPLE, 5), ListRing(5)
    masks = [np.ones(5, bool)] * 3 + [np.array([False, True, False])]
    for mask in masks:
        rows = random_rows(rng, len(mask))
        state = replay_add(state, rows, mask)
        ref.add(split_rows(rows), mask)
        assert_matches(state, ref)
    assert int(state.position) == 1 and int(state.size) == 5


def test_sampling_is_uniform_over_filled_rows():
    capacity, filled, draws = 16, 6, 60_000
    state = replay_init(dict(id=jnp.zeros((), jnp.int32)), capacity)
    state = replay_add(state, dict(id=jnp.arange(1, filled + 1)), jnp.ones(filled, bool))
    ids = np.asarray(jax.jit(replay_sample, static_argnums=2)(state, jax.random.key(0), capacity)["id"])
    assert set(ids) <= set(range(1, filled + 1))
    many = jax.jit(jax.vmap(replay_sample, in_axes=(None, 0, None)), static_argnums=2)
    ids = np.asarray(many(state, jax.random.split(jax.random.key(1), draws // 16), 16)["id"]).ravel()
    assert set(ids) == set(range(1, filled + 1))
    counts = np.bincount(ids, minlength=filled + 1)[1:]
    expected = len(ids) / filled
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 30  # df = 5; p(chi2 > 30) ~ 1.5e-5


def test_errors():
    state = replay_init(EXAMPLE, 4)
    with pytest.raises(ValueError, match=r"batch_size \(5\) must not exceed the buffer capacity \(4\)"):
        replay_sample(state, jax.random.key(0), 5)
    with pytest.raises(ValueError, match=r"N \(5\) must not exceed the buffer capacity \(4\)"):
        replay_add(state, random_rows(np.random.default_rng(0), 5), np.ones(5, bool))
    with pytest.raises(ValueError, match="capacity"):
        replay_init(EXAMPLE, 0)


def test_jit_vmap_batch_of_buffers():
    rng, capacity, b = np.random.default_rng(2), 8, 3
    states = jax.vmap(lambda _: replay_init(EXAMPLE, capacity))(jnp.arange(b))
    refs = [ListRing(capacity) for _ in range(b)]
    add = jax.jit(jax.vmap(replay_add))
    for _ in range(6):
        rows = [random_rows(rng, 5) for _ in range(b)]
        masks = rng.random((b, 5)) < [[0.2], [0.5], [0.9]]
        states = add(states, jax.tree.map(lambda *x: np.stack(x), *rows), masks)
        for i in range(b):
            refs[i].add(split_rows(rows[i]), masks[i])
    for i in range(b):
        assert_matches(jax.tree.map(lambda x: x[i], states), refs[i])
    sample = jax.jit(jax.vmap(replay_sample, in_axes=(0, 0, None)), static_argnums=2)
    batch = sample(states, jax.random.split(jax.random.key(3), b), 8)
    for i in range(b):
        filled = {r["reward"].item() for r in refs[i].rows if r is not None}
        assert set(np.asarray(batch["reward"][i]).tolist()) <= filled


def test_store_as_keeps_fields_narrow_and_samples_them_back_exactly():
    example = dict(obs=jnp.zeros((2, 3)), reward=jnp.zeros(()))
    plain = replay_init(example, 64)
    narrow = replay_init(example, 64, store_as={"obs": jnp.uint8})
    assert narrow.data["obs"].dtype == jnp.uint8 and narrow.data["reward"].dtype == jnp.float32
    assert narrow.data["obs"].nbytes * 4 == plain.data["obs"].nbytes
    rng = np.random.default_rng(0)
    rows = dict(obs=(rng.random((40, 2, 3)) < 0.5).astype(np.float32), reward=rng.normal(size=40).astype(np.float32))
    mask = rng.random(40) < 0.7

    @jax.jit
    def add_and_sample(state, key):
        state = replay_add(state, rows, mask)
        return state, replay_sample(state, key, 32)

    key = jax.random.PRNGKey(3)
    (s_plain, b_plain), (s_narrow, b_narrow) = add_and_sample(plain, key), add_and_sample(narrow, key)
    assert b_narrow["obs"].dtype == jnp.float32          # handed back in the example's dtype
    for k in rows:
        np.testing.assert_array_equal(b_narrow[k], b_plain[k])
    np.testing.assert_array_equal(s_narrow.data["obs"][: int(s_narrow.size)], rows["obs"][mask])
    # the narrow buffer vmaps like any other (its dtypes are static)
    stacked = jax.vmap(lambda k: replay_init(example, 8, store_as={"obs": "uint8"}))(jax.random.split(key, 2))
    assert stacked.data["obs"].shape == (2, 8, 2, 3) and stacked.widen == (("obs", "float32"),)
    with pytest.raises(ValueError, match="store_as keys"):
        replay_init(example, 8, store_as={"next_obs": jnp.uint8})
