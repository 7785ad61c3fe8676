# SPDX-License-Identifier: MIT
"""The Bellman minimum of an inertia stage over every previous ratio in one compiled pass.

:func:`previous_ratio_minimum` does for each previous-ratio node ``r`` what
:meth:`hevopt.dp.hev.inertia.InertiaRecursion._minimise_rows` does in three
passes (the costs of every (node, candidate) pair of
:func:`hevopt.dp.hev._kernels.costs.node_costs`, the group minimum of
:func:`hevopt.dp.tabled._kernels.group_minimum`, then the separable penalty pass
for the slots ``(e, r)``), without storing the ``nodes x candidates`` block: a
candidate's total ``((fuel + landing) + ratio factor) + event factor`` is formed
in the association of those passes, and the incumbent of each slot is replaced
by the key ``(total, engine state, fuel + landing + ratio factor, ratio node,
fuel + landing, candidate)`` in lexicographic order, which is the choice of the
three passes (ties included), because adding a constant is monotone in floating
point; so the order in which candidates are evaluated does not change the
choice, and a candidate may be skipped wherever a lower bound of its key does
not beat either incumbent (:func:`offer` with ``take`` False). The bounds:

* the member bound ``fuel + kappa P + offset`` of
  :mod:`hevopt.dp.hev._kernels.inertia_floor` (tangents of the next map's lower
  hull and of the convex current, one per next row and node, shared by every
  previous ratio), for a whole group of one next slot (first with its least fuel
  and least power, then the least over its lower-left (power, fuel) chain by a
  descent from the last node's vertex, :func:`hull_floor_walk`), for a block of
  ``BLOCK`` members adjacent in power (its least fuel and least power) and for
  each member, two operations each;
* :func:`block_floor` (the least fuel plus the least node the landings can
  meet) for a group;
* within a block whose landing values order by power (one cell, or the cells
  of one monotone run of the next map up to its round-off,
  :func:`~hevopt.dp.hev._kernels.inertia_floor.monotone_runs` and
  :func:`~hevopt.dp.hev._kernels.inertia_floor.run_slack`), each evaluated
  landing from the lowest one on, a floor of the later members' landings: a
  member that could not beat an incumbent with it is not evaluated, ties
  included, and the walk stops where the least fuel of the members left on
  that floor could not. Where the cells' nodes are equal, only the block's
  least (fuel, candidate) member is offered.

A landing next to a line or an infinite node takes the slot's general rule
inside the pass (:func:`hevopt.dp.engine._kernels.lines.general_one_slot_into`,
``boundary_line_1d`` compiled), after the node's other candidates.
``tests/test_dp_inertia.py``, ``tests/test_inertia_member_floor.py``,
``tests/test_inertia_block_order.py`` and ``tests/test_inertia_shared.py``
check each bound against the rule it bounds at landings chosen to break it,
the general rule against ``boundary_line_1d`` bit for bit, and the minimum and
the solves against every candidate and the three passes bit for bit.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine.costtogo import line as line_cost_to_go
from hevopt.dp.hev._kernels.inertia_floor import (
    FLOOR_INLINE,
    fuel_power_hull,
    hull_floor_walk,
    landing_cell,
    landing_window,
    offer,
    run_slack,
    window_floor,
)
from hevopt.dp.hev._kernels.inertia_tables import member_floors, plain_arguments, slot_rules
from hevopt.dp.hev._kernels.stage import BATTERY_HELPERS, BATTERY_INLINE
from hevopt.dp.jit import KernelRegistry
from hevopt.model.battery import battery_current_ok_scalar, battery_step_scalar
from hevopt.model.components import battery_ocv_scalar_V, battery_resistance_scalar_ohm

_line_interior = getattr(kernels._line_interior, "py_func", kernels._line_interior)
# interp.boundary_line_1d point by point, compiled after its home module's kernels
general_one_slot_into = getattr(
    line_cost_to_go.general_one_slot_rule, "py_func", line_cost_to_go.general_one_slot_rule
)

# the bounds' helpers the minimum calls (the tables' own: inertia_tables)
HELPERS = ("fuel_power_hull", "hull_floor_walk", "offer", "window_floor",
           "landing_window", "landing_cell", "run_slack")  # fmt: skip

_REGISTRY = KernelRegistry(
    globals(),
    BATTERY_HELPERS + HELPERS + ("general_one_slot_into",),
    inline=BATTERY_INLINE + tuple(h for h in FLOOR_INLINE if h in HELPERS),
    before=(line_cost_to_go.compile_line_rules,),
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile

BLOCK = 32  # members of a group bounded together (16: 3-5 % slower on 31 UDDS stages)

__all__ = ["battery_current_ok_scalar", "block_floor", "battery_ocv_scalar_V", "hull_floor_walk",
           "battery_resistance_scalar_ohm", "battery_step_scalar", "member_floors",
           "previous_ratio_minimum"]  # fmt: skip


@_kernel(inline="always")
def block_floor(window, battery, block):
    """A lower bound of ``fuel + landing`` over controls with fuel ``>= f_low`` and power in
    ``[p_low, p_high]`` at SOC ``s``, or ``-inf``: ``f_low`` plus the least node of the
    cells their landings can meet (:func:`landing_window`, :func:`window_floor`).

    ``window = (minima, base, cells)`` the next map's range minima,
    ``battery = (s, v, res, cap, limits)``, ``block = (f_low, p_low, p_high)``.
    """
    minima, base, cells = window
    f_low, p_low, p_high = block
    y_low, y_high = landing_window(battery, p_low, p_high)
    if y_low > y_high:
        return np.inf  # no control of the block draws a current within the limits
    return f_low + window_floor(minima, base, cells, y_low, y_high)


@_kernel
def _previous_ratio_minimum(params, x, rows, tables, factors, numbers, line, rules):
    """``value[e * R + r, node]``, ``policy[...]``, blocks skipped, candidates evaluated,
    candidates the bounds skipped one by one and landings the general rule took.

    ``tables = (power, fuel, engine, feasible, ratio_index)``: ``(R, C)`` stage
    rows per previous ratio and each control's ratio; ``factors = (ratio, event)``:
    ``ratio[r, i]`` and ``event[e_prev, e]`` the penalty factors;
    ``numbers = (dt, capacity, i_max, i_min)``; ``line`` the next map's
    ``kernel_arguments()``; ``rules = (slot_lines, floors, groups)``:
    ``slot_lines = (grid, lower, upper, value_lower, value_upper,
    last_at_or_below, first_at_or_above)`` per slot, ``floors`` of
    :func:`member_floors` (of every previous ratio's rows, so each part of
    ``rows`` reads the same) and ``groups`` the candidates by next slot in power
    order (:func:`hevopt.dp.hev._kernels.inertia_lines.slot_members`). The
    bounds (module docstring) cover the landings the interior rule takes; a
    window that meets another cell gives no bound, and those landings take the
    slot's general rule (``boundary_line_1d`` compiled).
    """
    power, fuel, engine, feasible, ratio_index = tables
    ratio, event = factors
    capacity, limits = numbers[1], (numbers[2], numbers[3])
    dt = numbers[0]
    values, n, origin, inv_step, lower, upper, tol, first_in, last_in = line
    cells = (n, origin, inv_step, first_in, last_in)
    slot_lines, floors, (group_start, group_members) = rules
    minima, kappa_of, offset_of, monotone = floors
    grid, slot_lower, slot_upper, value_lower, value_upper, below, above = slot_lines
    n_ratio, n_cand = power.shape
    # the landings of a node the general rule takes, finished together after its groups
    # (one call per run of one slot; the choice does not depend on the order)
    general_y, general_out = np.empty(n_cand + 2), np.empty(n_cand + 2)
    general_m = np.empty(n_cand + 2, dtype=np.intp)
    n_groups = 2 * n_ratio
    n_nodes = x.size
    multi = values.size > n
    cap = dt / (3600.0 * capacity)
    value = np.full((2 * n_ratio, n_nodes), np.inf)
    policy = np.full((2 * n_ratio, n_nodes), -1, dtype=np.int32)
    best = np.empty((2, 6))
    start = np.zeros(n_groups + 1, dtype=np.intp)
    members = np.empty(n_cand + 2, dtype=np.intp)
    # the members' operands in member order (the inner loop reads them in sequence)
    m_power, m_fuel = np.empty(n_cand + 2), np.empty(n_cand + 2)
    m_slot = np.empty((n_cand + 2, 2), dtype=np.intp)
    # per member the least fuel of its block's members from it up (down) in member order:
    # what the rest of a walk could reach at best
    f_up, f_down = np.empty(n_cand + 2), np.empty(n_cand + 2)
    p_min = np.empty(n_cand)  # per block its least power (its least fuel: f_up[lo])
    block_lo = np.empty(n_cand, dtype=np.intp)
    block_hi = np.empty(n_cand, dtype=np.intp)
    block_best = np.empty(n_cand, dtype=np.intp)
    step_d, step_i, step_y = np.empty(BLOCK + 2), np.empty(BLOCK + 2), np.empty(BLOCK + 2)
    group_blocks = np.zeros(n_groups + 1, dtype=np.intp)
    group_f = np.empty(n_groups)
    group_p = np.empty((n_groups, 2))
    hull = np.empty(n_cand, dtype=np.intp)  # per group its (power, fuel) chain
    hull_at = np.zeros(n_groups + 1, dtype=np.intp)
    hull_end = np.zeros(n_groups, dtype=np.intp)
    hull_pos = np.zeros(n_groups, dtype=np.intp)
    # the battery at each node (every previous ratio reads the same)
    v_at, res_at = np.empty(n_nodes), np.empty(n_nodes)
    for node in range(n_nodes):
        v_at[node] = battery_ocv_scalar_V(params, x[node])
        res_at[node] = battery_resistance_scalar_ohm(params, x[node])
    skipped = evaluated = general = 0  # general: the landings the general rule took
    spared = 0  # members the bounds skipped one by one
    for rr in range(rows.size):
        r = rows[rr]
        # the candidates after r by next slot, by ascending power within each
        # (slot_members: adjacent members land close, so a block's window is narrow)
        for g in range(n_groups + 1):
            start[g] = group_start[r, g]
        for m in range(start[n_groups]):
            members[m] = group_members[r, m]
        # blocks of BLOCK adjacent members of a group, with their least fuel and power
        # range. A member with the power and fuel of the group's last kept one lands
        # where it does at the same cost and loses the tie to it (a lower candidate:
        # equal powers keep candidate order): drop it (at standstill every split of a
        # ratio is one such run)
        n_blocks = 0
        kept = 0
        for g in range(n_groups):
            first = kept
            group_blocks[g] = n_blocks
            for m in range(start[g], start[g + 1]):
                c = members[m]
                if kept > first:
                    prev = members[kept - 1]
                    if power[r, c] == power[r, prev] and fuel[r, c] == fuel[r, prev]:
                        continue
                members[kept] = c
                kept += 1
            g_f, g_low, g_high = np.inf, np.inf, -np.inf
            for lo in range(first, kept, BLOCK):
                hi = min(lo + BLOCK, kept)
                block_lo[n_blocks], block_hi[n_blocks] = lo, hi
                f, p_low, p_high = np.inf, np.inf, -np.inf
                for m in range(lo, hi):
                    c = members[m]
                    f = min(f, fuel[r, c])
                    p_low = min(p_low, power[r, c])
                    p_high = max(p_high, power[r, c])
                p_min[n_blocks] = p_low
                # the member a flat landing prefers: least fuel, then lowest candidate
                least = lo
                for m in range(lo + 1, hi):
                    c, c_least = members[m], members[least]
                    if fuel[r, c] < fuel[r, c_least] or (
                        fuel[r, c] == fuel[r, c_least] and c < c_least
                    ):
                        least = m
                block_best[n_blocks] = least
                g_f, g_low, g_high = min(g_f, f), min(g_low, p_low), max(g_high, p_high)
                n_blocks += 1
            group_f[g], group_p[g, 0], group_p[g, 1] = g_f, g_low, g_high
        group_blocks[n_groups] = n_blocks
        for m in range(kept):
            c = members[m]
            m_power[m], m_fuel[m] = power[r, c], fuel[r, c]
            m_slot[m, 0], m_slot[m, 1] = engine[r, c], ratio_index[c]
        for b in range(n_blocks):
            f = np.inf
            for m in range(block_lo[b], block_hi[b]):
                f = min(f, m_fuel[m])
                f_down[m] = f
            f = np.inf
            for m in range(block_hi[b] - 1, block_lo[b] - 1, -1):
                f = min(f, m_fuel[m])
                f_up[m] = f
        for g in range(n_groups):
            lo = block_lo[group_blocks[g]] if group_blocks[g] < group_blocks[g + 1] else 0
            hi = block_hi[group_blocks[g + 1] - 1] if group_blocks[g] < group_blocks[g + 1] else 0
            hull_end[g] = fuel_power_hull(m_power, m_fuel, lo, hi, hull, hull_at[g])
            hull_at[g + 1] = hull_at[g] + (hi - lo)
            hull_pos[g] = hull_at[g]
        last = last_other = -1
        for node in range(n_nodes):
            s, v, res = x[node], v_at[node], res_at[node]
            for e in range(2):
                best[e, 0] = np.inf
                best[e, 5] = -1.0
            # the last node's choice first (a tight incumbent early), from the spare
            # slot at the end of members: block -1 of group -1
            members[n_cand], members[n_cand + 1] = last, last_other
            if last >= 0:
                for m in range(n_cand, n_cand + 2):
                    c = members[m]
                    m_power[m], m_fuel[m] = power[r, c], fuel[r, c]
                    m_slot[m, 0], m_slot[m, 1] = engine[r, c], ratio_index[c]
            n_general = 0
            for g in range(-1, n_groups):
                kappa, offset = np.nan, 0.0
                if g < 0:
                    if last < 0:
                        continue
                    b_first, b_last = -1, 0
                else:
                    b_first, b_last = group_blocks[g], group_blocks[g + 1]
                    if b_first == b_last:
                        continue
                    ec = 1 if g >= n_ratio else 0  # the group's slot (ec, ic)
                    ic_g = g - ec * n_ratio
                    w_r = ratio[r, ic_g]
                    base = g * n if multi else 0
                    row = g if multi else 0
                    kappa, offset = kappa_of[node, row], offset_of[node, row]
                    if best[0, 5] >= 0 and best[1, 5] >= 0 and kappa == kappa:
                        w = (group_f[g] + kappa * group_p[g, 0] + offset) + w_r
                        if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                            skipped += b_last - b_first
                            continue
                        # the least member floor of the group (two operations a vertex)
                        h, hull_pos[g] = hull_floor_walk(
                            m_power, m_fuel, hull, hull_at[g], hull_end[g], kappa, hull_pos[g]
                        )
                        w = (h + offset) + w_r
                        if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                            skipped += b_last - b_first
                            continue
                    if best[0, 5] >= 0 and best[1, 5] >= 0:
                        w = (
                            block_floor(
                                (minima, base, cells),
                                (s, v, res, cap, limits),
                                (group_f[g], group_p[g, 0], group_p[g, 1]),
                            )
                            + w_r
                        )
                        if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                            skipped += b_last - b_first
                            continue
                for b in range(b_first, b_last):
                    if b < 0:
                        lo, hi = n_cand, n_cand + 2
                    else:
                        lo, hi = block_lo[b], block_hi[b]
                        if best[0, 5] >= 0 and best[1, 5] >= 0 and kappa == kappa:
                            # kappa >= 0: the block's least fuel and least power
                            w = (f_up[lo] + kappa * p_min[b] + offset) + w_r
                            if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                                skipped += 1
                                continue
                    # a block of one slot: its extremes first. Every test of a landing (the
                    # step's margins, the window, the cell) is monotone in the power, so where
                    # both pass, every member between them does, in a cell between theirs;
                    # order 1: those cells' nodes are equal (each member lands at flat);
                    # 2 (3): the landing value never rises (falls) with the power: one cell
                    # (va + t (vb - va) is monotone in t) or, up to run_slack, the cells of
                    # one monotone run (monotone_runs; the grid's end cells extrapolate past
                    # their outer node). Inlined: as a helper it made the pass 25 % slower
                    ends = b >= 0 and hi - lo > 2
                    order = 0
                    slack = 0.0  # how far a later landing of the walk may fall below a floor
                    if ends:
                        d_lo, i_lo, y_lo = battery_step_scalar(s, v, res, m_power[lo], dt, capacity)
                        d_hi, i_hi, y_hi = battery_step_scalar(
                            s, v, res, m_power[hi - 1], dt, capacity
                        )
                        ok = (
                            battery_current_ok_scalar(d_lo, v, i_lo, limits[0], limits[1])
                            & (y_lo >= lower - tol)
                            & (y_lo <= upper + tol)
                            & battery_current_ok_scalar(d_hi, v, i_hi, limits[0], limits[1])
                            & (y_hi >= lower - tol)
                            & (y_hi <= upper + tol)
                        )
                        if ok:
                            j_top = landing_cell(y_lo, n, origin, inv_step)
                            j_bot = landing_cell(y_hi, n, origin, inv_step)
                            if j_bot >= first_in and j_top < last_in:
                                top = base + j_top + 1
                                rises = monotone[0, base + j_bot] >= top
                                falls = monotone[1, base + j_bot] >= top
                                va, vb = values[base + j_bot], values[base + j_bot + 1]
                                if rises and falls:
                                    order, flat = 1, va
                                elif j_top == j_bot:
                                    if np.isfinite(va) and np.isfinite(vb):
                                        order = 2 if vb > va else 3
                                else:
                                    order = 2 if rises else 3 if falls else 0
                                    slack = run_slack(va, values[top])
                    if order == 1:
                        # every member lands at the value flat: the block's least
                        # (fuel, candidate) wins among them
                        evaluated += 2
                        mb = block_best[b]
                        offer(best, event, (m_fuel[mb] + flat, w_r, ec, ic_g, members[mb]), True)
                        continue
                    if order > 1:
                        # from the member landing lowest in value: each landing (less the
                        # slack) is a floor of the later members' (ties included: the key's
                        # lower bound), and with the least fuel of those left, of all of them
                        floor = -np.inf
                        for i in range(hi - lo):
                            m = hi - 1 - i if order == 2 else lo + i
                            c = members[m]
                            both = best[0, 5] >= 0 and best[1, 5] >= 0
                            if both and kappa == kappa:
                                w = (m_fuel[m] + kappa * m_power[m] + offset) + w_r
                                if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                                    spared += 1
                                    continue
                            key = (m_fuel[m] + floor, w_r, ec, ic_g, c)
                            if both and floor > -np.inf and not offer(best, event, key, False):
                                spared += 1
                                continue
                            evaluated += 1
                            y = y_lo if m == lo else y_hi
                            if lo < m < hi - 1:
                                y = battery_step_scalar(s, v, res, m_power[m], dt, capacity)[2]
                            land, interior = _line_interior(
                                y, base, values, n, origin, inv_step, first_in, last_in
                            )
                            if not interior:  # not reached (every cell of the span is)
                                general_y[n_general], general_m[n_general] = y, m
                                n_general += 1
                                continue
                            offer(best, event, (m_fuel[m] + land, w_r, ec, ic_g, c), True)
                            floor = land - slack
                            # the rest of the walk at once: its least fuel on the floor
                            if i < hi - lo - 1:  # (both incumbents are set by now)
                                rest = f_down[m - 1] if order == 2 else f_up[m + 1]
                                key = (rest + floor, w_r, ec, ic_g, -1)
                                if not offer(best, event, key, False):
                                    spared += hi - lo - 1 - i
                                    break
                        continue
                    # the block's steps first, without a branch between them (their
                    # square roots and divisions overlap), then the members in order
                    for m in range(lo + ends, hi - ends):
                        step_d[m - lo], step_i[m - lo], step_y[m - lo] = battery_step_scalar(
                            s, v, res, m_power[m], dt, capacity
                        )
                    if ends:
                        step_d[0], step_i[0], step_y[0] = d_lo, i_lo, y_lo
                        k = hi - 1 - lo
                        step_d[k], step_i[k], step_y[k] = d_hi, i_hi, y_hi
                    for m in range(lo, hi):
                        c = members[m]
                        if best[0, 5] >= 0 and best[1, 5] >= 0 and kappa == kappa:
                            w = (m_fuel[m] + kappa * m_power[m] + offset) + w_r
                            if w + event[0, ec] > best[0, 0] and w + event[1, ec] > best[1, 0]:
                                spared += 1
                                continue
                        evaluated += 1
                        d, current, y = step_d[m - lo], step_i[m - lo], step_y[m - lo]
                        ok = (
                            battery_current_ok_scalar(d, v, current, limits[0], limits[1])
                            & (y >= lower - tol)
                            & (y <= upper + tol)
                        )
                        if not ok:
                            continue
                        ec_c = m_slot[m, 0]
                        ic = m_slot[m, 1]
                        base_c = (ec_c * n_ratio + ic) * n if multi else 0
                        land, interior = _line_interior(
                            y, base_c, values, n, origin, inv_step, first_in, last_in
                        )
                        if not interior:
                            general_y[n_general], general_m[n_general] = y, m
                            n_general += 1
                            continue
                        offer(best, event, (m_fuel[m] + land, ratio[r, ic], ec_c, ic, c), True)
            general += n_general
            a = 0
            while a < n_general:
                q = m_slot[general_m[a], 0] * n_ratio + m_slot[general_m[a], 1]
                b = a + 1
                while b < n_general and (
                    m_slot[general_m[b], 0] * n_ratio + m_slot[general_m[b], 1] == q
                ):
                    b += 1
                rule = (
                    origin, inv_step, slot_lower[q], slot_upper[q],
                    value_lower[q], value_upper[q], tol, below[q], above[q],
                )  # fmt: skip
                base_q = q * n if multi else 0
                row_q = values[base_q : base_q + n]
                general_one_slot_into(general_y[a:b], row_q, grid, rule, general_out[a:b])
                for i in range(a, b):
                    land = general_out[i]
                    if land == np.inf:
                        continue  # infeasible: +inf, never chosen
                    m = general_m[i]
                    key = (m_fuel[m] + land, ratio[r, m_slot[m, 1]], m_slot[m, 0], m_slot[m, 1])
                    offer(best, event, (*key, members[m]), True)
                a = b
            last = last_other = -1
            for e in range(2):
                if best[e, 5] >= 0:
                    value[e * n_ratio + r, node] = best[e, 0]
                    policy[e * n_ratio + r, node] = int(best[e, 5])
            if best[0, 5] >= 0 and best[1, 5] >= 0:
                last, last_other = int(best[0, 5]), int(best[1, 5])
    return value, policy, skipped, evaluated, spared, general


def previous_ratio_minimum(battery, x, rows, tables, factors, dt_s, line, slot_lines, *, shared):
    """Compiled :func:`_previous_ratio_minimum`: ``(value, policy, counts...)``.

    The counts: blocks skipped, landings evaluated, controls the member bound
    skipped, landings the general rule took.

    ``tables = (power_W, fuel_g, engine_on, feasible, ratio_index)`` of shape
    ``(R, C)`` (all previous ratios; ``rows`` those to minimise over),
    ``factors = (event, ratio)``, ``line`` the next map's ``kernel_arguments()``
    and ``slot_lines`` its ``(grid, lower, upper, value_lower, value_upper)`` per
    slot (lines NaN for an empty slot); ``shared = (floors, groups)`` what every
    part of ``rows`` reads: :func:`member_floors` and
    :func:`hevopt.dp.hev._kernels.inertia_lines.slot_members` of ``tables``.
    """
    _compiled()
    params, x, plain, numbers = plain_arguments(battery, x, tables, dt_s)
    event, ratio = factors
    return _previous_ratio_minimum(
        params,
        x,
        np.asarray(rows, dtype=np.intp),
        plain,
        (np.ascontiguousarray(ratio, dtype=float), np.ascontiguousarray(event, dtype=float)),
        numbers,
        line,
        (slot_rules(*slot_lines), *shared),
    )
