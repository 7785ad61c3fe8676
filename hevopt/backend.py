# SPDX-License-Identifier: MIT
"""The one place where numpy and CasADi need different primitives.

Physics code calls these functions instead of ``numpy`` or ``casadi`` directly, so
the same Python function evaluates on broadcast numpy arrays (DP, replay) and on
CasADi ``SX``/``MX``/``DM`` symbols (NLP). Arithmetic operators (+, -, *, /, **)
already work on both and are used as they are.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def is_symbolic(*values) -> bool:
    """True if any argument is a CasADi ``SX``, ``MX`` or ``DM``."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def where(condition, if_true, if_false):
    """Elementwise select: ``numpy.where`` or ``casadi.if_else``."""
    if is_symbolic(condition, if_true, if_false):
        return ca.if_else(condition, if_true, if_false)
    return np.where(condition, if_true, if_false)


def sqrt(x):
    return ca.sqrt(x) if is_symbolic(x) else np.sqrt(x)


def exp(x):
    return ca.exp(x) if is_symbolic(x) else np.exp(x)


def log(x):
    return ca.log(x) if is_symbolic(x) else np.log(x)


def tanh(x):
    return ca.tanh(x) if is_symbolic(x) else np.tanh(x)


def fabs(x):
    """Absolute value (not smooth at 0: use only on exogenous data or in replay)."""
    return ca.fabs(x) if is_symbolic(x) else np.abs(x)


def fmax(a, b):
    return ca.fmax(a, b) if is_symbolic(a, b) else np.maximum(a, b)


def fmin(a, b):
    return ca.fmin(a, b) if is_symbolic(a, b) else np.minimum(a, b)


def smooth_abs(x, width):
    """C-infinity approximation of ``|x|``: ``sqrt(x**2 + width**2) - width``.

    Exact 0 at ``x = 0``, within ``width`` of ``|x|`` everywhere.
    """
    return sqrt(x * x + width * width) - width


def polyval(coefficients: Sequence[float], x):
    """Horner evaluation of ``c[0] + c[1] x + c[2] x**2 + ...`` on either backend."""
    result = 0.0 * x + coefficients[-1]
    for c in reversed(coefficients[:-1]):
        result = result * x + c
    return result


class Interpolant1D:
    """A 1-D table: linear interpolation on numpy, a smooth B-spline fit on CasADi.

    Outside the table the numpy side extrapolates linearly from the end segments so
    that the DP sees the same trend the spline does; tables should cover the
    operating range anyway (margins decide feasibility, not the table edge).
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, name: str = "table"):
        self.x = np.asarray(x, dtype=float)
        self.y = np.asarray(y, dtype=float)
        if self.x.ndim != 1 or self.x.shape != self.y.shape or self.x.size < 2:
            raise ValueError(f"{name}: need two 1-D arrays of equal length >= 2")
        if np.any(np.diff(self.x) <= 0):
            raise ValueError(f"{name}: breakpoints must be strictly increasing")
        self.name = name
        self._spline = ca.interpolant(name, "bspline", [self.x.tolist()], self.y.tolist())

    def __call__(self, x):
        if is_symbolic(x):
            # casadi's B-spline is 0 outside its grid: evaluate it on the clamped
            # argument and extrapolate linearly from the end segments, as numpy does
            slope_lo = (self.y[1] - self.y[0]) / (self.x[1] - self.x[0])
            slope_hi = (self.y[-1] - self.y[-2]) / (self.x[-1] - self.x[-2])
            inside = ca.fmin(ca.fmax(x, self.x[0]), self.x[-1])
            if x.numel() == 1:
                spline = self._spline(inside)
            else:
                spline = self._spline.map(x.numel())(ca.reshape(inside, 1, x.numel())).T
            below = self.y[0] + slope_lo * (x - self.x[0])
            above = self.y[-1] + slope_hi * (x - self.x[-1])
            return ca.if_else(x < self.x[0], below, ca.if_else(x > self.x[-1], above, spline))
        x = np.asarray(x, dtype=float)
        slope_lo = (self.y[1] - self.y[0]) / (self.x[1] - self.x[0])
        slope_hi = (self.y[-1] - self.y[-2]) / (self.x[-1] - self.x[-2])
        inside = np.interp(x, self.x, self.y)
        below = self.y[0] + slope_lo * (x - self.x[0])
        above = self.y[-1] + slope_hi * (x - self.x[-1])
        return np.where(x < self.x[0], below, np.where(x > self.x[-1], above, inside))


class Interpolant2D:
    """A 2-D table on a rectilinear grid: bilinear on numpy, B-spline on CasADi.

    ``z[i, j]`` is the value at ``(x[i], y[j])``. Queries outside the grid are
    clamped to its edge on the numpy side; feasibility is decided by the model's
    margins, never by the table's extent.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, name: str = "map"):
        self.x = np.asarray(x, dtype=float)
        self.y = np.asarray(y, dtype=float)
        self.z = np.asarray(z, dtype=float)
        if self.z.shape != (self.x.size, self.y.size):
            raise ValueError(
                f"{name}: map shape {self.z.shape} does not match breakpoints "
                f"({self.x.size}, {self.y.size})"
            )
        for axis, values in (("first", self.x), ("second", self.y)):
            if values.size < 2 or np.any(np.diff(values) <= 0):
                raise ValueError(f"{name}: {axis} breakpoints must be strictly increasing")
        if not np.all(np.isfinite(self.z)):
            raise ValueError(f"{name}: map contains NaN or infinite values")
        self.name = name
        # casadi wants the values flattened in column-major (Fortran) order
        self._spline = ca.interpolant(
            name, "bspline", [self.x.tolist(), self.y.tolist()], self.z.ravel(order="F").tolist()
        )

    def __call__(self, x, y):
        if is_symbolic(x, y):
            # casadi's B-spline is 0 outside its grid: clamp, as the numpy side does
            x = ca.fmin(ca.fmax(x, self.x[0]), self.x[-1])
            y = ca.fmin(ca.fmax(y, self.y[0]), self.y[-1])
            n = max(x.numel() if is_symbolic(x) else 1, y.numel() if is_symbolic(y) else 1)
            if n == 1:
                return self._spline(ca.vertcat(x, y))
            ones = ca.DM.ones(n, 1)
            points = ca.horzcat(x * ones, y * ones).T  # 2 x n
            return self._spline.map(n)(points).T
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        xc = np.clip(x, self.x[0], self.x[-1])
        yc = np.clip(y, self.y[0], self.y[-1])
        i = np.clip(np.searchsorted(self.x, xc, side="right") - 1, 0, self.x.size - 2)
        j = np.clip(np.searchsorted(self.y, yc, side="right") - 1, 0, self.y.size - 2)
        tx = (xc - self.x[i]) / (self.x[i + 1] - self.x[i])
        ty = (yc - self.y[j]) / (self.y[j + 1] - self.y[j])
        z = self.z
        return (
            (1 - tx) * (1 - ty) * z[i, j]
            + tx * (1 - ty) * z[i + 1, j]
            + (1 - tx) * ty * z[i, j + 1]
            + tx * ty * z[i + 1, j + 1]
        )
