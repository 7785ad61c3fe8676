# SPDX-License-Identifier: MIT
"""Vectorised Illinois root finding on brackets: the crossings of the boundary lines."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hevopt.dp.engine._kernels import illinois as illinois_kernels


def illinois(
    residual: Callable[[np.ndarray], np.ndarray],
    a: np.ndarray,
    b: np.ndarray,
    fa: np.ndarray,
    fb: np.ndarray,
    *,
    xtol: float,
    ftol: float,
    max_iter: int = 60,
    masked: bool = False,
    compiled: bool = False,
) -> tuple[np.ndarray, int]:
    """Vectorised Illinois (modified regula falsi) root finding on brackets.

    Parameters
    ----------
    residual : callable
        ``residual(x) -> r`` elementwise for the whole vector ``x`` (``nan``
        where it cannot be evaluated; those entries keep their last estimate);
        with ``masked``, ``residual(x, active) -> r`` needs only the entries
        still iterating (``active``, a boolean mask; the others are ignored).
    a, b : numpy.ndarray
        Bracket ends with ``fa * fb <= 0``.
    fa, fb : numpy.ndarray
        Residuals at the bracket ends.
    xtol, ftol : float
        Stop when the bracket is shorter than ``xtol`` or ``|r| <= ftol``.
    max_iter : int
        Iteration cap (each iteration is one vectorised call of ``residual``).
    masked : bool
        Pass the mask of the entries still iterating to ``residual``.
    compiled : bool
        Update the brackets by the compiled loops of
        :mod:`hevopt.dp.engine._kernels.illinois` (numba needed): the same roots
        bit for bit, without a dozen numpy calls per iteration.

    Returns
    -------
    root : numpy.ndarray
        Estimates of the roots.
    evaluations : int
        Number of calls of ``residual``.
    """
    a, b = a.astype(float).copy(), b.astype(float).copy()
    fa, fb = fa.astype(float).copy(), fb.astype(float).copy()
    if compiled:
        return _illinois_compiled(residual, (a, b, fa, fb), (xtol, ftol), max_iter, masked)
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.where(fb != fa, (a * fb - b * fa) / (fb - fa), 0.5 * (a + b))
    active = (fa * fb < 0.0) & (np.abs(b - a) > xtol)
    evaluations = 0
    for _ in range(max_iter):
        if not np.any(active):
            break
        fr = residual(root, active) if masked else residual(root)
        evaluations += 1
        bad = ~np.isfinite(fr)
        active &= ~bad
        done = active & (np.abs(fr) <= ftol)
        active &= ~done
        # Illinois update: the retained end's residual is halved when the same end is kept twice
        flip = active & (fr * fb < 0.0)
        keep = active & ~flip
        a = np.where(flip, b, a)
        fa = np.where(flip, fb, np.where(keep, 0.5 * fa, fa))
        b = np.where(active, root, b)
        fb = np.where(active, fr, fb)
        active &= np.abs(b - a) > xtol
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.where(fb != fa, (a * fb - b * fa) / (fb - fa), 0.5 * (a + b))
        root = np.where(active, step, root)
    return root, evaluations


def _illinois_compiled(residual, bracket, tols, max_iter: int, masked: bool):
    # illinois() with its bracket updates compiled (the brackets updated in place)
    root, active, count = illinois_kernels.start(bracket, tols[0])
    evaluations = 0
    while count and evaluations < max_iter:
        fr = residual(root, active) if masked else residual(root)
        evaluations += 1
        count = illinois_kernels.update(bracket, np.asarray(fr, dtype=float), tols, root, active)
    return root, evaluations
