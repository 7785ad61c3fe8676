# SPDX-License-Identifier: MIT
"""Work the inertia DP shares across previous ratios (:mod:`hevopt.dp.hev.inertia`).

A stage's rows depend on the previous ratio ``i_k-1`` only through the inertia
torque ``J_in i0 / r_w (i_k - i_k-1) / dt v``, which vanishes at standstill
(``v = 0``): there every previous ratio has the same rows, and so the same
Bellman minimum wherever its ratio factor row is also the same (no ratio-rate
weight or limit). :func:`rows_like_first` finds those ratios, so the compiled
pass evaluates one of them and the others take its results (the pass is a
function of the ratio's rows, its factor row and the stage's common data:
identical inputs, identical results, bit for bit).

The boundary lines of every previous ratio come from one pass too
(:func:`slot_lines_all`): the extreme preimages per (previous ratio, next slot)
group, searched only in the groups that can hold a line where the compiled
search applies (:func:`hevopt.dp.hev._kernels.inertia_lines.group_extremes`),
else from every candidate's.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels.inertia_lines import NextLines, PreviousRows, group_extremes


def rows_like_first(arrays, ratio_factor: np.ndarray) -> np.ndarray:
    """``same[r]``: the rows and the ratio factor row of previous ratio ``r`` are ratio 0's.

    Parameters
    ----------
    arrays : tuple of numpy.ndarray
        ``(fuel, power, engine, feasible)``, each ``(R, C)`` (the stage's rows per
        previous ratio).
    ratio_factor : numpy.ndarray
        ``(R, R)``: ``ratio_factor[r, i]`` of the transition from ratio ``r`` to ``i``.

    Returns
    -------
    numpy.ndarray of bool
        ``(R,)``, true at 0; equality bit for bit (NaN equal to NaN), so a ratio
        marked here gives the pass exactly ratio 0's inputs.
    """
    same = np.ones(ratio_factor.shape[0], dtype=bool)
    for a in (*arrays, ratio_factor):
        equal = a == a[:1]
        if a.dtype.kind == "f":
            equal |= np.isnan(a) & np.isnan(a[:1])
        same &= equal.all(axis=1)
    return same


def copy_first(value: np.ndarray, policy: np.ndarray, same: np.ndarray) -> None:
    """Give the slots ``(e, r)`` of every ratio ``r`` marked in ``same`` ratio 0's results."""
    n_ratio = same.size
    copies = np.flatnonzero(same)[1:]
    for e in range(2):
        value[e * n_ratio + copies] = value[e * n_ratio]
        policy[e * n_ratio + copies] = policy[e * n_ratio]


def slot_lines_all(stages, nxt, penalty_matrix: np.ndarray, few_preimages: bool, pool=None):
    """The per-slot lines of :meth:`hevopt.dp.hev.limits.LimitedRecursion._slot_lines`
    for every previous ratio at once: ``(lower, upper, value_lower, value_upper)``.

    The same selections (extremes, ties within 1e-12, least costs) on the
    candidates of all previous ratios at once, each ratio's keyed by ``(r, next
    slot)``; only the two slots ``(e, r)`` of ratio ``r`` keep its lines, as the
    reference loop (``InertiaRecursion.fast = False``) keeps them.

    Parameters
    ----------
    stages : hevopt.dp.hev.inertia.InertiaStages
        With the stage loaded (``stages.arrays``).
    nxt : hevopt.dp.hev.slot_lines.SlotLineCostToGo
        The next stage's map.
    penalty_matrix : numpy.ndarray
        ``[previous slot, next slot]``, ``+inf`` where forbidden.
    few_preimages : bool
        Use the compiled search (numba, no battery tables, ``lines.applies``).
    pool : tuple, optional
        ``(executor, threads)``: the compiled search's workers.
    """
    n_ratio = stages.n_ratio
    n_slots = 2 * n_ratio
    ratios = np.arange(n_ratio)
    # previous slot (e, r) of each ratio r: its row of the penalty matrix
    previous = np.stack([ratios, ratios + n_ratio], axis=1)  # (R, 2)
    penalty = penalty_matrix[previous]  # (R, 2, next slots)
    allowed = np.isfinite(penalty)
    if few_preimages:
        fuel, power, engine, feasible = stages.arrays
        rows = PreviousRows(power, fuel, engine, feasible, stages.ratio_index)
        lines = NextLines(
            np.stack([np.broadcast_to(nxt.lower, n_slots), np.broadcast_to(nxt.upper, n_slots)]),
            np.stack(
                [
                    np.broadcast_to(nxt.value_lower, n_slots),
                    np.broadcast_to(nxt.value_upper, n_slots),
                ]
            ),
            allowed,
        )
        executor, threads = pool if pool is not None else (None, 1)
        groups = stages.member_groups(executor, threads)
        extremes, group_costs = group_extremes(
            stages.battery, stages.dt, rows, lines, groups, pool=executor, threads=threads
        )
    else:
        extremes, group_costs = _every_preimage(stages, nxt)
    out = []
    for side, worst in ((0, np.inf), (1, -np.inf)):
        extreme = extremes[side].reshape(n_ratio, 1, n_slots)
        group_cost = group_costs[side].reshape(n_ratio, 1, n_slots)
        reach = np.where(allowed & np.isfinite(extreme), extreme, worst)
        line = reach.min(axis=2) if side == 0 else reach.max(axis=2)
        with np.errstate(invalid="ignore"):  # inf - inf: slots without a line
            at_line = allowed & (np.abs(extreme - line[:, :, None]) <= 1e-12)
        value = np.where(at_line, group_cost + penalty, np.inf).min(axis=2)
        # (R, 2) -> slot e * R + r
        out.append((np.where(np.isfinite(line), line, np.nan).T.ravel(), value.T.ravel()))
    (lower, value_lower), (upper, value_upper) = out
    empty = ~(lower <= upper)
    lower[empty] = upper[empty] = np.nan
    value_lower[empty] = value_upper[empty] = np.inf
    return lower, upper, value_lower, value_upper


def _every_preimage(stages, nxt):
    """:func:`group_extremes` from every candidate's preimage (numpy, any battery)."""
    n_ratio = stages.n_ratio
    n_slots = 2 * n_ratio
    fuel, power, engine, feasible = stages.arrays
    row, cand = np.nonzero(feasible)
    slots = engine[row, cand].astype(np.intp) * n_ratio + stages.ratio_index[cand]
    key = row * n_slots + slots
    cost, power = fuel[row, cand], power[row, cand]
    extremes = np.empty((2, n_ratio * n_slots))
    group_costs = np.full((2, n_ratio * n_slots), np.inf)
    for side, name, pick, worst in (
        (0, "lower", np.minimum, np.inf),
        (1, "upper", np.maximum, -np.inf),
    ):
        target = np.asarray(getattr(nxt, name), float)[slots]
        next_value = np.asarray(getattr(nxt, f"value_{name}"), float)[slots]
        usable = np.flatnonzero(np.isfinite(target) & np.isfinite(next_value))
        start = np.full(cand.size, np.nan)
        if usable.size:
            s, ok = stages.preimage_powers(power[usable], target[usable])
            start[usable[ok]] = s[ok]
        valid = np.isfinite(start)
        extremes[side] = worst
        pick.at(extremes[side], key[valid], start[valid])
        ties = valid & (np.abs(start - extremes[side][key]) <= 1e-12)
        np.minimum.at(group_costs[side], key[ties], cost[ties] + next_value[ties])
    return extremes.reshape(2, n_ratio, n_slots), group_costs.reshape(2, n_ratio, n_slots)
