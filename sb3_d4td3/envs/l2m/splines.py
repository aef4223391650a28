"""OpenSim's ``SimmSpline``: the original's knee translation functions, used at run time by the ``"osim"`` dynamics
(:class:`~sb3_d4td3.envs.l2m.osim_paths.KneeCoupling`) and by the model tooling."""

from __future__ import annotations

import numpy as np


class SimmSpline:
    """Cubic spline with the end conditions of SIMM / OpenSim ``SimmSpline`` (Forsythe, Malcolm & Moler).

    The third derivative at each end matches that of the cubic through the four nearest knots; fewer than four
    knots fall back to a parabola (3) or a line (2). Outside the knots it extends linearly with the end slope.
    """

    def __init__(self, x, y):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        n = len(x)
        self.x, self.y = x, y
        b, c, d = np.zeros(n), np.zeros(n), np.zeros(n)
        if n == 2:
            b[:] = (y[1] - y[0]) / (x[1] - x[0])
        elif n == 3:
            # parabola through the three knots
            coef = np.polyfit(x - x[0], y, 2)
            for i in range(n):
                dx = x[i] - x[0]
                b[i] = coef[1] + 2 * coef[0] * dx
                c[i] = coef[0]
        else:
            d[:-1] = np.diff(x)
            slopes = np.diff(y) / d[:-1]
            b[0], b[-1] = -d[0], -d[n - 2]
            b[1:-1] = 2 * (d[:-2] + d[1:-1])
            c[1:-1] = slopes[1:] - slopes[:-1]
            c0 = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0])
            cn = c[n - 2] / (x[n - 1] - x[n - 3]) - c[n - 3] / (x[n - 2] - x[n - 4])
            c[0] = c0 * d[0] ** 2 / (x[3] - x[0])
            c[-1] = -cn * d[n - 2] ** 2 / (x[n - 1] - x[n - 4])
            for i in range(1, n):  # forward elimination of the tridiagonal system
                t = d[i - 1] / b[i - 1]
                b[i] -= t * d[i - 1]
                c[i] -= t * c[i - 1]
            c[-1] /= b[-1]
            for i in range(n - 2, -1, -1):  # back substitution: c = half the second derivative
                c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
            b[-1] = slopes[-1] + d[n - 2] * (c[n - 2] + 2 * c[-1])
            b[:-1] = slopes - d[:-1] * (c[1:] + 2 * c[:-1])
            d[:-1] = (c[1:] - c[:-1]) / d[:-1]
            d[-1] = d[n - 2]
            c *= 3
        self.b, self.c, self.d = b, c, d

    def __call__(self, q):
        q = np.asarray(q, dtype=float)
        i = np.clip(np.searchsorted(self.x, q, side="right") - 1, 0, len(self.x) - 2)
        dx = q - self.x[i]
        val = self.y[i] + dx * (self.b[i] + dx * (self.c[i] + dx * self.d[i]))
        lo, hi = q < self.x[0], q > self.x[-1]
        val = np.where(lo, self.y[0] + (q - self.x[0]) * self.b[0], val)
        return np.where(hi, self.y[-1] + (q - self.x[-1]) * self.b[-1], val)

    def segments(self) -> np.ndarray:
        """Power-basis coefficients (lowest order first, cubic) of each piece in q: row 0 the linear extension below
        the first knot, row i (1 <= i < n) the cubic on [x[i-1], x[i]], row n the linear extension above the last."""
        n = len(self.x)
        out = np.zeros((n + 1, 4))
        for i in range(n - 1):  # y + b t + c t^2 + d t^3 with t = q - x_i, expanded in powers of q
            x0, y, b, c, d = self.x[i], self.y[i], self.b[i], self.c[i], self.d[i]
            out[i + 1] = [
                y - b * x0 + c * x0**2 - d * x0**3,
                b - 2 * c * x0 + 3 * d * x0**2,
                c - 3 * d * x0,
                d,
            ]
        for row, k in ((0, 0), (n, n - 1)):
            out[row, :2] = [self.y[k] - self.b[k] * self.x[k], self.b[k]]
        return out
