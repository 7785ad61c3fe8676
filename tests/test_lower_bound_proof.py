# SPDX-License-Identifier: MIT
"""Each lemma of the certified lower bound, tested where it would fail if false.

* interval Taylor arithmetic: the model's own CVT demand evaluated on enclosures
  contains the sampled values and finite-difference derivatives;
* B-spline boxes: dense samples of a rippled table and of its second derivative
  along a path lie inside the coefficient-hull enclosures;
* battery window: the ranges contain a dense sampling and are attained (a
  polynomial OCV with an interior extremum, and a tabulated one);
* cell bounds: random points of every kept cell never go below that cell's
  bound, on the default maps, on tables with a narrow island, a dip, a kink and
  a steep ramp, and on the ADVISOR Prius maps (a semi-continuous engine torque);
* refusals: a model outside the proof is refused with its reason, and
  ``compare`` prints that reason on screen.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hevopt import cycles
from hevopt.comparisons.compare import bracket_note
from hevopt.comparisons.lower_bound import lower_bound, unsupported_reason
from hevopt.comparisons.lower_bound.battery import battery_window, energy_drawn_lower_J
from hevopt.comparisons.lower_bound.bspline_box import SplineBoxes
from hevopt.comparisons.lower_bound.cells import cell_bounds
from hevopt.comparisons.lower_bound.controls import SEGMENTS, torque_interval
from hevopt.comparisons.lower_bound.interval import Taylor
from hevopt.comparisons.lower_bound.stage import mode_tables, ratio_cells
from hevopt.model.admissible import RULES
from hevopt.model.components import CVT, RPM, Battery, default_vehicle
from hevopt.model.ems import EMSProblem
from hevopt.model.maps import Table1D, tabulate
from hevopt.model.powertrain import input_shaft_demand, powertrain_stage
from hevopt.model.vehicle_io import load_vehicle

PRIUS = Path(__file__).parent / "data" / "advisor_prius" / "prius.toml"
NAMES = ("speed_radps", "torque_Nm", "fuel_rate_gps")


def test_taylor_encloses_the_cvt_demand():
    """Values, slopes and curvatures of T_in(i) (the model's code) lie in the enclosures."""
    rng = np.random.default_rng(1)
    cvt = CVT()
    low = rng.uniform(0.46, 2.3, 400)
    high = low + rng.uniform(0.0, 0.1, 400)
    omega_out, torque_out = rng.uniform(50, 400, 400), rng.uniform(-150, 250, 400)

    def t_in(i):
        return torque_out / i + cvt.loss_torque_Nm(i, i * omega_out, torque_out / i)

    box = t_in(Taylor.variable(low, high))
    h = 1e-4
    for s in np.linspace(0.05, 0.95, 19):
        x = low + s * (high - low)
        value = t_in(x)
        slope = (t_in(x + h) - t_in(x - h)) / (2 * h)
        curvature = (t_in(x + h) - 2 * value + t_in(x - h)) / h**2
        assert np.all((box.lo <= value) & (value <= box.hi))
        assert np.all((box.d[0] - 1e-5 <= slope) & (slope <= box.d[1] + 1e-5))
        assert np.all((box.dd[0] - 1e-2 <= curvature) & (curvature <= box.dd[1] + 1e-2))


def _rippled_table():
    vehicle = default_vehicle()
    speeds = np.linspace(900 * RPM, 6100 * RPM, 14)
    torques = np.linspace(-5.0, 150.0, 17)

    def rippled(w, t):
        return vehicle.engine.fuel_rate_gps(w, t) * (1 + 0.2 * np.sin(w / 30.0) * np.cos(t / 12.0))

    return tabulate(rippled, speeds, torques, NAMES)


def test_spline_boxes_enclose_value_and_curvature():
    """Dense samples of the spline and its second derivative along a path stay inside."""
    table = _rippled_table()
    boxes = SplineBoxes(table.spline)
    rng = np.random.default_rng(2)
    w0 = rng.uniform(100, 600, 300)
    t0 = rng.uniform(4, 140, 300)  # boxes inside the grid: -5 <= t <= 150
    slope = rng.uniform(-1.0, 1.0, 300)  # the path t = t0 + slope (w - w0)
    span = 8.0
    w = Taylor.variable(w0, w0 + span)
    t = Taylor((t0 + np.minimum(0, slope) * span, t0 + np.maximum(0, slope) * span), (slope, slope))
    enclosure = boxes.compose(w, t)
    assert enclosure.second_bounded().all()

    def along(s):
        return table(w0 + s, t0 + slope * s)

    h = 1e-3
    for s in np.linspace(0.01, span - 0.01, 40):
        value = along(s)
        curvature = (along(s + h) - 2 * value + along(s - h)) / h**2
        assert np.all((enclosure.lo <= value) & (value <= enclosure.hi))
        assert np.all(enclosure.dd[0] - 1e-6 <= curvature)
        assert np.all(curvature <= enclosure.dd[1] + 1e-6)


@pytest.mark.parametrize("tabulated", [False, True])
def test_battery_window_contains_and_attains(tabulated):
    """V_oc, R and |V_oc'| ranges contain a dense sampling; polynomial ranges are attained.

    The OCV's slope here has an interior maximum (the model wants the OCV itself to
    rise over the window) and the resistance its vertex inside the window: the end
    values alone would miss both.
    """
    battery = Battery(ocv_coefficients_V=(2.0, 0.0, 9.0, -5.0), resistance_reference_soc=0.55)
    if tabulated:
        soc = np.linspace(0.3, 0.9, 13)
        ocv = Table1D(tuple(soc), tuple(battery.open_circuit_voltage_V(soc) / 72), "soc", "ocv_V")
        battery = replace(battery, ocv_table=ocv)
    window = battery_window(battery)
    soc = np.linspace(battery.soc_min, battery.soc_max, 20001)
    v = battery.open_circuit_voltage_V(soc)
    r = battery.internal_resistance_ohm(soc)
    slope = np.abs(np.gradient(v, soc))
    assert window.voltage_min_V <= v.min() and v.max() <= window.voltage_max_V
    assert window.resistance_min_ohm <= r.min() and r.max() <= window.resistance_max_ohm
    assert slope.max() <= window.voltage_lipschitz_V * (1 + 1e-6)
    assert slope.max() > max(slope[0], slope[-1]) + 1.0  # the interior maximum matters
    assert r.min() < min(r[0], r[-1])
    if not tabulated:
        assert window.voltage_max_V == pytest.approx(v.max(), rel=1e-9)
        assert window.voltage_min_V == pytest.approx(v.min(), rel=1e-9)
        assert window.resistance_min_ohm == pytest.approx(r.min(), rel=1e-9)
        assert window.voltage_lipschitz_V == pytest.approx(slope.max(), rel=1e-4)


def test_energy_bound_is_smooth_through_the_current_limits():
    """D_lo has no kink at the current limits: its second difference stays bounded."""
    battery = Battery()
    window = battery_window(battery)
    p = np.linspace(-45e3, 60e3, 20001)
    d, disc = energy_drawn_lower_J(battery, window, p, 1.0)
    assert np.all(disc > 0)
    second = np.diff(d, 2) / (p[1] - p[0]) ** 2
    assert np.abs(second).max() < 1e-4  # J/W^2: smooth (a kink would give ~ jump / step)


def _island(vehicle, width_w=0.1, width_t=0.08, depth=0.3):
    engine = vehicle.engine
    speeds = np.linspace(900 * RPM, 6100 * RPM, 40)
    speeds = np.unique(np.concatenate([speeds, 300 + np.linspace(-3.5, 3.5, 15) * width_w]))
    torques = np.linspace(-5.0, 150.0, 40)
    torques = np.unique(np.concatenate([torques, 60 + np.linspace(-3.4, 3.4, 18) * width_t]))

    def island(w, t):
        dip = depth * np.exp(-(((w - 300.0) / width_w) ** 2) - ((t - 60.0) / width_t) ** 2)
        return engine.fuel_rate_gps(w, t) * (1 - dip)

    table = tabulate(island, speeds, torques, NAMES)
    return replace(vehicle, engine=replace(engine, fuel_map=table))


def _shaped(kind):
    vehicle = default_vehicle()
    engine = vehicle.engine
    speeds = np.linspace(900 * RPM, 6100 * RPM, 21)
    torques = np.linspace(-5.0, 150.0, 24)
    if kind == "kink":  # |T - 70| in a coarse table: the spline bends hard there

        def shape(w, t):
            return engine.fuel_rate_gps(w, t) + 0.004 * np.abs(t - 70.0)

    elif kind == "steep":

        def shape(w, t):
            return engine.fuel_rate_gps(w, t) * (1 + 3.0 * (t > 100) * ((t - 100) / 50) ** 2)

    else:  # a dip: a broad low region at mid speed

        def shape(w, t):
            dip = 0.25 * np.exp(-(((w - 250.0) / 40.0) ** 2) - ((t - 80.0) / 20.0) ** 2)
            return engine.fuel_rate_gps(w, t) * (1 - dip)

    table = tabulate(shape, speeds, torques, NAMES)
    return replace(vehicle, engine=replace(engine, fuel_map=table))


VEHICLES = {
    "default": default_vehicle,
    "island": lambda: _island(default_vehicle(), 2.0, 2.0),
    "dip": lambda: _shaped("dip"),
    "kink": lambda: _shaped("kink"),
    "steep": lambda: _shaped("steep"),
    "prius": lambda: load_vehicle(PRIUS),
}


def _sample_cost(problem, window, stage, engine_on, ratio, theta):
    """The stage cost fuel + the energy bound at given (ratio, theta), by the model."""
    cycle, vehicle = problem.cycle, problem.vehicle
    v = cycle.stage_mean_speed_mps[stage]
    a = cycle.stage_acceleration_mps2[stage]
    demand = input_shaft_demand(vehicle, v, a, ratio)
    still = 0.0 if np.asarray(demand.output_speed_radps) > 0 else 1.0
    low, high, _ = torque_interval(vehicle, demand, engine_on, still)
    t_in = demand.input_torque_Nm
    if engine_on:
        te = low + theta * (high - low)
        tm = t_in - te
    else:
        tm = low + theta * (high - low)
        te = 0.0 * tm
    result = powertrain_stage(
        vehicle, demand, te, tm, problem.soc_initial, cycle.dt_s, 1.0 if engine_on else 0.0
    )
    margins = result.effective_margins()
    ok = (high - low >= 0) & (np.asarray(t_in) >= 0 if engine_on else True)
    for name, value in margins.items():
        if name in RULES or not result.margin_set()[name].soc_dependent:
            ok = ok & (np.asarray(value) >= -1e-9)
    energy, _ = energy_drawn_lower_J(vehicle.battery, window, result.battery_power_W, cycle.dt_s)
    return np.asarray(result.fuel_rate_gps) * cycle.dt_s, np.asarray(energy), ok


@pytest.mark.parametrize("name", sorted(VEHICLES))
@pytest.mark.parametrize("engine_on", [True, False])
def test_random_points_never_below_their_cell_bound(name, engine_on):
    """Random feasible points of each cell cost at least that cell's bound (two multipliers)."""
    problem = EMSProblem(cycles.load("udds").head(240), vehicle=VEHICLES[name]())
    checked = random_points_checked(problem, np.arange(20, 240, 11), engine_on, (8, 6, None), 3)
    assert checked > 200  # the test looks at feasible points, not an empty set


def random_points_checked(problem, stages, engine_on, resolution, seed) -> int:
    """Assert 400 random points per stage cost at least their cell's bound; count the feasible.

    ``resolution``: ``(n_ratio, n_theta, group_steps)`` of :func:`mode_tables`.
    """
    window = battery_window(problem.vehicle.battery)
    n_ratio = resolution[0]
    edges = ratio_cells(problem, n_ratio)
    rng = np.random.default_rng(seed)
    checked = 0
    for k in stages:
        table = mode_tables(problem, window, slice(k, k + 1), engine_on, *resolution)
        ratio = rng.uniform(edges[0], edges[-1], 400)
        theta = rng.uniform(0.0, 1.0, 400)
        fuel, energy, ok = _sample_cost(problem, window, k, engine_on, ratio, theta)
        cell = np.clip(np.searchsorted(edges, ratio, side="right") - 1, 0, n_ratio - 1)
        for mu in (0.0, 7e-5):
            bound = cell_bounds(table, mu)[0]
            cost = fuel + mu * energy
            assert np.all(cost[ok] >= bound[cell[ok]] - 1e-12), (problem.vehicle.name, k, mu)
        checked += int(ok.sum())
    return checked


def test_island_is_inside_the_bracket():
    """The narrow BSFC island of issue 23: LB <= 128.68 g, the crafted trajectory's J.

    UDDS 300 s at fuel only. The sampled bound said 141.188 g, blind to the island
    (0.1 rad/s by 0.08 N m, 30 % below the default map); a trajectory that runs the
    engine there replays feasible at 128.68 g. The proved bound sees it through the
    convex hull of the spline's coefficients (measured 90.3 g: loose where the map is,
    as it must be for a bound that holds).
    """
    problem = EMSProblem(cycles.load("udds").head(300), vehicle=_island(default_vehicle()))
    bound = lower_bound(problem)
    assert bound.status == "solved"
    assert bound.value_g <= 128.68


def test_prius_semicontinuous_engine_torque_is_respected():
    """The Prius map starts at 8.54 N m: an engine on below it is outside the bound's set."""
    vehicle = load_vehicle(PRIUS)
    problem = EMSProblem(cycles.load("udds").head(200), vehicle=vehicle)
    cycle = problem.cycle
    moving = np.flatnonzero(cycle.stage_mean_speed_mps > 8)[:20]
    demand = input_shaft_demand(
        vehicle,
        cycle.stage_mean_speed_mps[moving][:, None],
        cycle.stage_acceleration_mps2[moving][:, None],
        np.linspace(0.6, 1.2, 5)[None, :],
    )
    low, high, _ = torque_interval(vehicle, demand, True)
    usable = high >= low
    assert usable.any()
    assert np.all(low[usable] >= vehicle.engine.fuel_map.y[0])
    assert np.all(high[usable] <= vehicle.engine.fuel_map.y[-1])


def test_unsupported_models_are_refused_with_the_reason():
    vehicle = default_vehicle()
    inertia = EMSProblem(cycles.load("udds").head(30), vehicle=replace(vehicle, inertia="on"))
    assert "inertia" in unsupported_reason(inertia)
    table = tabulate(
        vehicle.engine.fuel_rate_gps,
        np.linspace(900 * RPM, 6100 * RPM, 8),
        np.linspace(-5.0, 150.0, 8),
        NAMES,
        extrapolation="clamp",
    )
    clamped = replace(vehicle, engine=replace(vehicle.engine, fuel_map=table))
    with pytest.raises(ValueError, match="extrapolate beyond their grid"):
        lower_bound(EMSProblem(cycles.load("udds").head(30), vehicle=clamped))
    assert unsupported_reason(EMSProblem(cycles.load("udds").head(30))) is None


def test_bracket_line_says_why_there_is_no_bound():
    """compare's bracket line: the bound when there is one, else the reason (issue 25)."""
    reason = "vehicle inertia = 'on' is not supported"
    line = bracket_note(float("nan"), 100.0, "dp", float("nan"), skipped=reason)
    assert line == f"bracket: no certified lower bound: {reason}"
    assert bracket_note(float("nan"), 100.0, "dp", float("nan")) == ""
    assert bracket_note(99.0, 100.0, "dp", 0.01).startswith("bracket: LB = 99.000 g")


def test_segments_constant_matches_tables():
    """The tables' ratio axis has 2 SEGMENTS nodes per cell plus one (shape contract)."""
    problem = EMSProblem(cycles.load("udds").head(40))
    table = mode_tables(problem, battery_window(problem.vehicle.battery), slice(0, 40), True, 5, 4)
    assert table.fuel_g.shape == (40, 2 * SEGMENTS * 5 + 1, 5)


def test_compare_prints_why_there_is_no_bound():
    """``compare`` on a vehicle with the inertia on: the reason is on screen (issue 25)."""
    from hevopt.comparisons.compare import compare
    from hevopt.dp.hev import HEVGrid

    vehicle = replace(default_vehicle(), inertia="on")
    problem = EMSProblem(cycles.load("udds").head(20), vehicle=vehicle, soc_tolerance=0.01)
    grid = HEVGrid(soc_step=0.004, n_split=11, n_ratio=9)
    result = compare(
        problem, grid=grid, formulation="exact", nlp=False, coarser_check=False, jobs=1
    )
    assert result.bound is None
    assert "inertia" in result.settings["bound_skipped"]
    table = result.table()
    assert "bracket: no certified lower bound: vehicle inertia = 'on' is not supported" in table


@pytest.mark.parametrize("chunk", [None, 97])
def test_nodes_are_the_full_grid_model_values_where_the_bound_reads_them(chunk, monkeypatch):
    """The gathered node evaluation gives, bit for bit, the model's numbers on the full
    grid at every node of a kept cell, including the rows whose torque interval is one
    point (evaluated once there): both modes, traction and braking stages, a random
    half of the cells kept; in the default chunks and in chunks of 97 nodes, whose
    ends fall inside stages and ratio rows."""
    from hevopt.comparisons.lower_bound import nodes
    from hevopt.comparisons.lower_bound.controls import mode_ratio_range, stage_traction
    from hevopt.comparisons.lower_bound.nodes import node_costs, stage_costs

    if chunk is not None:
        monkeypatch.setattr(nodes, "NODE_CHUNK", chunk)

    problem = EMSProblem(cycles.load("udds").head(120), alpha_g=0.5, beta_g_s2=0.2)
    window = battery_window(problem.vehicle.battery)
    v = problem.cycle.stage_mean_speed_mps[:, None]
    a = problem.cycle.stage_acceleration_mps2[:, None]
    rng = np.random.default_rng(24)
    n_cells, per_cell, n_theta = 5, 4, 6
    for on in (True, False):
        lo, hi, still = mode_ratio_range(problem, v, a, on)
        edges = np.linspace(problem.vehicle.cvt.ratio_min, problem.vehicle.cvt.ratio_max, 6)
        ends = np.broadcast_to(edges, (v.shape[0], 6))
        kept = rng.random((v.shape[0], n_cells)) < 0.5
        traction = stage_traction(problem.vehicle, v, a, ends, np.ones_like(kept))
        # ratio nodes across the mode's admissible range (the parametrisation's)
        top = np.where(lo <= hi, hi, lo)
        ratio = lo + (top - lo) * np.linspace(0.0, 1.0, n_cells * per_cell + 1)[None, :]
        stages = (v, a, still, traction, lo <= hi)
        fuel, energy = node_costs(problem, window, stages, ratio, on, n_theta, kept)
        demand = input_shaft_demand(
            problem.vehicle, v[:, :, None], a[:, :, None], ratio[:, :, None]
        )
        low, high, _ = torque_interval(
            problem.vehicle, demand, on, still[:, :, None], traction=traction[:, :, None]
        )
        theta = np.linspace(0.0, 1.0, n_theta + 1)[None, None, :]
        with np.errstate(all="ignore"):
            _, full_fuel, full_energy, _ = stage_costs(
                problem, window, demand, low, high, theta, on
            )
        read = np.zeros(ratio.shape, dtype=bool)
        read[:, :-1] |= np.repeat(kept, per_cell, axis=1)
        read[:, 1:] |= np.repeat(kept, per_cell, axis=1)
        single = np.broadcast_to(high - low, ratio.shape[:2] + (1,))[:, :, 0] == 0
        assert (single & read).any() or on  # engine off: traction stages, T_m = T_in
        for got, want in ((fuel, full_fuel), (energy, full_energy)):
            want = np.broadcast_to(np.asarray(want, float), got.shape)
            np.testing.assert_array_equal(got[read], want[read])


@pytest.mark.parametrize("vehicle", ["default", "prius"])
def test_power_flows_are_the_stage_functions_numbers(vehicle):
    """The enclosures read fuel and battery power from ``power_flows``, the SOC-free part
    of ``powertrain_stage``: on random stages, ratios and torques (inside and outside
    every limit, both engine states, the Prius' tabulated maps), its numbers are the
    stage function's bit for bit."""
    from hevopt.model.powertrain import power_flows

    chosen = default_vehicle() if vehicle == "default" else load_vehicle(PRIUS)
    rng = np.random.default_rng(5)
    shape = (400,)
    speed = rng.uniform(0.0, 35.0, shape)
    accel = rng.uniform(-3.0, 2.5, shape)
    ratio = rng.uniform(chosen.cvt.ratio_min, chosen.cvt.ratio_max, shape)
    demand = input_shaft_demand(chosen, speed, accel, ratio)
    engine_torque = rng.uniform(-20.0, 160.0, shape)
    em_torque = demand.input_torque_Nm - engine_torque + rng.uniform(-30.0, 30.0, shape)
    flag = (rng.random(shape) < 0.5).astype(float)
    with np.errstate(all="ignore"):
        full = powertrain_stage(chosen, demand, engine_torque, em_torque, 0.55, 1.0, flag)
        flows = power_flows(chosen, demand, engine_torque, em_torque, flag)
    for name in flows._fields:
        np.testing.assert_array_equal(getattr(flows, name), getattr(full, name), err_msg=name)


def test_tables_do_not_depend_on_the_chunks(monkeypatch):
    """The node evaluation, the enclosures and the float32 rounding run in chunks (for
    the cache); with chunks of 97 nodes, 37 pieces and 101 entries, whose ends fall
    inside stages, cells and rows, every table of both modes is the same bit for bit
    and the proved share the same number, on a stretch with traction, braking and
    standstill."""
    from hevopt.comparisons.lower_bound import nodes, stage

    problem = EMSProblem(cycles.load("udds").head(90), alpha_g=0.5, beta_g_s2=0.2)
    window = battery_window(problem.vehicle.battery)
    stages = np.arange(problem.cycle.n_stages)
    names = ("fuel_g", "energy_J", "fuel_error_g", "energy_error_J", "fuel_low_g", "energy_low_J")

    def tables():
        return [mode_tables(problem, window, stages, on, 6, 8, 2) for on in (True, False)]

    default = tables()
    monkeypatch.setattr(nodes, "NODE_CHUNK", 97)
    monkeypatch.setattr(nodes, "ROUND_CHUNK", 101)
    monkeypatch.setattr(stage, "PIECE_CHUNK", 37)
    for want, got in zip(default, tables(), strict=True):
        for name in names + ("kept",):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        assert got.proved_share == want.proved_share
