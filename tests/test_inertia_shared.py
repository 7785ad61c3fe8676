# SPDX-License-Identifier: MIT
"""The work the inertia DP shares across previous ratios (``dp/hev/inertia_share.py``).

Three shortcuts, each against the thing it replaces, at inputs chosen to break
it: the standstill copy (ratios with ratio 0's rows take its minimum) against
the reference path on a solve that has standstill stages and no ratio-rate
weight (the only case where it applies) and at rows that differ from ratio 0's
in one entry; the group chain of the member floor against every member; the
slot lines' compiled group search against every candidate's preimage, bit for bit.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace

import numpy as np
import pytest

from hevopt import cycles
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import inertia as hev_inertia
from hevopt.dp.hev import inertia_share
from hevopt.dp.hev._kernels import inertia as kernel
from hevopt.dp.hev._kernels import lines as hev_lines
from hevopt.dp.hev._kernels.inertia_lines import (
    NextLines,
    PreviousRows,
    group_extremes,
    slot_members,
)
from hevopt.dp.jit import kernels_available
from hevopt.model import default_vehicle
from hevopt.model.ems import EMSProblem

VEHICLE = default_vehicle()
ON = dataclasses.replace(VEHICLE, inertia="on")
compiled = pytest.mark.skipif(not kernels_available(), reason="numba not available")


def _rows(rng, n_ratio=5, n_cand=7):
    fuel = rng.uniform(0.0, 2.0, (n_ratio, n_cand))
    fuel[:, 3] = np.nan  # the model's NaN where a control is infeasible
    power = rng.uniform(-3e4, 3e4, (n_ratio, n_cand))
    engine = rng.integers(0, 2, (n_ratio, n_cand)).astype(bool)
    feasible = rng.random((n_ratio, n_cand)) < 0.8
    factor = rng.uniform(0.0, 1.0, (n_ratio, n_ratio))
    factor[:, 1] = np.inf
    return [fuel, power, engine, feasible], factor


def test_rows_like_first_marks_only_exact_copies():
    """Copies of ratio 0 (NaN where it has NaN) are marked; one entry off in any array is not."""
    rng = np.random.default_rng(2)
    arrays, factor = _rows(rng)
    for r in (2, 4):
        for a in arrays:
            a[r] = a[0]
        factor[r] = factor[0]
    same = inertia_share.rows_like_first(arrays, factor)
    assert same.tolist() == [True, False, True, False, True]
    for which in range(5):  # each array (and the factor row) in turn, one entry
        changed = [a.copy() for a in arrays]
        row_factor = factor.copy()
        target = row_factor if which == 4 else changed[which]
        if target.dtype == bool:
            target[2, -1] = ~target[2, -1]
        elif which == 0:
            target[2, 3] = 1.0  # a number where ratio 0 has NaN
        else:
            target[2, -1] = np.nextafter(target[2, -1], np.inf)
        same = inertia_share.rows_like_first(changed, row_factor)
        assert same.tolist() == [True, False, False, False, True], which
    value = np.arange(20.0).reshape(10, 2)
    policy = np.arange(20).reshape(10, 2)
    inertia_share.copy_first(value, policy, np.array([True, False, True, False, True]))
    np.testing.assert_array_equal(value[[2, 4, 7, 9]], value[[0, 0, 5, 5]])
    np.testing.assert_array_equal(policy[[1, 3, 6, 8]], np.arange(20).reshape(10, 2)[[1, 3, 6, 8]])


@compiled
def _assert_same_solution(a, b):
    """Two successful solves with the same J, cost-to-go and controls, bit for bit."""
    assert a.success and b.success
    assert a.cost == b.cost
    assert a.metrics["cost_to_go_initial"] == b.metrics["cost_to_go_initial"]
    for name in ("split", "ratio", "engine_on", "soc"):
        np.testing.assert_array_equal(a.stages.get(name), b.stages.get(name))


def test_standstill_copy_reproduces_the_reference_path_bit_for_bit(monkeypatch):
    """UDDS starts with 20 s at rest: there every ratio's rows are ratio 0's (no ratio weight).

    The compiled pass computes ratio 0 only and copies; every slot's value and
    policy at every stage, J, the cost-to-go and the controls must be the three
    passes' per ratio exactly, and the copy must have happened (all ratios
    shared at some stage) or the test says nothing.
    """
    shared = []
    find = hev_inertia.rows_like_first

    def counting(arrays, factor):
        same = find(arrays, factor)
        shared.append(int(same.sum()))
        return same

    monkeypatch.setattr(hev_inertia, "rows_like_first", counting)
    compiled_minimum = hev_inertia.InertiaRecursion._compiled_minimum
    compared = []

    def both(self, k, x):  # every slot's value and policy, not only the path's
        out = compiled_minimum(self, k, x)
        if out is not None:
            value, policy = self._minimise_rows(k, x, np.arange(self.n_ratio))
            np.testing.assert_array_equal(out[0], value)
            finite = np.isfinite(value)
            np.testing.assert_array_equal(out[1][finite], policy[finite])
            compared.append(k)
        return out

    monkeypatch.setattr(hev_inertia.InertiaRecursion, "_compiled_minimum", both)
    # beta = 0 (the default): the ratio factor rows are all alike
    problem = EMSProblem(cycles.load("udds").head(40.0), vehicle=ON, soc_tolerance=2e-3)
    grid = dp_hev.HEVGrid(soc_step=0.002, n_split=11, n_ratio=9)
    fast = dp_hev.solve(problem, "exact", grid, progress=False)
    monkeypatch.setattr(hev_inertia.InertiaRecursion, "fast", False)
    reference = dp_hev.solve(problem, "exact", grid, progress=False)
    _assert_same_solution(fast, reference)
    assert max(shared) == grid.n_ratio and min(shared) == 1
    assert len(compared) == problem.cycle.n_stages


@compiled
def test_group_chain_floor_is_the_least_member_floor():
    """The chain's least ``fuel + kappa P`` is every member's least, to 1e-12, never above.

    Groups of random points, with runs of equal power, collinear points, a
    single point, at slopes from 0 (the least fuel) to steep (the least power).
    """
    kernel._compiled()  # the helpers compile with the module's kernels
    rng = np.random.default_rng(8)
    checked = 0
    for size in (1, 2, 3, 6, 20, 43):
        for _ in range(30):
            power = np.sort(rng.uniform(-3e4, 3e4, size))
            fuel = rng.uniform(0.0, 2.0, size)
            if size >= 6:
                power[2:4] = power[2]  # a run of equal power
                power[4:6] = np.sort(power[4:6])
                fuel[4] = fuel[3] + (fuel[5] - fuel[3]) * (power[4] - power[3]) / (
                    power[5] - power[3] + 1e-300
                )  # on the chord of its neighbours
            hull = np.empty(size, dtype=np.intp)
            end = kernel.fuel_power_hull(power, fuel, 0, size, hull, 0)
            assert 1 <= end <= size
            for kappa in (0.0, 1e-6, 1e-4, 1e-3, rng.uniform(0.0, 1e-3), 1.0):
                least = np.min(fuel + kappa * power)
                # the descent from any vertex finds the least, never above it
                for start in range(end):
                    walked, at = kernel.hull_floor_walk(power, fuel, hull, 0, end, kappa, start)
                    assert walked <= least, (size, kappa, start)
                    assert walked >= least - 1e-9 * (abs(least) + 1.0), (size, kappa, start)
                    assert 0 <= at < end
                checked += 1
    assert checked > 1000


@compiled
def test_the_chain_descent_holds_where_the_floor_cancels():
    """Adversarial: ``fuel + kappa P`` near 0 from large terms of both signs, and
    points a round-off off a line (the chain's tests then round either way)."""
    kernel._compiled()
    rng = np.random.default_rng(9)
    for _ in range(300):
        size = int(rng.integers(3, 44))
        power = np.sort(rng.uniform(1e4, 3e4, size))
        kappa = float(rng.uniform(1e-5, 1e-3))
        # on a line of slope -kappa, each point moved by a few ulps
        fuel = 50.0 - kappa * power
        fuel = fuel + rng.integers(-4, 5, size) * np.spacing(fuel)
        hull = np.empty(size, dtype=np.intp)
        end = kernel.fuel_power_hull(power, fuel, 0, size, hull, 0)
        least = np.min(fuel + kappa * power)
        for start in range(end):
            walked, _ = kernel.hull_floor_walk(power, fuel, hull, 0, end, kappa, start)
            assert walked <= least, (size, start)


@compiled
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_group_search_gives_every_preimage_lines_bit_for_bit(seed):
    """The slot lines from the compiled group search against every candidate's numpy preimage.

    Random stage rows (runs of equal power, a repeated ratio, infeasible
    controls, powers past the current limits), lines per slot with an empty
    slot and an infinite line value, forbidden moves (seed 0 none): the lines
    and line values of every slot must be equal bit for bit, over one worker
    and two; the groups searched must have the every-preimage extremes, and the
    search must have skipped some (or the bound is untested).
    """
    rng = np.random.default_rng(seed)
    battery = VEHICLE.battery
    grid = np.linspace(0.4, 0.8, 401)
    assert hev_lines.applies(battery, grid)
    n_ratio, n_split = 6, 9
    ratio_index = np.tile(np.arange(n_ratio), n_split)
    n_cand = ratio_index.size
    scale = battery.current_max_A * 250.0
    power = rng.uniform(-1.3, 1.3, (n_ratio, n_cand)) * scale
    power[:, 5:9] = power[:, 5:6]  # equal powers
    power[1] = power[0]  # a repeated ratio
    fuel = rng.uniform(0.0, 2.0, (n_ratio, n_cand))
    engine = rng.integers(0, 2, (n_ratio, n_cand)).astype(bool)
    feasible = rng.random((n_ratio, n_cand)) < 0.85
    n_slots = 2 * n_ratio
    lower, upper = rng.uniform(0.45, 0.55, n_slots), rng.uniform(0.6, 0.75, n_slots)
    lower[3] = upper[3] = np.nan
    if seed == 3:  # common lines: every group's bound is near the others'
        lower[:], upper[:] = 0.5, 0.7
    value_lower, value_upper = rng.uniform(5.0, 9.0, n_slots), rng.uniform(2.0, 6.0, n_slots)
    value_upper[7] = np.inf
    penalty = rng.uniform(0.0, 1.0, (n_slots, n_slots))
    if seed:
        penalty[rng.random((n_slots, n_slots)) < 0.3] = np.inf
    rows = PreviousRows(power, fuel, engine, feasible, ratio_index)
    stages = SimpleNamespace(
        n_ratio=n_ratio,
        arrays=(fuel, power, engine, feasible),
        ratio_index=ratio_index,
        dt=1.0,
        battery=battery,
        member_groups=lambda pool=None, threads=1: slot_members(rows, pool=pool, threads=threads),
    )
    stages.preimage_powers = lambda p, t: hev_inertia.InertiaStages.preimage_powers(stages, p, t)
    nxt = SimpleNamespace(
        lower=lower, upper=upper, value_lower=value_lower, value_upper=value_upper
    )
    exact = inertia_share.slot_lines_all(stages, nxt, penalty, False)
    assert np.isfinite(exact[0]).sum() >= n_ratio
    every = inertia_share._every_preimage(stages, nxt)
    previous = np.stack([np.arange(n_ratio), np.arange(n_ratio) + n_ratio], axis=1)
    allowed = np.isfinite(penalty[previous])
    lines = NextLines(np.stack([lower, upper]), np.stack([value_lower, value_upper]), allowed)
    with ThreadPoolExecutor(2) as pool:
        for parallel in (None, (pool, 2)):
            got = inertia_share.slot_lines_all(stages, nxt, penalty, True, parallel)
            for a, b in zip(got, exact, strict=True):
                np.testing.assert_array_equal(a, b)
        extreme, cost = group_extremes(battery, 1.0, rows, lines, slot_members(rows))
    searched = np.isfinite(extreme)
    np.testing.assert_array_equal(extreme[searched], every[0][searched])
    np.testing.assert_array_equal(cost[searched], every[1][searched])
    assert (np.isfinite(every[0]) & ~searched).any()


@compiled
def test_slot_members_are_a_stable_sort_by_power_of_each_slot():
    """Against a stable argsort of every candidate, then bucketed by slot: runs of equal
    power, slots in, against and out of power order, one-member and empty slots."""
    rng = np.random.default_rng(11)
    n_ratio, n_split = 6, 9
    ratio_index = np.repeat(np.arange(n_ratio), n_split)
    for trial in range(40):
        n_cand = ratio_index.size
        power = rng.uniform(-3e4, 3e4, (n_ratio, n_cand))
        if trial % 4 == 0:  # the power falling with the candidate in every slot
            power = -np.sort(power, axis=1)
        elif trial % 4 == 1:  # rising
            power = np.sort(power, axis=1)
        power[:, ::3] = np.round(power[:, ::3], -4)  # runs of equal power
        engine = rng.integers(0, 2, (n_ratio, n_cand)).astype(bool)
        feasible = rng.random((n_ratio, n_cand)) < 0.85
        rows = PreviousRows(power, np.zeros_like(power), engine, feasible, ratio_index)
        start, members = slot_members(rows)
        for r in range(n_ratio):
            slot = engine[r].astype(int) * n_ratio + ratio_index
            order = [c for c in np.argsort(power[r], kind="stable") if feasible[r, c]]
            for q in range(2 * n_ratio):
                expected = [c for c in order if slot[c] == q]
                np.testing.assert_array_equal(members[r, start[r, q] : start[r, q + 1]], expected)


@compiled
def test_landing_cell_is_the_cell_the_interior_rule_interpolates_in():
    """``landing_cell`` repeats ``_line_interior``'s cell (two lines of it): at landings on
    nodes, a round-off either side of them, below the grid and past its end, the
    interpolation on that cell is the interior rule's value bit for bit."""
    kernel._compiled()
    grid = np.linspace(0.4, 0.8, 401)
    n, origin, inv_step = grid.size, grid[0], 1.0 / (grid[1] - grid[0])
    rng = np.random.default_rng(13)
    values = rng.uniform(5.0, 9.0, n)
    nodes = grid[rng.integers(0, n, 200)]
    ys = np.concatenate(
        [nodes, np.nextafter(nodes, 0.0), np.nextafter(nodes, 1.0), rng.uniform(0.39, 0.81, 400)]
    )
    for y in ys:
        j = kernel.landing_cell(y, n, origin, inv_step)
        assert 0 <= j <= n - 2
        t = (y - origin) * inv_step - j
        expected = values[j] + t * (values[j + 1] - values[j])
        value, _ = kernel._line_interior(y, 0, values, n, origin, inv_step, 0, n - 1)
        assert value == expected, y


def test_a_stage_like_the_last_keeps_its_rows_and_changes_nothing(monkeypatch):
    """Stages of equal speed and acceleration (UDDS's first 20 s at rest, a cruise) take the
    last stage's rows: the same J, cost-to-go and controls bit for bit as a solve that
    evaluates the model at every stage, with fewer model evaluations, the rows kept
    read-only (a write to them would change a later stage) and each stage's rows equal
    to the model's when they were taken over."""
    problem = EMSProblem(
        cycles.load("udds").head(60.0), vehicle=ON, beta_g_s2=0.2, soc_tolerance=2e-3
    )
    grid = dp_hev.HEVGrid(soc_step=0.002, n_split=11, n_ratio=9)
    rows_of = hev_inertia.stage_rows
    calls = []

    def counting(problem, tables, ratios, k, previous):
        calls.append(k)
        rows = rows_of(problem, tables, ratios, k, previous)
        for a in rows.__dict__.values():
            a.setflags(write=False)
        return rows

    store = hev_inertia.InertiaStages._store
    checked = []

    def checking(self, k, previous, rows=None):
        if rows is not None:  # taken over: the model's own rows of stage k, exactly
            fresh = rows_of(self.problem, self.controls, self.ratios, k, previous)
            for name in ("fuel_g", "power_W", "engine_on", "feasible"):
                np.testing.assert_array_equal(getattr(rows, name), getattr(fresh, name))
            checked.append(k)
        return store(self, k, previous, rows)

    monkeypatch.setattr(hev_inertia, "stage_rows", counting)
    monkeypatch.setattr(hev_inertia.InertiaStages, "_store", checking)
    kept = dp_hev.solve(problem, "exact", grid, progress=False)
    n_kept = len(calls)
    # every stage evaluated: no rows taken over
    monkeypatch.setattr(
        hev_inertia.InertiaStages,
        "_store",
        lambda self, k, previous, rows=None: store(self, k, previous),
    )
    calls.clear()
    every = dp_hev.solve(problem, "exact", grid, progress=False)
    _assert_same_solution(kept, every)
    assert len(checked) >= 15 and n_kept <= len(calls) - 15
