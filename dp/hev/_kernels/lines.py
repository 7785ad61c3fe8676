# SPDX-License-Identifier: MIT
"""The boundary lines of an HEV stage in compiled passes (numba).

What :meth:`hevopt.dp.tabled.TabledRecursion._line_extremes` does with the
hooks of :class:`hevopt.dp.hev.stages.HEVStages`: :func:`full_scan` inverts the
battery step on both lines for every candidate (:func:`_preimages`, the
fixed-point iteration of :meth:`~hevopt.dp.hev.stages.HEVStages.preimage`) and takes
the extreme feasible starts and their ties. :func:`line_extremes` finds the
same from a few preimages. The preimage
``s(P) = target + I(s, P) dt / 3600 Q`` rises with the battery power ``P``
(``dI/dP = 1 / sqrt(D) > 0`` and the fixed point contracts), and so does the
current at it; the candidates' feasibility is the current window
``I_min <= I <= I_max`` (the discriminant is positive wherever ``I <= I_max``
when ``I_max < V_oc / 2R``, which the caller checks). So, with the candidates
in power order:

* the lowest feasible start on the lower line is at the first candidate above
  the charge limit (found by bisection), the highest on the upper line at the
  last one below the discharge limit;
* only the candidates whose start lies within :data:`WINDOW_SOC` of those need
  the exact evaluation: below the window a candidate misses the limit by far
  more than round-off, beyond it its start is farther than the 1e-12 of a tie.

Each start is computed by :func:`_preimage_at`, the operations of
:func:`_preimages` for one pair, so the extremes and ties
are the full scan's bit for bit (``tests/test_dp_hev_lines.py`` checks every
stage of UDDS at the reference grid and random stages). The full scan costs
``2 x candidates`` preimages per stage, this about 2 x 20.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels.battery import BatteryStep, battery_step_arguments
from hevopt.dp.jit import KernelRegistry
from hevopt.model.battery import battery_step_scalar
from hevopt.model.components import battery_ocv_scalar_V, battery_resistance_scalar_ohm

PREIMAGE_ITERATIONS = 4  # dI/ds is tiny: four fixed-point steps reach round-off
# SOC: the exact window around the bisected limit. Round-off and the fixed point's
# residual are ~1e-12 at most; 1e-7 (about 2 mA of current) leaves five decades.
WINDOW_SOC = 1e-7

_REGISTRY = KernelRegistry(
    globals(),
    ["battery_ocv_scalar_V", "battery_resistance_scalar_ohm", "battery_step_scalar"],
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile
compile_kernels = _REGISTRY.compile  # for the kernels of other modules that call these


@_kernel
def _preimages(cell: BatteryStep, power, target):
    """Per pair, the SOC from which ``power[j]`` lands on ``target[j]``, and its feasibility.

    The iterations outermost: the pairs are independent, and the loops over them
    run 3x faster than one pair's whole iteration at a time.
    """
    params, dt, capacity, current_max, current_min = cell
    cap = dt / (3600.0 * capacity)
    size = power.size
    start = target.copy()
    current = np.empty(size)
    for _ in range(PREIMAGE_ITERATIONS):
        for j in range(size):
            s = start[j]
            v = battery_ocv_scalar_V(params, s)
            res = battery_resistance_scalar_ohm(params, s)
            current[j] = battery_step_scalar(s, v, res, power[j], dt, capacity)[1]
        for j in range(size):
            start[j] = target[j] + current[j] * cap
    ok = np.empty(size, dtype=np.bool_)
    for j in range(size):
        s = start[j]
        v = battery_ocv_scalar_V(params, s)
        res = battery_resistance_scalar_ohm(params, s)
        d, i, _y = battery_step_scalar(s, v, res, power[j], dt, capacity)
        ok[j] = (d / (v * v) >= 0) & (current_max - i >= 0) & (i - current_min >= 0)
    return start, ok


@_kernel
def _line_extremes(cell: BatteryStep, power, cand, lower, upper):
    """Both lines' extreme preimages over the feasible candidates and their ties.

    :meth:`hevopt.dp.tabled.TabledRecursion._line_extremes` on the preimages of
    :func:`_preimages`: the lowest start on the lower line, the highest on the
    upper one, and the feasible candidates (indices into ``cand``) within 1e-12.
    Returns ``(extremes, ties_lower, ties_upper)``; no feasible candidate: an
    empty tie list.
    """
    n = cand.size
    both = np.empty(2 * n)
    targets = np.empty(2 * n)
    for j in range(n):
        both[j] = both[n + j] = power[cand[j]]
        targets[j] = lower
        targets[n + j] = upper
    start, ok = _preimages(cell, both, targets)
    extremes = np.full(2, np.nan)
    for side in range(2):
        for j in range(n):
            if ok[side * n + j]:
                s = start[side * n + j]
                e = extremes[side]
                if np.isnan(e) or (s < e if side == 0 else s > e):
                    extremes[side] = s
    ties = []
    for side in range(2):
        count = 0
        mark = np.zeros(n, dtype=np.bool_)
        for j in range(n):
            if ok[side * n + j] and abs(start[side * n + j] - extremes[side]) <= 1e-12:
                mark[j] = True
                count += 1
        found = np.empty(count, dtype=np.int64)
        count = 0
        for j in range(n):
            if mark[j]:
                found[count] = j
                count += 1
        ties.append(found)
    return extremes, ties[0], ties[1]


@_kernel
def _preimage_at(cell: BatteryStep, power, target):
    """One pair of :func:`_preimages`: ``(start, charge_ok, discharge_ok)``.

    The same operations in the same order; feasible is ``charge_ok and discharge_ok``.
    """
    params, dt, capacity, current_max, current_min = cell
    cap = dt / (3600.0 * capacity)
    start = target
    for _ in range(PREIMAGE_ITERATIONS):
        v = battery_ocv_scalar_V(params, start)
        res = battery_resistance_scalar_ohm(params, start)
        current = battery_step_scalar(start, v, res, power, dt, capacity)[1]
        start = target + current * cap
    v = battery_ocv_scalar_V(params, start)
    res = battery_resistance_scalar_ohm(params, start)
    d, i, _y = battery_step_scalar(start, v, res, power, dt, capacity)
    charge = i - current_min >= 0
    discharge = (d / (v * v) >= 0) & (current_max - i >= 0)
    return start, charge, discharge


@_kernel
def _evaluate(cell: BatteryStep, power, target):
    """:func:`_preimage_at` as ``(start, flags)``: 1 above the charge limit, 2 within the discharge.

    Feasible is 3. An equal power gives the same start bit for bit (a function of
    the power and the target), so the callers evaluate each run of equal power
    once, at its first rank: at standstill every control has the same power.
    """
    s, charge, discharge = _preimage_at(cell, power, target)
    return s, (1 if charge else 0) + (2 if discharge else 0)


@_kernel
def _side(cell: BatteryStep, p, order, target, lowest, mark):
    """One line: the extreme feasible start; ``mark[j]`` set on its ties (positions in ``cand``).

    ``lowest``: the lower line (the smallest start, at the charge limit);
    otherwise the upper line (the largest, at the discharge limit). Returns
    ``nan`` without a feasible candidate.
    """
    n = order.size
    head = np.empty(n, dtype=np.int64)  # first rank of each run of equal power
    for r in range(n):
        same = r > 0 and p[order[r]] == p[order[r - 1]]
        head[r] = head[r - 1] if same else r
    start = np.full(n, np.nan)  # per run head, once evaluated
    ok = np.zeros(n, dtype=np.int64)
    # the limit by bisection: the first rank above the charge limit (lower line) or
    # the first one beyond the discharge limit (upper line)
    low, high = 0, n
    while low < high:
        mid = (low + high) // 2
        h = head[mid]
        if np.isnan(start[h]):  # a run of equal power is evaluated once (see _evaluate)
            start[h], ok[h] = _evaluate(cell, p[order[h]], target)
        if (ok[h] & 1 == 0) if lowest else (ok[h] & 2 != 0):
            low = mid + 1
        else:
            high = mid
    # outwards from the limit: first the ranks that miss it (one within round-off of
    # the limit may pass), then those that pass, until the starts leave the window
    if lowest:
        runs = ((low - 1, -1), (low, 1))
    else:
        runs = ((low, 1), (low - 1, -1))
    extreme = np.nan
    for run in range(2):
        r, direction = runs[run]
        reference = np.nan
        while 0 <= r < n:
            h = head[r]
            if np.isnan(start[h]):
                start[h], ok[h] = _evaluate(cell, p[order[h]], target)
            s = start[h]
            if run == 0:  # missing the limit: the window of the rank next to it
                if np.isnan(reference):
                    reference = s
                if abs(s - reference) > WINDOW_SOC:
                    break
            elif not np.isnan(extreme) and abs(s - extreme) > WINDOW_SOC:
                break  # passing: past the window of the extreme found
            if ok[h] == 3 and (np.isnan(extreme) or (s < extreme if lowest else s > extreme)):
                extreme = s
            r += direction
    if np.isnan(extreme):
        return extreme
    for r in range(n):
        h = head[r]
        if ok[h] == 3 and not np.isnan(start[h]) and abs(start[h] - extreme) <= 1e-12:
            mark[order[r]] = True
    return extreme


@_kernel
def _both_lines(cell: BatteryStep, power, cand, order, lower, upper):
    """Both lines: ``(extremes, ties_lower, ties_upper)`` as :func:`_line_extremes`."""
    n = cand.size
    p = np.empty(n)
    for j in range(n):
        p[j] = power[cand[j]]
    extremes = np.full(2, np.nan)
    ties = []
    for side in range(2):
        mark = np.zeros(n, dtype=np.bool_)
        target = lower if side == 0 else upper
        extremes[side] = _side(cell, p, order, target, side == 0, mark)
        found = np.flatnonzero(mark)
        ties.append(found.astype(np.int64))
    return extremes, ties[0], ties[1]


def applies(battery, soc_nodes) -> bool:
    """Whether the bisection's premise holds: ``I_max < V_oc / 2R`` with room at every node.

    Then a discharge current within the limit has a positive discriminant, and
    the feasible candidates are one run in power order. Otherwise the caller
    keeps the full scan.
    """
    v = battery.open_circuit_voltage_V(soc_nodes)
    r = battery.internal_resistance_ohm(soc_nodes)
    return bool(np.all(2.0 * r * battery.current_max_A < 0.9 * v))


def line_extremes(battery, power_W, cand, order, lower, upper, dt_s: float):
    """:func:`full_scan` from a few preimages.

    Parameters
    ----------
    battery : hevopt.model.components.Battery
        Without tables, with :func:`applies` true.
    power_W : numpy.ndarray
        Battery power of every control of the stage.
    cand : numpy.ndarray of int
        The candidates.
    order : numpy.ndarray of int
        Positions in ``cand`` by ascending power (any sort: ties are evaluated alike).
    lower, upper : float
        The next stage's lines.
    dt_s : float

    Returns
    -------
    list of (float, numpy.ndarray)
        Per line, the extreme start (``nan`` without a feasible candidate) and the
        ties (positions in ``cand``, ascending).
    """
    _compiled()
    cell = tuple(battery_step_arguments(battery, dt_s))  # plain: numba's fast typing path
    extremes, ties_lower, ties_upper = _both_lines(
        cell, power_W, cand, order, float(lower), float(upper)
    )
    return [(float(extremes[0]), ties_lower), (float(extremes[1]), ties_upper)]


def full_scan(battery, power_W, cand, lower, upper, dt_s: float):
    """Compiled :meth:`hevopt.dp.tabled.TabledRecursion._line_extremes` for the HEV: every preimage.

    Parameters
    ----------
    battery : hevopt.model.components.Battery
        Without tables (the caller checks).
    power_W : numpy.ndarray
        Battery power of every control of the stage.
    cand : numpy.ndarray of int
        The candidates.
    lower, upper : float
        The next stage's lines.
    dt_s : float

    Returns
    -------
    list of (float, numpy.ndarray)
        Per line, the extreme start (``nan`` without a feasible candidate) and the ties.
    """
    _compiled()
    cell = tuple(battery_step_arguments(battery, dt_s))  # plain: numba's fast typing path
    extremes, ties_lower, ties_upper = _line_extremes(
        cell, power_W, cand, float(lower), float(upper)
    )
    return [(float(extremes[0]), ties_lower), (float(extremes[1]), ties_upper)]
