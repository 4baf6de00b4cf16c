"""Functional prioritized replay: sizes, dtypes, wrap-around, priorities, sampling statistics."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hclm_jax.algorithms.replay import PrioritizedBufferState, make_prioritized_buffer

EXAMPLE = {
    "rgb": jnp.zeros((4, 2, 3), jnp.uint8),
    "height": jnp.zeros((4, 2), jnp.float16),
    "action": jnp.zeros((3,), jnp.int32),
    "reward": jnp.zeros((), jnp.float32),
}


def _items(values):
    """Items whose every field encodes its id (so slots can be read back)."""
    values = np.asarray(values)
    n = len(values)
    return {
        "rgb": jnp.asarray(np.broadcast_to(values[:, None, None, None], (n, 4, 2, 3)).astype(np.uint8)),
        "height": jnp.asarray(np.broadcast_to(values[:, None, None], (n, 4, 2)).astype(np.float16)),
        "action": jnp.asarray(np.broadcast_to(values[:, None], (n, 3)).astype(np.int32)),
        "reward": jnp.asarray(values.astype(np.float32)),
    }


def _jit(buf):
    """The buffer with jitted functions (faster on CPU than op-by-op dispatch)."""
    return buf._replace(init=jax.jit(buf.init), add=jax.jit(buf.add), sample=jax.jit(buf.sample),
                        update_priorities=jax.jit(buf.update_priorities),
                        can_sample=jax.jit(buf.can_sample))


def _make(*args, **kw):
    return _jit(make_prioritized_buffer(*args, **kw))


def _buffer(max_size=5, batch=4, alpha=1.0, beta=1.0, **kw):
    return _make(max_size, batch, alpha, beta, EXAMPLE, **kw)


def test_bad_sizes_raise_clear_errors():
    with pytest.raises(ValueError, match="max_size"):
        _buffer(max_size=0)
    with pytest.raises(ValueError, match="sample_batch_size"):
        _buffer(batch=0)
    with pytest.raises(ValueError, match="sample_batch_size"):
        _buffer(batch=2.5)
    with pytest.raises(ValueError, match="alpha"):
        _buffer(alpha=-0.1)
    with pytest.raises(ValueError, match="beta"):
        _buffer(beta=float("nan"))
    with pytest.raises(ValueError, match="min_size"):
        _buffer(max_size=5, min_size=6)
    with pytest.raises(ValueError, match="no array leaves"):
        make_prioritized_buffer(5, 2, 0.6, 0.4, {})
    with pytest.raises(ValueError, match="arrays"):
        make_prioritized_buffer(5, 2, 0.6, 0.4, {"x": 3})


def test_add_checks_shapes_dtypes_and_structure_when_traced():
    buf = _buffer()
    state = buf.init()
    add = jax.jit(buf.add)
    bad_shape = {**_items([1, 2]), "rgb": jnp.zeros((2, 4, 3, 3), jnp.uint8)}
    with pytest.raises(ValueError, match="leading batch axis"):
        add(state, bad_shape)
    bad_dtype = {**_items([1, 2]), "height": jnp.zeros((2, 4, 2), jnp.float32)}
    with pytest.raises(ValueError, match="float16"):
        add(state, bad_dtype)
    unbatched = jax.tree_util.tree_map(lambda x: x[0], _items([1]))
    with pytest.raises(ValueError, match="leading batch axis"):
        add(state, unbatched)
    with pytest.raises(ValueError, match="structure"):
        add(state, {"rgb": _items([1])["rgb"]})
    with pytest.raises(ValueError, match="batch of 6"):
        add(state, _items(range(6)))


def test_dtypes_preserved_and_wrap_around():
    buf = _buffer(max_size=5, batch=3)
    add = jax.jit(buf.add)
    state = buf.init()
    assert state.storage["rgb"].dtype == jnp.uint8 and state.storage["rgb"].shape == (5, 4, 2, 3)
    assert state.storage["height"].dtype == jnp.float16
    assert state.priorities.dtype == jnp.float32
    assert not bool(buf.can_sample(state))
    state = add(state, _items([1, 2, 3]))
    assert (int(state.size), int(state.insert_index)) == (3, 3)
    assert bool(buf.can_sample(state))
    state = add(state, _items([4, 5, 6, 7]))  # overflows: 6, 7 overwrite slots 0, 1
    assert (int(state.size), int(state.insert_index)) == (5, 2)
    np.testing.assert_array_equal(state.storage["reward"], [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(state.storage["rgb"][:, 0, 0, 0], [6, 7, 3, 4, 5])
    assert state.storage["height"].dtype == jnp.float16
    sample = jax.jit(buf.sample)(state, jax.random.key(0))
    assert sample.items["rgb"].dtype == jnp.uint8 and sample.items["rgb"].shape == (3, 4, 2, 3)
    assert sample.items["height"].dtype == jnp.float16
    # Each sampled item is the one stored at its index.
    np.testing.assert_array_equal(sample.items["reward"], state.storage["reward"][sample.indices])


def test_new_items_get_max_priority_and_priorities_update():
    buf = _buffer(max_size=6, batch=2, priority_eps=0.0)
    state = buf.add(buf.init(), _items([0, 1, 2]))
    np.testing.assert_array_equal(state.priorities, [1, 1, 1, 0, 0, 0])
    state = jax.jit(buf.update_priorities)(state, jnp.array([0, 2]), jnp.array([3.0, 0.5]))
    np.testing.assert_allclose(state.priorities, [3.0, 1.0, 0.5, 0, 0, 0])
    assert float(state.max_priority) == 3.0
    state = buf.add(state, _items([3]))
    np.testing.assert_allclose(state.priorities, [3.0, 1.0, 0.5, 3.0, 0, 0])
    # Lower priorities later do not lower the maximum given to new items.
    state = buf.update_priorities(state, jnp.array([0, 3]), jnp.array([0.1, 0.1]))
    state = buf.add(state, _items([4]))
    assert float(state.priorities[4]) == 3.0
    eps_buf = _buffer(max_size=6, batch=2, priority_eps=0.01)
    s = eps_buf.add(eps_buf.init(), _items([0]))
    s = eps_buf.update_priorities(s, jnp.array([0]), jnp.array([0.0]))
    assert float(s.priorities[0]) == pytest.approx(0.01)


def _frequencies(buf, state, n_draws, key):
    keys = jax.random.split(key, n_draws // buf.sample_batch_size)
    indices = jax.jit(jax.vmap(lambda k: buf.sample(state, k).indices))(keys)
    return np.bincount(np.asarray(indices).ravel(), minlength=buf.max_size)


@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_sampling_frequencies_match_priorities(alpha):
    priorities = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 10.0])
    buf = _make(8, 1000, alpha, 0.4, EXAMPLE, priority_eps=0.0)
    state = buf.add(buf.init(), _items(range(6)))  # slots 6, 7 stay empty
    state = buf.update_priorities(state, jnp.arange(6), jnp.asarray(priorities))
    counts = _frequencies(buf, state, 40_000, jax.random.key(1))
    assert counts[4] == 0 and counts[6] == 0 and counts[7] == 0  # zero priority, empty slots
    p = priorities**alpha * (priorities > 0)
    p = p / p.sum()
    nonzero = p > 0
    expected = counts.sum() * p[nonzero]
    chi2 = float(np.sum((counts[:6][nonzero] - expected) ** 2 / expected))
    assert chi2 < 18.47, (chi2, counts)  # chi-square, 4 degrees of freedom, p = 0.999


def test_importance_weights_by_hand():
    priorities = jnp.array([1.0, 2.0, 3.0, 4.0])
    beta = 0.5
    buf = _make(4, 64, 1.0, beta, EXAMPLE, priority_eps=0.0)
    state = buf.update_priorities(buf.add(buf.init(), _items(range(4))), jnp.arange(4), priorities)
    sample = buf.sample(state, jax.random.key(3))
    probs = np.array([0.1, 0.2, 0.3, 0.4])
    w = (4 * probs) ** -beta
    w = w / w.max()  # = [1, 0.7071, 0.5774, 0.5]
    idx = np.asarray(sample.indices)
    np.testing.assert_allclose(sample.probabilities, probs[idx], rtol=1e-6)
    np.testing.assert_allclose(sample.weights, w[idx], rtol=1e-5)
    assert len(set(idx.tolist())) == 4
    # A traced beta overrides the construction value (for annealing).
    s1 = jax.jit(buf.sample)(state, jax.random.key(3), jnp.float32(1.0))
    np.testing.assert_allclose(s1.weights, (0.1 / probs[np.asarray(s1.indices)]), rtol=1e-5)


def test_alpha_zero_is_uniform_over_stored_items():
    buf = _make(6, 500, 0.0, 1.0, EXAMPLE, priority_eps=0.0)
    state = buf.add(buf.init(), _items(range(3)))
    state = buf.update_priorities(state, jnp.arange(3), jnp.array([0.1, 1.0, 100.0]))
    sample = buf.sample(state, jax.random.key(0))
    assert int(sample.indices.max()) <= 2
    np.testing.assert_allclose(sample.weights, 1.0)
    np.testing.assert_allclose(sample.probabilities, 1.0 / 3.0, rtol=1e-6)


def test_runs_inside_scan_without_python_state():
    buf = _buffer(max_size=4, batch=2)

    def body(state, x):
        state = buf.add(state, _items_traced(x))
        s = buf.sample(state, jax.random.fold_in(jax.random.key(0), x))
        state = buf.update_priorities(state, s.indices, jnp.full((2,), x, jnp.float32))
        return state, s.indices

    state, _ = jax.jit(lambda s: jax.lax.scan(body, s, jnp.arange(1, 7)))(buf.init())
    assert isinstance(state, PrioritizedBufferState)
    assert (int(state.size), int(state.insert_index)) == (4, 2)
    np.testing.assert_array_equal(state.storage["reward"], [5, 6, 3, 4])
    assert float(state.max_priority) == pytest.approx(6.0)


def _items_traced(x):
    return {
        "rgb": jnp.full((1, 4, 2, 3), x, jnp.uint8),
        "height": jnp.full((1, 4, 2), x, jnp.float16),
        "action": jnp.full((1, 3), x, jnp.int32),
        "reward": jnp.full((1,), x, jnp.float32),
    }
