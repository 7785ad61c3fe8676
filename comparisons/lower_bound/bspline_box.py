# SPDX-License-Identifier: MIT
"""Enclosures of tabulated maps over boxes: the convex hull of a B-spline's coefficients.

The second lemma of :mod:`~hevopt.comparisons.lower_bound.interval` (a
tensor-product B-spline on a box lies between the least and greatest of the
coefficients whose basis functions do not vanish there; its partial derivatives
are B-splines whose coefficients are differences of the original ones), for
many boxes at once: a table of the coefficient extremes per knot span and a
sparse range-minimum table over the spans. :meth:`SplineBoxes.compose` gives a
tabulated map of :class:`~hevopt.comparisons.lower_bound.interval.Taylor`
arguments by the chain rule on those enclosures.
"""

from __future__ import annotations

import numpy as np

from hevopt.comparisons.lower_bound.interval import (
    INF,
    ZERO,
    Taylor,
    iadd,
    imul,
    iscale,
    isq,
    widen,
)


class _RangeTable:
    """Least and greatest coefficient over rectangles of knot spans (sparse tables)."""

    def __init__(self, spline):
        self.k = spline.degrees
        self.breaks = []
        self.spans = []  # per axis: index m of the knot interval of each span
        for t, lo, hi in zip(spline.knots, spline.lower, spline.upper, strict=True):
            b = np.unique(t[(t >= lo) & (t <= hi)])
            self.breaks.append(b)
            self.spans.append(np.searchsorted(t, b[:-1], side="right") - 1)
        c = spline.coefficients
        lo_c, hi_c = c.copy(), c.copy()
        # extremes over the (k + 1) coefficients active on each span, axis by axis
        for axis, (k, m) in enumerate(zip(self.k, self.spans, strict=True)):
            idx = m[:, None] - k + np.arange(k + 1)[None, :]  # (spans, k+1)
            lo_c = np.take(lo_c, idx, axis=axis).min(axis=axis + 1)
            hi_c = np.take(hi_c, idx, axis=axis).max(axis=axis + 1)
        self.levels_lo = self._padded(self._sparse(lo_c, np.minimum), np.inf)
        self.levels_hi = self._padded(self._sparse(hi_c, np.maximum), -np.inf)

    @staticmethod
    def _sparse(a, op):
        """``levels[l0][l1][p, q]``: op over ``[p, p + 2^l0) x [q, q + 2^l1)``."""
        axes_levels = []
        current = [a]
        for axis in range(a.ndim):
            nxt = []
            for base in current:
                row = [base]
                step = 1
                while 2 * step <= a.shape[axis]:
                    prev = row[-1]
                    n = prev.shape[axis] - step
                    lead = np.take(prev, np.arange(n), axis=axis)
                    tail = np.take(prev, np.arange(step, step + n), axis=axis)
                    row.append(op(lead, tail))
                    step *= 2
                nxt.append(row)
            current = [x for row in nxt for x in row]
            axes_levels.append(len(nxt[0]))
        return current, axes_levels

    @staticmethod
    def _padded(sparse, fill):
        """The levels as one array ``[l0, (l1,) p, (q)]``, the entries past a level's end
        ``fill`` (no query reaches them: a range of length ``2^l`` starts at most ``2^l``
        before the end)."""
        tables, counts = sparse
        shape = tables[0].shape
        out = np.full((*counts, *shape), fill)
        for flat, table in enumerate(tables):
            level = np.unravel_index(flat, counts)
            out[(*level, *(slice(0, m) for m in table.shape))] = table
        return out

    def _span_range(self, axis, lo, hi):
        b = self.breaks[axis]
        first = np.clip(np.searchsorted(b, lo, side="right") - 1, 0, b.size - 2)
        last = np.clip(np.searchsorted(b, hi, side="left") - 1, 0, b.size - 2)
        return first, np.maximum(last, first)

    def query(self, lows, highs):
        """``(least, greatest)`` coefficient active on each box (arrays broadcast)."""
        arrays = np.broadcast_arrays(*[np.asarray(x, float) for x in (*lows, *highs)])
        n_ax = len(self.breaks)
        levels, starts = [], []
        for a in range(n_ax):
            first, last = self._span_range(a, arrays[a], arrays[n_ax + a])
            lev = np.floor(np.log2(last - first + 1)).astype(int)
            levels.append(lev)
            starts.append((first, last - (1 << lev) + 1))
        out = []
        for table, op in ((self.levels_lo, np.minimum), (self.levels_hi, np.maximum)):
            value = None
            for combo in range(1 << n_ax):
                pos = tuple(starts[a][(combo >> a) & 1] for a in range(n_ax))
                here = table[(*levels, *pos)]
                value = here if value is None else op(value, here)
            out.append(value)
        return out[0], out[1]


class SplineBoxes:
    """Enclosures of a 1-D or 2-D B-spline and its partials (to second order) on boxes."""

    def __init__(self, spline):
        self.spline = spline
        self.lower, self.upper = spline.lower, spline.upper
        n = len(spline.knots)
        self.tables = {(): _RangeTable(spline)}
        first = {}
        for a in range(n):
            if spline.degrees[a] >= 1:
                first[a] = spline.derivative(a)
                self.tables[(a,)] = _RangeTable(first[a])
        # the chain rule needs the spline C1 (degree >= 2 on every axis); a degree-1
        # axis has kinks at its knots, whose second derivative is not bounded
        if min(spline.degrees) >= 2:
            for a in range(n):
                for b in range(a, n):
                    self.tables[(a, b)] = _RangeTable(first[a].derivative(b))

    def enclose(self, key, lows, highs):
        """``(lo, hi)`` of the partial ``key`` (axes tuple) over the boxes; unbounded if none."""
        if key not in self.tables:
            shape = np.broadcast(*lows).shape
            return np.full(shape, -INF), np.full(shape, INF)
        lo, hi = self.tables[key].query(list(lows), list(highs))
        return widen(lo, hi)

    def compose(self, *args: Taylor) -> Taylor:
        """The spline of Taylor arguments (chain rule on the partials' enclosures).

        Boxes are clipped to the spline's domain, so the value enclosure holds for
        every point inside it (the only points a table with ``extrapolation =
        "infeasible"`` allows); where a box reaches outside, the derivatives are
        reported unbounded (the model's extension there is not this spline).
        """
        limits = list(zip(args, self.lower, self.upper, strict=True))
        # an unknown (NaN) end asks for the whole domain's hull
        lows = [np.clip(np.where(np.isnan(a.lo), lo, a.lo), lo, hi) for a, lo, hi in limits]
        highs = [np.clip(np.where(np.isnan(a.hi), hi, a.hi), lo, hi) for a, lo, hi in limits]
        inside = np.ones(np.broadcast(*lows).shape, dtype=bool)
        for a, lo, hi in limits:
            inside &= (a.lo >= lo) & (a.hi <= hi)
        v = self.enclose((), lows, highs)
        d, dd = ZERO, ZERO
        n = len(args)
        for a in range(n):
            fa = self.enclose((a,), lows, highs)
            d = iadd(d, imul(fa, args[a].d))
            dd = iadd(dd, imul(fa, args[a].dd))
            for b in range(a, n):
                fab = self.enclose((a, b), lows, highs)
                term = isq(args[a].d) if a == b else iscale(imul(args[a].d, args[b].d), 2.0)
                dd = iadd(dd, imul(fab, term))
        d = (np.where(inside, d[0], -INF), np.where(inside, d[1], INF))
        dd = (np.where(inside, dd[0], -INF), np.where(inside, dd[1], INF))
        return Taylor(v, d, dd)


_BOXES: dict[int, tuple[object, SplineBoxes]] = {}


def spline_boxes(spline) -> SplineBoxes:
    """The :class:`SplineBoxes` of a spline, built once per spline object."""
    key = id(spline)
    if key not in _BOXES or _BOXES[key][0] is not spline:
        _BOXES[key] = (spline, SplineBoxes(spline))
    return _BOXES[key][1]
