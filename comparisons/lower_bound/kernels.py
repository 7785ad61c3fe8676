# SPDX-License-Identifier: MIT
"""Compiled inner loops of the certified lower bound (numba), with numpy as the reference.

The dual function of :func:`hevopt.comparisons.lower_bound.lower_bound` is
evaluated some twenty-five times (the grid dual, then the certified one:
:mod:`.dual_search`), and each evaluation makes two passes over the stage
tables: the cell bounds (:func:`hevopt.comparisons.lower_bound.cells.cell_bounds`,
a minimum of ``fuel + mu D`` over the four corners of every sub-cell, less the
error terms, or the enclosure's bound where larger) and the forward recursion
over (engine state, ratio cell). In numpy
the first is half a dozen passes over tables of ``(stages, 241, 25)`` with
temporaries, the second a Python loop over the stages. Here each is one pass.

The kernels repeat the numpy operations in the same float64 order (product, sum,
corner minimum, the two error terms subtracted in turn, the rounding allowance,
the enclosure's bound), so the bound is the same number on either path. The cell
kernel computes the enclosure's bound ``B2`` of a piece and theta group (one
enclosure for its eight or so sub-cells) first and skips them where it is not
below the cell's least bound so far (``max(B1, B2) >= B2``: that minimum cannot
change), about half of the sub-cells near the optimal multiplier;
``tests/test_lower_bound.py`` checks it. numba
is optional: without it, or with ``HEVOPT_DP_NUMBA=0`` (the switch of
:mod:`hevopt.dp.kernels`), the numpy path runs.
"""

from __future__ import annotations

import threading

import numpy as np

from hevopt.dp.jit import kernels_available

_LOCK = threading.Lock()
_COMPILED: dict[str, object] = {}


def available() -> bool:
    """Whether the compiled path runs (numba installed and not switched off)."""
    return kernels_available()


ROUND64 = 8.0 * 2.0**-53
"""Relative allowance for the float64 operations of one sub-cell bound (eight of them,
each within half a unit in the last place of a term no larger than the allowance's
base: the corner sizes plus the errors)."""


def _cell_bounds_py(tables, kept, mu, rigorous, layout, out):
    # tables: (fuel, energy, fuel_error, energy_error, fuel_low, energy_low) of a ModeTable;
    # layout: (sub-cell rows per cell, theta steps per enclosure group).
    # out[k, c] = min over the sub-cells of cell c and every theta step of
    # max(B1, B2): B1 the least corner of fuel + mu energy less the errors, B2 the
    # enclosure's lower end of the sub-cell's piece and theta group (see the stage
    # module), in float64 as numpy does it. A piece is two sub-cell rows.
    fuel, energy, fuel_error, energy_error, fuel_low, energy_low = tables
    rows_per_cell, steps_per_group = layout
    n, rows, cols = fuel.shape
    n_groups = fuel_low.shape[2]
    value_at = np.empty((rows, cols))
    size_at = np.empty((rows, cols))
    for k in range(n):
        if not kept[k].any():  # no kept cell (the caller writes +inf there)
            out[k, :] = np.inf
            continue
        for c in range(out.shape[1]):
            if not kept[k, c]:  # the caller writes +inf there: not computed
                out[k, c] = np.inf
                continue
            # each node of the cell once: c = energy mu + fuel, and its size
            for s in range(c * rows_per_cell, (c + 1) * rows_per_cell + 1):
                for t in range(cols):
                    e, f = float(energy[k, s, t]), float(fuel[k, s, t])
                    value_at[s, t] = e * mu + f
                    size_at[s, t] = abs(e) * mu + abs(f)
            best = np.inf
            for p in range(c * rows_per_cell // 2, (c + 1) * rows_per_cell // 2):
                for g in range(n_groups):
                    low = float(fuel_low[k, p, g])
                    if low == np.inf:
                        continue  # proved empty: +inf, never below best
                    b2 = -np.inf
                    if rigorous:
                        if mu > 0:
                            b2 = low + mu * float(energy_low[k, p, g])
                        else:
                            b2 = low
                        if abs(b2) < np.inf:
                            b2 = b2 - ROUND64 * abs(b2)
                        if b2 != b2:
                            b2 = -np.inf
                    steps = range(g * steps_per_group, min((g + 1) * steps_per_group, cols - 1))
                    for s in range(2 * p, 2 * p + 2):
                        for t in steps:
                            if b2 >= best:
                                break  # max(B1, B2) >= B2 >= best: the minimum stays
                            value = min(
                                min(value_at[s, t], value_at[s, t + 1]),
                                min(value_at[s + 1, t], value_at[s + 1, t + 1]),
                            )
                            if rigorous:
                                big = max(
                                    max(size_at[s, t], size_at[s, t + 1]),
                                    max(size_at[s + 1, t], size_at[s + 1, t + 1]),
                                )
                                b1 = value - float(fuel_error[k, s, t])
                                b1 = b1 - mu * float(energy_error[k, s, t])
                                if b1 > -np.inf:
                                    b1 = b1 - ROUND64 * (big + abs(value - b1))
                                if b1 != b1:
                                    b1 = -np.inf
                                value = max(b1, b2)
                            if value < best:
                                best = value
            out[k, c] = best


def _sub_cell_errors_py(group_error, nodes, steps_per_group, rounding_rel, out):
    # out[i, s, t] = group_error[i, t // steps_per_group] + rounding_rel * corner, corner the
    # largest |node| of sub-cell (s, t) (rows first, then theta, as numpy's maxima), NaN
    # propagated (as np.maximum) and then +inf: the stage module's error terms
    m, rows, cols = out.shape
    for i in range(m):
        for s in range(rows):
            for t in range(cols):
                a, b = abs(nodes[i, s, t]), abs(nodes[i, s + 1, t])
                c, d = abs(nodes[i, s, t + 1]), abs(nodes[i, s + 1, t + 1])
                if a != a or b != b or c != c or d != d:
                    out[i, s, t] = np.inf
                    continue
                left = a if a > b else b
                right = c if c > d else d
                corner = left if left > right else right
                error = group_error[i, t // steps_per_group] + rounding_rel * corner
                out[i, s, t] = np.inf if error != error else error


def sub_cell_errors(group_error, nodes, steps_per_group: int, rounding_rel: float):
    """The error terms of the sub-cells ``(m, 2, n_theta)`` from their pieces' and theta
    groups' ``(m, groups)`` and the pieces' nodes ``(m, 3, n_theta + 1)``, or None
    (numba off: the stage module's numpy path, the same operations)."""
    if not available():
        return None
    m, rows, cols = nodes.shape
    out = np.empty((m, rows - 1, cols - 1))
    _kernel("_sub_cell_errors")(
        np.ascontiguousarray(group_error, dtype=float),
        np.ascontiguousarray(nodes, dtype=float),
        int(steps_per_group),
        float(rounding_rel),
        out,
    )
    return out


def _recursion_py(g_off, g_on, between, first, event, e0):
    # forward recursion over (engine state, ratio cell): value[e, r]
    n, cells = g_off.shape
    value = np.empty((2, cells))
    for e in range(2):
        start = 0.0 if e == e0 else event
        for r in range(cells):
            stage = g_on[0, r] if e == 1 else g_off[0, r]
            value[e, r] = stage + start + first[r]
    switched = np.empty((2, cells))
    for k in range(1, n):
        for e in range(2):
            for r in range(cells):
                switched[e, r] = min(value[e, r], value[1 - e, r] + event)
        for e in range(2):
            for q in range(cells):
                best = np.inf
                for r in range(cells):
                    candidate = switched[e, r] + between[r, q]
                    if candidate < best:
                        best = candidate
                stage = g_on[k, q] if e == 1 else g_off[k, q]
                value[e, q] = stage + best
    low = np.inf
    for e in range(2):
        for r in range(cells):
            low = min(low, value[e, r])
    return low


def _kernel(name: str):
    """The numba-compiled function ``name`` (compiled and cached on first use)."""
    if name not in _COMPILED:
        with _LOCK:
            if name not in _COMPILED:
                from numba import njit

                _COMPILED[name] = njit(cache=True, nogil=True)(globals()[name + "_py"])
    return _COMPILED[name]


def cell_minima(table, mu: float, rigorous: bool, rows_per_cell: int) -> np.ndarray:
    """``(n, cells)`` float64 minima of the sub-cell bounds, ``rows_per_cell`` sub-cell
    rows per cell (two per piece)."""
    n, rows, _ = table.fuel_g.shape
    out = np.empty((n, (rows - 1) // rows_per_cell), dtype=float)
    tables = (
        table.fuel_g,
        table.energy_J,
        table.fuel_error_g,
        table.energy_error_J,
        table.fuel_low_g,
        table.energy_low_J,
    )
    _kernel("_cell_bounds")(
        tables,
        table.kept,
        float(mu),
        bool(rigorous),
        (int(rows_per_cell), int(table.group_steps)),
        out,
    )
    return out


def recursion(g_off, g_on, between, first, event: float, e0: int) -> float:
    """Least value of the relaxed problem's forward recursion (see ``lower_bound``)."""
    return float(
        _kernel("_recursion")(
            np.ascontiguousarray(g_off, dtype=float),
            np.ascontiguousarray(g_on, dtype=float),
            np.ascontiguousarray(between, dtype=float),
            np.ascontiguousarray(first, dtype=float),
            float(event),
            int(e0),
        )
    )
