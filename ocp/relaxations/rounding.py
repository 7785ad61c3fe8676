# SPDX-License-Identifier: MIT
"""Rounding a relaxed engine multiplier to a schedule: combinatorial integral approximation.

Given the relaxed multiplier ``sigma_k in [0, 1]`` of the outer-convexified NLP
(:mod:`hevopt.ocp.hev.convexified`), the combinatorial integral approximation (CIA, Sager,
Jung and Kirches 2011) picks the binary schedule ``b`` whose running integral stays
close to the multiplier's, which bounds the change of the state trajectory by the
integrality gap. Here it also prices the engine events, so the rounding respects the
event penalty of the cost J::

    minimise  w * sum_k |D_k|  +  c * sum_k |b_k - b_k-1|,   D_k = sum_{j<=k} (sigma_j - b_j)

with ``b_k = 0`` where the engine cannot run, ``b_k = 1`` where only it can,
``b_-1`` the initial engine state and optionally ``|D_k| <= D_max``.
``D_k = S_k - B_k`` with ``S_k`` the multiplier's prefix sum (data) and ``B_k``
the number of on stages so far, an integer in ``0..k+1``: a DP over (engine
state, ``B_k``) solves the problem exactly, in ``O(N^2)`` numpy operations
(0.2 s for N = 1369). The package lists hold no CIA solver (pycombina, the
reference implementation, is not among them), and this
exact DP fits in a page, so it is written here.
"""

from __future__ import annotations

import numpy as np


def cia_objective(
    sigma, schedule, *, switch_cost: float, deviation_weight: float = 1.0, initial_on: int = 0
) -> float:
    """The CIA objective of a binary ``schedule`` against the multiplier ``sigma``."""
    sigma = np.asarray(sigma, dtype=float)
    b = np.asarray(schedule, dtype=float)
    deviation = np.cumsum(sigma - b)
    previous = np.concatenate([[float(initial_on)], b[:-1]])
    switches = np.abs(b - previous).sum()
    return float(deviation_weight * np.abs(deviation).sum() + switch_cost * switches)


def cia_schedule(
    sigma,
    allowed=None,
    *,
    switch_cost: float,
    deviation_weight: float = 1.0,
    initial_on: int = 0,
    max_deviation: float = np.inf,
    required=None,
) -> np.ndarray:
    """The exact minimiser of the CIA objective with switching cost (module docstring).

    Parameters
    ----------
    sigma : array_like
        Relaxed multiplier per stage, in [0, 1].
    allowed : array_like of bool, optional
        Stages where the engine may run (default: all).
    switch_cost : float
        Cost ``c`` of one engine event (same unit as ``deviation_weight``).
    deviation_weight : float
        Weight ``w`` of one stage of accumulated deviation.
    initial_on : {0, 1}
        Engine state before the first stage.
    max_deviation : float
        Hard bound ``D_max`` on ``|D_k|`` (default none).
    required : array_like of bool, optional
        Stages where the engine must run (the engine-off mode is infeasible there).

    Returns
    -------
    numpy.ndarray
        The schedule (0/1 floats). Ties go to the engine off.

    Raises
    ------
    ValueError
        For a malformed input, or no schedule meeting ``max_deviation``.
    """
    sigma = np.asarray(sigma, dtype=float).ravel()
    n = sigma.size
    allowed = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool).ravel()
    required = np.zeros(n, bool) if required is None else np.asarray(required, bool).ravel()
    if allowed.size != n or not np.all((sigma >= -1e-9) & (sigma <= 1 + 1e-9)):
        raise ValueError("cia_schedule: sigma must lie in [0, 1], allowed match its length")
    if switch_cost < 0 or deviation_weight < 0 or initial_on not in (0, 1):
        raise ValueError("cia_schedule: costs must be >= 0 and initial_on 0 or 1")
    prefix = np.cumsum(sigma)
    counts = np.arange(n + 1)  # B: on stages so far
    value = np.full((2, n + 1), np.inf)
    value[initial_on, 0] = 0.0
    came_from = np.zeros((n, 2, n + 1), dtype=np.int8)  # previous engine state
    for k in range(n):
        new = np.full((2, n + 1), np.inf)
        for b in (0, 1):
            if (b == 1 and not allowed[k]) or (b == 0 and required[k]):
                continue
            # from state (p, B) to (b, B + b)
            stay = value[b] if b == 0 else np.concatenate([[np.inf], value[1][:-1]])
            move = value[1 - b] + switch_cost
            if b == 1:
                move = np.concatenate([[np.inf], move[:-1]])
            best = np.minimum(stay, move)
            came_from[k, b] = np.where(move < stay, 1 - b, b)
            deviation = np.abs(prefix[k] - counts)
            cost = deviation_weight * deviation
            cost = np.where(deviation <= max_deviation + 1e-12, cost, np.inf)
            new[b] = best + cost
        value = new
    state, count = np.unravel_index(int(np.argmin(value)), value.shape)
    if not np.isfinite(value[state, count]):
        raise ValueError(f"cia_schedule: no schedule keeps |D_k| <= {max_deviation:g}")
    schedule = np.zeros(n)
    for k in range(n - 1, -1, -1):
        schedule[k] = state
        previous = int(came_from[k, state, count])
        count -= state
        state = previous
    return schedule
