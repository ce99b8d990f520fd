import jax
import jax.numpy as jnp
import numpy as np

from jerl import population as pop


def individual(seed):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return {"dense": {"w": jax.random.normal(k1, (3, 2)), "b": jax.random.normal(k2, (2,))},
            "scale": jnp.asarray(float(seed))}


def assert_tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_flatten_round_trips_and_rows_of_a_population_unravel_with_one_function():
    trees = [individual(s) for s in range(3)]
    vec, unravel = pop.flatten(trees[0])
    assert vec.shape == (3 * 2 + 2 + 1,)
    assert_tree_equal(unravel(vec), trees[0])
    # The leaves in ravel_pytree's order (dict keys sorted): dense.b, dense.w (C order), scale.
    t = trees[1]
    want = np.concatenate([np.asarray(t["dense"]["b"]), np.asarray(t["dense"]["w"]).reshape(-1), [1.0]])
    np.testing.assert_array_equal(pop.flatten(t)[0], want)
    mat = jnp.stack([pop.flatten(t)[0] for t in trees])          # the EAs' [N, D] matrix
    for i, t in enumerate(trees):
        assert_tree_equal(jax.vmap(unravel)(mat)["dense"]["w"][i], t["dense"]["w"])


def test_blend_known_numbers():
    a = {"x": jnp.array([1.0, 2.0]), "y": jnp.array(10.0)}
    b = {"x": jnp.array([3.0, 6.0]), "y": jnp.array(0.0)}
    out = pop.blend(a, b, 0.25)
    np.testing.assert_allclose(out["x"], [2.5, 5.0])
    np.testing.assert_allclose(out["y"], 2.5)
    out = jax.jit(pop.blend)(a, b, jnp.float32(1.0))
    assert_tree_equal(out, a)
