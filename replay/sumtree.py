"""A numpy sum tree (with a max tree beside it) for prioritized sampling.

Leaves live at ``[size, 2 size)`` of a flat array, ``size`` being the capacity rounded
up to a power of two; node ``i`` has children ``2i`` and ``2i + 1`` and the root is
node 1. Every inner node is recomputed from its two children (never adjusted by a
delta), so the sums carry no drift however many updates they see.

Batched operations loop over the ``log2(size)`` tree levels, never over the items:
:meth:`SumTree.update_many` and :meth:`SumTree.find_prefix_sums` cost
``O(batch log n)`` in a handful of numpy calls per level.
"""

from __future__ import annotations

import time

import numpy as np

#: update_many walks up from each leaf in turn for at most this many leaves (its vectorised
#: levels cost more for a few; `sag bench replay` times batches of 8 and of 256)
LOOP_MAX = 40


class SumTree:
    """Sums and maxima of ``capacity`` non-negative leaf values.

    Usage::

        tree = SumTree(4)
        tree.update_many([0, 1, 2], [1.0, 2.0, 1.0])
        idxs = tree.find_prefix_sums(rng.random(32) * tree.total)  # draws leaf i w.p. v_i / total
    """

    def __init__(self, capacity: int) -> None:
        if not isinstance(capacity, (int, np.integer)) or capacity < 1:
            raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")
        self._capacity = int(capacity)
        self._size = 1 << max(0, (self._capacity - 1).bit_length())
        self._depth = self._size.bit_length() - 1
        self._sum = np.zeros(2 * self._size, dtype=np.float64)
        self._max = np.zeros(2 * self._size, dtype=np.float64)
        # Python-float views of the same memory: fast scalar reads and writes.
        self._sum_mv = memoryview(self._sum)
        self._max_mv = memoryview(self._max)

    @property
    def capacity(self) -> int:
        return self._capacity

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return self._sum_mv[1]

    @property
    def max(self) -> float:
        """Largest leaf (0 when empty)."""
        return self._max_mv[1]

    def __len__(self) -> int:
        return self._capacity

    def get(self, idx: int) -> float:
        """Value of leaf ``idx``."""
        self._check_index(idx)
        return self._sum_mv[idx + self._size]

    def values(self, idxs: np.ndarray | list[int] | None = None) -> np.ndarray:
        """Leaf values at ``idxs`` (all leaves when None), as a new array."""
        leaves = self._sum[self._size : self._size + self._capacity]
        if idxs is None:
            return leaves.copy()
        return leaves[self._check_indices(idxs)]

    def update(self, idx: int, value: float) -> None:
        """Set leaf ``idx`` to ``value`` in O(log n)."""
        self._check_index(idx)
        value = float(value)
        if not (value >= 0.0 and value < float("inf")):
            raise ValueError(f"sum-tree values must be finite and >= 0, got {value}")
        self._set(idx, value)

    def _set(self, idx: int, value: float) -> None:
        """:meth:`update` of a checked index and value."""
        s, m = self._sum_mv, self._max_mv
        i = idx + self._size
        s[i] = value
        m[i] = value
        j = i >> 1
        while j:
            s[j] = s[2 * j] + s[2 * j + 1]
            j >>= 1
        i >>= 1
        while i:  # ancestors keep their max once one node's max is unchanged
            ml, mr = m[2 * i], m[2 * i + 1]
            best = ml if ml >= mr else mr
            if m[i] == best:
                break
            m[i] = best
            i >>= 1

    def update_many(self, idxs: np.ndarray | list[int], values: np.ndarray | list[float]) -> None:
        """Set leaves ``idxs`` to ``values``; for a repeated index the last value wins."""
        idxs = self._check_indices(idxs)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != idxs.shape:
            raise ValueError(f"update_many: {idxs.size} indices but {values.size} values")
        if idxs.size == 0:
            return
        if not np.all(np.isfinite(values) & (values >= 0)):
            raise ValueError("sum-tree values must be finite and >= 0")
        if idxs.size <= LOOP_MAX:  # a few leaves: one walk up each costs less than the vectorised levels
            for i, v in zip(idxs.tolist(), values.tolist()):
                self._set(i, v)  # in order: for a repeated index the last value wins
            return
        # Keep the last occurrence of each index (fancy assignment order is unspecified).
        rev = idxs[::-1]
        uniq, first = np.unique(rev, return_index=True)
        nodes = uniq + self._size
        self._sum[nodes] = values[::-1][first]
        self._max[nodes] = self._sum[nodes]
        for _ in range(self._depth):
            nodes = nodes >> 1
            if nodes.size > 1:  # nodes stay sorted: drop neighbours that are equal
                keep = np.empty(nodes.size, dtype=bool)
                keep[0] = True
                np.not_equal(nodes[1:], nodes[:-1], out=keep[1:])
                nodes = nodes[keep]
            left = 2 * nodes
            self._sum[nodes] = self._sum[left] + self._sum[left + 1]
            self._max[nodes] = np.maximum(self._max[left], self._max[left + 1])

    def find_prefix_sums(self, values: np.ndarray | list[float]) -> np.ndarray:
        """For each v, the leaf i with ``sum(leaves[:i]) <= v < sum(leaves[:i + 1])``.

        Values are clamped into ``[0, total)`` in effect: a descent never enters a
        subtree whose sum is 0, so while ``total > 0`` the result is always a leaf with a
        positive value (rounding cannot pick an empty or padding leaf).
        """
        v = np.array(values, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)):
            raise ValueError("find_prefix_sums: values must be finite")
        idx = np.ones(v.size, dtype=np.int64)
        tree = self._sum
        for _ in range(self._depth):
            left = 2 * idx
            left_sum = tree[left]
            go_right = (v >= left_sum) & (tree[left + 1] > 0)
            go_right |= left_sum <= 0  # an empty left subtree is never chosen
            v = np.where(go_right, v - left_sum, v)
            idx = left + go_right
        return idx - self._size

    def _check_index(self, idx: int) -> None:
        if not 0 <= idx < self._capacity:
            raise IndexError(f"sum-tree index {idx} out of range [0, {self._capacity})")

    def _check_indices(self, idxs: np.ndarray | list[int]) -> np.ndarray:
        arr = np.asarray(idxs, dtype=np.int64).reshape(-1)
        if arr.size and (arr.min() < 0 or arr.max() >= self._capacity):
            raise IndexError(f"sum-tree indices out of range [0, {self._capacity})")
        return arr


def bench_sumtree(n: int = 10**6, ops: int = 200_000, batch: int = 256, seed: int = 0) -> dict[str, float]:
    """Measure a ``SumTree(n)`` in-process: updates/s (single and batched) and samples/s.

    Args:
        n: capacity (filled with random priorities first).
        ops: number of leaf updates and of samples in each timed phase (the single-update
            phase runs ``ops // 10`` of them: it is the slow path).
        batch: batch size of ``update_many`` and ``find_prefix_sums``.
        seed: seed of the random indices and values.

    Returns:
        ``{"n", "batch", "single_updates_per_s", "batched_updates_per_s",
        "batch8_updates_per_s", "batch8_vectorised_updates_per_s", "samples_per_s"}`` (batches
        of 8 as :meth:`SumTree.update_many` takes them, and forced through its vectorised path).
    """
    rng = np.random.default_rng(seed)
    tree = SumTree(n)
    tree.update_many(np.arange(n), rng.random(n))
    idxs = rng.integers(0, n, ops)
    vals = rng.random(ops)

    singles = max(1, ops // 10)
    t0 = time.perf_counter()
    for i, p in zip(idxs[:singles].tolist(), vals[:singles].tolist()):
        tree.update(i, p)
    single = singles / (time.perf_counter() - t0)

    t0 = time.perf_counter()
    for s in range(0, ops, batch):
        tree.update_many(idxs[s : s + batch], vals[s : s + batch])
    batched = ops / (time.perf_counter() - t0)

    small = {}  # batches of 8, as replay's ingest takes them when it keeps up: walked, and vectorised
    global LOOP_MAX
    keep = LOOP_MAX
    try:
        for name, loop_max in (("walked", keep), ("vectorised", 0)):
            LOOP_MAX = loop_max
            t0 = time.perf_counter()
            for s in range(0, singles, 8):
                tree.update_many(idxs[s : s + 8], vals[s : s + 8])
            small[name] = singles / (time.perf_counter() - t0)
    finally:
        LOOP_MAX = keep

    draws = rng.random(ops)
    t0 = time.perf_counter()
    for s in range(0, ops, batch):
        tree.find_prefix_sums(draws[s : s + batch] * tree.total)
    samples = ops / (time.perf_counter() - t0)
    return {
        "n": float(n),
        "batch": float(batch),
        "single_updates_per_s": single,
        "batched_updates_per_s": batched,
        "batch8_updates_per_s": small["walked"],
        "batch8_vectorised_updates_per_s": small["vectorised"],
        "samples_per_s": samples,
    }
