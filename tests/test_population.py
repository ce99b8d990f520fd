import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jerl import population as pop


def individual(seed):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return {"dense": {"w": jax.random.normal(k1, (3, 2)), "b": jax.random.normal(k2, (2,))},
            "scale": jnp.asarray(float(seed))}


def assert_tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_stack_unstack_round_trip():
    trees = [individual(s) for s in range(4)]
    stacked = pop.stack(trees)
    assert pop.size(stacked) == 4 and stacked["dense"]["w"].shape == (4, 3, 2)
    for a, b in zip(pop.unstack(stacked), trees):
        assert_tree_equal(a, b)
    assert_tree_equal(pop.take(stacked, 2), trees[2])
    with pytest.raises(ValueError):
        pop.stack([])
    with pytest.raises(ValueError):
        pop.size({"a": jnp.zeros((3, 1)), "b": jnp.zeros((4,))})


def test_put_take_with_traced_index():
    stacked = pop.stack([individual(s) for s in range(4)])
    new = individual(9)

    @jax.jit
    def swap(tree, i, value):
        return pop.put(tree, i, value), pop.take(tree, i)

    out, old = swap(stacked, jnp.int32(1), new)
    assert_tree_equal(old, individual(1))
    assert_tree_equal(pop.take(out, 1), new)
    for i in (0, 2, 3):
        assert_tree_equal(pop.take(out, i), individual(i))
    assert_tree_equal(pop.take(stacked, 1), individual(1))  # functional: input untouched


def test_flatten_round_trips():
    trees = [individual(s) for s in range(3)]
    vec, unravel = pop.flatten(trees[0])
    assert vec.shape == (3 * 2 + 2 + 1,)
    assert_tree_equal(unravel(vec), trees[0])
    mat = pop.flatten_population(pop.stack(trees))
    assert mat.shape == (3, 9)
    for i, t in enumerate(trees):
        np.testing.assert_array_equal(mat[i], pop.flatten(t)[0])
    assert_tree_equal(pop.unflatten_population(mat, unravel), pop.stack(trees))


def test_blend_known_numbers():
    a = {"x": jnp.array([1.0, 2.0]), "y": jnp.array(10.0)}
    b = {"x": jnp.array([3.0, 6.0]), "y": jnp.array(0.0)}
    out = pop.blend(a, b, 0.25)
    np.testing.assert_allclose(out["x"], [2.5, 5.0])
    np.testing.assert_allclose(out["y"], 2.5)
    out = jax.jit(pop.blend)(a, b, jnp.float32(1.0))
    assert_tree_equal(out, a)
