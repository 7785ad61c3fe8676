# SPDX-License-Identifier: MIT
"""Compiled checks of a block's model outputs (numba): feasibility and clamped landings.

:func:`hevopt.dp.engine.evaluation.evaluate_stage` checks what the model returns
on every block: a finite stage cost, each continuous next state inside its grid
(with a slack of 1e-9 steps), the landing clamped onto the grid. On the small
blocks of the line refinement and the forward passes (a few dozen pairs, some
ten thousand calls per solve) those dozen numpy calls per block cost more in
overhead than in arithmetic. :func:`cost_feasible` and :func:`landings` are the
same operations as one loop each, elementwise and in the same order (numpy's
``maximum``/``minimum`` keep the first operand when it is NaN or strictly
beyond, the second otherwise), so the outputs are the same bit for bit. They
report a NaN (or ``-inf`` cost) where it matters instead of raising: the caller
then runs the numpy checks, which name the point. Compiled on first use by the
project's registry (:mod:`hevopt.dp.jit`).
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.jit import KernelRegistry

# False: the callers take their numpy rule (the tests compare the two)
ENABLED = True
_REGISTRY = KernelRegistry(globals())


@_REGISTRY.kernel
def _cost_feasible(cost, allowed, use_allowed, feasible):
    # feasible = allowed & isfinite(cost); False when a NaN or -inf cost is allowed
    rows, cols = feasible.shape
    for r in range(rows):
        for c in range(cols):
            v = cost[r, c]
            ok = use_allowed == 0 or allowed[r, c]
            if ok and (v != v or v == -np.inf):
                return False
            feasible[r, c] = ok and np.isfinite(v)
    return True


@_REGISTRY.kernel
def _landings(raw, bounds, feasible, clamped):
    # feasible &= first - slack <= raw <= last + slack; clamped = the landing clipped onto
    # [first, last], first where infeasible; False when a feasible landing is NaN
    low, high, first, last = bounds
    rows, cols = feasible.shape
    for r in range(rows):
        for c in range(cols):
            if feasible[r, c] and raw[r, c] != raw[r, c]:
                return False
    for r in range(rows):
        for c in range(cols):
            v = raw[r, c]
            ok = feasible[r, c] and v >= low and v <= high
            feasible[r, c] = ok
            if not ok:
                v = first
            # np.maximum then np.minimum: the first operand when NaN or strictly beyond
            if not (v > first or v != v):
                v = first
            if not (v < last or v != v):
                v = last
            clamped[r, c] = v
    return True


def cost_feasible(cost: np.ndarray, allowed: np.ndarray | None, feasible: np.ndarray) -> bool:
    """``feasible = allowed & isfinite(cost)`` in place (2-D); False on an allowed NaN or -inf."""
    _REGISTRY.compile()
    use = 0 if allowed is None else 1
    return bool(_cost_feasible(cost, feasible if allowed is None else allowed, use, feasible))


def landings(raw: np.ndarray, bounds, feasible: np.ndarray, clamped: np.ndarray) -> bool:
    """Landings inside the grid and clamped onto it, in place (2-D); False on a feasible NaN.

    ``bounds`` is ``(low, high, first, last)``: the grid ends with and without the slack.
    """
    _REGISTRY.compile()
    return bool(_landings(raw, bounds, feasible, clamped))


@_REGISTRY.kernel
def _one_state(cost, allowed, use_allowed, raw, bounds, feasible, clamped):
    # _cost_feasible then _landings: the checks of a one-state block
    if not _cost_feasible(cost, allowed, use_allowed, feasible):
        return False
    return _landings(raw, bounds, feasible, clamped)


def one_state(cost: np.ndarray, allowed: np.ndarray | None, raw: np.ndarray, bounds):
    """:func:`cost_feasible` and :func:`landings` of a one-state block in one call (2-D).

    Returns ``(ok, feasible, clamped)``; ``ok`` False on an allowed NaN or ``-inf``
    cost or a feasible NaN landing (the outputs are then meaningless).
    """
    _REGISTRY.compile()
    feasible, clamped = np.empty(cost.shape, dtype=np.bool_), np.empty(cost.shape)
    use = 0 if allowed is None else 1
    given = feasible if allowed is None else allowed  # (unread without a mask)
    # arrays as arguments, not in tuples nor returned: each costs a microsecond a call
    ok = _one_state(cost, given, use, raw, bounds, feasible, clamped)
    return bool(ok), feasible, clamped


@_REGISTRY.kernel
def _row_minimum(cost, landing, feasible, best, best_q):
    # q = where(feasible & isfinite(landing), cost + landing, inf); np.argmin of each row
    # (the first minimum, the first NaN if any) and its value
    rows, cols = feasible.shape
    for r in range(rows):
        at, low = 0, np.inf
        for c in range(cols):
            v = landing[r, c]
            q = cost[r, c] + v if feasible[r, c] and np.isfinite(v) else np.inf
            if c == 0 or q < low or (q != q and low == low):
                at, low = c, q
        best[r] = at
        best_q[r] = low


def row_minimum(cost: np.ndarray, landing: np.ndarray, feasible: np.ndarray):
    """``(best, best_q)``: ``np.argmin`` of each row of the Bellman sum and its value (2-D).

    The sum is ``cost + landing`` where ``feasible`` and the landing is finite,
    ``+inf`` elsewhere, as the numpy minimum forms it.
    """
    _REGISTRY.compile()
    rows = feasible.shape[0]
    best = np.empty(rows, dtype=np.int64)
    best_q = np.empty(rows)
    _row_minimum(cost, landing, feasible, best, best_q)
    return best, best_q
