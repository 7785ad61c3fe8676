# SPDX-License-Identifier: MIT
"""How the inertia minimum orders a block's landings (``dp/hev/_kernels/inertia.py``).

The compiled pass evaluates a block whose landing values order by power from
its lowest landing on, and skips each later member (or all that are left) that
could not win with the last evaluated landing, less the run's slack, as its own
(ties included); where the span's nodes are equal it offers one member. A wrong
order or too small a slack would skip a winner and change the optimum. These
tests check the runs the order rests on (every linked step the right way, in
rationals), the slack against the interior rule's own round-off on runs whose
steps are inexact, and the pass against every candidate evaluated, bit for bit,
on maps chosen to break it: steps of a few ulps, rows that cross zero, nodes a
factor apart, runs one ulp off, values that decay towards zero by orders of
magnitude a node (a late stage's cost-to-go at high SOC); nodes at the grid's
ends (the window refuses part of a block there, and the end cells' landings
reach their outer nodes).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from hevopt.dp.hev._kernels import inertia as kernel
from hevopt.dp.hev._kernels import inertia_tables
from hevopt.dp.hev._kernels.inertia_lines import PreviousRows, slot_members
from hevopt.dp.jit import kernels_available
from hevopt.model import default_vehicle

BATTERY = default_vehicle().battery
compiled = pytest.mark.skipif(not kernels_available(), reason="numba not available")


def _rows(rng, n):
    """Next-map rows that try to break a monotone order (one of each kind a call)."""
    j = np.arange(n, dtype=float)
    falling = 300.0 - 1e-13 * j  # steps of a few ulps: many landings round alike
    crossing = 1e-3 * (1.0 - j / (n / 2))  # through zero: inexact steps there
    apart = np.where(j < n / 2, 1.0, 3.0) + 1e-3 * j  # one step by a factor 2.x
    flat = np.full(n, 7.0)
    flat[int(rng.integers(n // 4, 3 * n // 4))] = np.nextafter(7.0, 8.0)  # one ulp off
    wavy = 20.0 + np.sin(j / 3.0) + rng.uniform(0.0, 1e-9, n)
    holed = 50.0 - 0.01 * j
    holed[int(rng.integers(n // 4, 3 * n // 4))] = np.inf
    rising = 5.0 + np.cumsum(rng.choice([0.0, 0.0, 1e-15, 0.3], n))  # runs of equal nodes
    sloped = 100.0 - 30.0 * j / n + rng.uniform(0.0, 1e-4, n)  # falling, a little wavy
    # towards zero by orders of magnitude (every step inexact), then zeros: the ties of
    # a cost-to-go that is 0 at high SOC late in a cycle
    decaying = np.where(j < n / 2, 30.0 * 10.0 ** (-12.0 * j / (n / 2)), 0.0)
    decaying *= 1.0 + rng.uniform(0.0, 0.3, n)
    decaying = np.sort(decaying)[::-1] * (j < 0.6 * n)
    return np.stack([falling, crossing, apart, flat, wavy, holed, rising, sloped, decaying])


@compiled
def test_monotone_runs_link_only_steps_the_right_way():
    """Every step a run links never falls (rises), checked in rationals, between finite
    nodes; a run stops exactly where the next step breaks that, and at a row's end."""
    kernel._compiled()
    rng = np.random.default_rng(21)
    n = 60
    rows = _rows(rng, n)
    values = np.ascontiguousarray(rows.reshape(-1))
    end = inertia_tables.monotone_runs(values, n)
    inexact = 0
    for i in range(values.size - 1):
        if i % n == n - 1:
            assert end[0, i] == end[1, i] == i  # a row's last node ends its runs
            continue
        va, vb = values[i], values[i + 1]
        finite = bool(np.isfinite(va) and np.isfinite(vb))
        step = Fraction(float(vb)) - Fraction(float(va)) if finite else None
        for way, holds in ((0, finite and step >= 0), (1, finite and step <= 0)):
            if holds:
                assert end[way, i] == end[way, i + 1] > i, (i, way, va, vb)
            else:
                assert end[way, i] == i, (i, way, va, vb)
        inexact += finite and step != Fraction(float(vb - va))
    assert inexact > 10  # the runs link inexact steps too (the slack covers them)
    assert (end[0] > np.arange(values.size)).sum() > 50
    assert (end[1] > np.arange(values.size)).sum() > 50


def _run_rows(rng, n):
    """Monotone rows whose steps are inexact: magnitudes decades apart, through zero,
    tiny steps on large values, subnormal tails."""
    j = np.arange(n, dtype=float)
    return [
        30.0 * 10.0 ** (-7.0 * j) * (1.0 + rng.uniform(0, 0.5, n)).cumprod()[::-1] / 2.0**n,
        np.sort(rng.uniform(-1.0, 1.0, n) * 10.0 ** rng.integers(-30, 3, n)),
        np.cumsum(rng.choice([0.0, 1e-300, 1e-16, 1.0], n)) - 0.5,
        1e3 + np.cumsum(rng.choice([0.0, 2.3e-13, 7e-14], n)),
        np.sort(rng.uniform(0.0, 1.0, n) * 10.0 ** rng.integers(-320, -300, n))[::-1],
        np.sort(np.concatenate([rng.uniform(-1e-3, 0, n // 2), rng.uniform(0, 1e5, n - n // 2)])),
    ]


@compiled
@pytest.mark.parametrize("seed", range(4))
def test_a_run_orders_the_interior_rule_within_its_slack(seed):
    """Along a run, every landing value of the interior rule (the kernel's own source)
    is at least every earlier one's less ``run_slack`` of the run's end nodes, at
    landings packed where the round-off is worst: at the cells' nodes, an ulp either
    side of them and past the grid's ends by the landing tolerance."""
    kernel._compiled()
    rng = np.random.default_rng(40 + seed)
    n = 24
    origin, inv_step = 0.4, 1.0 / 0.001
    for row in _run_rows(rng, n):
        row = np.ascontiguousarray(np.where(np.isfinite(row), row, 0.0))
        end = inertia_tables.monotone_runs(row, n)
        way = 0 if end[0, 0] == n - 1 else 1
        assert end[way, 0] == n - 1, row  # each row is one run
        nodes = origin + np.arange(n) / inv_step
        y = np.concatenate(
            [nodes, np.nextafter(nodes, -1.0), np.nextafter(nodes, 2.0)]
            + [nodes[:-1] + rng.uniform(0, 1, (8, n - 1)).ravel()[: n - 1] / inv_step]
            + [np.array([origin - 1e-12, nodes[-1] + 1e-12])]
        )
        y = np.sort(y[(y >= origin - 1e-12) & (y <= nodes[-1] + 1e-12)])
        land = np.array(
            [kernel._line_interior(v, 0, row, n, origin, inv_step, 0, n - 1)[0] for v in y]
        )
        # along the run: rising values with the landing (way 0), falling (way 1)
        seq = land if way == 0 else land[::-1]
        slack = float(kernel.run_slack(row[0], row[-1]))
        drop = np.maximum.accumulate(seq) - seq  # how far a value falls below an earlier one
        # no value here (nor in two million random cells tried by hand) fell below an
        # earlier one at all: the slack is what the proof needs, not what was seen
        assert np.all(drop <= slack), (row, drop.max(), slack)


def _brute_force(battery, x, tables, factors, dt, line):
    """The three passes' choice by their key, every candidate evaluated (interior only)."""
    power, fuel, engine, feasible, ratio_index = tables
    event, ratio = factors
    values, n, origin, inv_step, lower, upper, tol, first_in, last_in = line
    params = battery.scalar_parameters()
    limits = (battery.current_max_A, battery.current_min_A)
    n_ratio = power.shape[0]
    value = np.full((2 * n_ratio, x.size), np.inf)
    policy = np.full((2 * n_ratio, x.size), -1)
    for node, s in enumerate(x):
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        for r in range(n_ratio):
            best = [None, None]
            for c in np.flatnonzero(feasible[r]):
                d, current, y = kernel.battery_step_scalar(
                    s, v, res, power[r, c], dt, battery.capacity_Ah
                )
                ok = kernel.battery_current_ok_scalar(d, v, current, *limits)
                if not (ok and lower - tol <= y <= upper + tol):
                    continue
                ec, ic = int(engine[r, c]), int(ratio_index[c])
                land, interior = kernel._line_interior(
                    y, (ec * n_ratio + ic) * n, values, n, origin, inv_step, first_in, last_in
                )
                assert interior  # the maps below keep every accepted landing interior
                xc = fuel[r, c] + land
                wc = xc + ratio[r, ic]
                for e in range(2):
                    key = (wc + event[e, ec], ec, wc, ic, xc, int(c))
                    if best[e] is None or key < best[e]:
                        best[e] = key
            for e in range(2):
                if best[e] is not None:
                    value[e * n_ratio + r, node] = best[e][0]
                    policy[e * n_ratio + r, node] = best[e][5]
    return value, policy


@compiled
@pytest.mark.parametrize("seed", range(11))
def test_the_pass_is_the_brute_force_choice_on_maps_that_tie_and_nearly_tie(seed):
    """The compiled minimum against every candidate evaluated, bit for bit, where the
    shortcuts bite hardest: next maps whose rows are flat (one node an ulp off), fall by
    a few ulps a node, cross zero, jump by a factor, or rise in steps with runs of
    equal nodes; many controls of zero fuel (the ties of a braking stage) next to
    engine-on ones; splits whose powers run both ways against candidate order."""
    kernel._compiled()
    rng = np.random.default_rng(30 + seed)
    n_ratio, n_split = 3, 72  # groups of more members than a block (kernel.BLOCK)
    grid = np.linspace(0.4, 0.8, 201)
    n, origin, inv_step = grid.size, grid[0], 1.0 / (grid[1] - grid[0])
    rows = _rows(rng, n)
    # one kind of row for every slot (each then decides the choice), a few ulps apart
    # per slot; the last seeds mix the kinds (no hole: every landing interior)
    kinds = [0, 1, 2, 3, 4, 6, 7, 8]
    picks = np.full(6, kinds[seed]) if seed < len(kinds) else rng.choice(kinds, 6)
    slots = rows[picks] + np.abs(rows[picks]) * 1e-15 * np.arange(2 * n_ratio)[:, None]
    values = np.ascontiguousarray(slots.reshape(-1))
    line = (values, n, origin, inv_step, grid[0], grid[-1], 1e-9, 0, n - 1)
    slot_lines = (
        grid,
        np.full(2 * n_ratio, grid[0]),
        np.full(2 * n_ratio, grid[-1]),
        np.full(2 * n_ratio, np.inf),
        np.full(2 * n_ratio, np.inf),
    )
    n_cand = n_split * n_ratio
    ratio_index = np.repeat(np.arange(n_ratio), n_split)
    split = np.tile(np.linspace(0.0, 1.0, n_split), n_ratio)
    sign = rng.choice([1.0, -1.0], n_ratio)[ratio_index]  # power against candidate order too
    power = np.empty((n_ratio, n_cand))
    fuel = np.zeros((n_ratio, n_cand))
    engine = np.zeros((n_ratio, n_cand), dtype=bool)
    for r in range(n_ratio):
        power[r] = sign * (-2.5e4 + 3e4 * split) + 1e3 * r
        power[r, ::7] = power[r, 1::7][: power[r, ::7].size]  # equal powers
        on = rng.uniform(size=n_cand) < 0.3
        engine[r] = on
        fuel[r, on] = rng.uniform(0.1, 0.5, on.sum())
        fuel[r, ~on & (rng.uniform(size=n_cand) < 0.2)] = 1e-3  # a little fuel, else none
    feasible = rng.uniform(size=(n_ratio, n_cand)) < 0.9
    ratio_factor = rng.choice([0.0, 0.0, 1e-3], (n_ratio, n_ratio))
    event_factor = np.array([[0.0, 0.2], [0.0, 0.0]])
    tables = (power, fuel, engine, feasible, ratio_index)
    x = np.sort(np.concatenate([rng.uniform(0.41, 0.8, 36), [0.4, 0.799, 0.8, 0.8]]))
    dt = 0.25 if seed % 2 else 1.0  # a block's landings in one cell, or over several
    groups = slot_members(PreviousRows(power, fuel, engine, feasible, ratio_index))
    assert np.diff(groups[0], axis=1).max() > kernel.BLOCK  # a walk meets a block's end
    value, policy = _brute_force(BATTERY, x, tables, (event_factor, ratio_factor), dt, line)
    skipped = 0
    # all nodes in one call (each node starts from its neighbour's choice), then each
    # node alone (no such start: the shortcuts must find the winner themselves)
    for nodes in [np.arange(x.size)] + [np.array([i]) for i in range(x.size)]:
        floors = kernel.member_floors(BATTERY, x[nodes], tables, dt, line)
        out = kernel.previous_ratio_minimum(
            BATTERY,
            x[nodes],
            np.arange(n_ratio),
            tables,
            (event_factor, ratio_factor),
            dt,
            line,
            slot_lines,
            shared=(floors, groups),
        )
        np.testing.assert_array_equal(out[0], value[:, nodes])
        np.testing.assert_array_equal(out[1], policy[:, nodes])
        skipped += out[2] + out[4]
    assert skipped > 0  # some blocks or members were skipped, not all evaluated
