# SPDX-License-Identifier: MIT
"""Compiled bookkeeping of the vectorised Illinois iteration (numba).

:func:`hevopt.dp.engine.illinois.illinois` refines the crossings of a boundary-line
stage on the model: each iteration is one call of the model on the crossings
still iterating and some fifteen numpy passes over a few dozen entries to
update the brackets, each costing more in call overhead than in arithmetic;
as many again select the crossings to refine and form the lines from the roots.
:func:`start` and :func:`update`, :func:`pick` and :func:`side_lines` are those
passes as one loop each, operation
for operation the numpy rule's (the same products, quotients and comparisons in
the same order, elementwise), so the roots are the same bit for bit
(``tests/test_dp_engine_stages.py``). Compiled on first use by the project's
registry (:mod:`hevopt.dp.jit`) with numpy's error model (0/0 is NaN there).
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.jit import KernelRegistry

# False: the callers take their numpy rule (the tests compare the two)
ENABLED = True
_REGISTRY = KernelRegistry(globals(), inline={"_secant", "_row_extreme"})
# the fields of one side of the line candidates (hevopt.dp.engine._kernels.lines)
FIELDS = ("", "_cell", "_target", "_ya", "_yb")


@_REGISTRY.kernel(error_model="numpy")
def _secant(a, b, fa, fb):
    # the regula falsi point, or the midpoint where the two residuals are equal
    if fb != fa:
        return (a * fb - b * fa) / (fb - fa)
    return 0.5 * (a + b)


@_REGISTRY.kernel(error_model="numpy")
def _start(bracket, xtol, root, active):
    # numpy: root = where(fb != fa, secant, midpoint); active = (fa fb < 0) & (|b - a| > xtol)
    a, b, fa, fb = bracket
    count = 0
    for i in range(a.size):
        root[i] = _secant(a[i], b[i], fa[i], fb[i])
        active[i] = fa[i] * fb[i] < 0.0 and abs(b[i] - a[i]) > xtol
        count += active[i]
    return count


@_REGISTRY.kernel(error_model="numpy")
def _update(bracket, fr, tols, root, active):
    # one Illinois step on the entries still active, as illinois() does it in numpy:
    # drop non-finite and converged residuals, flip or keep (halving the kept end's
    # residual), move the far end to the root, stop on a short bracket, next secant point
    a, b, fa, fb = bracket
    xtol, ftol = tols
    count = 0
    for i in range(a.size):
        if not active[i]:
            continue
        r = fr[i]
        if not np.isfinite(r) or abs(r) <= ftol:
            active[i] = False
            continue
        if r * fb[i] < 0.0:
            a[i] = b[i]
            fa[i] = fb[i]
        else:
            fa[i] = 0.5 * fa[i]
        b[i] = root[i]
        fb[i] = r
        if abs(b[i] - a[i]) > xtol:
            root[i] = _secant(a[i], b[i], fa[i], fb[i])
            count += 1
        else:
            active[i] = False
    return count


def start(bracket, xtol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """``(root, active, count)``: the first secant points and the brackets to iterate.

    ``bracket`` is ``(a, b, fa, fb)``, float64 arrays of one length (updated by
    :func:`update` in place).
    """
    _REGISTRY.compile()
    root = np.empty(bracket[0].size)
    active = np.empty(bracket[0].size, dtype=np.bool_)
    count = _start(bracket, float(xtol), root, active)
    return root, active, int(count)


def update(bracket, fr, tols, root, active) -> int:
    """One Illinois step in place from the residuals ``fr``; returns the entries still active.

    ``tols`` is ``(xtol, ftol)``; ``root`` and ``active`` are :func:`start`'s.
    """
    return int(_update(bracket, fr, (float(tols[0]), float(tols[1])), root, active))


@_REGISTRY.kernel(error_model="numpy")
def _row_extreme(side, values, si, n_u):
    # np.min (side 0) or np.max (side 1) of row si: NaN first, as numpy propagates it
    extreme = values[si, 0]
    for j in range(1, n_u):
        v = values[si, j]
        if extreme != extreme:
            break
        if v != v or (v < extreme if side == 0 else v > extreme):
            extreme = v
    return extreme


@_REGISTRY.kernel(error_model="numpy")
def _pick_side(side, candidates, reach, grid, out, n):
    # the crossings of one side within reach of its slot's extreme (np.min / np.max over
    # the controls, NaN first), in np.nonzero's row-major order, appended from entry n on
    point, cell, target, ya, yb = candidates
    d_out, j_out, c_out, t_out, a_out, b_out, fa_out, fb_out = out
    s, n_u = point.shape
    for si in range(s):
        extreme = _row_extreme(side, point, si, n_u)
        for j in range(n_u):
            c = cell[si, j]
            if c >= 0 and abs(point[si, j] - extreme) <= reach:
                aim = target[si, j]
                d_out[n], j_out[n], c_out[n], t_out[n] = si, j, c, aim
                a_out[n], b_out[n] = grid[c], grid[c + 1]
                fa_out[n], fb_out[n] = ya[si, j] - aim, yb[si, j] - aim
                n += 1
    return n


@_REGISTRY.kernel(error_model="numpy")
def _side_line(side, point, picked, first, last, lines):
    # the refined crossings (root clipped into its cell as np.minimum(np.maximum(...))) in
    # place of their estimates, then the slot's extreme over the controls (NaN first), NaN
    # where it is not finite
    d, j, root, a, b = picked
    values = point.copy()
    for i in range(first, last):
        r = root[i]
        if not (r > a[i] or r != r):
            r = a[i]
        if not (r < b[i] or r != r):
            r = b[i]
        values[d[i], j[i]] = r
    s, n_u = values.shape
    for si in range(s):
        extreme = _row_extreme(side, values, si, n_u)
        lines[side, si] = extreme if np.isfinite(extreme) else np.nan


def pick(found, reach: float, grid: np.ndarray):
    """The crossings of both sides to refine: ``(d, j, cell, target, xa, xb, fa, fb), n_low``.

    The selection of :func:`hevopt.dp.engine.lines._refine_lines` (the crossings
    within ``reach`` of their slot's extreme, the low side first), as one loop:
    arrays of the picked entries and the number of low ones.
    """
    _REGISTRY.compile()
    s, n_u = found["low"].shape
    size = 2 * s * n_u
    out = (
        np.empty(size, dtype=np.int64),
        np.empty(size, dtype=np.int64),
        np.empty(size, dtype=np.int64),
        *(np.empty(size) for _ in range(5)),
    )
    reach = float(reach)
    sides = [tuple(found[side + name] for name in FIELDS) for side in ("low", "high")]
    n_low = _pick_side(0, sides[0], reach, grid, out, 0)
    n = _pick_side(1, sides[1], reach, grid, out, n_low)
    return tuple(v[:n] for v in out), int(n_low)


def side_lines(found, picked, root, n_low: int) -> dict[str, np.ndarray]:
    """The lines of every slot from the refined roots of :func:`pick`'s entries."""
    s = found["low"].shape[0]
    lines = np.empty((2, s))
    d, j, _, _, a, b, _, _ = picked
    entries = (d, j, root, a, b)
    _side_line(0, found["low"], entries, 0, n_low, lines)
    _side_line(1, found["high"], entries, n_low, d.size, lines)
    return {"low": lines[0], "high": lines[1]}
