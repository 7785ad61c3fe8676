# SPDX-License-Identifier: MIT
"""Compiled passes of the tabled recursion (numba), with the numpy rules as the reference.

For :mod:`hevopt.dp.tabled`: the HEV stage in one pass (:func:`battery_line_costs`:
the model's battery step :func:`hevopt.model.powertrain.battery_step_scalar`, its
current margins and the boundary-line landing), the group minimum and the
second pass of the separable penalty (:func:`separable_reduce`). Each repeats the
numpy operations in order; ``tests/test_dp_hev.py`` and ``tests/test_dp_tabled.py``
check them against the numpy path bit for bit. Compiled on first use and cached
on disk like :mod:`hevopt.dp.kernels`, whose :data:`~hevopt.dp.kernels.AVAILABLE`
switch applies.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.jit import KernelRegistry
from hevopt.model.powertrain import battery_current_ok_scalar, battery_step_scalar

# the plain source of the shared landing rule (its compiled twin may exist already)
_line_interior = getattr(kernels._line_interior, "py_func", kernels._line_interior)

_REGISTRY = KernelRegistry(
    globals(),
    ["battery_step_scalar", "battery_current_ok_scalar", "_line_interior"],
    inline=["battery_current_ok_scalar", "_line_interior"],
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile  # compiles every kernel of this module on first use


@_kernel
def _battery_line_costs(
    x,
    v_oc,
    resistance,
    power,
    stage_cost,
    slot,
    dt,
    capacity,
    current_max,
    current_min,
    values,
    n,
    origin,
    inv_step,
    lower,
    upper,
    tol,
    first_in,
    last_in,
):
    """Battery step, feasibility and boundary-line landing of every (node, control) pair.

    What :meth:`hevopt.dp.tabled.TabledRecursion._stage_costs` computes for the
    HEV in numpy (:func:`hevopt.model.powertrain.battery_step` with its current
    margins, then :func:`_line_landing`), in one pass: the step is the model's
    :func:`~hevopt.model.powertrain.battery_step_scalar`, the margins its
    expressions. Returns ``(cost, x_next, slow)``: ``stage_cost + landing`` where
    the pair is feasible and lands by the interior rule, ``+inf`` elsewhere;
    ``slow`` marks the feasible pairs the caller finishes by the general rule.

    Parameters
    ----------
    x, v_oc, resistance : numpy.ndarray
        Nodes and the battery's open-circuit voltage and resistance there.
    power, stage_cost : numpy.ndarray
        Battery power and stage cost of each control.
    slot : numpy.ndarray of int
        Next-stage slot of each control.
    dt, capacity, current_max, current_min : float
        Stage length, capacity (A h) and current limits.
    values ... last_in
        As :func:`_line_landing`.
    """
    rows, cols = x.size, power.size
    cost = np.empty((rows, cols))
    nxt = np.empty((rows, cols))
    slow = np.zeros((rows, cols), dtype=np.bool_)
    multi = values.size > n
    ok = np.empty(cols, dtype=np.bool_)
    for r in range(rows):
        v, res, s = v_oc[r], resistance[r], x[r]
        # first the step of the whole row, without branches (the loop vectorises:
        # square roots and divisions dominate)
        for c in range(cols):
            d, current, y = battery_step_scalar(s, v, res, power[c], dt, capacity)
            nxt[r, c] = y
            ok[c] = (
                battery_current_ok_scalar(d, v, current, current_max, current_min)
                & (y >= lower - tol)
                & (y <= upper + tol)
            )
        for c in range(cols):
            if not ok[c]:
                cost[r, c] = np.inf
                continue
            slot_base = slot[c] * n if multi else 0
            value, interior = _line_interior(
                nxt[r, c], slot_base, values, n, origin, inv_step, first_in, last_in
            )
            if not interior:
                slow[r, c] = True
                cost[r, c] = np.inf
            else:
                cost[r, c] = stage_cost[c] + value
    return cost, nxt, slow


@_kernel
def _group_minimum(cost, control_slot, n_slots):
    """Pass 1 of :meth:`hevopt.dp.penalty.SeparablePenalty.group_minimum`, one pass per node.

    The best candidate of every slot group at every node: ``(best, column)``,
    ties (and groups whose candidates are all infinite) to the first candidate
    in candidate order; slots no candidate reaches keep ``+inf`` and column 0.
    """
    n_nodes, n_cand = cost.shape
    best = np.full((n_nodes, n_slots), np.inf)
    column = np.zeros((n_nodes, n_slots), dtype=np.intp)
    seen = np.zeros(n_slots, dtype=np.bool_)
    for r in range(n_nodes):
        seen[:] = False
        for j in range(n_cand):
            q = control_slot[j]
            value = cost[r, j]
            if not seen[q]:
                seen[q] = True
                best[r, q] = value
                column[r, q] = j
            elif value < best[r, q]:
                best[r, q] = value
                column[r, q] = j
    return best, column


@_kernel
def _separable_reduce(best, column, outer, inner):
    """Pass 2 of :meth:`hevopt.dp.penalty.SeparablePenalty.reduce` for two factors.

    ``best[node, q]`` and ``column[node, q]`` from the group minimum, the slot
    ``q = q_o * n_i + q_i`` over the factors ``outer[p_o, q_o]`` and
    ``inner[p_i, q_i]``. The numpy pass operation for operation: the inner factor
    first (``v[q_o, p_i] = min_q_i best[q_o, q_i] + inner[p_i, q_i]``), then the
    outer one, ties to the lowest slot of each factor; returns
    ``(value[node, p], column[node, p])``.
    """
    n_nodes = best.shape[0]
    n_o, n_i = outer.shape[0], inner.shape[0]
    value = np.empty((n_nodes, n_o * n_i))
    chosen = np.empty((n_nodes, n_o * n_i), dtype=np.intp)
    inner_t = np.ascontiguousarray(inner.T)  # [q_i, p_i]: the p_i loops run contiguous
    v = np.empty((n_o, n_i))
    arg = np.empty((n_o, n_i), dtype=np.intp)
    low = np.empty(n_i)
    at = np.empty(n_i, dtype=np.intp)
    for r in range(n_nodes):
        # the loops over p_i innermost (they vectorise); q ascending with a strict
        # comparison keeps the first minimum, as argmin does
        for qo in range(n_o):
            row = qo * n_i
            for pi in range(n_i):
                v[qo, pi] = best[r, row] + inner_t[0, pi]
                arg[qo, pi] = 0
            for qi in range(1, n_i):
                b = best[r, row + qi]
                for pi in range(n_i):
                    w = b + inner_t[qi, pi]
                    if w < v[qo, pi]:
                        v[qo, pi] = w
                        arg[qo, pi] = qi
        for po in range(n_o):
            for pi in range(n_i):
                low[pi] = v[0, pi] + outer[po, 0]
                at[pi] = 0
            for qo in range(1, n_o):
                f = outer[po, qo]
                for pi in range(n_i):
                    w = v[qo, pi] + f
                    if w < low[pi]:
                        low[pi] = w
                        at[pi] = qo
            for pi in range(n_i):
                value[r, po * n_i + pi] = low[pi]
                chosen[r, po * n_i + pi] = column[r, at[pi] * n_i + arg[at[pi], pi]]
    return value, chosen


def group_minimum(cost, control_slot, n_slots):
    """Compiled ``_group_minimum``: the best candidate of every slot group per node."""
    _compiled()
    return _group_minimum(cost, control_slot, n_slots)


def separable_reduce(best, column, outer, inner):
    """Compiled ``_separable_reduce``: pass 2 of the separable penalty for two factors."""
    _compiled()
    return _separable_reduce(best, column, outer, inner)


def battery_line_costs(*args):
    """Compiled ``_battery_line_costs``: HEV stage costs with boundary-line landings."""
    _compiled()
    return _battery_line_costs(*args)
