# SPDX-License-Identifier: MIT
"""Compiled step 1 of the boundary-line search (numba), with the numpy rule as the reference.

:func:`hevopt.dp.lines.line_candidates` classifies every landing of the grid
(below, inside, above the next stage's lines) and finds, per slot and control,
the lowest and highest state whose landing reaches the feasible set, and the
cell where a line is crossed. In numpy that is some forty passes over arrays of
(slots x states x controls); :func:`line_candidates` here is one pass per
(slot, control) column, operation for operation the same (same thresholds,
same interpolation of the crossing, first minimum or maximum as ``argmin`` /
``argmax``, NaN first as they do), so the two agree bit for bit;
``tests/test_dp_engine_reuse.py`` checks it on random columns. Compiled on
first use and cached on disk like :mod:`hevopt.dp.kernels`, whose
:data:`~hevopt.dp.kernels.AVAILABLE` switch applies. ``CALLS`` counts its calls.
"""

from __future__ import annotations

import threading
from collections import Counter

import numpy as np

_LOCK = threading.Lock()
_COMPILED = None
CALLS: Counter = Counter()

SIDES = ("low", "high")
FIELDS = ("", "_cell", "_target", "_ya", "_yb")


def _columns(grid, y, usable, feasible, band_low, band_high, tol, point, cell, target, ya, yb):
    # point/target/ya/yb: (2, s, n_u) float, cell: (2, s, n_u) int; side 0 low, 1 high
    s, n, n_u = y.shape
    status = np.empty(n, dtype=np.int8)
    for si in range(s):
        for j in range(n_u):
            node_low, node_high = np.inf, -np.inf
            for i in range(n):
                v = y[si, i, j]
                code = -1
                if feasible[si, i, j] and v < band_low[si, i, j] - tol:
                    code = 0
                if usable[si, i, j]:
                    code = 1
                if feasible[si, i, j] and v > band_high[si, i, j] + tol:
                    code = 2
                status[i] = code
                if code == 1:
                    node_low = min(node_low, grid[i])
                    node_high = max(node_high, grid[i])
            for side in range(2):
                pick = 0
                best = np.inf if side == 0 else -np.inf
                nan_seen = False
                for i in range(n - 1):
                    sa, sb = status[i], status[i + 1]
                    lo_a, lo_b = band_low[si, i, j], band_low[si, i + 1, j]
                    hi_a, hi_b = band_high[si, i, j], band_high[si, i + 1, j]
                    both = sa >= 0 and sb >= 0 and lo_a == lo_b and hi_a == hi_b
                    if side == 0:
                        to_low = both and sa == 0 and sb >= 1
                        to_high = both and sa == 2 and sb <= 1
                    else:
                        to_low = both and sb == 0 and sa >= 1
                        to_high = both and sb == 2 and sa <= 1
                    if not (to_low or to_high):
                        continue
                    aim = lo_a if to_low else hi_a
                    y_a, y_b = y[si, i, j], y[si, i + 1, j]
                    fraction = (aim - y_a) / (y_b - y_a)
                    if not np.isnan(fraction):
                        fraction = min(max(fraction, 0.0), 1.0)
                    estimate = grid[i] + (grid[i + 1] - grid[i]) * fraction
                    if nan_seen:
                        continue
                    if np.isnan(estimate):
                        nan_seen = True  # argmin/argmax stop at the first NaN
                        pick, best = i, estimate
                    elif (side == 0 and estimate < best) or (side == 1 and estimate > best):
                        pick, best = i, estimate
                node = node_low if side == 0 else node_high
                is_cell = best < node if side == 0 else best > node
                point[side, si, j] = best if is_cell else node
                cell[side, si, j] = pick if is_cell else -1
                # the line value and landings at the picked cell (cell 0 when none crossed)
                sa, sb = status[pick], status[pick + 1]
                lo_a, lo_b = band_low[si, pick, j], band_low[si, pick + 1, j]
                hi_a, hi_b = band_high[si, pick, j], band_high[si, pick + 1, j]
                both = sa >= 0 and sb >= 0 and lo_a == lo_b and hi_a == hi_b
                if side == 0:
                    to_low = both and sa == 0 and sb >= 1
                else:
                    to_low = both and sb == 0 and sa >= 1
                target[side, si, j] = lo_a if to_low else hi_a
                ya[side, si, j] = y[si, pick, j]
                yb[side, si, j] = y[si, pick + 1, j]


def _kernel():
    global _COMPILED
    if _COMPILED is None:
        with _LOCK:
            if _COMPILED is None:
                from numba import njit

                # numpy's error model: 0/0 is NaN here as in the numpy rule, not an exception
                _COMPILED = njit(cache=True, nogil=True, error_model="numpy")(_columns)
    return _COMPILED


def line_candidates(grid, y, usable, feasible, band_low, band_high, tol) -> dict[str, np.ndarray]:
    """:func:`hevopt.dp.lines.line_candidates` in one compiled pass (same arguments and result).

    Needs ``grid.size >= 2``.
    """
    CALLS["line_candidates"] += 1
    s, _, n_u = y.shape
    point = np.empty((2, s, n_u))
    cell = np.empty((2, s, n_u), dtype=np.intp)
    target = np.empty((2, s, n_u))
    ya = np.empty((2, s, n_u))
    yb = np.empty((2, s, n_u))
    _kernel()(
        np.ascontiguousarray(grid, dtype=float),
        y,
        usable,
        feasible,
        band_low,
        band_high,
        float(tol),
        point,
        cell,
        target,
        ya,
        yb,
    )
    out = {}
    for k, side in enumerate(SIDES):
        for name, array in zip(FIELDS, (point, cell, target, ya, yb), strict=True):
            out[side + name] = array[k]
    return out
