# SPDX-License-Identifier: MIT
"""The search for the best multiplier: a concave maximisation with a certificate.

Every multiplier ``mu >= 0`` gives a valid lower bound ``L(mu)`` (the theorem's
dual step), so the search decides only how tight the bound is, never whether
it holds. The relaxed problem's dual is concave in ``mu``: at each stage and cell its
cost is a minimum over controls of terms affine in ``mu`` (fuel plus ``mu``
times the battery energy), the recursion adds and minimises such functions, and
the terminal term is linear. The bound evaluates a certified lower estimate of
it (per sub-cell the larger of a corner bound and an enclosure's, less rounding
allowances), which is concave up to those estimates' slack; on the bundled
cycles the values found lie on a concave curve to about 1e-9 of the value.
Where they do not, the enclosure below is a good guide, not a proof: it
decides when to stop, never whether the bound holds.

For a concave function the chords of the points evaluated so far enclose the
maximum: between two neighbouring points the function lies below the two
neighbouring chords extended (their lower envelope). The search evaluates
where that envelope peaks (a *sandwich* or chord-intersection step, kept away
from the points already known), which on a piecewise-linear or smooth concave
function closes in far faster than golden section, and stops when the
envelope's peak exceeds the best value found by no more than the tolerance:
then no multiplier in the interval gives a bound higher by more than that.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

KEEP_AWAY = 0.05
"""A new point keeps at least this share of its interval from the interval's ends
(the safeguard that makes every step shrink the bracket)."""


DUAL_DOUBLINGS = 6
"""Widenings of the interval before the dual is declared unbounded."""

GUESS_EFFICIENCY = 0.35
"""The first multiplier is ``1 / (0.35 LHV)``: fuel per joule of charge at a good
engine's efficiency, where the best multiplier of a charge-sustaining cycle lies
(6.6e-5 to 7.0e-5 g/J on the bundled cycles, 1 / (0.34..0.36 LHV)). Only a
starting point: the search goes on from it."""

LOCAL_WIDTH = 1e-3
"""The certified search starts on ``best (1 +- 0.001)`` around the grid dual's best
multiplier (on the bundled cycles the two maximisers differ by under 1e-4 of it;
the interval widens where they differ more)."""

GRID_TOLERANCE = 1e-6
"""The grid dual's search only places the certified one: to 1e-6 of its value."""

REACH = 0.25
"""Without a chord beyond an interval, a new point goes this share of the interval
from the best point (the maximum is more likely near it than far)."""


class Search(NamedTuple):
    """The dual's values at the multipliers tried, and how the search ended."""

    values: dict  # mu (g/J) -> L(mu) (g)
    bounded: bool  # the best mu fell inside the last interval searched
    mu_high: float  # that interval's upper end (g/J)
    envelope_excess_g: float  # the chords' peak above the best value (inf: not closed)


class _Line(NamedTuple):
    """The chord through two evaluated points, extended."""

    x0: float
    f0: float
    slope: float

    def at(self, x: float) -> float:
        return self.f0 + self.slope * (x - self.x0)


def _chord(xs, fs, i: int) -> _Line | None:
    """The chord through points ``i`` and ``i + 1``, if both exist and are finite."""
    if i < 0 or i + 1 >= len(xs) or not (math.isfinite(fs[i]) and math.isfinite(fs[i + 1])):
        return None
    return _Line(xs[i], fs[i], (fs[i + 1] - fs[i]) / (xs[i + 1] - xs[i]))


def _interval_peak(a: float, b: float, left: _Line | None, right: _Line | None, fa, fb):
    """``(peak, where)``: the enclosure's highest value on ``[a, b]`` and its place.

    ``left`` is the chord on the interval to the left (its extension bounds the
    function from above to its right), ``right`` the chord to the right.
    Without a chord on one side, only the other bounds the function.
    """
    if left is None and right is None:
        return math.inf, a + GOLDEN * (b - a)
    if left is None:  # right's extension rises towards a (its slope is <= 0 here)
        return max(right.at(a), right.at(b)), b - REACH * (b - a)
    if right is None:
        return max(left.at(a), left.at(b)), a + REACH * (b - a)
    if left.slope > right.slope:  # the extensions cross: the envelope peaks there
        x = (right.f0 - left.f0 + left.slope * left.x0 - right.slope * right.x0) / (
            left.slope - right.slope
        )
        x = min(max(x, a), b)
    else:  # a non-concave wrinkle (rounding): the interval's better end
        x = a if fa >= fb else b
    return min(left.at(x), right.at(x)), x


def _step(xs, fs):
    """``(excess, x)``: the enclosure's peak above the best value, and where to look."""
    best = max(range(len(xs)), key=lambda i: (fs[i], -xs[i]))
    peaks = []
    for i in (best - 1, best):  # the two intervals next to the best point
        if i < 0 or i + 1 >= len(xs):
            continue
        a, b = xs[i], xs[i + 1]
        chords = _chord(xs, fs, i - 1), _chord(xs, fs, i + 1)
        peak, x = _interval_peak(a, b, *chords, fs[i], fs[i + 1])
        keep = KEEP_AWAY * (b - a)
        peaks.append((peak, min(max(x, a + keep), b - keep)))
    peak, x = max(peaks)
    return max(0.0, peak - fs[best]), x


def maximise_concave(
    f: Callable[[float], float],
    high: float,
    *,
    low: float = 0.0,
    guess: float | None = None,
    evaluations: int,
    tolerance: Callable[[float], float],
    doublings: int,
) -> Search:
    """Maximise a concave ``f`` on ``[low, high]``, widening while the best is at an end.

    The interval doubles its width towards the end where the best value lies
    (never below 0); a best value at ``0`` is a maximum (``mu >= 0``).

    Parameters
    ----------
    f : callable
        The function (``-inf`` where infeasible is allowed).
    high : float
        First upper end of the interval (> ``low``).
    low : float
        First lower end (>= 0).
    guess : float, optional
        A first point inside it, where the maximum is expected.
    evaluations : int
        At most this many evaluations inside each interval searched.
    tolerance : callable
        ``tolerance(best value)``: stop once the chords' enclosure of the maximum
        exceeds the best value by no more than this.
    doublings : int
        At most this many intervals before the search reports that the maximum
        lies beyond (``bounded`` False).
    """
    values: dict[float, float] = {}

    def value(x: float) -> float:
        if x not in values:
            values[x] = f(x)
        return values[x]

    def inside():
        xs = sorted(x for x in values if low <= x <= high)
        return xs, [values[x] for x in xs]

    def at_an_open_end(xs, fs) -> bool:
        best = max(range(len(xs)), key=lambda i: (fs[i], -xs[i]))
        return best == len(xs) - 1 or (best == 0 and low > 0.0)

    excess = math.inf
    for _ in range(doublings):
        value(low), value(high)
        if guess is not None and low < guess < high:
            value(guess)
        for _ in range(evaluations):
            xs, fs = inside()
            if max(fs) == math.inf:
                return Search(values, True, high, 0.0)  # infeasible at every mu
            if at_an_open_end(xs, fs) and math.isfinite(max(fs)):
                break  # widen
            excess, x = _step(xs, fs)
            if excess <= tolerance(max(fs)) or x in values:
                break
            value(x)
        xs, fs = inside()
        if not at_an_open_end(xs, fs):
            excess = _step(xs, fs)[0] if len(xs) > 2 else math.inf
            return Search(values, True, high, excess)
        width = high - low
        if max(fs) == fs[-1]:
            high += width
        else:
            low = max(0.0, low - width)
    return Search(values, False, high, math.inf)


def best_multiplier(
    dual: Callable[..., float],
    *,
    lhv_J_per_g: float,
    mu_high: float,
    evaluations: int,
    tolerance: float,
) -> tuple[Search, int]:
    """The certified dual's best multiplier, and the grid-dual evaluations it took.

    First on the grid dual (``dual(mu, rigorous=False)``: the node values only,
    about half the work of an evaluation), from ``[0, mu_high]`` and a physical
    guess (:data:`GUESS_EFFICIENCY`); then on the certified dual ``dual(mu)``
    from a narrow interval around the grid's best multiplier (the two differ by
    the error terms, small and smooth in ``mu``), widened while its best value
    sits at an end. Where the grid search does not close in (an unbounded or
    infinite dual, or a best multiplier of 0), or the certified peak lies beyond
    the widened interval, the certified search runs from ``[0, mu_high]``.
    ``tolerance`` is relative to the best value.
    """

    def search(f, low, high, guess, rel):
        return maximise_concave(
            f,
            high,
            low=low,
            guess=guess,
            evaluations=evaluations,
            tolerance=lambda best: rel * abs(best),
            doublings=DUAL_DOUBLINGS,
        )

    guess = 1.0 / (GUESS_EFFICIENCY * lhv_J_per_g)
    grid = search(lambda mu: dual(mu, rigorous=False), 0.0, mu_high, guess, GRID_TOLERANCE)
    best = max(grid.values, key=lambda m: (grid.values[m], -m))
    if not (grid.bounded and math.isfinite(grid.values[best]) and best > 0.0):
        return search(dual, 0.0, mu_high, guess, tolerance), len(grid.values)
    half = LOCAL_WIDTH * best
    local = search(dual, max(0.0, best - half), best + half, best, tolerance)
    if local.bounded:
        return local, len(grid.values)
    # the certified peak lies far from the grid's: the whole interval, from the best so far
    at = max(local.values, key=lambda m: (local.values[m], -m))
    full = search(dual, 0.0, max(mu_high, 2.0 * at), at, tolerance)
    return full._replace(values={**local.values, **full.values}), len(grid.values)
