"""Device-resident uniform replay ring buffer, usable under jit and vmap.

Hand-written because ERL stores a variable number of valid rows per
generation (episodes end at different steps), i.e. a masked add, which library
buffers such as flashbax don't offer.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayState:
    data: Any  # pytree of arrays, each [capacity, ...]
    position: jax.Array  # int32: next row to write
    size: jax.Array  # int32: rows filled, <= capacity
    # (key, dtype name) of the fields stored narrower than they are sampled (static: part of the tree's shape)
    widen: tuple = struct.field(pytree_node=False, default=())


def _capacity(state: ReplayState) -> int:
    return jax.tree.leaves(state.data)[0].shape[0]


def replay_init(example: Any, capacity: int, store_as: dict | None = None) -> ReplayState:
    """An empty buffer of ``capacity`` rows shaped like ``example``.

    ``store_as`` ({key: dtype}, ``example`` a dict) keeps those fields in a narrower dtype and gives them back
    in the example's on sampling: for values the narrow type holds exactly (MinAtar's 0/1 observation planes as
    uint8 take a quarter of the memory; a 1M-row buffer of them is 0.8 GB instead of 3.2 GB per seed).
    """
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    store_as = dict(store_as or {})
    if store_as and not (isinstance(example, dict) and set(store_as) <= set(example)):
        raise ValueError(f"store_as keys {sorted(store_as)} must be keys of the example dict")
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example)
    widen = []
    for k, dtype in sorted(store_as.items()):
        if jnp.dtype(dtype) != data[k].dtype:
            widen.append((k, data[k].dtype.name))
            data[k] = jnp.zeros(data[k].shape, dtype)
    return ReplayState(data=data, position=jnp.zeros((), jnp.int32),
                       size=jnp.zeros((), jnp.int32), widen=tuple(widen))


def replay_add(state: ReplayState, rows: Any, mask: jax.Array) -> ReplayState:
    """Write the rows whose mask is True, in order, contiguously from `position`."""
    capacity = _capacity(state)
    n = {x.shape[0] for x in jax.tree.leaves(rows)}
    if len(n) != 1:
        raise ValueError(f"all leaves of rows need the same leading axis N, got {sorted(n)}")
    (n,) = n
    if n > capacity:
        # Beyond this, one add could write a slot twice and the scatter order
        # would decide which row survives.
        raise ValueError(f"rows N ({n}) must not exceed the buffer capacity ({capacity})")
    mask = jnp.asarray(mask, bool)
    if mask.shape != (n,):
        raise ValueError(f"mask must have shape ({n},), got {mask.shape}")
    offset = jnp.cumsum(mask, dtype=jnp.int32) - 1
    # Masked-out rows get an out-of-range index, which mode="drop" discards.
    idx = jnp.where(mask, (state.position + offset) % capacity, capacity)
    data = jax.tree.map(lambda d, r: d.at[idx].set(r.astype(d.dtype), mode="drop"),
                        state.data, rows)
    count = jnp.sum(mask, dtype=jnp.int32)
    return state.replace(data=data, position=(state.position + count) % capacity,
                         size=jnp.minimum(state.size + count, capacity))


@jax.named_scope("replay_sample")
def replay_sample(state: ReplayState, key: jax.Array, batch_size: int) -> Any:
    """Uniform draw (with replacement) over the filled rows [0, size).

    An empty buffer returns copies of row 0 (zeros) rather than failing, since
    emptiness is only known at run time.
    """
    capacity = _capacity(state)
    if batch_size > capacity:
        raise ValueError(
            f"batch_size ({batch_size}) must not exceed the buffer capacity ({capacity})")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    batch = jax.tree.map(lambda d: d[idx], state.data)
    if state.widen:
        batch = {**batch, **{k: batch[k].astype(dtype) for k, dtype in state.widen}}
    return batch
