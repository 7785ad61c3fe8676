# SPDX-License-Identifier: MIT
"""The compiled Taylor operations of the lower bound are the numpy ones, bit for bit.

:mod:`hevopt.comparisons.lower_bound.fused` does each Taylor operation (sum,
product, scaling, square, the chain rule of ``sqrt``/``tanh``/reciprocal) in one
compiled pass instead of one pass per interval operation. The proof rests on the
interval operations (outward rounding after each); these tests check that the
one-pass versions give the same numbers as the numpy path, on random Taylor
numbers whose ends include zeros of both signs, subnormals, huge values,
infinities and NaN (unknown), in the broadcasting patterns the bound uses
(arrays of two shapes, the scalar zero derivatives of a constant).
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt.comparisons.lower_bound import interval as iv
from hevopt.comparisons.lower_bound import kernels as lower_bound_kernels

SPECIAL = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, -1e-310, 1e300, -1e300])


def _ends(rng, shape):
    lo = rng.normal(0, 10, shape) * 10.0 ** rng.integers(-5, 5, shape)
    hi = lo + np.abs(rng.normal(0, 10, shape))
    for x in (lo, hi):
        flat = x.reshape(-1)
        pick = rng.random(flat.size) < 0.15
        flat[pick] = rng.choice(SPECIAL, pick.sum())
    return lo, hi


def _taylor(rng, shape, constant=False):
    if constant:
        return iv.Taylor(_ends(rng, shape))  # zero derivatives: scalars
    return iv.Taylor(_ends(rng, shape), _ends(rng, shape), _ends(rng, shape))


def _cases(rng):
    a, b = _taylor(rng, (300, 4)), _taylor(rng, (300, 1))
    k = _taylor(rng, (300, 1), constant=True)
    c = rng.choice([0.0, -1.5, 2.0, np.inf, -0.0], (300, 1))
    # an undecided branch between zeros of both signs and NaN: np.minimum's choices
    zeros = np.array([0.0, -0.0, np.nan, 1.0])
    x0, y0 = np.meshgrid(zeros, zeros)
    z_a = iv.Taylor((x0, x0), (y0, x0), (x0, y0))
    z_b = iv.Taylor((y0, y0), (x0, y0), (y0, x0))
    undecided = iv.Taylor.constant(-1.0, 1.0)
    return {
        "a + b": lambda: a + b,
        "a - b": lambda: a - b,
        "a + k": lambda: a + k,
        "k + k": lambda: k + k,
        "a * b": lambda: a * b,
        "k * a": lambda: k * a,
        "k * k": lambda: k * k,
        "a * a": lambda: a * a,
        "b ** 2": lambda: b**2,
        "k ** 2": lambda: k**2,
        "a * 2.5": lambda: a * 2.5,
        "a * -0.0": lambda: a * -0.0,
        "a * c": lambda: a * c,
        "k * c": lambda: k * c,
        "a / b": lambda: a / b,
        "sqrt(a)": lambda: np.sqrt(a),
        "tanh(b)": lambda: np.tanh(b),
        "1 / k": lambda: 1.0 / k,
        "choose(b, a, k)": lambda: iv.choose(b, a, k),
        "choose(k, k, b)": lambda: iv.choose(k, k, b),
        "maximum(a, b)": lambda: iv.maximum(a, b),
        "minimum(k, a)": lambda: iv.minimum(k, a),
        "choose(undecided, zeros)": lambda: iv.choose(undecided, z_a, z_b),
    }


def _ends_of(t):
    # the sign bit too (a zero's sign decides 1 / 0 downstream), not a NaN's: any NaN
    # means "unknown"
    ends = [np.asarray(x, float) for x in (*t.v, *t.d, *t.dd)]
    return ends + [np.signbit(x) & ~np.isnan(x) for x in ends]


def test_compiled_taylor_operations_are_the_numpy_ones(monkeypatch):
    """Every Taylor operation: the same six ends on both paths (NaN where NaN)."""
    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    cases = _cases(np.random.default_rng(41))
    with np.errstate(all="ignore"):  # inf - inf, 0 * inf: NaN, "unknown", on purpose
        fused = {name: _ends_of(op()) for name, op in cases.items()}
        monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
        reference = {name: _ends_of(op()) for name, op in cases.items()}
    for name in cases:
        for end, (got, want) in enumerate(zip(fused[name], reference[name], strict=True)):
            got, want = np.broadcast_arrays(got, want)
            np.testing.assert_array_equal(got, want, err_msg=f"{name}, end {end}")


def test_compiled_taylor_operations_enclose_the_function():
    """Adversarial: the fused product and square still enclose the true value and
    derivatives of ``f(x) g(x)`` and ``f(x)^2`` for polynomials on random boxes."""
    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(43)
    lo = rng.normal(0, 3, (500, 1))
    hi = lo + rng.random((500, 1))
    x = iv.Taylor.variable(lo, hi)
    f = x * x * 0.5 - x * 3.0 + 1.0  # f = x^2/2 - 3x + 1
    g = x * (x + 2.0)  # g = x^2 + 2x
    h, s = f * g, f.square()
    t = lo + (hi - lo) * rng.random((500, 7))  # points in each box
    fv, fd, fdd = 0.5 * t * t - 3 * t + 1, t - 3, 1.0
    gv, gd, gdd = t * t + 2 * t, 2 * t + 2, 2.0
    exact = {
        "f g": (h, fv * gv, fd * gv + fv * gd, fdd * gv + 2 * fd * gd + fv * gdd),
        "f^2": (s, fv * fv, 2 * fv * fd, 2 * (fd * fd + fv * fdd)),
    }
    for name, (taylor, v, d, dd) in exact.items():
        for (end_lo, end_hi), value in ((taylor.v, v), (taylor.d, d), (taylor.dd, dd)):
            assert np.all(end_lo <= value) and np.all(value <= end_hi), name


def test_compiled_sub_cell_errors_are_the_numpy_ones(monkeypatch):
    """The sub-cells' error terms (group term plus the corners' rounding allowance, +inf
    where unknown) in one pass: the numpy path's numbers, with NaN, infinite and
    negative nodes and group terms, and a last theta group shorter than the others."""
    from hevopt.comparisons.lower_bound import stage

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(47)
    m, n_theta, group = 200, 10, 4  # groups of 4, 4 and 2 theta steps
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300])
    nodes = rng.normal(0, 100, (m, 3, n_theta + 1))
    nodes[rng.random(nodes.shape) < 0.05] = rng.choice(special, 1)[0]
    group_error = np.abs(rng.normal(0, 1, (m, 1, 3)))
    group_error[rng.random(group_error.shape) < 0.1] = rng.choice(special, 1)[0]
    compiled = stage._sub_cell_errors(group_error, nodes, group)
    monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
    reference = stage._sub_cell_errors(group_error, nodes, group)
    assert compiled.shape == reference.shape == (m, 2, n_theta)
    np.testing.assert_array_equal(compiled, reference)
    assert not np.isnan(compiled).any()


def test_mode_tables_are_the_same_on_both_paths(monkeypatch):
    """Every stored table of a block (nodes, error terms, enclosure ends, kept cells,
    proved share), engine on and off, is the same on the compiled and the numpy path."""
    from hevopt import cycles
    from hevopt.comparisons.lower_bound.battery import battery_window
    from hevopt.comparisons.lower_bound.stage import mode_tables
    from hevopt.model.ems import EMSProblem

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    problem = EMSProblem(cycles.load("wltc").head(80))
    window = battery_window(problem.vehicle.battery)
    stages = np.arange(0, 80, 2)

    def tables():
        return [mode_tables(problem, window, stages, on, 8, 8) for on in (True, False)]

    compiled = tables()
    monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
    reference = tables()
    for got, want in zip(compiled, reference, strict=True):
        for name in ("fuel_g", "energy_J", "fuel_error_g", "energy_error_J"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        for name in ("fuel_low_g", "energy_low_J", "kept"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        assert got.proved_share == want.proved_share
