# SPDX-License-Identifier: MIT
"""Compiled bookkeeping of the vectorised Illinois iteration (numba).

:func:`hevopt.dp.engine.lines.illinois` refines the crossings of a boundary-line
stage on the model: each iteration is one call of the model on the crossings
still iterating and some fifteen numpy passes over a few dozen entries to
update the brackets, each costing more in call overhead than in arithmetic.
:func:`start` and :func:`update` are those passes as one loop each, operation
for operation the numpy rule's (the same products, quotients and comparisons in
the same order, elementwise), so the roots are the same bit for bit
(``tests/test_dp_engine_stages.py``). Compiled on first use by the project's
registry (:mod:`hevopt.dp.jit`) with numpy's error model (0/0 is NaN there).
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.jit import KernelRegistry

_REGISTRY = KernelRegistry(globals())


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
