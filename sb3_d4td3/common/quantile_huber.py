"""Kernel of :func:`sb3_d4td3.common.losses.quantile_huber_loss`: exact sums over the targets from one merge.

For current values theta_i (P per row, with quantile fractions tau_i) and target samples y_j (M per row), it returns
S_i = sum_j rho_i(y_j - theta_i) and dS_i / dtheta_i without building the (P, M) matrix. With y sorted, the targets
of theta fall into four contiguous ranges of u = y - theta: A (u < -kappa), B (-kappa <= u < 0), C (0 <= u < kappa)
and D (u >= kappa), bounded by the counts a = #{y < theta - kappa}, b = #{y < theta} and c = #{y < theta + kappa}.
With prefix sums P1[x] = sum_{j < x} y_(j) and P2[x] = sum_{j < x} y_(j)^2, let

    F(x) = x theta - P1[x]                    = sum_{j < x} (theta - y_(j))
    H(x) = P2[x] - 2 theta P1[x] + x theta^2  = sum_{j < x} (y_(j) - theta)^2

and then (weights 1 - tau on A and B, tau on C and D):

    S  = (1 - tau) G1 + tau G2,  G1 = kappa F(a) - kappa^2 a / 2 + (H(b) - H(a)) / 2
                                 G2 = (H(c) - H(b)) / 2 + kappa (F(c) - F(M)) - kappa^2 (M - c) / 2
    dS = (1 - tau) D1 + tau D2,  D1 = kappa a + F(b) - F(a),  D2 = F(c) - F(b) - kappa (M - c)

Ties at a range bound do not matter: L_kappa is C^1 at u = +-kappa and the weight switches where L_kappa(0) = 0.

On the CPU the compiled kernel ``csrc/quantile_huber.c`` evaluates these sums (in double, the counts from pointers
that walk along the nearly sorted quantiles); without it (:mod:`sb3_d4td3.common.native`) a merge in NumPy and
PyTorch gives the counts, and off the CPU a binary search.
"""

from __future__ import annotations

import ctypes
import threading
from pathlib import Path

import numpy as np
import torch as th

from sb3_d4td3.common.native import load_library

_BITS = 10  # each of the three counts a, b, c gets 10 bits of one int32
_MASK = (1 << _BITS) - 1
_COLUMN_MASK = (1 << 29) - 1  # float64 mantissa bits below float32 precision
_BLOCK_ROWS = 64  # rows merged at a time: a block's buffers (~1 MB at P = 202, M = 101) stay in L2
_CPU_MERGE = True  # False: the binary-search path (used off the CPU) everywhere
_local = threading.local()
ABI = 1  #: the version of the kernels' argument lists: csrc/quantile_huber.c's quantile_huber_abi()
_NATIVE: list = []  # [the compiled kernel's function or None], loaded on first use


def _native_kernel():
    """``qh_rho_sums`` of the compiled library, or None (see :mod:`sb3_d4td3.common.native`)."""
    if not _NATIVE:
        lib = load_library(Path(__file__).parent, "_quantile_huber", ABI)
        fn = None if lib is None else lib.qh_rho_sums
        if fn is not None:
            ptr, size = ctypes.c_void_p, ctypes.c_long
            fn.argtypes = [ptr, ptr, ptr, size, size, size, ctypes.c_double, ctypes.c_double, ptr, ptr]
            fn.restype = ctypes.c_int
        _NATIVE.append(fn)
    return _NATIVE[0]


def rho_sums(current: th.Tensor, target: th.Tensor, taus: th.Tensor, kappa: float, scale: float, want_grad: bool):
    """scale * sum_{k, i} S_ki per sample (shape (B,)) and scale * dS (shape (B, K, N), or None), in float32.

    :param current: current quantiles theta, shape (B, K, N), any strides
    :param target: targets y, shape (B, M)
    :param taus: quantile fractions of the N quantiles
    :param kappa: Huber threshold
    :param scale: factor applied to both results
    :param want_grad: whether to compute dS
    """
    batch, n_critics, n_quantiles = current.shape
    n_targets, n_theta = target.shape[1], n_critics * n_quantiles
    tau = taus.to(device=current.device, dtype=th.float32).repeat(n_critics)  # tau of every (k, i)
    loss = th.empty(batch, device=current.device)
    grad = th.empty((batch, n_critics, n_quantiles), device=current.device) if want_grad else None
    kernel = _native_kernel() if current.device.type == "cpu" else None
    if kernel is not None:
        theta, y = current.float().contiguous(), target.float().contiguous()
        out = (loss.data_ptr(), None if grad is None else grad.data_ptr())
        if kernel(theta.data_ptr(), y.data_ptr(), tau.data_ptr(), batch, n_theta, n_targets, kappa, scale, *out) != 0:
            raise MemoryError("quantile_huber: the compiled kernel could not allocate its buffers")
        return loss, grad
    # Centre each sample on its target mean (u = y - theta is translation invariant): small prefix sums.
    centre = target.mean(dim=1, keepdim=True)
    if not (_CPU_MERGE and current.device.type == "cpu" and n_targets <= _MASK):
        theta = (current - centre[:, :, None]).reshape(batch, n_theta).float()
        y = (target - centre).float()
        work = tuple(th.empty((3, batch, n_theta), device=current.device) for _ in range(3))
        _sums(theta, *_brackets_torch(theta, y, kappa), n_targets, tau, kappa, scale, work, loss, grad)
        return loss, grad
    # CPU: blocks of rows whose buffers stay in the core's cache, reused between calls (fresh large tensors also
    # cost page faults on every call)
    ws = _workspace(min(batch, _BLOCK_ROWS), n_targets, n_theta)
    for start in range(0, batch, _BLOCK_ROWS):
        rows = slice(start, start + _BLOCK_ROWS)
        n_rows = len(range(*rows.indices(batch)))
        theta, y = ws.theta[:n_rows], ws.y[:n_rows]
        th.sub(current[rows], centre[rows, :, None], out=theta.view(n_rows, n_critics, n_quantiles))
        th.sub(target[rows], centre[rows], out=y)
        brackets = _brackets_cpu(theta.numpy(), y.numpy(), kappa, ws)
        work = tuple(w[:, :n_rows] for w in ws.work)
        _sums(theta, *brackets, n_targets, tau, kappa, scale, work, loss[rows], None if grad is None else grad[rows])
    return loss, grad


def _sums(theta, x, p1x, p2x, p1_m, n_targets: int, tau, kappa: float, scale: float, work, loss, grad) -> None:
    """Write scale * sum_i S_i into ``loss`` (R,) and scale * dS into ``grad`` (R, K, N) or skip it (None).

    :param theta: centred current values, (R, P)
    :param x: the counts a, b, c as floats, (3, R, P)
    :param p1x: P1 at a, b, c, (3, R, P)
    :param p2x: P2 at a, b, c, (3, R, P)
    :param p1_m: P1[M], (R, 1)
    :param n_targets: M
    :param work: three (3, R, P) buffers
    """
    f, h, t = work
    th.mul(x, theta, out=f).sub_(p1x)  # F(x) = x theta - P1[x], for x = a, b, c
    th.sub(f, p1x, out=h).mul_(theta).add_(p2x)  # H(x) = P2[x] + theta (F(x) - P1[x])
    (f_a, f_b, f_c), (h_a, h_b, h_c), (a, _, c) = f, h, x
    g1, g2, f_m = t
    # 2 G1 = (H(b) - H(a)) + 2 kappa F(a) - kappa^2 a
    th.sub(h_b, h_a, out=g1).add_(f_a, alpha=2 * kappa).sub_(a, alpha=kappa * kappa)
    # 2 G2 = (H(c) - H(b)) + 2 kappa (F(c) - F(M)) - kappa^2 (M - c), with F(M) = M theta - P1[M]
    th.mul(theta, n_targets, out=f_m).sub_(p1_m).sub_(f_c)  # F(M) - F(c)
    th.sub(h_c, h_b, out=g2).sub_(f_m, alpha=2 * kappa).sub_(c, alpha=-kappa * kappa).sub_(kappa * kappa * n_targets)
    th.sum(th.lerp(g1, g2, tau, out=g1), dim=1, out=loss).mul_(0.5 * scale)  # S = G1 + tau (G2 - G1)
    if grad is not None:
        d1, d2 = g2, f_m
        th.sub(f_b, f_a, out=d1).add_(a, alpha=kappa)  # D1 = kappa a + F(b) - F(a)
        th.sub(f_c, f_b, out=d2).add_(c, alpha=kappa).sub_(kappa * n_targets)  # D2 = F(c) - F(b) - kappa (M - c)
        th.lerp(d1, d2, tau, out=grad.view(d1.shape)).mul_(scale)  # dS = D1 + tau (D2 - D1)


def _brackets_torch(theta: th.Tensor, y: th.Tensor, kappa: float) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """Counts a, b, c (as float, (3, B, P)), P1 and P2 at them, and P1[M]: binary search in the sorted y."""
    batch = y.shape[0]
    y_sorted = y.sort(dim=1).values
    counts = th.searchsorted(y_sorted, th.cat([theta - kappa, theta, theta + kappa], dim=1))  # (B, 3P)
    zero = y.new_zeros(batch, 1)
    p1 = th.cat([zero, y_sorted.cumsum(dim=1)], dim=1)  # P1[x], (B, M + 1)
    p2 = th.cat([zero, y_sorted.square().cumsum(dim=1)], dim=1)  # P2[x]

    def per_bound(t: th.Tensor) -> th.Tensor:
        return t.view(batch, 3, -1).transpose(0, 1)

    return per_bound(counts.to(y.dtype)), per_bound(p1.gather(1, counts)), per_bound(p2.gather(1, counts)), p1[:, -1:]


class _Workspace:
    """Buffers for one block of rows, reused between calls; numpy arrays with torch views where torch uses them."""

    def __init__(self, rows: int, n_targets: int, n_theta: int):
        length = 3 * n_targets + n_theta
        self.theta, self.y = th.empty((rows, n_theta)), th.empty((rows, n_targets))  # centred inputs
        # merge
        self.keys = np.empty((rows, length), np.float64)
        self.columns = np.arange(length, dtype=np.int64)
        self.sorted_columns = np.empty((rows, length), np.int64)
        self.sorted_columns_t = th.from_numpy(self.sorted_columns).view(-1)
        self.packed = th.empty(rows * length, dtype=th.int32)
        self.cumulative = th.empty((rows, length), dtype=th.int32)
        self.unsorted = th.empty(rows * length, dtype=th.int32)
        self.unsorted_np = self.unsorted.numpy()
        self.row_offsets = np.arange(rows, dtype=np.int64)[:, None] * length
        self.weights = th.zeros(length, dtype=th.int32)  # 1, 2^10, 2^20 for the groups y + kappa, y, y - kappa
        for group in range(3):
            self.weights[group * n_targets : (group + 1) * n_targets] = 1 << (_BITS * group)
        self.counts = np.empty((3, rows, n_theta), np.int32)
        # prefix sums and their values at the counts
        self.index = np.empty((3, rows, n_theta), np.int64)
        self.prefix_offsets = np.arange(rows, dtype=np.int64)[:, None] * (n_targets + 1)
        self.p1 = np.zeros((rows, n_targets + 1), np.float32)
        self.p2 = np.zeros((rows, n_targets + 1), np.float32)
        self.x = np.empty((3, rows, n_theta), np.float32)
        self.p1x = np.empty((3, rows, n_theta), np.float32)
        self.p2x = np.empty((3, rows, n_theta), np.float32)
        self.p1_m = np.empty((rows, 1), np.float32)
        self.results = tuple(th.from_numpy(v) for v in (self.x, self.p1x, self.p2x, self.p1_m))
        self.work = tuple(th.empty((3, rows, n_theta)) for _ in range(3))  # F(x), H(x), temporaries


def _workspace(rows: int, n_targets: int, n_theta: int) -> _Workspace:
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (rows, n_targets, n_theta)
    if key not in cache:
        if len(cache) >= 4:
            cache.clear()
        cache[key] = _Workspace(*key)
    return cache[key]


def _brackets_cpu(
    theta: np.ndarray, y: np.ndarray, kappa: float, ws: _Workspace
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """As :func:`_brackets_torch` for one block of rows, from a merge; returns views of the workspace ``ws``."""
    rows = y.shape[0]
    counts = _merge_counts(theta, y, kappa, ws)
    p1, p2 = ws.p1[:rows], ws.p2[:rows]
    y_sorted = np.sort(y, axis=1)
    np.cumsum(y_sorted, axis=1, out=p1[:, 1:])  # P1[x]
    np.cumsum(np.square(y_sorted, out=y_sorted), axis=1, out=p2[:, 1:])  # P2[x]
    index = np.add(counts, ws.prefix_offsets[:rows], out=ws.index[:, :rows])
    np.take(p1, index, out=ws.p1x[:, :rows])
    np.take(p2, index, out=ws.p2x[:, :rows])
    ws.x[:, :rows] = counts
    ws.p1_m[:rows] = p1[:, -1:]
    x, p1x, p2x, p1_m = (v[:, :rows] if v.dim() == 3 else v[:rows] for v in ws.results)
    return x, p1x, p2x, p1_m


def _merge_counts(theta: np.ndarray, y: np.ndarray, kappa: float, ws: _Workspace) -> np.ndarray:
    """a, b, c (int32, (3, R, P)) from one row-wise SIMD sort of the merged values [y + kappa, y, y - kappa, theta].

    y + kappa < theta <=> y < theta - kappa (and y - kappa < theta <=> y < theta + kappa), so the numbers of elements
    of the three y groups sorted before theta are a, b and c. Each float32 value becomes a float64 key carrying its
    column in the 29 mantissa bits that float32 leaves empty: keys sort by value first (the column never reaches
    the next float32), ties by column. A cumulative sum of group weights over the sorted row counts all three
    groups at once (three 10-bit counters in an int32); a scatter by column restores the original order.
    numpy sorts (SIMD); torch does the gather, cumulative sum and scatter (several times faster there).
    """
    rows, n_targets = y.shape
    keys = ws.keys[:rows]
    np.add(y, kappa, out=keys[:, :n_targets])  # float32 values, exact in float64
    keys[:, n_targets : 2 * n_targets] = y
    np.subtract(y, kappa, out=keys[:, 2 * n_targets : 3 * n_targets])
    keys[:, 3 * n_targets :] = theta
    key_bits = keys.view(np.int64)
    key_bits |= ws.columns
    keys.sort(axis=1)
    columns = np.bitwise_and(key_bits, _COLUMN_MASK, out=ws.sorted_columns[:rows])
    weights = th.index_select(ws.weights, 0, ws.sorted_columns_t[: columns.size], out=ws.packed[: columns.size])
    packed = th.cumsum(weights.view(columns.shape), dim=1, dtype=th.int32, out=ws.cumulative[:rows])  # 3 counters
    columns += ws.row_offsets[:rows]
    ws.unsorted[: columns.size].scatter_(0, ws.sorted_columns_t[: columns.size], packed.view(-1))
    unsorted = ws.unsorted_np[: columns.size].reshape(columns.shape)[:, 3 * n_targets :]  # back in column order
    a, b, c = ws.counts[:, :rows]
    np.bitwise_and(unsorted, _MASK, out=a)
    np.right_shift(unsorted, _BITS, out=b)
    np.bitwise_and(b, _MASK, out=b)
    np.right_shift(unsorted, 2 * _BITS, out=c)
    return ws.counts[:, :rows]
