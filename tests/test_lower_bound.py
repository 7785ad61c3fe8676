# SPDX-License-Identifier: MIT
"""The certified lower bound against independent references.

References: an exact quadrature of the open-circuit voltage (the battery energy
bound), a grid eight times finer (every cell bound), problems whose optimum is
known in closed form (pure electric driving: J* = 0, or one forced engine
event: J* = alpha), a dense DP with an NLP polish (a brute-forced optimum with
on/off decisions), and the exact DP and the NLP on UDDS. "LB <= J" is asserted
with a round-off allowance of 1e-9 relative only: a valid bound never exceeds
a feasible cost.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from hevopt import cycles
from hevopt.comparisons.lower_bound import lower_bound
from hevopt.comparisons.lower_bound.battery import battery_window, energy_drawn_lower_J
from hevopt.comparisons.lower_bound.cells import cell_bounds
from hevopt.comparisons.lower_bound.controls import torque_interval
from hevopt.comparisons.lower_bound.stage import mode_tables
from hevopt.cycles.cycle import from_arrays
from hevopt.dp.hev import HEVGrid
from hevopt.dp.hev import solve as dp_solve
from hevopt.model.components import RPM, Battery, default_vehicle
from hevopt.model.ems import EMSProblem
from hevopt.model.maps import tabulate
from hevopt.model.powertrain import (
    BATTERY_MARGINS,
    battery_step,
    input_shaft_demand,
    powertrain_stage,
)
from hevopt.ocp.hev import solve as nlp_solve

ROUND_OFF = 1e-9  # relative: sums of ~1000 stage costs in float64
COARSE = HEVGrid(soc_step=0.002, n_split=21, n_ratio=21)


def _assert_below(bound: float, cost: float):
    assert bound <= cost * (1 + ROUND_OFF), f"LB {bound} above a feasible J {cost}"


def test_energy_bound_below_exact_chemical_energy():
    """D_lo(P) <= 3600 Q (F(s) - F(s')) at every SOC of the window (quadrature of V_oc)."""
    battery = Battery()
    window = battery_window(battery)
    dt = 1.0
    for power in np.linspace(-40e3, 45e3, 37):
        lower = float(energy_drawn_lower_J(battery, window, np.array(power), dt)[0])
        worst = np.inf
        for soc in np.linspace(battery.soc_min, battery.soc_max, 41):
            step = battery_step(battery, soc, power, dt)
            s_next = float(step.soc_next)
            if not battery.soc_min <= s_next <= battery.soc_max:
                continue  # infeasible: the bound need not hold
            integral, _ = quad(battery.open_circuit_voltage_V, s_next, soc, epsabs=1e-12)
            worst = min(worst, 3600.0 * battery.capacity_Ah * integral)
        assert lower <= worst + 1e-9, (power, lower, worst)
        # tight to the SOC dependence of the resistive loss (a few % of the loss)
        if np.isfinite(worst) and abs(power) > 1e3:
            assert worst - lower < 0.03 * abs(worst)


@pytest.mark.parametrize("engine_on", [True, False])
def test_cell_bounds_below_a_finer_grid(engine_on):
    """Every cell bound lies below the grid minimum of that cell on a grid 8x finer.

    And every cell the fine grid finds feasible is kept by the coarse one: the
    inner minimisation never discards a feasible cell.
    """
    problem = EMSProblem(cycles.load("udds").head(120))
    window = battery_window(problem.vehicle.battery)
    stages = slice(0, 120)
    coarse = mode_tables(problem, window, stages, engine_on, 10, 6)
    fine = mode_tables(problem, window, stages, engine_on, 80, 48)
    for mu in (0.0, 7e-5, 2e-4):
        low = cell_bounds(coarse, mu)
        grid = cell_bounds(fine, mu, rigorous=False).reshape(120, 10, 8).min(axis=2)
        assert np.all(~np.isfinite(grid) | np.isfinite(low)), "a feasible cell was discarded"
        finite = np.isfinite(grid)
        assert finite.sum() > 100
        assert np.all(low[finite] <= grid[finite] + 1e-12)


@pytest.mark.parametrize("engine_on", [True, False])
def test_torque_interval_is_the_models(engine_on):
    """The bound's torque interval at a ratio is exactly the model's feasible one.

    Its ends meet every non-battery margin of the model, and 1e-3 N m beyond
    either end some margin is broken: the bound neither adds nor loses controls.
    """
    problem = EMSProblem(cycles.load("udds").head(300))
    vehicle, cycle = problem.vehicle, problem.cycle
    moving = cycle.stage_mean_speed_mps > 1.0
    v = cycle.stage_mean_speed_mps[moving][:, None]
    a = cycle.stage_acceleration_mps2[moving][:, None]
    ratio = np.linspace(0.5, 2.4, 9)[None, :]
    demand = input_shaft_demand(vehicle, v, a, ratio)
    low, high, _ = torque_interval(vehicle, demand, engine_on)
    omega = np.asarray(demand.input_speed_radps)
    usable = (high - low > 1e-2) & (omega <= vehicle.em.max_speed_radps)
    if engine_on:
        usable &= (omega >= vehicle.engine.min_speed_radps) & (demand.input_torque_Nm >= 0)
    assert usable.sum() > 100

    def worst_margin(torque):
        t_in = np.asarray(demand.input_torque_Nm)
        te, tm = (torque, t_in - torque) if engine_on else (0.0 * torque, torque)
        on = (1.0 if engine_on else 0.0) + 0.0 * torque
        result = powertrain_stage(vehicle, demand, te, tm, 0.6, cycle.dt_s, on)
        margins = [
            np.broadcast_to(m, torque.shape)
            for name, m in result.effective_margins().items()
            if name not in BATTERY_MARGINS
        ]
        return np.min(np.stack(margins), axis=0)

    for inside in (low, high, 0.5 * (low + high)):
        assert np.all(worst_margin(inside)[usable] >= -1e-6)
    for outside in (low - 1e-3, high + 1e-3):
        assert np.all(worst_margin(outside)[usable] < 0)


def test_inner_error_small_at_steady_cruise():
    """NEDC's first 120 s (steady 32 km/h cruises): the cell errors stay small.

    The rigorous bound costs less than 1 % against the plain grid minimum
    (measured 0.36 %); a curvature estimate polluted by round-off on a sliver of
    a ratio cell once put this bound at -12000 g.
    """
    bound = lower_bound(EMSProblem(cycles.load("nedc").head(120)))
    assert bound.status == "solved"
    assert 0 <= bound.inner_error_bound_g < 1e-2 * bound.value_g


def _electric_cycle(n=6):
    """Slow creeping: the input shaft cannot reach the engine's minimum speed."""
    speed = np.array([0.0, 0.4, 0.8, 1.0, 0.8, 0.4, 0.0][: n + 1])
    return from_arrays(np.arange(speed.size, dtype=float), speed, name="creep")


def test_pure_electric_problem_is_tight():
    """Engine cannot run: J* = 0 (wide terminal band), and LB = 0 to the rounding allowance.

    The directed float32 storage and the float64 allowances move it below 0 by
    less than 1e-12 g (measured 8e-45 g), never above.
    """
    problem = EMSProblem(_electric_cycle(), soc_tolerance=0.05)
    bound = lower_bound(problem)
    assert bound.status == "solved"
    assert -1e-12 <= bound.value_g <= 0.0


def test_forced_engine_event_is_tight():
    """Engine on at key-on but unable to run: J* = alpha (one off event)."""
    problem = EMSProblem(_electric_cycle(), soc_tolerance=0.05, alpha_g=0.7, engine_on_initial=1)
    bound = lower_bound(problem)
    assert bound.value_g == pytest.approx(0.7, abs=1e-12)


def test_unreachable_terminal_soc_is_reported():
    """Terminal SOC far above reach with the engine unable to run: the dual is unbounded.

    The bound then grows with the multiplier; the status says so, and the value
    reached is still a valid (large) bound.
    """
    problem = EMSProblem(_electric_cycle(), soc_initial=0.5, soc_final=0.75)
    bound = lower_bound(problem)
    assert bound.status == "infeasible"
    assert "out of reach" in bound.message
    assert bound.value_g > 1e3


@pytest.fixture(scope="module")
def brute_force():
    """A 12 s launch-cruise-brake cycle: dense exact DP, then the NLP polish."""
    speed = np.array([0, 2, 5, 8, 11, 13, 14, 14, 14, 12, 9, 5, 0], dtype=float)
    cycle = from_arrays(np.arange(speed.size, dtype=float), speed, name="launch")
    problem = EMSProblem(cycle, alpha_g=0.3, beta_g_s2=0.1, soc_tolerance=1e-3)
    dense = HEVGrid(soc_step=0.0005, n_split=161, n_ratio=81)
    dp = dp_solve(problem, "exact", dense, progress=False)
    nlp = nlp_solve(problem, relaxation="smooth+polish", warm_start=dp)
    best = min(s.cost for s in (dp, nlp) if s.success)
    return problem, dp, best


def test_brute_forced_optimum_is_bracketed(brute_force):
    """LB <= the best of a dense DP and its NLP polish, within 4 %.

    Measured 2.6 %: with 12 stages the duality gap of the one dualised energy
    balance is not small (it shrinks like 1/N; on UDDS it is a few 0.1 %).
    """
    problem, dp, best = brute_force
    assert dp.metrics["engine_events"] >= 1  # the on/off decision is exercised
    bound = lower_bound(problem)
    _assert_below(bound.value_g, best)
    assert (best - bound.value_g) / best < 0.04


def test_options_keep_the_bound_valid(brute_force):
    """Coarser grids, no ratio-rate term: all still below J, and lower."""
    problem, _, best = brute_force
    reference = lower_bound(problem).value_g
    for options in (
        {"n_ratio": 8, "n_theta": 4},
        {"keep_ratio_rate": False},
    ):
        value = lower_bound(problem, **options).value_g
        _assert_below(value, best)
        assert value <= reference + 1e-3 * abs(reference)


def test_record_is_json():
    bound = lower_bound(EMSProblem(_electric_cycle(), soc_tolerance=0.05))
    record = json.loads(json.dumps(bound.to_dict()))
    assert record["value_g"] == bound.value_g
    assert len(record["relaxation_steps"]) == 9


@pytest.mark.parametrize("weights", [(0.0, 0.0), (0.5, 0.2)])
def test_udds_head_below_dp_and_nlp(weights):
    """UDDS 200 s: LB <= exact DP's J and <= the NLP's replayed J; gap under 2 %."""
    problem = EMSProblem(cycles.load("udds").head(200), alpha_g=weights[0], beta_g_s2=weights[1])
    bound = lower_bound(problem)
    dp = dp_solve(problem, "exact", COARSE, progress=False)
    nlp = nlp_solve(problem, relaxation="smooth+polish", warm_start=dp)
    assert dp.success and nlp.success
    _assert_below(bound.value_g, dp.cost)
    _assert_below(bound.value_g, nlp.cost)
    # measured 0.3 % (fuel only) and 1.1 % (default weights) on 300 s
    assert (min(dp.cost, nlp.cost) - bound.value_g) / nlp.cost < 0.02


def test_spline_fuel_map_below_dp_and_nlp():
    """A tabulated (cubic-spline) fuel map with a ripple: LB below DP and NLP.

    The ripple (3 % in speed and torque) makes the map non-polynomial, so the
    spline is not the parametric map in disguise and its curvature matters.
    Gap under 5 %: measured 4.1 %, and 3.5 % with the parametric map on the same
    150 s (eight engine events in 34 g: the duality gap of a short cycle).
    """
    vehicle = default_vehicle()
    engine = vehicle.engine
    speeds = np.linspace(900 * RPM, 6100 * RPM, 27)
    torques = np.linspace(-5.0, 150.0, 32)

    def rippled(w, t):
        return engine.fuel_rate_gps(w, t) * (1 + 0.03 * np.sin(w / 40.0) * np.cos(t / 25.0))

    table = tabulate(rippled, speeds, torques, ("speed_radps", "torque_Nm", "fuel_rate_gps"))
    vehicle = replace(vehicle, engine=replace(engine, fuel_map=table))
    problem = EMSProblem(cycles.load("udds").head(150), vehicle=vehicle, alpha_g=0.5, beta_g_s2=0.2)
    bound = lower_bound(problem)
    dp = dp_solve(problem, "exact", COARSE, progress=False)
    nlp = nlp_solve(problem, relaxation="smooth+polish", warm_start=dp)
    assert dp.success and nlp.success
    _assert_below(bound.value_g, dp.cost)
    _assert_below(bound.value_g, nlp.cost)
    assert (min(dp.cost, nlp.cost) - bound.value_g) / nlp.cost < 0.05


def test_linear_tables_are_refused():
    vehicle = default_vehicle()
    engine = vehicle.engine
    table = tabulate(
        engine.fuel_rate_gps,
        np.linspace(900 * RPM, 6100 * RPM, 12),
        np.linspace(-5.0, 150.0, 12),
        ("speed_radps", "torque_Nm", "fuel_rate_gps"),
        interpolation="linear",
    )
    vehicle = replace(vehicle, engine=replace(engine, fuel_map=table))
    with pytest.raises(ValueError, match="linear interpolation"):
        lower_bound(EMSProblem(_electric_cycle(), vehicle=vehicle))


def test_udds_400_s_fuel_only_below_dp_and_nlp():
    """UDDS 400 s, alpha = beta = 0: LB below both solvers, certified gap under 0.5 %.

    The full cycle (and the other three) is ``benchmarks/bench_bound.py``, which
    checks LB against every feasible J and prints the gap beside its target.
    """
    problem = EMSProblem(cycles.load("udds").head(400))
    bound = lower_bound(problem)
    dp = dp_solve(problem, "exact", progress=False)
    nlp = nlp_solve(problem, relaxation="smooth+polish", warm_start=dp)
    assert dp.success and nlp.success
    _assert_below(bound.value_g, dp.cost)
    _assert_below(bound.value_g, nlp.cost)
    assert (min(dp.cost, nlp.cost) - bound.value_g) / nlp.cost < 0.005


def test_compiled_and_numpy_paths_give_the_same_bound(monkeypatch):
    """The numba kernels repeat the numpy float64 operations: the same numbers, bit for bit.

    Both the cell bounds (rigorous and plain) and the whole bound on a 60 s head
    with both drivability terms (the recursion over ratio cells) and without
    (the recursion over the engine state only).
    """
    from hevopt.comparisons.lower_bound import kernels as lower_bound_kernels

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    problem = EMSProblem(cycles.load("udds").head(60), alpha_g=0.5, beta_g_s2=0.2)
    table = mode_tables(problem, battery_window(problem.vehicle.battery), slice(0, 60), True, 10, 6)
    compiled = {
        (mu, rigorous): cell_bounds(table, mu, rigorous=rigorous)
        for mu in (0.0, 7e-5)
        for rigorous in (True, False)
    }
    bounds = {w: lower_bound(problem.with_weights(*w)).value_g for w in ((0.5, 0.2), (0.0, 0.0))}
    monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
    for (mu, rigorous), cells in compiled.items():
        np.testing.assert_array_equal(cells, cell_bounds(table, mu, rigorous=rigorous))
    for weights, value in bounds.items():
        assert lower_bound(problem.with_weights(*weights)).value_g == value


def test_compiled_cell_bounds_skip_nothing_that_counts(monkeypatch):
    """The cell kernel skips a sub-cell whose enclosure bound B2 is not below the
    cell's least bound so far: on random tables where B2 wins, loses and ties in
    every order (B2 equal to B1, above and below every corner, +-inf errors and
    ends, proved-empty sub-cells, negative energies), the kernel's cells are the
    numpy path's, bit for bit, at every multiplier."""
    from hevopt.comparisons.lower_bound import kernels as lower_bound_kernels
    from hevopt.comparisons.lower_bound.stage import ModeTable

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(7)
    n, cells, steps = 40, 5, 6
    rows = 8 * cells
    f32 = np.float32
    fuel = rng.uniform(0.0, 2.0, (n, rows + 1, steps + 1)).astype(f32)
    energy = rng.uniform(-3e4, 3e4, (n, rows + 1, steps + 1)).astype(f32)
    sub = (n, rows, steps)
    fuel_error = rng.uniform(0.0, 0.05, sub).astype(f32)
    energy_error = rng.uniform(0.0, 50.0, sub).astype(f32)
    corners = np.minimum(fuel[:, :-1:2, :-1], fuel[:, 1::2, 1:])  # one per piece
    fuel_error[rng.random(sub) < 0.05] = np.inf  # not proved
    kept = rng.random((n, cells)) < 0.8
    tables = {}
    for group_steps in (1, 2, 4):  # 4: the last of 6 theta steps is a group of 2
        pieces = (n, rows // 2, -(-steps // group_steps))
        first = corners[:, :, ::group_steps]
        # enclosure ends around the corners: B2 decides about half of the sub-cells
        fuel_low = (first + rng.uniform(-0.3, 0.3, pieces)).astype(f32)
        energy_low = rng.uniform(-3e4, 3e4, pieces).astype(f32)
        ties = rng.random(pieces) < 0.1  # B2 exactly a neighbour's (the skip's ">=")
        fuel_low[ties] = np.roll(fuel_low, 1, axis=1)[ties]
        energy_low[ties] = np.roll(energy_low, 1, axis=1)[ties]
        energy_low[rng.random(pieces) < 0.05] = -np.inf
        fuel_low[rng.random(pieces) < 0.05] = -np.inf
        fuel_low[rng.random(pieces) < 0.1] = np.inf  # proved empty
        fuel_low[:3] = np.inf  # whole stages empty
        tables[group_steps] = ModeTable(
            fuel, energy, fuel_error, energy_error, fuel_low, energy_low, kept, group_steps
        )
    multipliers = (0.0, 1e-6, 3e-5, 7e-5, 1e-3)
    compiled = {
        (g, mu, rigorous): cell_bounds(table, mu, rigorous=rigorous)
        for g, table in tables.items()
        for mu in multipliers
        for rigorous in (True, False)
    }
    monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
    for (g, mu, rigorous), values in compiled.items():
        want = cell_bounds(tables[g], mu, rigorous=rigorous)
        np.testing.assert_array_equal(values, want, err_msg=f"group {g}, mu {mu}")


def test_compiled_interval_operations_are_the_numpy_ones(monkeypatch):
    """Each fused ufunc gives the numpy interval operation's numbers, bit for bit.

    Random ends with zeros of both signs, infinities and NaN (unknown ends), in
    every combination of broadcasting the bound uses (arrays, scalars, the zero
    derivative of a constant).
    """
    from hevopt.comparisons.lower_bound import interval as iv
    from hevopt.comparisons.lower_bound import kernels as lower_bound_kernels

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(23)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, -1e-310, 1e300, -1e300])

    def interval(shape):
        a = rng.normal(0, 10, shape) * 10.0 ** rng.integers(-5, 5, shape)
        b = a + np.abs(rng.normal(0, 10, shape))
        flat = a.reshape(-1)
        pick = rng.random(flat.size) < 0.2
        flat[pick] = rng.choice(special, pick.sum())
        return a, b

    x, y = interval((400, 3)), interval((400, 1))
    cases = [
        ("iadd", (x, y)),
        ("isub", (x, y)),
        ("imul", (x, y)),
        ("imul", (iv.ZERO, y)),
        ("imul", (x, (np.float64(2.0), np.float64(3.0)))),
        ("iscale", (x, 0.0)),
        ("iscale", (x, -2.5)),
        ("iscale", (x, rng.choice([0.0, -1.5, 2.0], (400, 1)))),
        ("isq", (x,)),
        ("_clean", x),
    ]
    with np.errstate(all="ignore"):  # inf - inf and 0 * inf: NaN, "unknown", on purpose
        fused = {i: getattr(iv, name)(*args) for i, (name, args) in enumerate(cases)}
        monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
        reference = {i: getattr(iv, name)(*args) for i, (name, args) in enumerate(cases)}
    for i, (name, _) in enumerate(cases):
        for got, want in zip(fused[i], reference[i], strict=True):
            got, want = np.broadcast_arrays(np.asarray(got, float), np.asarray(want, float))
            assert got.shape == want.shape, name
            np.testing.assert_array_equal(got, want, err_msg=name)


def test_compiled_directed_rounding_is_the_numpy_one(monkeypatch):
    """The compiled float32 rounding (a bit step instead of ``np.nextafter``) gives
    the numpy path's bits on every kind of float64: normal values of every scale,
    values that round to float32 subnormals or to zero of either sign, beyond the
    float32 range (to +-inf and the largest float32), infinities and NaN. And the
    direction holds: no stored value above its float64 (down), none below (up)."""
    from hevopt.comparisons.lower_bound import kernels as lower_bound_kernels
    from hevopt.comparisons.lower_bound.nodes import round_down, round_up

    if not lower_bound_kernels.available():
        pytest.skip("numba not installed")
    rng = np.random.default_rng(29)
    scales = 10.0 ** rng.integers(-50, 45, 20000 - 16)
    edge = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e300, -1e300, 3.4028235e38, 3.4028236e38]
    edge += [-3.4028236e38, 1e-46, -1e-46, 5e-324, -5e-324, 1.401298464324817e-45, -1e-300]
    x = np.concatenate([rng.normal(0, 1, scales.size) * scales, edge]).reshape(-1, 8)
    compiled = (round_down(x), round_up(x))
    monkeypatch.setattr(lower_bound_kernels, "available", lambda: False)
    reference = (round_down(x), round_up(x))
    for got, want in zip(compiled, reference, strict=True):
        assert got.dtype == np.float32 and got.shape == x.shape
        np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))
    finite = ~np.isnan(x)
    assert np.all(compiled[0][finite].astype(float) <= x[finite])
    assert np.all(compiled[1][finite].astype(float) >= x[finite])
