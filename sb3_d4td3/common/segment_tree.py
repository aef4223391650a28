"""Vectorised sum and min segment trees for proportional prioritized replay (Schaul et al., 2016).

A tree over ``size`` leaves is one float64 array of length ``2 * capacity`` (``capacity`` = ``size`` rounded up
to a power of two): node 1 is the root, node ``i`` has children ``2i`` and ``2i + 1``, leaf ``j`` is node
``capacity + j``. Unused leaves hold the operation's neutral element (0 for sums, +inf for minima).
Batched updates and searches walk all ``log2(capacity)`` levels at once for the whole batch: no Python loop
over items. Every internal node is recomputed from its two children, so sums never drift.
"""

from __future__ import annotations

import numpy as np


def last_occurrences(indices: np.ndarray) -> np.ndarray:
    """Positions of the last occurrence of each distinct value of ``indices`` (sorted by value).

    :param indices: 1-D integer array, possibly with repeated values
    :return: positions into ``indices``, one per distinct value
    """
    _, first_in_reversed = np.unique(indices[::-1], return_index=True)
    return indices.size - 1 - first_in_reversed


class SegmentTree:
    """A complete binary tree whose internal nodes hold ``operation`` of their children.

    :param size: number of leaves (>= 1)
    :param operation: a binary NumPy ufunc, associative and commutative (``np.add``, ``np.minimum``)
    :param neutral: the operation's neutral element, the value of unused leaves
    """

    def __init__(self, size: int, operation: np.ufunc, neutral: float) -> None:
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"size must be an integer >= 1, got {size!r}")
        self.size = int(size)
        self.capacity = 1 << (self.size - 1).bit_length()
        self.depth = self.capacity.bit_length() - 1  # levels below the root
        self.operation = operation
        self.neutral = float(neutral)
        self.tree = np.full(2 * self.capacity, self.neutral, dtype=np.float64)
        self._shifts = np.arange(1, self.depth + 1, dtype=np.int64)[:, None]

    def reset(self) -> None:
        """Set every leaf (and so every node) back to the neutral element."""
        self.tree.fill(self.neutral)

    def __getitem__(self, indices: np.ndarray | int) -> np.ndarray | float:
        """Leaf values at ``indices``."""
        return self.tree[self.capacity + np.asarray(indices)]

    def leaves(self) -> np.ndarray:
        """A copy of the ``size`` leaf values."""
        return self.tree[self.capacity : self.capacity + self.size].copy()

    def _check_indices(self, indices: np.ndarray) -> None:
        if indices.size and (indices.min() < 0 or indices.max() >= self.size):
            raise ValueError(f"indices must be in [0, {self.size}), got values in [{indices.min()}, {indices.max()}]")

    def update(self, indices: np.ndarray, values: np.ndarray | float, unique: bool = False) -> None:
        """Set leaves ``indices`` to ``values`` and refresh their ancestors.

        :param indices: 1-D integer leaf indices; with repeats the last write wins, as in a Python loop
        :param values: one value per index (or a scalar)
        :param unique: promise that ``indices`` has no repeats (skips the de-duplication sort)
        """
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        values = np.asarray(values, dtype=np.float64)
        if values.size != 1 and values.size != indices.size:
            raise ValueError(f"values must be a scalar or have one value per index ({indices.size}), got {values.shape}")
        values = np.broadcast_to(values.reshape(-1), indices.shape)
        self._check_indices(indices)
        if not unique and indices.size > 1:
            keep = last_occurrences(indices)
            indices, values = indices[keep], values[keep]
        tree = self.tree
        leaves = indices + self.capacity
        tree[leaves] = values
        # Levels wider than the batch: refresh the batch's ancestors, the whole batch climbing one level per step.
        # Narrower levels (near the root) are recomputed whole with slices, which is cheaper and gives the same values.
        narrow = min(max(indices.size, 1).bit_length(), self.depth)  # levels 0 .. narrow - 1 have < 2 * batch nodes
        parents = leaves >> self._shifts[: self.depth - narrow]
        lefts = parents << 1
        rights = lefts | 1
        operation = self.operation
        for parent, left, right in zip(parents, lefts, rights, strict=True):  # a repeated parent gets the same value
            tree[parent] = operation(tree[left], tree[right])
        for level in range(narrow - 1, -1, -1):
            first, last = 1 << level, 2 << level  # nodes of this level; their children are 2 * first .. 2 * last - 1
            tree[first:last] = operation(tree[2 * first : 2 * last : 2], tree[2 * first + 1 : 2 * last : 2])

    def update_range(self, start: int, values: np.ndarray) -> None:
        """Set the contiguous leaves ``start .. start + len(values) - 1`` (faster than :meth:`update`).

        :param start: first leaf index
        :param values: 1-D values
        """
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if start < 0 or start + values.size > self.size:
            raise ValueError(f"leaf range [{start}, {start + values.size}) is outside [0, {self.size})")
        if values.size == 0:
            return
        tree = self.tree
        lo = start + self.capacity
        hi = lo + values.size  # exclusive
        tree[lo:hi] = values
        for _ in range(self.depth):
            lo, hi = lo >> 1, ((hi - 1) >> 1) + 1
            tree[lo:hi] = self.operation(tree[2 * lo : 2 * hi : 2], tree[2 * lo + 1 : 2 * hi : 2])

    def reduce(self) -> float:
        """The operation over all leaves (the root)."""
        return float(self.tree[1])


class SumSegmentTree(SegmentTree):
    """Sum tree: total mass and batched prefix-sum search.

    :param size: number of leaves (>= 1)
    """

    def __init__(self, size: int) -> None:
        super().__init__(size, np.add, 0.0)

    def total(self) -> float:
        """Sum of all leaves."""
        return self.reduce()

    def find_prefixsum_idx(self, prefix_sums: np.ndarray) -> np.ndarray:
        """For each mass ``m``, the leaf ``i`` with ``sum(leaves[:i]) <= m < sum(leaves[:i + 1])``.

        Equivalent to ``np.searchsorted(np.cumsum(leaves), m, side="right")``: leaves of zero mass are never
        returned for ``0 <= m < total``. Masses at or above the total land on the last leaves; callers clip.

        :param prefix_sums: 1-D masses, each in ``[0, total)``
        :return: int64 leaf indices, one per mass
        """
        mass = np.array(prefix_sums, dtype=np.float64).reshape(-1)
        nodes = np.ones(mass.shape, dtype=np.int64)
        tree = self.tree
        for _ in range(self.depth):
            nodes <<= 1  # left child
            left_mass = tree[nodes]
            go_right = mass >= left_mass
            mass -= left_mass * go_right
            nodes += go_right
        return nodes - self.capacity


class MinSegmentTree(SegmentTree):
    """Min tree: the smallest leaf (unused leaves are +inf).

    :param size: number of leaves (>= 1)
    """

    def __init__(self, size: int) -> None:
        super().__init__(size, np.minimum, np.inf)

    def min(self) -> float:
        """Smallest leaf."""
        return self.reduce()
