# SPDX-License-Identifier: MIT
"""The stage of the basic HEV formulation in compiled passes (numba).

What :class:`hevopt.dp.tabled.TabledRecursion` does per stage in numpy with the
hooks of :class:`hevopt.dp.hev.HEVStages`, in a few kernels:

* :func:`_line_extremes`: the boundary lines, i.e. the fixed-point inversion of
  the battery step on both lines for every candidate (:func:`_preimages`, the
  iteration of :meth:`~hevopt.dp.hev.HEVStages.preimage`), the extreme starts and
  their ties (:meth:`~hevopt.dp.tabled.TabledRecursion._line_extremes`);
* :func:`_resource_order`: the candidates by power, then cost (``numpy.lexsort``);
* :func:`_pareto_fronts`: the exact Pareto cut per node (bisection on the
  charge-current limit and the upper line, both monotone in the power) and the
  union of the suffix fronts of each node group, as
  :func:`hevopt.dp.pareto.suffix_fronts` builds them;
* :func:`_front_minimum`: battery step, current limits, line landing and stage
  cost of every (node, front candidate) pair and the first minimum per node,
  the per-pair arithmetic of
  :func:`hevopt.dp.tabled_kernels._battery_line_costs`. Rows with a landing
  next to a line or an infinite node come back flagged; the caller finishes
  them by the general rule, as the numpy path does. Without pruning the front
  is every candidate (:func:`full_minimum`).

The battery's open-circuit voltage and resistance come from the model's
compilable accessors (:func:`hevopt.model.components.battery_ocv_scalar_V`,
:func:`~hevopt.model.components.battery_resistance_scalar_ohm`) and the step
from :func:`hevopt.model.powertrain.battery_step_scalar`: the physics stays in
:mod:`hevopt.model`. Batteries with tables keep the numpy path.
``tests/test_dp_hev_stage.py`` checks every pass against the numpy path bit for
bit. Compiled on first use and cached on disk like :mod:`hevopt.dp.kernels`,
whose :data:`~hevopt.dp.kernels.AVAILABLE` switch applies.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.jit import KernelRegistry
from hevopt.model.components import battery_ocv_scalar_V, battery_resistance_scalar_ohm
from hevopt.model.powertrain import battery_current_ok_scalar, battery_step_scalar

# the model's scalar functions first: the kernels call them (see _compiled)
PREIMAGE_ITERATIONS = 4  # dI/ds is tiny: four fixed-point steps reach round-off


# the plain source of the shared landing rule (its compiled twin may exist already)
_line_interior = getattr(kernels._line_interior, "py_func", kernels._line_interior)

_REGISTRY = KernelRegistry(
    globals(),
    [
        "battery_ocv_scalar_V",
        "battery_resistance_scalar_ohm",
        "battery_step_scalar",
        "battery_current_ok_scalar",
        "_line_interior",
    ],
    inline=["battery_current_ok_scalar", "_line_interior"],
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile  # compiles every kernel of this module on first use


@_kernel
def _preimages(params, power, target, dt, capacity, current_max, current_min):
    """Per pair, the SOC from which ``power[j]`` lands on ``target[j]``, and its feasibility.

    The iterations outermost: the pairs are independent, and the loops over them
    run 3x faster than one pair's whole iteration at a time.
    """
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
def _line_extremes(params, power, cand, lower, upper, dt, capacity, current_max, current_min):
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
    start, ok = _preimages(params, both, targets, dt, capacity, current_max, current_min)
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
def _resource_order(p, cost, cand, order):
    """``cand`` sorted by power, then cost, then position: ``cand[numpy.lexsort((cost, power))]``.

    ``p = power[cand]`` and ``order`` any sort of it (numpy's quicksort). The key
    (power, cost, position) is unique, so sorting the runs of equal power by
    cost, then position, gives lexsort's permutation whatever ``order`` did with
    ties: 4x faster than lexsort.
    """
    n = cand.size
    i = 0
    while i < n:
        e = i + 1
        while e < n and p[order[e]] == p[order[i]]:
            e += 1
        if e - i > 1:  # a run of equal power: by cost, then by position
            run = np.sort(order[i:e])
            c = np.empty(e - i)
            for m in range(e - i):
                c[m] = cost[cand[run[m]]]
            by_cost = np.argsort(c, kind="mergesort")  # stable: positions stay ascending
            for m in range(e - i):
                order[i + m] = run[by_cost[m]]
        i = e
    out = np.empty(n, dtype=np.int64)
    for j in range(n):
        out[j] = cand[order[j]]
    return out


@_kernel
def _pareto_fronts(params, x, power, cost, controls, dt, capacity, current_min, upper):
    """Pareto cut per node and the fronts of the two node groups.

    ``power[controls]`` and ``cost[controls]`` are in resource order (power
    ascending); positions below index ``controls``. The cut of a
    node is the first candidate with ``I - I_min >= 0`` and ``s+ <= upper``
    (:meth:`hevopt.dp.hev.HEVStages.resource_qualifies`; monotone in the power,
    so the bisection finds the unique cut). Group 0: cut 0; group 1: a cut inside;
    -1: none qualifies. ``fronts[g, :counts[g]]`` are the positions on the
    union of the suffix fronts of the group's cuts, ascending.
    """
    size, nodes = controls.size, x.size
    group = np.full(nodes, -1, dtype=np.int64)
    keep = np.zeros((2, size), dtype=np.bool_)
    seen = np.zeros(size, dtype=np.bool_)
    for r in range(nodes):
        s = x[r]
        v = battery_ocv_scalar_V(params, s)
        res = battery_resistance_scalar_ohm(params, s)
        low, high = 0, size
        while low < high:
            mid = (low + high) // 2
            _d, current, y = battery_step_scalar(s, v, res, power[controls[mid]], dt, capacity)
            if (current - current_min >= 0) and (y <= upper):
                high = mid
            else:
                low = mid + 1
        if low == size:
            continue
        g = 0 if low == 0 else 1
        group[r] = g
        if seen[low]:
            continue
        seen[low] = True
        keep[g, low] = True  # the front of the suffix from `low` (pareto.suffix_fronts)
        running = cost[controls[low]]
        for p in range(low + 1, size):
            if cost[controls[p]] < running:
                keep[g, p] = True
                running = cost[controls[p]]
    fronts = np.zeros((2, size), dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)
    for g in range(2):
        m = 0
        for p in range(size):
            if keep[g, p]:
                fronts[g, m] = p
                m += 1
        counts[g] = m
    return group, fronts, counts


@_kernel
def _front_minimum(
    params,
    x,
    group,
    fronts,
    counts,
    power,
    stage_cost,
    slot,
    controls,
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
    cost_out,
    slow_out,
    best,
    arg,
    redo,
    row_start,
    row_stop,
):
    """Costs of every (node, front candidate) pair and the first minimum per node.

    Rows ``row_start:row_stop``; the pair arithmetic of
    :func:`hevopt.dp.tabled_kernels._battery_line_costs`, candidate
    ``controls[fronts[g, m]]`` of the tables at front position ``m`` of the node's
    group ``g``. Writes ``cost_out[r, m]`` (``+inf`` where
    infeasible; the landing SOC where ``slow_out``: next to a line or an
    infinite node), ``best[r]`` and ``arg[r]`` (the first minimum over the
    front, as ``numpy.argmin``) and ``redo[r]`` (a slow pair in the row).
    """
    multi = values.size > n
    width = fronts.shape[1]
    # the group's candidate tables in front order (contiguous: the step loop vectorises)
    power_f = np.empty((2, width))
    cost_f = np.empty((2, width))
    slot_f = np.empty((2, width), dtype=np.int64)
    for g in range(2):
        for m in range(counts[g]):
            c = controls[fronts[g, m]]
            power_f[g, m], cost_f[g, m], slot_f[g, m] = power[c], stage_cost[c], slot[c]
    landing = np.empty(width)
    ok = np.empty(width, dtype=np.bool_)
    for r in range(row_start, row_stop):
        g = group[r]
        best[r] = np.inf
        arg[r] = 0
        redo[r] = False
        if g < 0:
            continue
        s = x[r]
        v = battery_ocv_scalar_V(params, s)
        res = battery_resistance_scalar_ohm(params, s)
        # first the step of the whole row, without branches, then the landings
        for m in range(counts[g]):
            d, current, y = battery_step_scalar(s, v, res, power_f[g, m], dt, capacity)
            landing[m] = y
            ok[m] = (
                battery_current_ok_scalar(d, v, current, current_max, current_min)
                & (y >= lower - tol)
                & (y <= upper + tol)
            )
        low = np.inf
        at = 0
        for m in range(counts[g]):
            value = np.inf
            if ok[m]:
                y = landing[m]
                slot_base = slot_f[g, m] * n if multi else 0
                landed, interior = _line_interior(
                    y, slot_base, values, n, origin, inv_step, first_in, last_in
                )
                if not interior:
                    slow_out[r, m] = True
                    redo[r] = True
                    cost_out[r, m] = y
                    continue
                value = cost_f[g, m] + landed
            cost_out[r, m] = value
            if value < low:  # the first minimum; all infinite: 0, as numpy.argmin
                low = value
                at = m
        best[r] = low
        arg[r] = at


def line_extremes(battery, power_W, cand, lower, upper, dt_s: float):
    """Compiled :meth:`hevopt.dp.tabled.TabledRecursion._line_extremes` for the HEV.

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
    extremes, ties_lower, ties_upper = _line_extremes(
        battery.scalar_parameters(),
        power_W,
        cand,
        float(lower),
        float(upper),
        float(dt_s),
        float(battery.capacity_Ah),
        float(battery.current_max_A),
        float(battery.current_min_A),
    )
    return [(float(extremes[0]), ties_lower), (float(extremes[1]), ties_upper)]


def pruned_minimum(battery, x, power_W, cost_g, slot, cand, dt_s, upper, next_ctg):
    """The pruned Bellman minimum of a basic stage: ``(best, policy, full_search_nodes)``.

    Parameters
    ----------
    battery : hevopt.model.components.Battery
        Without tables.
    x : numpy.ndarray
        The nodes between the lines.
    power_W, cost_g, slot : numpy.ndarray
        Battery power, stage cost and next-stage slot of every control of the stage.
    cand : numpy.ndarray of int
        The candidates (ascending); they are searched in resource order, as
        ``cand[numpy.lexsort((cost_g[cand], power_W[cand]))]``.
    dt_s : float
    upper : float
        The next stage's upper line with its tolerance (the Pareto cut's bound).
    next_ctg : hevopt.dp.boundary.LineCostToGo
        With ``kernel_arguments()`` (the caller checks).

    Returns
    -------
    best, policy : numpy.ndarray
        Per node, as :meth:`hevopt.dp.tabled.TabledRecursion._pruned_minimum`.
    full_search_nodes : int
        Nodes whose cut lies inside the candidates.
    """
    _compiled()
    params = battery.scalar_parameters()
    p = power_W[cand]
    controls = _resource_order(p, cost_g, cand, np.argsort(p))
    group, fronts, counts = _pareto_fronts(
        params,
        x,
        power_W,
        cost_g,
        controls,
        float(dt_s),
        float(battery.capacity_Ah),
        float(battery.current_min_A),
        float(upper),
    )
    best, policy = _search(
        battery, x, group, fronts, counts, power_W, cost_g, slot, controls, dt_s, next_ctg
    )
    return best, policy, int(np.count_nonzero(group == 1))


def full_minimum(battery, x, power_W, cost_g, slot, controls, dt_s, next_ctg):
    """The Bellman minimum over every candidate ``controls`` (in their order): ``(best, policy)``.

    What :meth:`hevopt.dp.tabled.TabledRecursion._minimise` does without pruning
    (the fused costs and ``numpy.argmin``); arguments as :func:`pruned_minimum`.
    """
    _compiled()
    group = np.zeros(x.size, dtype=np.int64)
    fronts = np.zeros((2, controls.size), dtype=np.int64)
    fronts[0] = np.arange(controls.size)
    counts = np.array([controls.size, 0], dtype=np.int64)
    return _search(
        battery, x, group, fronts, counts, power_W, cost_g, slot, controls, dt_s, next_ctg
    )


def _search(battery, x, group, fronts, counts, power_W, cost_g, slot, controls, dt_s, ctg):
    # the front minimum in the calling thread: a stage is ~0.1 ms of kernel work, and
    # handing half of the rows to a second thread measured no faster
    nodes, width = x.size, max(int(counts.max()), 1)
    cost_out = np.empty((nodes, width))
    slow_out = np.zeros((nodes, width), dtype=np.bool_)
    best = np.empty(nodes)
    arg = np.empty(nodes, dtype=np.int64)
    redo = np.empty(nodes, dtype=np.bool_)
    fixed = (battery.scalar_parameters(), x, group, fronts, counts, power_W, cost_g, slot)
    fixed += (controls, float(dt_s), float(battery.capacity_Ah))
    fixed += (float(battery.current_max_A), float(battery.current_min_A))
    fixed += ctg.kernel_arguments() + (cost_out, slow_out, best, arg, redo)
    _front_minimum(*fixed, 0, nodes)
    if redo.any():
        _finish_slow_rows(
            group, fronts, counts, cost_g, slot, controls, cost_out, slow_out, best, arg, ctg
        )
    policy = np.zeros(nodes, dtype=np.intp)
    member = group >= 0
    policy[member] = controls[fronts[group[member], arg[member]]]
    return best, policy


def _finish_slow_rows(
    group, fronts, counts, cost_g, slot, controls, cost_out, slow_out, best, arg, ctg
):
    # the landings next to a line or an infinite node by the general rule, then the
    # first minimum of those rows again (what fused_costs and argmin do in numpy)
    rr, mm = np.nonzero(slow_out)
    control = controls[fronts[group[rr], mm]]
    landing = ctg._landing_general(cost_out[rr, mm], slot[control])
    cost_out[rr, mm] = cost_g[control] + landing
    redo_rows = np.unique(rr)
    for g in range(2):
        rows = redo_rows[group[redo_rows] == g]
        if rows.size:
            block = cost_out[rows, : counts[g]]
            at = np.argmin(block, axis=1)
            best[rows] = block[np.arange(rows.size), at]
            arg[rows] = at
