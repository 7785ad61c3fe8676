# SPDX-License-Identifier: MIT
"""A per-control lower bound of ``fuel + landing`` for the inertia's compiled pass.

:func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum` skips a group or
a block of controls where a bound of their least total exceeds both incumbents;
the survivors (about 23 of 1681 controls per previous ratio and node on UDDS
at the reference grid) each cost a battery step and a landing. This module's
bound is linear in a control's fuel and battery power, so it costs two
operations per control and is tight per control (a block's bound pairs its
least fuel with its least power, which belong to different members):

* the interior rule interpolates linearly between two finite nodes of the next
  map, so its value is at least any line under the lower convex hull of the
  nodes (:func:`lower_hulls`, a tangent at the expected landing:
  :func:`map_line`, :func:`tangent_floor`);
* the current ``I(P) = (v - sqrt(v^2 - 4 res P)) / (2 res)`` of a power ``P`` is
  convex in ``P``, so it is at least its tangent at any power ``P0``; where the
  hull's slope is ``<= 0`` (more charge costs no more) the landing
  ``s - I cap`` is then at most the tangent's, and the line's value at it is a
  lower bound of the landing value.

The bound holds only for landings the interior rule takes; the caller applies
it where every landing the controls' currents allow lies in interior cells
within the grid. These, the window bound's range minima and landing window, the
next map's monotone runs (:func:`monotone_runs`) and the incumbents' rule of
choice are plain functions the kernel module compiles with its own
(:mod:`hevopt.dp.hev._kernels.inertia` registers them): they call no other
kernel.
"""

from __future__ import annotations

import numpy as np

FLOOR_INLINE = (
    "map_line",
    "tangent_floor",
    "offer",
    "window_floor",
    "landing_window",
    "hull_floor_walk",
    "landing_cell",
    "run_slack",
)


def lower_hulls(values, n, first_in, last_in):
    """The lower convex hull of the finite nodes ``first_in .. last_in`` of every row.

    ``values`` holds rows of ``n`` nodes back to back (one row per slot, or one
    row). Returns ``(node, value, size, least)``: per row the hull's vertices in
    node units (``node[row, :size[row]]``, increasing) and their values, and the
    vertex of the least value (``-1`` for a row without finite node).
    """
    rows = values.size // n
    node = np.empty((rows, n))
    value = np.empty((rows, n))
    size = np.zeros(rows, dtype=np.intp)
    least = np.full(rows, -1, dtype=np.intp)
    for row in range(rows):
        k = 0
        for j in range(first_in, last_in + 1):
            v = values[row * n + j]
            if not np.isfinite(v):
                continue
            # drop the last vertex while it is on or above the chord to the new node
            while k >= 2:
                j0, v0 = node[row, k - 2], value[row, k - 2]
                j1, v1 = node[row, k - 1], value[row, k - 1]
                if (v1 - v0) * (j - j0) >= (v - v0) * (j1 - j0):
                    k -= 1
                else:
                    break
            node[row, k], value[row, k] = j, v
            k += 1
        size[row] = k
        best = np.inf
        for i in range(k):
            if value[row, i] < best:
                best, least[row] = value[row, i], i
    return node, value, size, least


def map_line(hull, row, at, position, battery, reference_W, window):
    """``(slope, anchor_j, anchor_v, vertex)``: a line under the next map where landings are.

    ``hull = (node, value, size, least)`` of :func:`lower_hulls`; ``row`` the
    next slot's row; ``at`` a vertex to start the search from (the last call's
    ``vertex`` of the row: the tangent points move little from node to node);
    ``position`` the node ``s`` in node units of the next map (``(s - origin) /
    step``); ``battery = (v, res, cap_nodes)``, ``cap_nodes`` the SOC per ampere
    in node units; ``reference_W`` a power whose landing picks the hull's
    segment; ``window = (values, base, j_low, j_high)`` the row's nodes (from
    ``values[base]``) that every landing lies between (their cells' nodes
    ``j_low .. j_high + 1``, finite).

    ``anchor_v + slope (j - anchor_j)`` (node units, ``slope <= 0``) has the
    slope of the hull at ``reference_W``'s landing and lies under the window's
    nodes (through the lowest ``value - slope node``), so under the
    interpolation wherever a landing can be; ``slope`` is NaN where no bound is
    given (no hull, or the power beyond the discriminant's root).
    """
    node, value, size, least = hull
    v, res, cap_nodes = battery
    k = size[row]
    if k == 0:
        return np.nan, 0.0, 0.0, at
    discriminant = v * v - 4.0 * res * reference_W
    if not discriminant > 0.0:
        return np.nan, 0.0, 0.0, at
    current = (v - np.sqrt(discriminant)) / (2.0 * res)
    # the expected landing of P0 and the hull's segment there
    y0 = position - current * cap_nodes
    i = min(max(at, 0), max(k - 2, 0))
    while i > 0 and node[row, i] > y0:
        i -= 1
    while i < k - 2 and node[row, i + 1] < y0:
        i += 1
    slope = 0.0
    if k >= 2:
        slope = (value[row, i + 1] - value[row, i]) / (node[row, i + 1] - node[row, i])
    if slope > 0.0:
        # the landing is bounded from above only: a rising line gives no bound there,
        # a horizontal line under the window's nodes does
        slope = 0.0
    # the line slope (j - j0) + v0 under the window's nodes: through its lowest one
    values, first, j_low, j_high = window
    anchor_j, anchor_v = float(j_low), values[first + j_low]
    for j in range(j_low + 1, j_high + 2):
        if values[first + j] - slope * (j - anchor_j) < anchor_v:
            anchor_j, anchor_v = float(j), values[first + j]
    return slope, anchor_j, anchor_v, i


def tangent_floor(line, position, battery, reference_W):
    """``(kappa, offset)``: ``fuel + kappa P + offset <= fuel + landing`` (NaN kappa: no bound).

    For every control of power ``P`` whose step is accepted and whose landing the
    interior rule takes inside the window ``line = (slope, anchor_j, anchor_v,
    ...)`` of :func:`map_line` was found for. The current ``I(P)`` is convex, so
    at least its tangent at ``reference_W``; with ``slope <= 0`` the line's value
    at the tangent's landing is then at most the line's at the landing. Any
    tangent point gives a valid bound, the nearest to the members the tightest.
    ``battery = (v, res, cap_nodes)`` and ``position`` as :func:`map_line`'s.
    """
    slope, anchor_j, anchor_v = line[0], line[1], line[2]
    v, res, cap_nodes = battery
    discriminant = v * v - 4.0 * res * reference_W
    if not (discriminant > 0.0 and slope == slope):
        return np.nan, 0.0
    root = np.sqrt(discriminant)
    current = (v - root) / (2.0 * res)
    slope_I = 1.0 / root  # dI/dP at P0
    # landing (node units) <= position - cap_nodes (I0 + (P - P0) slope_I - 1e-3): a
    # milliampere covers the round-off of the step and of the node position many times
    kappa = -slope * cap_nodes * slope_I
    base = position - anchor_j - cap_nodes * (current - reference_W * slope_I) + 1e-3 * cap_nodes
    offset = anchor_v + slope * base
    margin = 1e-8 * (abs(anchor_v) + abs(slope) * (abs(base) + abs(cap_nodes) + 1.0) + 1.0)
    return kappa, offset - margin


def range_minima(values, n, reach):
    """``table[l, i] = min(values[i : i + 2**l])`` (a sparse table), non-finite values as ``-inf``.

    The window bound reads the least node of a run of cells in two look-ups
    instead of a loop over them; a non-finite node anywhere in the run makes
    the minimum ``-inf`` (the bound gives up there, as the interior rule does).
    ``values`` holds rows of ``n`` nodes. Up to ``reach`` cells past a row's end
    node (the landing tolerance over the step) the interior rule extrapolates
    the end cell, by at most ``reach`` times its difference: each end node
    enters lowered by twice that.
    """
    size = values.size
    levels = 1
    while (1 << levels) <= size:
        levels += 1
    table = np.empty((levels, size))
    for i in range(size):
        v = values[i]
        table[0, i] = v if np.isfinite(v) else -np.inf
    for end in range(0, size if n > 1 else 0, n):
        for j, k in ((end, end + 1), (end + n - 1, end + n - 2)):
            if np.isfinite(values[j]) and np.isfinite(values[k]):
                table[0, j] = values[j] - 2.0 * reach * abs(values[k] - values[j])
    for lev in range(1, levels):
        half = 1 << (lev - 1)
        for i in range(size):
            a = table[lev - 1, i]
            if i + half < size:
                a = min(a, table[lev - 1, i + half])
            table[lev, i] = a
    return table


def offer(best, event, candidate, take):
    """Does a candidate beat an incumbent ``best[e]`` of either slot? With ``take``, it
    replaces each incumbent it beats.

    ``candidate = (fuel + landing, ratio factor, engine state, ratio node,
    control)``; ``best[e] = (total, engine state, fuel + landing + ratio factor,
    ratio node, fuel + landing, control)``, compared in that lexicographic order:
    the choice of the group minimum and the separable pass (module docstring),
    whatever the order of evaluation. Every element is non-decreasing in ``fuel +
    landing`` (adding a constant is monotone in floating point), so a candidate
    offered with a lower bound of its ``fuel + landing`` in place of the value
    that does not beat either incumbent (``take`` False) cannot be chosen: ties
    included, which a bound on the total alone must leave to the evaluation.
    """
    xc, w_ratio, ec_c, ic, c = candidate
    wc = xc + w_ratio
    beaten = False
    for e in range(2):
        t = wc + event[e, ec_c]
        if t != best[e, 0]:
            better = t < best[e, 0]
        elif ec_c != best[e, 1]:
            better = ec_c < best[e, 1]
        elif wc != best[e, 2]:
            better = wc < best[e, 2]
        elif ic != best[e, 3]:
            better = ic < best[e, 3]
        elif xc != best[e, 4]:
            better = xc < best[e, 4]
        else:
            better = c < best[e, 5]
        if better:
            beaten = True
            if take:
                best[e, 0], best[e, 1], best[e, 2] = t, ec_c, wc
                best[e, 3], best[e, 4], best[e, 5] = ic, xc, c
    return beaten


def window_floor(minima, base, cells, y_low, y_high):
    """A lower bound of every interior landing in ``[y_low, y_high]``, or ``-inf``.

    ``minima`` the next map's :func:`range_minima`; ``cells = (n, origin,
    inv_step, first_in, last_in)``: its grid and the range of cells its interior
    rule takes.

    The interior rule interpolates between the two finite nodes of a cell strictly
    between the lines, so its value is at least the least node of the cells the
    window meets, less round-off (the relative 1e-8 covers the interpolation; an
    end node enters ``minima`` lowered by what the rule's extrapolation up to the
    landing tolerance past it can lose). ``-inf`` where the
    window meets a cell the interior rule does not take (a line, an infinite
    node): those landings go to the general rule, which this bound does not cover.
    """
    n, origin, inv_step, first_in, last_in = cells
    j_low = int(np.floor((y_low - origin) * inv_step))
    j_high = int(np.floor((y_high - origin) * inv_step))
    j_low = min(max(j_low, 0), n - 2)
    j_high = min(max(j_high, 0), n - 2)
    if j_low < first_in or j_high >= last_in:
        return -np.inf
    # the nodes j_low .. j_high + 1: two overlapping runs of 2**lev nodes
    a, b = base + j_low, base + j_high + 1
    lev = 0
    while (2 << lev) <= b - a + 1:
        lev += 1
    low = min(minima[lev, a], minima[lev, b - (1 << lev) + 1])
    if not np.isfinite(low):
        return -np.inf
    return low - 1e-8 * (abs(low) + 1.0)


def landing_window(battery, p_low, p_high):
    """``(y_low, y_high)``: every accepted landing of a power in ``[p_low, p_high]`` lies there.

    ``battery = (s, v, res, cap, limits)``
    (:func:`hevopt.dp.hev._kernels.inertia.block_floor`); ``y_low > y_high`` where
    no power of the range draws a current within the limits.
    """
    s, v, res, cap, limits = battery
    i_max, i_min = limits
    i_low = max(p_low / v, i_min)
    drop = v - res * (i_max if p_high >= 0 else i_min)
    i_high = min(p_high / drop, i_max) if drop > 0 else i_max
    if i_low > i_high:
        return np.inf, -np.inf
    return s - i_high * cap - 1e-9, s - i_low * cap + 1e-9


def fuel_power_hull(power, fuel, lo, hi, hull, k0):
    """The lower-left convex chain of the points ``(power[m], fuel[m])``, ``lo <= m < hi``.

    The members come by ascending power; the chain's vertices (member indices)
    go to ``hull[k0:]``, from the least power to the least fuel, and the end is
    returned. For ``kappa >= 0`` the least ``fuel + kappa power`` of the members
    is at one of them (a line of slope ``-kappa`` under every point touches the
    lower hull where its slope is ``-kappa``, between those two vertices).
    """
    k = k0
    for m in range(lo, hi):
        p, f = power[m], fuel[m]
        if k > k0 and power[hull[k - 1]] == p:  # equal power: the lower fuel only
            if fuel[hull[k - 1]] <= f:
                continue
            k -= 1
        # drop the last vertex while it is on or above the chord to the new point
        while k - k0 >= 2:
            a, b = hull[k - 2], hull[k - 1]
            if (fuel[b] - fuel[a]) * (p - power[a]) >= (f - fuel[a]) * (power[b] - power[a]):
                k -= 1
            else:
                break
        hull[k] = m
        k += 1
    least = k0
    for i in range(k0, k):
        if fuel[hull[i]] < fuel[hull[least]]:
            least = i
    return least + 1 if k > k0 else k0


def hull_floor_walk(power, fuel, hull, a, b, kappa, start):
    """``min fuel + kappa power`` over a group's members by a descent along its chain
    ``hull[a:b]`` from the vertex ``start``: ``(floor, vertex)``, ``+inf`` if empty.

    ``fuel + kappa power`` is convex along the chain, so a vertex no greater than
    its neighbours is the least one up to the round-off of the chain's tests; less
    a relative 1e-12 for it (a member the chain dropped may lie under it by that).
    """
    if b <= a:
        return np.inf, start
    i = min(max(start, a), b - 1)
    m = hull[i]
    h = fuel[m] + kappa * power[m]
    while i > a:
        m = hull[i - 1]
        g = fuel[m] + kappa * power[m]
        if g > h:
            break
        i, h = i - 1, g
    while i < b - 1:
        m = hull[i + 1]
        g = fuel[m] + kappa * power[m]
        if g >= h:
            break
        i, h = i + 1, g
    m = hull[i]
    scale = abs(fuel[m]) + abs(kappa * power[m]) + 1.0
    return h - 1e-12 * scale, i


def monotone_runs(values, n):
    """``end[0, i]`` (``end[1, i]``): the last node of the run from ``i`` in ``i``'s row over
    which the nodes are finite and never fall (never rise).

    ``values`` rows of ``n`` nodes back to back; ``end[., i] = i`` where the run
    stops at ``i`` (the next node breaks it, is non-finite, or ``i`` is the row's
    last). Within one cell the interior rule's ``va + t (vb - va)`` is monotone in
    the landing (each operation rounds monotonically); across the cells of a run
    it is monotone up to its round-off, :func:`run_slack` of the run's end nodes.
    Where both runs cover a span its nodes are all equal, and each landing there
    takes that value exactly (``va + t * 0``).
    """
    end = np.empty((2, values.size), dtype=np.intp)
    for row in range(values.size // n):
        base = row * n
        end[0, base + n - 1] = end[1, base + n - 1] = base + n - 1
        for j in range(n - 2, -1, -1):
            i = base + j
            va, vb = values[i], values[i + 1]
            finite = np.isfinite(va) and np.isfinite(vb)
            end[0, i] = end[0, i + 1] if finite and vb >= va else i
            end[1, i] = end[1, i + 1] if finite and vb <= va else i
    return end


RUN_SLACK_REL = 2.0**-48
RUN_SLACK_ABS = 1e-300


def run_slack(va, vb):
    """How far an interior landing value may fall below an earlier one along a run.

    ``va``, ``vb`` the end nodes of a run of :func:`monotone_runs` (the largest
    magnitude of a monotone run is at an end: ``M = max(|va|, |vb|)``). The
    interior rule computes ``z = va' + t (vb' - va')`` for the landing's cell
    ``(va', vb')`` in three rounded operations with ``|t| <= 1 + 1e-9`` (an end
    cell extrapolates by the landing tolerance), so it lies within ``7.1 u M``
    (``u = 2**-53``) of the exact value, and in exact arithmetic the values of a
    run never fall along it. So a later landing's value is at least an earlier
    one's less ``2 * 7.1 u M``; the slack ``2**-48 M`` is 32 u M, plus ``1e-300``
    for subnormal round-off. Steps ``vb' - va'`` need not be exact.
    """
    return RUN_SLACK_REL * max(abs(va), abs(vb)) + RUN_SLACK_ABS


def landing_cell(y, n, origin, inv_step):
    """The cell :func:`hevopt.dp.kernels._line_interior` interpolates a landing ``y`` in
    (its node ``j``, the same operations; monotone in ``y``)."""
    j = int((y - origin) * inv_step)
    return min(max(j, 0), n - 2)
