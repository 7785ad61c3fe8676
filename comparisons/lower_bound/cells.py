# SPDX-License-Identifier: MIT
"""The cell bounds of a mode table at one multiplier: the dual's inner minimum.

Per cell, the least over its sub-cells of ``max(B1, B2)`` (the cell-bound lemma
of :mod:`~hevopt.comparisons.lower_bound.stage`): compiled by
:mod:`~hevopt.comparisons.lower_bound.kernels` where numba is available, numpy
here otherwise (the same operations in the same order: the same bound).
"""

from __future__ import annotations

import numpy as np

from hevopt.comparisons.lower_bound import kernels
from hevopt.comparisons.lower_bound.controls import SEGMENTS
from hevopt.comparisons.lower_bound.stage import ModeTable


def cell_bounds(table: ModeTable, mu: float, *, rigorous: bool = True) -> np.ndarray:
    """``(n, n_ratio)`` lower bounds of ``fuel + mu D`` over each kept cell (+inf else).

    ``rigorous=False`` gives the plain grid minimum (for the reported error bound).
    One float64 multiplier in every term; compiled by
    :mod:`hevopt.comparisons.lower_bound.kernels` where numba is available (the
    same operations in the same order: the same bound).
    """
    mu = float(mu)
    if kernels.available():
        cells = kernels.cell_minima(table, mu, rigorous, 2 * SEGMENTS)
        return np.where(table.kept, cells, np.inf)
    fuel, energy = table.fuel_g.astype(float), table.energy_J.astype(float)
    c = energy * mu + fuel
    size = np.abs(energy) * mu + np.abs(fuel)
    corners = np.minimum(c[:, :, :-1], c[:, :, 1:])
    corners = np.minimum(corners[:, :-1], corners[:, 1:])
    if rigorous:
        corners = _rigorous_corners(table, mu, size, corners)
    corners = np.where(table.sub_cell_lows()[0] == np.inf, np.inf, corners)  # proved empty
    sub = corners.min(axis=2)  # (n, 2 SEGMENTS n_ratio)
    cells = sub.reshape(sub.shape[0], -1, 2 * SEGMENTS).min(axis=2)
    return np.where(table.kept, cells, np.inf)


@np.errstate(invalid="ignore")
def _rigorous_corners(table: ModeTable, mu: float, size, corners):
    """``max(B1, B2)`` per sub-cell (numpy path of the kernel, same operations)."""
    big = np.maximum(size[:, :, :-1], size[:, :, 1:])
    big = np.maximum(big[:, :-1], big[:, 1:])
    b1 = corners - table.fuel_error_g.astype(float)
    b1 = b1 - mu * table.energy_error_J.astype(float)
    allowance = kernels.ROUND64 * (big + np.abs(corners - b1))
    b1 = np.where(np.isfinite(b1), b1 - allowance, b1)
    fuel_low, energy_low = table.sub_cell_lows()
    if mu > 0:
        b2 = fuel_low.astype(float) + mu * energy_low.astype(float)
    else:
        b2 = fuel_low.astype(float)
    b2 = np.where(np.isfinite(b2), b2 - kernels.ROUND64 * np.abs(b2), b2)
    b1 = np.where(np.isnan(b1), -np.inf, b1)
    b2 = np.where(np.isnan(b2), -np.inf, b2)
    return np.maximum(b1, b2)
