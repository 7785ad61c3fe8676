# SPDX-License-Identifier: MIT
"""The extreme preimages of the (previous ratio, next slot) groups of an inertia stage.

:func:`group_extremes` gives what the array pass of
:func:`hevopt.dp.hev.inertia_share.slot_lines_all` forms from every
candidate's preimage, from a few preimages per group: per previous ratio ``r``
and next slot ``q``, the lowest feasible start onto ``q``'s lower line and the
highest onto its upper line over the candidates feasible after ``r`` that move
to ``q``, and the least ``fuel + line value`` of their ties (within 1e-12).
Each group is one call of the single-line search of
:mod:`hevopt.dp.hev._kernels.lines` (bisection to the current limit in power
order, exact preimages in a window around it), which finds the full scan's
extremes and ties bit for bit where :func:`hevopt.dp.hev._kernels.lines.applies`
holds. Only the groups that can hold a slot's line are searched: the start
rises with the power, so the preimage of a group's least (greatest) power
bounds its extreme on the lower (upper) line, and the groups go by that bound
until it passes the line found for every previous slot that may move to them;
the others keep ``+-inf`` (they are neither a line nor within 1e-12 of one, so
no line or line value changes). A stage then costs about two preimages per
group and side and a search for a few.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hevopt.dp.hev._kernels import lines as hev_lines
from hevopt.dp.hev._kernels.battery import battery_step_arguments
from hevopt.dp.jit import KernelRegistry

# the single-line search, compiled in its home module first (its helpers are there)
line_side = getattr(hev_lines._side, "py_func", hev_lines._side)
preimage_at = getattr(hev_lines._preimage_at, "py_func", hev_lines._preimage_at)

_REGISTRY = KernelRegistry(
    globals(), ("line_side", "preimage_at"), before=(hev_lines.compile_kernels,)
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile


class PreviousRows(NamedTuple):
    """A stage's rows per previous ratio, ``(R, C)``, and each control's ratio node."""

    power_W: np.ndarray
    fuel_g: np.ndarray
    engine_on: np.ndarray
    feasible: np.ndarray
    ratio_index: np.ndarray


class NextLines(NamedTuple):
    """The next map's lines per slot, ``(2, slots)``: ``[lower, upper]`` and their values;
    ``allowed[r, e, q]``: the move from slot ``(e, r)`` to slot ``q`` is allowed."""

    line: np.ndarray
    value: np.ndarray
    allowed: np.ndarray


@_kernel
def _slot_members(power, engine, feasible, ratio_index, part):
    """``(start, members)`` for the previous ratios in ``part``: see :func:`slot_members`."""
    n_ratio, n_cand = power.shape
    n_slots = 2 * n_ratio
    start = np.zeros((n_ratio, n_slots + 1), dtype=np.intp)
    members = np.empty((n_ratio, n_cand), dtype=np.intp)
    fill = np.empty(n_slots, dtype=np.intp)
    for r in part:
        for c in range(n_cand):
            if feasible[r, c]:
                start[r, engine[r, c] * n_ratio + ratio_index[c] + 1] += 1
        for q in range(n_slots):
            start[r, q + 1] += start[r, q]
            fill[q] = start[r, q]
        # by slot, then each slot sorted by (power, candidate): the order of a stable
        # sort of all the candidates by power. A slot holds a few dozen candidates in
        # or against power order (the power follows the split), so the insertion sort
        # runs on the slot in whichever direction is nearer that order
        for c in range(n_cand):
            if feasible[r, c]:
                q = engine[r, c] * n_ratio + ratio_index[c]
                members[r, fill[q]] = c
                fill[q] += 1
        for q in range(n_slots):
            a, b = start[r, q], start[r, q + 1]
            if b - a > 1 and power[r, members[r, a]] > power[r, members[r, b - 1]]:
                members[r, a:b] = members[r, a:b][::-1].copy()
            for i in range(a + 1, b):
                c = members[r, i]
                p = power[r, c]
                j = i
                while j > a:
                    prev = members[r, j - 1]
                    if not (power[r, prev] > p or (power[r, prev] == p and prev > c)):
                        break
                    members[r, j] = prev
                    j -= 1
                members[r, j] = c
    return start, members


@_kernel
def _group_extremes(cell, rows, lines, groups, part):
    """``(extreme, cost)[side, r, q]`` for the previous ratios ``r`` in ``part``:
    see :func:`group_extremes`."""
    power, fuel, engine, feasible, ratio_index = rows
    line, line_value, allowed = lines
    start, members = groups
    n_ratio, n_cand = power.shape
    n_slots = line.shape[1]
    extreme = np.empty((2, n_ratio, n_slots))
    extreme[0], extreme[1] = np.inf, -np.inf
    cost = np.full((2, n_ratio, n_slots), np.inf)
    p = np.empty(n_cand)
    order = np.arange(n_cand)
    mark = np.zeros(n_cand, dtype=np.bool_)
    key = np.empty(n_slots)
    live = np.empty(n_slots, dtype=np.intp)
    least_key = np.empty(2)
    for r in part:
        for side in range(2):
            # a bound of each group's extreme, as a key that rises away from the line
            # (the start on the lower line, minus it on the upper): the preimage of
            # the group's least power (lower line) or greatest (upper line), as the
            # start rises with the power; 1e-9 covers its round-off many times over
            n_live = 0
            for q in range(n_slots):
                a, b = start[r, q], start[r, q + 1]
                target, value = line[side, q], line_value[side, q]
                if a == b or not (np.isfinite(target) and np.isfinite(value)):
                    continue
                extreme_power = (
                    power[r, members[r, a]] if side == 0 else power[r, members[r, b - 1]]
                )
                bound = preimage_at(cell, extreme_power, target)[0]
                key[n_live] = bound - 1e-9 if side == 0 else -(bound + 1e-9)
                live[n_live] = q
                n_live += 1
            by_key = np.argsort(key[:n_live])
            least_key[:] = np.inf  # per previous engine state: the line's key so far
            for t in range(n_live):
                q, bound = live[by_key[t]], key[by_key[t]]
                # a group whose bound lies beyond the line found (by more than the
                # 1e-12 of a tie) for every previous slot that may move to it is
                # neither that line nor at it: its extreme changes no line or value
                needed = False
                for e in range(2):
                    if allowed[r, e, q] and not bound > least_key[e] + 1e-12:
                        needed = True
                if not needed:
                    continue
                a, b = start[r, q], start[r, q + 1]
                size = b - a
                for j in range(size):
                    p[j] = power[r, members[r, a + j]]
                target, value = line[side, q], line_value[side, q]
                mark[:size] = False
                s = line_side(cell, p[:size], order[:size], target, side == 0, mark[:size])
                if np.isnan(s):
                    continue
                extreme[side, r, q] = s
                least = np.inf
                for j in range(size):
                    if mark[j]:
                        least = min(least, fuel[r, members[r, a + j]] + value)
                cost[side, r, q] = least
                for e in range(2):
                    if allowed[r, e, q]:
                        least_key[e] = min(least_key[e], s if side == 0 else -s)
    return extreme, cost


def _plain_rows(rows: PreviousRows):
    return (
        np.ascontiguousarray(rows.power_W, dtype=float),
        np.ascontiguousarray(rows.fuel_g, dtype=float),
        np.ascontiguousarray(rows.engine_on, dtype=np.intp),
        np.ascontiguousarray(rows.feasible, dtype=np.bool_),
        np.ascontiguousarray(rows.ratio_index, dtype=np.intp),
    )


def slot_members(rows: PreviousRows, *, pool=None, threads=1):
    """The candidates feasible after each previous ratio by next slot, in power order.

    Returns ``(start, members)``: ``members[r, start[r, q] : start[r, q + 1]]``
    are the candidates feasible after ratio ``r`` that move to slot ``q``
    (engine state ``* R +`` ratio node), by ascending battery power (equal
    powers in candidate order). Computed once per stage for the lines and the
    Bellman minimum; ``pool`` and ``threads`` as :func:`group_extremes`'s.
    """
    _compiled()
    power, _fuel, engine, feasible, ratio_index = _plain_rows(rows)

    def run(part):
        return _slot_members(power, engine, feasible, ratio_index, part)

    return _over_parts(run, power.shape[0], pool, threads)


def _over_parts(run, n_ratio, pool, threads):
    """``run(part)`` over interleaved parts of the previous ratios, its rows merged."""
    workers = threads if pool is not None else 1
    parts = [np.arange(i, n_ratio, workers) for i in range(min(workers, n_ratio))]
    if len(parts) == 1:
        return run(parts[0])
    out = list(pool.map(run, parts))
    first = out[0]
    for part, arrays in zip(parts[1:], out[1:], strict=True):
        for into, a in zip(first, arrays, strict=True):
            into[..., part, :] = a[..., part, :]
    return first


def group_extremes(
    battery, dt_s: float, rows: PreviousRows, lines: NextLines, groups, *, pool=None, threads=1
):
    """Per side, previous ratio and next slot: the extreme feasible start and its ties' cost.

    Parameters
    ----------
    battery : hevopt.model.components.Battery
        Without tables, with :func:`hevopt.dp.hev._kernels.lines.applies` true.
    dt_s : float
    rows : PreviousRows
    lines : NextLines
    groups : tuple
        :func:`slot_members` of ``rows``.
    pool : concurrent.futures.ThreadPoolExecutor, optional
        With ``threads`` workers: runs the previous ratios in ``threads``
        interleaved parts (the kernel releases the GIL; each ratio's numbers are
        its own, so the parts change none).
    threads : int

    Returns
    -------
    extreme, cost : numpy.ndarray
        ``(2, R, slots)``: side 0 the lowest start onto the lower line (``+inf``
        without a feasible candidate or line), side 1 the highest onto the upper
        one (``-inf``); ``cost`` the least ``fuel + line value`` of the
        candidates within 1e-12 of the extreme (``+inf`` without one). A group
        beyond every line it may hold (module docstring) is left at ``+-inf``
        and ``+inf``: the lines and line values formed from these are those of
        every group's.
    """
    _compiled()
    cell = tuple(battery_step_arguments(battery, dt_s))  # plain: numba's fast typing path
    next_lines = (
        np.ascontiguousarray(lines.line, dtype=float),
        np.ascontiguousarray(lines.value, dtype=float),
        np.ascontiguousarray(lines.allowed, dtype=np.bool_),
    )
    plain = _plain_rows(rows)

    def run(part):
        return _group_extremes(cell, plain, next_lines, groups, part)

    return _over_parts(run, plain[0].shape[0], pool, threads)
