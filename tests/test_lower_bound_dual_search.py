# SPDX-License-Identifier: MIT
"""The multiplier search of the bound (``comparisons/lower_bound/dual_search.py``).

The search decides only how tight the bound is (any multiplier gives a valid
bound), so these tests check what it promises: on a concave function the value
it returns is within its tolerance of the true maximum (the chords' enclosure
really encloses it), it widens the interval while the maximum lies beyond, it
reports an unbounded function, and it needs far fewer evaluations than the
golden section it replaced. The functions are the kinds the dual is: piecewise
linear with many kinks (a minimum of affine functions), smooth, kinked at the
maximum, flat, with the maximum at 0 or beyond the first interval.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hevopt.comparisons.lower_bound.dual_search import maximise_concave


def _search(f, high=1.0, tolerance=1e-9, evaluations=40, guess=None):
    return maximise_concave(
        f,
        high,
        guess=guess,
        evaluations=evaluations,
        tolerance=lambda best: tolerance * max(abs(best), 1.0),
        doublings=6,
    )


def _best(search):
    return max(search.values.values())


def _min_of_lines(intercepts, slopes):
    """A concave piecewise-linear function: the least of the lines (as the dual is)."""
    return lambda x: float(np.min(intercepts + slopes * x))


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=2, max_value=60),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.floats(min_value=0.02, max_value=3.5),
)
def test_the_maximum_of_a_minimum_of_lines_is_found_within_the_tolerance(n_lines, seed, peak):
    """Random kinked concave functions (a minimum of ``n_lines`` lines) with the peak
    anywhere in ``(0, 3.5]``, beyond the first interval ``[0, 1]`` too: the value
    found is within the tolerance of the exact maximum (a linear programme's
    answer, computed here from the lines' vertices), and the enclosure that the
    search reports as its excess is at least the true shortfall."""
    rng = np.random.default_rng(seed)
    # lines through points of a concave curve around the peak, slopes perturbed (the
    # signs kept, so the last line falls and the function is bounded): a kinked hull
    at = np.append(np.sort(rng.uniform(0.0, 2.0 * peak, n_lines - 1)), 2.0 * peak + 1.0)
    slopes = -2.0 * (at - peak) * rng.uniform(0.3, 3.0, n_lines)
    intercepts = -((at - peak) ** 2) - slopes * at + rng.uniform(0.0, 0.01, n_lines)
    f = _min_of_lines(intercepts, slopes)
    # the exact maximum on [0, inf): at 0 or at a vertex of two lines
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (intercepts[None, :] - intercepts[:, None]) / (slopes[:, None] - slopes[None, :])
    x = np.append(x[np.isfinite(x) & (x > 0)], 0.0)
    exact = float(np.max(np.min(intercepts[None, :] + slopes[None, :] * x[:, None], axis=1)))
    search = _search(f)
    assert search.bounded
    shortfall = exact - _best(search)
    assert shortfall <= 1e-9 * max(abs(exact), 1.0) + 1e-12
    assert shortfall <= search.envelope_excess_g + 1e-12


@pytest.mark.parametrize(
    ("f", "argmax"),
    [
        (lambda x: -((x - 0.137) ** 2), 0.137),  # smooth
        (lambda x: -abs(x - 0.61) * 30.0, 0.61),  # one kink at the peak
        (lambda x: min(3.0 * x, 2.0 - 1000.0 * (x - 0.2)), 202.0 / 1003.0),  # steep on one side
        (lambda x: -x, 0.0),  # the best multiplier is 0
        (lambda x: min(x, 2.5), None),  # flat beyond 2.5: any point there is a maximum
    ],
    ids=["smooth", "kink", "lopsided", "at-zero", "plateau"],
)
def test_shapes_of_the_dual(f, argmax):
    """The shapes the dual takes: the maximum found to the tolerance, in far fewer
    evaluations than the 34 of the golden section with 30 steps."""
    search = _search(f, high=1.0, tolerance=1e-10)
    exact = f(argmax) if argmax is not None else 2.5
    assert search.bounded
    assert _best(search) == pytest.approx(exact, abs=1e-9)
    assert len(search.values) <= 30


def test_infeasible_values_are_not_chords():
    """``-inf`` on part of the interval (the multiplier makes a stage infeasible in a
    test's model): the search stays on the finite part and finds its maximum."""
    search = _search(lambda x: -math.inf if x > 0.5 else -((x - 0.3) ** 2))
    assert _best(search) == pytest.approx(0.0, abs=1e-9)


def test_a_dual_that_grows_without_end_is_reported():
    """A dual still rising at the last interval (terminal set out of reach): not bounded."""
    search = _search(lambda x: 7.0 * x)
    assert not search.bounded
    assert search.mu_high == pytest.approx(64.0)
    assert math.isinf(search.envelope_excess_g)


def test_infinite_everywhere_is_bounded_with_no_excess():
    """``+inf`` at every multiplier (a stage with no admissible control): one answer."""
    search = _search(lambda x: math.inf)
    assert search.bounded and _best(search) == math.inf


def test_a_good_guess_saves_evaluations():
    """The physical first guess (5 % beside the peak) costs no more than none."""
    f = _min_of_lines(*_lines_around(0.33, 300))
    blind = _search(f, high=4.7)
    guessed = _search(f, high=4.7, guess=0.35)
    assert _best(guessed) == pytest.approx(_best(blind), abs=1e-8)
    assert len(guessed.values) <= len(blind.values) + 1


def _lines_around(peak, n):
    """Tangents of ``-(x - peak)^2`` at ``n`` points: a smooth function's kinked hull."""
    at = np.linspace(0.0, 2.0 * peak, n)
    slopes = -2.0 * (at - peak)
    return -((at - peak) ** 2) - slopes * at, slopes


def _two_duals(shift):
    """A grid dual (kinked, concave, peak at 6.6e-5 g/J as on the bundled cycles) and a
    certified one below it whose error term grows with ``mu``: its peak lies left of
    the grid's by ``shift`` of it."""
    intercepts, slopes = _lines_around(6.6e-5, 200)
    scale = 1e11  # grams at the peak's curvature of the dual
    peak = 6.6e-5 * (1.0 - shift)
    calls = {"grid": 0, "certified": 0}

    def dual(mu, rigorous=True):
        calls["certified" if rigorous else "grid"] += 1
        grid = 500.0 + scale * float(np.min(intercepts + slopes * mu))
        if not rigorous:
            return grid
        # subtracting a line keeps it concave and moves its peak to `peak`
        return grid - 2.0 * scale * (6.6e-5 - peak) * mu - 0.3

    return dual, calls


@pytest.mark.parametrize("shift", [0.0, 1e-5, 3e-4, 0.02, 0.3])
def test_the_certified_search_starts_from_the_grid_and_still_finds_its_own_peak(shift):
    """The two-phase search: the grid dual places the certified one's first interval;
    when their peaks differ (by up to 30 %, far beyond the narrow first interval)
    the interval widens until it holds the certified peak, found to the tolerance,
    and the certified evaluations stay few where the peaks agree."""
    from hevopt.comparisons.lower_bound.dual_search import best_multiplier

    dual, calls = _two_duals(shift)
    search, n_grid = best_multiplier(
        dual, lhv_J_per_g=42600.0, mu_high=4.7e-4, evaluations=30, tolerance=1e-8
    )
    exact = max(dual(mu) for mu in np.linspace(0.0, 2e-4, 200001))
    best = _best(search)
    assert search.bounded
    assert best >= exact - 1e-8 * abs(exact) - 1e-6  # the dense scan's own resolution
    assert n_grid == calls["grid"]
    if shift <= 3e-4:
        assert len(search.values) <= 12


def test_an_unbounded_grid_dual_falls_back_to_the_certified_search():
    """A grid dual that still grows at the last interval: the certified search runs
    on its own from ``[0, mu_high]`` and reports what it finds (here: unbounded)."""
    from hevopt.comparisons.lower_bound.dual_search import best_multiplier

    search, n_grid = best_multiplier(
        lambda mu, rigorous=True: 7.0 * mu,
        lhv_J_per_g=42600.0,
        mu_high=1.0,
        evaluations=30,
        tolerance=1e-8,
    )
    assert not search.bounded and n_grid > 0
