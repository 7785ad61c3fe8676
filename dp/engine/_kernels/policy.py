# SPDX-License-Identifier: MIT
"""The policy map of a boundary-line stage at one state, compiled (numba).

``forward="policy"`` interpolates the stored control map at the simulated state
every stage: :meth:`hevopt.dp.engine.costtogo.line.LineCostToGo.control` with the
partners and weights of :func:`hevopt.dp.interp.boundary_line_weights_1d`, some
fifty numpy calls on one point and two full-table passes per stage.
:func:`line_control` is the same rule for one point as one loop, operation for
operation (``interp.locate``'s uniform path, ``np.clip`` and ``np.where`` as
scalar tests), so the controls are the same bit for bit
(``tests/test_dp_engine_stages.py``); a grid that ``interp.locate`` would not
take as uniform is left to numpy. Compiled on first use by the project's
registry (:mod:`hevopt.dp.jit`).
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.interp import SNAP
from hevopt.dp.jit import KernelRegistry

# False: the callers take their numpy rule (the tests compare the two)
ENABLED = True
_REGISTRY = KernelRegistry(globals(), inline={"_clip"})


@_REGISTRY.kernel
def _clip(v, low, high):
    # np.clip as np.minimum(np.maximum(v, low), high): the first operand when NaN or beyond
    if not (v > low or v != v):
        v = low
    if not (v < high or v != v):
        v = high
    return v


@_REGISTRY.kernel(error_model="numpy")
def _line_control(point, maps, lines, grid, controls, out):
    # LineCostToGo.control at one point: boundary_line_weights_1d's two partners (a node or
    # a line point) and weights, then each control's value there; False: grid not uniform
    y, slot = point
    values, policy = maps
    lower, upper, policy_lower, policy_upper = lines
    control_values, nearest = controls
    n = grid.size
    step = (grid[n - 1] - grid[0]) / (n - 1)
    for i in range(n - 1):
        if not abs((grid[i + 1] - grid[i]) - step) <= 1e-12 * step:
            return False
    lo, hi = lower[slot], upper[slot]
    defined = np.isfinite(lo) and np.isfinite(hi)
    yc = _clip(y, lo if defined else grid[0], hi if defined else grid[n - 1])
    # interp.locate's uniform path
    position = (yc - grid[0]) * (1.0 / step)
    position = _clip(position, 0.0, n - 1.0)
    rounded = np.rint(position)
    if abs(position - rounded) < SNAP:
        position = rounded
    index = min(int(position), n - 2)
    xa, xb = grid[index], grid[index + 1]
    at_lower = defined and xa <= lo
    at_upper = defined and xb >= hi
    if at_lower:
        xa = lo
    if at_upper:
        xb = hi
    width = xb - xa
    t = _clip((yc - xa) / width, 0.0, 1.0) if width > 0.0 else 0.0
    ua = at_lower or (np.isfinite(values[slot, index]) and policy[slot, index] >= 0)
    ub = at_upper or (np.isfinite(values[slot, index + 1]) and policy[slot, index + 1] >= 0)
    wa = 1.0 - t if ua else 0.0
    wb = t if ub else 0.0
    total = wa + wb
    # on an unusable node with a usable partner of zero weight: take the partner
    if total == 0.0 and ua:
        wa = 1.0
    if total == 0.0 and not ua and ub:
        wb = 1.0
    total = wa + wb
    wa = wa / total if total > 0.0 else 0.0
    wb = wb / total if total > 0.0 else 0.0
    for k in range(control_values.shape[0]):
        table = control_values[k]
        pa, pb = policy[slot, index], policy[slot, index + 1]
        if at_lower:
            pa = policy_lower[slot]
        if at_upper:
            pb = policy_upper[slot]
        va = table[pa] if pa >= 0 else np.nan
        vb = table[pb] if pb >= 0 else np.nan
        va = va if wa > 0.0 else 0.0
        vb = vb if wb > 0.0 else 0.0
        if nearest[k]:
            value = va if wa >= wb else vb
        else:
            value = wa * va + wb * vb
        out[k] = value if wa + wb > 0.0 else np.nan
    return True


def line_control(y: float, slot: int, maps, lines, grid, controls) -> np.ndarray | None:
    """The policy map's controls at one state, or None where numpy's rule must decide.

    Parameters
    ----------
    y : float
        The continuous state.
    slot : int
        Its slot.
    maps : tuple
        ``(values, policy)``, ``(slots, n)`` each: the cost-to-go and the flat control
        index at the nodes (-1 where infeasible).
    lines : tuple
        ``(lower, upper, policy_lower, policy_upper)`` per slot.
    grid : numpy.ndarray
        The continuous grid (float64).
    controls : tuple
        ``(control_values, nearest)``: the flat control grid of each control
        ``(k, n_controls)`` and whether it is taken from the nearer partner.

    Returns
    -------
    numpy.ndarray or None
        One value per control (NaN where neither partner is usable); None when
        the grid is not uniform to ``interp.locate``.
    """
    _REGISTRY.compile()
    out = np.empty(controls[0].shape[0])
    if not _line_control((float(y), int(slot)), maps, lines, grid, controls, out):
        return None
    return out
