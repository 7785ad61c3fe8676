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
    guess: float | None = None,
    evaluations: int,
    tolerance: Callable[[float], float],
    doublings: int,
) -> Search:
    """Maximise a concave ``f`` on ``[0, high]``, doubling ``high`` while the best is at it.

    Parameters
    ----------
    f : callable
        The function (``-inf`` where infeasible is allowed).
    high : float
        First upper end of the interval (> 0).
    guess : float, optional
        A first point inside it, where the maximum is expected.
    evaluations : int
        At most this many evaluations inside each interval searched.
    tolerance : callable
        ``tolerance(best value)``: stop once the chords' enclosure of the maximum
        exceeds the best value by no more than this.
    doublings : int
        At most this many intervals (each twice the previous) before the search
        reports that the maximum lies beyond.
    """
    values: dict[float, float] = {}

    def value(x: float) -> float:
        if x not in values:
            values[x] = f(x)
        return values[x]

    excess = math.inf
    for _ in range(doublings):
        value(0.0), value(high)
        if guess is not None and 0.0 < guess < high:
            value(guess)
        for _ in range(evaluations):
            xs = sorted(x for x in values if x <= high)
            fs = [values[x] for x in xs]
            if max(fs) == math.inf:
                return Search(values, True, high, 0.0)  # infeasible at every mu
            if max(fs) == fs[-1] and math.isfinite(fs[-1]):
                break  # best at the end: widen
            excess, x = _step(xs, fs)
            if excess <= tolerance(max(fs)) or x in values:
                break
            value(x)
        xs = sorted(x for x in values if x <= high)
        best_x = max(xs, key=lambda x: (values[x], -x))
        if best_x < high:
            xs_f = [values[x] for x in xs]
            excess = _step(xs, xs_f)[0] if len(xs) > 2 else math.inf
            return Search(values, True, high, excess)
        high *= 2.0
    return Search(values, False, high, math.inf)
