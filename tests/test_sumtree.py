"""SumTree against a brute-force numpy model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from replay.sumtree import SumTree, bench_sumtree


def _reference_find(leaves: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.cumsum(leaves), values, side="right")


@pytest.mark.parametrize("capacity", [1, 2, 5, 8, 1000])
def test_update_total_max_and_find_match_brute_force(capacity: int) -> None:
    rng = np.random.default_rng(capacity)
    tree, ref = SumTree(capacity), np.zeros(capacity)
    for _ in range(200):
        i, p = int(rng.integers(capacity)), float(rng.random() * 10)
        tree.update(i, p)
        ref[i] = p
    idxs = rng.integers(0, capacity, 300)
    vals = rng.random(300)
    tree.update_many(idxs, vals)
    for i, v in zip(idxs, vals):
        ref[i] = v
    np.testing.assert_array_equal(tree.values(), ref)
    assert tree.total == pytest.approx(ref.sum(), rel=1e-12)
    assert tree.max == ref.max()
    draws = rng.random(5000) * tree.total * 0.999999
    np.testing.assert_array_equal(tree.find_prefix_sums(draws), _reference_find(ref, draws))


def test_update_many_last_value_wins_for_repeated_indices() -> None:
    tree = SumTree(4)
    tree.update_many([1, 2, 1, 1, 3], [5.0, 1.0, 7.0, 2.0, 4.0])
    np.testing.assert_array_equal(tree.values(), [0.0, 2.0, 1.0, 4.0])
    assert tree.total == 7.0 and tree.max == 4.0


@pytest.mark.parametrize("k", [1, 7, 40, 41, 300])
def test_update_many_walked_and_vectorised_build_the_same_tree(k: int) -> None:
    """update_many walks up from each leaf for a few (replay's ingest batches) and goes level by
    level for many: both give exactly the nodes that update() one by one gives."""
    from replay import sumtree

    rng = np.random.default_rng(k)
    idxs = rng.integers(0, 50, k)  # repeats: the last value wins in every path
    vals = rng.random(k) * 3
    trees = {}
    for name, loop_max in (("walked", 10**6), ("vectorised", 0)):
        trees[name] = SumTree(50)
        trees[name].update_many(np.arange(50), np.ones(50))
        old = sumtree.LOOP_MAX
        sumtree.LOOP_MAX = loop_max
        try:
            trees[name].update_many(idxs, vals)
        finally:
            sumtree.LOOP_MAX = old
    one = SumTree(50)
    one.update_many(np.arange(50), np.ones(50))
    for i, v in zip(idxs.tolist(), vals.tolist()):
        one.update(i, v)
    for t in trees.values():
        np.testing.assert_array_equal(t._sum, one._sum)
        np.testing.assert_array_equal(t._max, one._max)
    assert (k <= sumtree.LOOP_MAX) == (k in (1, 7, 40))  # the default takes the walk for these


def test_zero_and_padding_leaves_are_never_found() -> None:
    tree = SumTree(6)  # 8 leaves, 2 of them padding
    tree.update_many([0, 1, 2, 3, 4, 5], [0.0, 1e-3, 0.0, 2.0, 0.0, 1.0])
    edges = np.array([0.0, 1e-3, 2.001, tree.total, tree.total * 2, -1.0])
    found = tree.find_prefix_sums(np.concatenate([edges, np.linspace(0, tree.total, 999)]))
    assert set(found.tolist()) <= {1, 3, 5}
    assert found[3] == 5 and found[4] == 5  # v >= total clamps to the last positive leaf


def test_max_follows_decreases() -> None:
    tree = SumTree(3)
    tree.update_many([0, 1, 2], [3.0, 9.0, 1.0])
    tree.update(1, 0.5)
    assert tree.max == 3.0
    tree.update_many([0], [0.0])
    assert tree.max == 1.0


def test_invalid_input_is_refused() -> None:
    tree = SumTree(4)
    with pytest.raises(ValueError):
        SumTree(0)
    with pytest.raises(IndexError):
        tree.update(4, 1.0)
    with pytest.raises(ValueError):
        tree.update(0, -1.0)
    with pytest.raises(ValueError):
        tree.update(0, float("nan"))
    with pytest.raises(IndexError):
        tree.update_many([0, -1], [1.0, 1.0])
    with pytest.raises(ValueError):
        tree.update_many([0, 1], [1.0])
    with pytest.raises(ValueError):
        tree.find_prefix_sums([float("inf")])


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.lists(st.tuples(st.integers(0, 10**6), st.floats(0, 100)), min_size=1, max_size=60))
def test_random_sequences_match_the_model(capacity: int, ops: list[tuple[int, float]]) -> None:
    tree, ref = SumTree(capacity), np.zeros(capacity)
    for n, (i, p) in enumerate(ops):
        i %= capacity
        if n % 2:
            tree.update(i, p)
        else:
            tree.update_many([i], [p])
        ref[i] = p
    assert tree.total == pytest.approx(ref.sum(), rel=1e-9, abs=1e-12)
    assert tree.max == ref.max()
    if ref.sum() > 0:
        draws = np.linspace(0, ref.sum(), 50, endpoint=False)
        found = tree.find_prefix_sums(draws)
        assert np.all(ref[found] > 0)


def test_bench_reports_positive_rates_on_a_consistent_tree() -> None:
    out = bench_sumtree(n=10_000, ops=5_000, batch=128, seed=1)
    for key in ("single_updates_per_s", "batched_updates_per_s", "samples_per_s"):
        assert out[key] > 0
    assert out["n"] == 10_000
