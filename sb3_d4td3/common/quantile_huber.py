"""Kernels of :func:`sb3_d4td3.common.losses.quantile_huber_loss`: exact sums over targets from one merge.

For current values theta_i (P per row, with quantile fractions tau_i) and target samples y_j (M per row), they
return S_i = sum_j rho_i(y_j - theta_i) and its derivative dS_i / dtheta_i without building the (P, M) matrix.
With y sorted, the targets of theta fall into four contiguous ranges of u = y - theta: A (u < -kappa), B (-kappa <=
u < 0), C (0 <= u < kappa) and D (u >= kappa), bounded by the counts a = #{y < theta - kappa}, b = #{y < theta} and
c = #{y < theta + kappa}. With prefix sums P1[x] = sum_{j < x} y_(j), P2[x] = sum_{j < x} y_(j)^2, let

    F(x) = x theta - P1[x]                    = sum_{j < x} (theta - y_(j))
    H(x) = P2[x] - 2 theta P1[x] + x theta^2  = sum_{j < x} (y_(j) - theta)^2

and then (weights 1 - tau on A and B, tau on C and D):

    S  = (1 - tau) G1 + tau G2,  G1 = kappa F(a) - kappa^2 a / 2 + (H(b) - H(a)) / 2
                                 G2 = (H(c) - H(b)) / 2 + kappa (F(c) - F(M)) - kappa^2 (M - c) / 2
    dS = (1 - tau) D1 + tau D2,  D1 = kappa a + F(b) - F(a),  D2 = F(c) - F(b) - kappa (M - c)

Ties at a range bound do not matter: L_kappa is C^1 at u = +-kappa and the weight switches where L_kappa(0) = 0.
"""

from __future__ import annotations

import threading

import numpy as np
import torch as th

_BITS = 21  # each of the three counts a, b, c gets 21 bits of one int64
_MASK = (1 << _BITS) - 1
_COLUMN_MASK = (1 << 29) - 1  # float64 mantissa bits below float32 precision
_local = threading.local()


def rho_sums_torch(theta: th.Tensor, y: th.Tensor, tau: th.Tensor, kappa: float, want_grad: bool):
    """S (summed over i too, shape (B,)) and dS (shape (B, P) or None) with torch ops (any device)."""
    batch, n_targets = y.shape
    y_sorted = y.sort(dim=1).values
    queries = th.cat([theta - kappa, theta, theta + kappa], dim=1)
    counts = th.searchsorted(y_sorted, queries).view(batch, 3, -1)  # a, b, c
    zero = y.new_zeros(batch, 1)
    p1 = th.cat([zero, y_sorted.cumsum(dim=1)], dim=1)  # P1[x], (B, M + 1)
    p2 = th.cat([zero, y_sorted.square().cumsum(dim=1)], dim=1)  # P2[x]
    flat = counts.view(batch, -1)
    p1x, p2x = p1.gather(1, flat).view_as(counts), p2.gather(1, flat).view_as(counts)
    x, theta3 = counts.to(y.dtype), theta[:, None, :]
    f = x * theta3 - p1x  # F(x)
    h = p2x + theta3 * (f - p1x)  # H(x)
    (f_a, f_b, f_c), (h_a, h_b, h_c), (a, _, c) = f.unbind(1), h.unbind(1), x.unbind(1)
    f_m = n_targets * theta - p1[:, -1:]  # F(M)
    g1 = kappa * f_a - 0.5 * kappa * kappa * a + 0.5 * (h_b - h_a)
    g2 = 0.5 * (h_c - h_b) + kappa * (f_c - f_m) - 0.5 * kappa * kappa * (n_targets - c)
    loss = (g1 + tau * (g2 - g1)).sum(dim=1)
    if not want_grad:
        return loss, None
    d1 = kappa * a + f_b - f_a
    d2 = f_c - f_b - kappa * (n_targets - c)
    return loss, d1 + tau * (d2 - d1)


class _Workspace:
    """Buffers reused between calls of one shape (no allocation, no page faults, warm caches)."""

    def __init__(self, batch: int, n_targets: int, n_theta: int):
        length = 3 * n_targets + n_theta
        self.merged = np.empty((batch, length), np.float32)
        self.keys = np.empty((batch, length), np.float64)
        self.packed = np.empty((batch, length), np.int64)
        self.flat = np.empty((batch, length), np.int64)
        self.unsorted = np.empty(batch * length, np.int64)
        self.columns = np.arange(length, dtype=np.int64)
        self.row_offsets = np.arange(batch, dtype=np.int64)[:, None] * length
        self.weights = np.zeros(length, np.int64)  # 1, 2^21, 2^42 for the groups y + kappa, y, y - kappa; 0 for theta
        for group in range(3):
            self.weights[group * n_targets : (group + 1) * n_targets] = 1 << (_BITS * group)
        self.prefix_offsets = np.arange(batch, dtype=np.int64)[:, None] * (n_targets + 1)
        self.p1 = np.zeros((batch, n_targets + 1), np.float32)
        self.p2 = np.zeros((batch, n_targets + 1), np.float32)
        self.ints = [np.empty((batch, n_theta), np.int64) for _ in range(4)]
        self.f = [np.empty((batch, n_theta), np.float32) for _ in range(3)]
        self.h = [np.empty((batch, n_theta), np.float32) for _ in range(3)]
        self.tmp = [np.empty((batch, n_theta), np.float32) for _ in range(5)]


def _workspace(batch: int, n_targets: int, n_theta: int) -> _Workspace:
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (batch, n_targets, n_theta)
    if key not in cache:
        if len(cache) >= 4:
            cache.clear()
        cache[key] = _Workspace(*key)
    return cache[key]


def _counts_numpy(theta: np.ndarray, y: np.ndarray, kappa: float, ws: _Workspace) -> list[np.ndarray]:
    """a, b, c (int64, (B, P)) from one row-wise SIMD sort of the merged values [y + kappa, y, y - kappa, theta].

    y + kappa < theta <=> y < theta - kappa (and y - kappa < theta <=> y < theta + kappa), so the numbers of elements
    of the three y groups sorted before theta are a, b and c. Each float32 value becomes a float64 key carrying its
    column in the 29 mantissa bits that float32 leaves empty: keys sort by value first (the column never reaches
    the next float32), ties by column. A cumulative sum of group weights over the sorted row counts all three
    groups at once; a scatter by column restores the original order.
    """
    n_targets = y.shape[1]
    merged = ws.merged
    np.add(y, kappa, out=merged[:, :n_targets])
    merged[:, n_targets : 2 * n_targets] = y
    np.subtract(y, kappa, out=merged[:, 2 * n_targets : 3 * n_targets])
    merged[:, 3 * n_targets :] = theta
    ws.keys[...] = merged  # exact in float64
    key_bits = ws.keys.view(np.int64)
    key_bits |= ws.columns
    ws.keys.sort(axis=1)
    columns = np.bitwise_and(key_bits, _COLUMN_MASK, out=ws.flat)
    np.take(ws.weights, columns, out=ws.packed)
    np.cumsum(ws.packed, axis=1, out=ws.packed)  # three counters packed in one int64
    columns += ws.row_offsets
    ws.unsorted[columns.ravel()] = ws.packed.ravel()  # back to column order
    packed = ws.unsorted.reshape(ws.keys.shape)[:, 3 * n_targets :]
    a, b, c, _ = ws.ints
    np.bitwise_and(packed, _MASK, out=a)
    np.right_shift(packed, _BITS, out=b)
    np.bitwise_and(b, _MASK, out=b)
    np.right_shift(packed, 2 * _BITS, out=c)
    return [a, b, c]


def rho_sums_numpy(theta: np.ndarray, y: np.ndarray, tau: np.ndarray, kappa: float, want_grad: bool):
    """As :func:`rho_sums_torch` for C-contiguous float32 CPU arrays; returns fresh arrays."""
    batch, n_theta = theta.shape
    n_targets = y.shape[1]
    ws = _workspace(batch, n_targets, n_theta)
    counts = _counts_numpy(theta, y, kappa, ws)
    y_sorted = np.sort(y, axis=1)
    np.cumsum(y_sorted, axis=1, out=ws.p1[:, 1:])  # P1[x]
    np.cumsum(np.square(y_sorted, out=y_sorted), axis=1, out=ws.p2[:, 1:])  # P2[x]
    p1, p2 = ws.p1.ravel(), ws.p2.ravel()
    t0, t1, t2, a, c = ws.tmp
    for x, f, h in zip(counts, ws.f, ws.h, strict=True):
        index = np.add(x, ws.prefix_offsets, out=ws.ints[3])
        p1x, p2x = np.take(p1, index, out=t0), np.take(p2, index, out=t1)
        t2[...] = x
        np.multiply(t2, theta, out=f)
        f -= p1x  # F(x) = x theta - P1[x]
        np.subtract(f, p1x, out=h)
        h *= theta
        h += p2x  # H(x) = P2[x] + theta (F(x) - P1[x])
    (f_a, f_b, f_c), (h_a, h_b, h_c) = ws.f, ws.h
    a[...], c[...] = counts[0], counts[2]
    np.subtract(n_targets, c, out=c)  # M - c
    # G1 = kappa F(a) - kappa^2 a / 2 + (H(b) - H(a)) / 2
    g1 = np.subtract(h_b, h_a, out=t0)
    g1 *= 0.5
    g1 += kappa * f_a - (0.5 * kappa * kappa) * a
    # G2 = (H(c) - H(b)) / 2 + kappa (F(c) - F(M)) - kappa^2 (M - c) / 2, with F(M) = M theta - P1[M]
    g2 = np.subtract(h_c, h_b, out=t1)
    g2 *= 0.5
    f_m = np.multiply(theta, n_targets, out=t2)
    f_m -= ws.p1[:, -1:]
    g2 += kappa * (f_c - f_m) - (0.5 * kappa * kappa) * c
    # S = G1 + tau (G2 - G1)
    g2 -= g1
    g2 *= tau
    g2 += g1
    loss = g2.sum(axis=1)
    if not want_grad:
        return loss, None
    # D1 = kappa a + F(b) - F(a);  D2 = F(c) - F(b) - kappa (M - c);  dS = D1 + tau (D2 - D1)
    d1 = np.subtract(f_b, f_a, out=t0)
    d1 += kappa * a
    d2 = np.subtract(f_c, f_b, out=t1)
    d2 -= kappa * c
    d2 -= d1
    d2 *= tau
    return loss, d2 + d1
