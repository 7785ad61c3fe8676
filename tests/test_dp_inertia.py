# SPDX-License-Identifier: MIT
"""The exact DP with the input-side inertia (``hevopt.dp.hev.inertia``).

Short cycle heads and coarse grids keep every test to seconds; the solves the
tests share are module fixtures.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hevopt import cycles
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import inertia as hev_inertia
from hevopt.dp.hev.grid import stage_tables
from hevopt.dp.jit import kernels_available
from hevopt.model import default_vehicle, driveline, rules
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.model.powertrain import battery_step, energy_terms, input_shaft_demand, powertrain_stage

VEHICLE = default_vehicle()
ON = dataclasses.replace(VEHICLE, inertia="on")
# the plain tensor grids: the inertia DP has no per-stage split candidates, so the
# inertia-off solves it is compared with run on the same controls
GRID = dp_hev.HEVGrid(soc_step=0.005, n_split=11, n_ratio=11, split_candidates=False)
FINE = GRID.refined()
HEAD_S = 100.0  # idle, then the first two accelerations of UDDS: the ratio moves


def _zero_inertia_on(vehicle):
    """Inertia 'on' with every inertia 0: the model adds exact zeros."""
    return dataclasses.replace(
        vehicle,
        inertia="on",
        engine=dataclasses.replace(vehicle.engine, inertia_kgm2=0.0),
        em=dataclasses.replace(vehicle.em, rotor_inertia_kgm2=0.0),
        cvt=dataclasses.replace(vehicle.cvt, primary_pulley_inertia_kgm2=0.0),
    )


def _problem(vehicle=ON, duration_s=HEAD_S, **limits) -> EMSProblem:
    cycle = cycles.load("udds").head(duration_s)
    return EMSProblem(
        cycle, vehicle=vehicle, alpha_g=0.5, beta_g_s2=0.2, soc_tolerance=2e-3, **limits
    )


def _solve(problem, grid=GRID):
    return dp_hev.solve(problem, "exact", grid, progress=False)


@pytest.fixture(scope="module")
def inertia_dp():
    sol = _solve(_problem())
    assert sol.success, sol.message
    return sol


@pytest.fixture(scope="module")
def inertia_dp_fine():
    sol = _solve(_problem(), FINE)
    assert sol.success, sol.message
    return sol


def test_zero_inertia_on_reproduces_the_inertia_off_dp():
    """J_in = 0 with inertia 'on' is the inertia-off exact DP (1e-12; also with a limit).

    The model adds exact zeros, the tables per previous ratio equal the common
    ones and the per-slot lines equal the common lines, so the answers agree to
    round-off in the recursion's association of sums (1e-12 absolute, in g).
    """
    for limits in ({}, {"ratio_rate_limit_1ps": 0.3}):
        off = _solve(_problem(VEHICLE, 60.0, **limits))
        zero = _solve(_problem(_zero_inertia_on(VEHICLE), 60.0, **limits))
        assert off.success and zero.success
        assert abs(off.cost - zero.cost) <= 1e-12
        ctg_off, ctg_zero = off.metrics["cost_to_go_initial"], zero.metrics["cost_to_go_initial"]
        assert abs(ctg_off - ctg_zero) <= 1e-12
        np.testing.assert_array_equal(off.stages["ratio"], zero.stages["ratio"])
        assert "inertia" in zero.settings and "inertia" not in off.settings


def test_stage_rows_with_inertia_off_are_the_common_tables():
    """Inertia 'off': every previous-ratio row of a stage is that stage's common table, exactly."""
    problem = _problem(VEHICLE, 60.0)
    tables = stage_tables(problem, GRID)
    ratios = GRID.ratios(problem)
    for k in (0, 25, 40, problem.cycle.n_stages - 1):
        rows = hev_inertia.stage_rows(problem, tables, ratios, k, np.arange(GRID.n_ratio))
        for name, table in (
            ("fuel_g", tables.fuel_g),
            ("power_W", tables.power_W),
            ("engine_on", tables.engine_on),
            ("feasible", tables.feasible),
        ):
            np.testing.assert_array_equal(getattr(rows, name), np.tile(table[k], (GRID.n_ratio, 1)))


def _path_cost(problem, sol):
    """J and the SOC path accumulated from the DP's own stage rows along its controls."""
    tables = stage_tables(problem, GRID)
    ratios, splits = GRID.ratios(problem), GRID.splits()
    ratio_idx = np.array([int(np.argmin(np.abs(ratios - i))) for i in sol.stages["ratio"]])
    split_idx = np.array([int(np.argmin(np.abs(splits - u))) for u in sol.stages["split"]])
    control = split_idx * GRID.n_ratio + ratio_idx
    previous = np.concatenate(
        [[int(np.argmin(np.abs(ratios - problem.ratio_previous)))], ratio_idx]
    )
    dt, battery = problem.cycle.dt_s, problem.vehicle.battery
    total, e_prev, soc = 0.0, problem.engine_on_initial, [problem.soc_initial]
    for k in range(problem.cycle.n_stages):
        rows = hev_inertia.stage_rows(problem, tables, ratios, k, previous[k : k + 1])
        c = control[k]
        assert rows.feasible[0, c]
        e = int(rows.engine_on[0, c])
        rate = rules.ratio_rate_1ps(ratios[previous[k]], ratios[ratio_idx[k]], dt)
        event = rules.engine_event_size(e_prev, e)
        total += rows.fuel_g[0, c]
        total += rules.drivability_penalty_g(problem.alpha_g, problem.beta_g_s2, event, rate)
        soc.append(float(battery_step(battery, soc[-1], rows.power_W[0, c], dt).soc_next))
        e_prev = e
    return total, np.array(soc)


def test_dp_cost_equals_its_replay_with_inertia_on(inertia_dp):
    """The J the DP's rows give along its path is the replay's J (rel. 1e-9), and it is feasible.

    The rows (grid tables per previous ratio) and the replay (one trajectory)
    evaluate the same model on the same points by different paths, so only
    round-off separates them; the SOC path agrees to 1e-12 for the same reason.
    """
    problem = _problem()
    assert inertia_dp.success and inertia_dp.diagnostics["violations"] == {}
    total, soc = _path_cost(problem, inertia_dp)
    assert total == pytest.approx(inertia_dp.cost, rel=1e-9)
    np.testing.assert_allclose(soc, inertia_dp.nodes["soc"], rtol=0, atol=1e-12)
    # the inertia is really in the answer: the ratio moves while the car accelerates
    assert np.max(np.abs(inertia_dp.stages["ratio_rate_per_s"])) > 0
    replay_off = evaluate(
        _problem(VEHICLE), inertia_dp.stages["ratio"], split=inertia_dp.stages["split"]
    )
    assert replay_off.metrics["fuel_g"] != inertia_dp.metrics["fuel_g"]


def test_energy_balance_of_the_inertia_dp_answer(inertia_dp):
    """fuel + V_oc I dt = wheel + losses + inertia work over the DP answer (rel. 1e-9).

    An identity of the model at the answer's operating points, so round-off only;
    the inertia's work must be present (nonzero).
    """
    problem = _problem()
    cycle, st = problem.cycle, inertia_dp.stages
    v, a, dt = cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2, cycle.dt_s
    previous = np.concatenate([[problem.ratio_previous], st["ratio"][:-1]])
    demand = input_shaft_demand(ON, v, a, st["ratio"], previous, dt)
    result = powertrain_stage(
        ON, demand, st["engine_torque_Nm"], st["em_torque_Nm"], inertia_dp.nodes["soc"][:-1], dt
    )
    terms = {k: float(np.sum(val)) for k, val in energy_terms(result, dt).items()}
    assert (
        abs(terms["inertia_J"]) > 0 and np.max(np.abs(energy_terms(result, dt)["inertia_J"])) > 10
    )
    sources = terms["fuel_J"] + terms["battery_internal_J"]
    sinks = sum(val for k, val in terms.items() if k not in ("fuel_J", "battery_internal_J"))
    assert abs(sources - sinks) / sum(abs(val) for val in terms.values()) < 1e-9


def test_nlp_from_the_inertia_dp_agrees_within_the_grid_error(inertia_dp, inertia_dp_fine):
    """The NLP (inertia on, fixed schedule) from the DP answer ends near or below the DP's J.

    The DP is a global optimum on its grid; its distance to the continuous
    optimum is estimated by the coarse-to-refined change ``err``. The NLP,
    polishing the DP's trajectory in the continuous controls (same model, same
    engine schedule), must end at or below the DP's J plus ``err`` (it cannot be
    worse than its start by more than the grid's own error) and not more than
    ``2 err`` below it: with first-order convergence in the grid step the coarse
    answer is about ``2 err`` above the continuous optimum, and a local optimum
    cannot be below the global one. A floor of 0.5 % of J covers a refinement
    step that happens to change J little.
    """
    from hevopt.ocp import hev as nlp_hev

    problem = _problem()
    err = max(abs(inertia_dp.cost - inertia_dp_fine.cost), 5e-3 * inertia_dp.cost)
    nlp = nlp_hev.solve(problem, relaxation="fixed", warm_start=inertia_dp)
    assert nlp.success, nlp.message
    assert nlp.cost <= inertia_dp.cost + err
    assert nlp.cost >= inertia_dp.cost - 2 * err
    assert nlp.cost >= inertia_dp_fine.cost - 2 * err


def test_inertia_off_answers_break_the_engine_limit_with_the_inertia(inertia_dp):
    """Replayed with the inertia on, the inertia-off DP's answer needs more engine torque
    than the engine has (it runs the engine at its maximum while the ratio moves); the
    inertia DP's answer meets every limit. This is what solving with the inertia buys.
    """
    off = _solve(_problem(VEHICLE))
    assert off.success
    judged = evaluate(_problem(), off.stages["ratio"], split=off.stages["split"])
    assert "engine_torque_max" in judged.diagnostics["violations"]
    assert inertia_dp.success and inertia_dp.diagnostics["violations"] == {}


def test_inertia_dp_is_optimal_against_a_feasible_inertia_off_answer():
    """A grid answer of the inertia-off DP, judged with the inertia on, costs at least the
    inertia DP's J up to the grid error.

    WLTC's first 40 s: the inertia-off answer meets every limit with the inertia
    on except the terminal SOC, so the inertia problem is posed with the terminal
    set ``[s_N, s_N + 2 tol]`` starting at the answer's own final SOC (the answer
    is then feasible and ends at the set's lowest SOC: no cheaper end for the DP).
    The inertia DP is optimal for that problem up to its grid error; with ``err``
    the coarse-to-refined change and first-order convergence, the coarse answer is
    about ``2 err`` and the refined one ``err`` above the continuous optimum, which
    cannot exceed the judged answer's J.
    """
    cycle, tol = cycles.load("wltc").head(40.0), 2e-3
    off_problem = EMSProblem(cycle, alpha_g=0.5, beta_g_s2=0.2, soc_tolerance=tol)
    off = _solve(off_problem)
    assert off.success
    on_problem = dataclasses.replace(off_problem, vehicle=ON)
    s_n = evaluate(on_problem, off.stages["ratio"], split=off.stages["split"]).metrics["soc_final"]
    fair = dataclasses.replace(on_problem, soc_final=s_n + tol * (1 - 1e-9))
    judged = evaluate(fair, off.stages["ratio"], split=off.stages["split"])
    assert judged.success, judged.message
    coarse, fine = _solve(fair), _solve(fair, FINE)
    assert coarse.success and fine.success
    err = abs(coarse.cost - fine.cost)
    assert judged.cost >= coarse.cost - 2 * err
    assert judged.cost >= fine.cost - err
    assert judged.cost != off.cost  # the inertia changes what the same controls cost


def test_inertia_and_limits_combine():
    """A rate limit with the inertia on holds after replay, and it binds."""
    free = _solve(_problem(duration_s=60.0))
    rate_free = float(np.max(np.abs(free.stages["ratio_rate_per_s"])))
    limit = 0.5 * rate_free
    limited = _solve(_problem(duration_s=60.0, ratio_rate_limit_1ps=limit))
    assert limited.success, limited.message
    margins = driveline.limit_margins(
        _problem(duration_s=60.0, ratio_rate_limit_1ps=limit), limited.stages["ratio"]
    )
    assert np.min(margins["ratio_rate_limit"]) >= -1e-12
    assert limited.cost >= free.cost - 1e-9  # a restriction cannot lower the optimum (same grid)
    jerk = _solve(_problem(duration_s=60.0, jerk_limit_mps3=0.05))
    assert jerk.success, jerk.message
    assert np.max(np.abs(jerk.stages["jerk_mps3"])) <= 0.05 * (1 + 1e-9)


def test_basic_single_and_policy_refuse_the_inertia():
    problem = _problem(duration_s=30.0)
    for formulation in ("basic", "single"):
        with pytest.raises(ValueError, match=f"DP {formulation}: vehicle inertia = 'on' needs"):
            dp_hev.solve(problem, formulation, GRID, progress=False)
    with pytest.raises(ValueError, match="forward='value'"):
        dp_hev.solve(problem, "exact", GRID, forward="policy", progress=False)


def test_cost_estimate_counts_the_real_tables(inertia_dp):
    """``inertia_cost`` (in the settings) against the tables the two DPs really hold."""
    problem = _problem()
    tables = stage_tables(problem, GRID)
    n_soc, n = GRID.soc_nodes(problem).size, problem.cycle.n_stages
    cost = inertia_dp.settings["inertia"]["cost"]
    assert cost == hev_inertia.inertia_cost(n, GRID, n_soc)
    assert cost["off"]["tables_bytes"] == tables.fuel_g.nbytes + tables.power_W.nbytes
    rows = hev_inertia.stage_rows(
        problem, tables, GRID.ratios(problem), 30, np.arange(GRID.n_ratio)
    )
    assert cost["on"]["tables_bytes"] == rows.fuel_g.nbytes + rows.power_W.nbytes  # one stage
    assert cost["off"]["landings"] == n * n_soc * tables.split.size
    assert cost["work_ratio"] == GRID.n_ratio  # one landing per previous ratio and control
    from hevopt.comparisons import lower_bound

    with pytest.raises(ValueError, match="lower_bound: vehicle inertia = 'on'"):
        lower_bound.lower_bound(_problem(duration_s=30.0))


def test_bench_jerk_inertia_rows(capsys, monkeypatch):
    """``benchmarks/bench_jerk.py --inertia`` adds the inertia DP and the judged off answer."""
    import importlib.util
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "benchmarks"
    monkeypatch.syspath_prepend(str(folder))  # as when run as a script: its helpers beside it
    path = folder / "bench_jerk.py"
    spec = importlib.util.spec_from_file_location("bench_jerk", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    argv = ["--duration", "60", "--soc-step", "0.01", "--n-split", "6", "--n-ratio", "6"]
    assert bench.main([*argv, "--no-nlp", "--rate-limit", "0", "--inertia"]) == 0
    out = capsys.readouterr().out
    assert "exact DP, inertia on" in out and "exact DP (inertia off), replayed on" in out


def test_slot_lines_landing_equals_the_general_rule():
    """Per-slot lines through the union's fast rule give the general rule's landings.

    Values are finite only between each slot's own lines (as the recursion leaves
    them); the fast rule differs from the general one only by not snapping a
    landing within 1e-9 of a cell onto a node, so 1e-9 of the value scale.
    """
    from hevopt.dp.engine.costtogo import LineCostToGo

    rng = np.random.default_rng(5)
    grid = np.linspace(0.4, 0.8, 81)
    n_slots = 6
    lower = rng.uniform(0.41, 0.55, n_slots)
    upper = rng.uniform(0.62, 0.79, n_slots)
    lower[2], upper[2] = np.nan, np.nan  # an empty slot
    values = rng.uniform(10.0, 20.0, (n_slots, grid.size))
    with np.errstate(invalid="ignore"):
        own = (grid[None, :] >= lower[:, None]) & (grid[None, :] <= upper[:, None])
    values[~own] = np.inf
    value_lower, value_upper = rng.uniform(10, 20, n_slots), rng.uniform(10, 20, n_slots)
    args = (values, grid, lower, upper, value_lower, value_upper, 1e-12)
    y = rng.uniform(0.38, 0.82, (300, 40))
    slot = rng.integers(0, n_slots, (1, 40))
    fast = hev_inertia.SlotLineCostToGo(*args).landing([y], slot)
    general = LineCostToGo(*args)._landing_general(y, np.broadcast_to(slot, y.shape))
    assert np.array_equal(np.isfinite(fast), np.isfinite(general))
    assert np.isfinite(fast).mean() > 0.3  # most landings are inside some slot's lines
    finite = np.isfinite(general)
    np.testing.assert_allclose(fast[finite], general[finite], rtol=0, atol=1e-9 * 20.0)


@pytest.mark.skipif(
    not kernels_available(), reason="the compiled pass needs numba (HEVOPT_DP_NUMBA=0)"
)
@pytest.mark.parametrize(
    ("grid", "duration_s", "limits"),
    [
        (GRID, 60.0, {"ratio_rate_limit_1ps": 0.3}),
        (dp_hev.HEVGrid(soc_step=0.001, n_split=15, n_ratio=13), 45.0, {"jerk_limit_mps3": 0.05}),
        (dp_hev.HEVGrid(soc_step=0.001, n_split=15, n_ratio=13), 45.0, {}),
    ],
)
def test_compiled_pass_reproduces_the_reference_path_bit_for_bit(
    monkeypatch, grid, duration_s, limits
):
    """The compiled pass over every previous ratio against the three passes, bit for bit.

    Same J, cost-to-go at the initial state and controls at every stage, exactly:
    the kernel forms each total in the association of the three passes and breaks
    ties as they do. The fine SOC step makes the cost-to-go bounds skip blocks
    and single controls, and the lines make the kernel take the general rule:
    the test fails unless all happened, so no shortcut goes untested.
    """
    problem = _problem(duration_s=duration_s, **limits)
    seen = {"skipped": 0, "spared": 0, "general": 0}
    kernel = hev_inertia.previous_ratio_minimum

    def counting(*args, **kwargs):
        out = kernel(*args, **kwargs)
        seen["skipped"] += int(out[2])
        seen["spared"] += int(out[4])
        seen["general"] += int(out[5])
        return out

    monkeypatch.setattr(hev_inertia, "previous_ratio_minimum", counting)
    fast = _solve(problem, grid)
    monkeypatch.setattr(hev_inertia.InertiaRecursion, "fast", False)
    reference = _solve(problem, grid)
    assert fast.success and reference.success
    assert fast.cost == reference.cost
    ctg = "cost_to_go_initial"
    assert fast.metrics[ctg] == reference.metrics[ctg]
    for name in ("split", "ratio", "engine_on", "soc"):
        if name in reference.stages:
            np.testing.assert_array_equal(fast.stages[name], reference.stages[name])
    if grid.soc_step <= 0.001:
        assert seen["skipped"] > 0 and seen["spared"] > 0
    assert seen["general"] > 0


def _line_map(rng, n_slots=6):
    """A per-slot line map as the recursion leaves it: finite only between each slot's lines."""
    grid = np.linspace(0.4, 0.8, 81)
    lower = rng.uniform(0.41, 0.55, n_slots)
    upper = rng.uniform(0.62, 0.79, n_slots)
    lower[2] = upper[2] = np.nan  # an empty slot
    values = rng.uniform(10.0, 20.0, (n_slots, grid.size))
    with np.errstate(invalid="ignore"):
        own = (grid[None, :] >= lower[:, None]) & (grid[None, :] <= upper[:, None])
    values[~own] = np.inf
    values[0, 40] = np.inf  # a hole inside a slot's lines
    value_lower, value_upper = rng.uniform(5.0, 20.0, n_slots), rng.uniform(5.0, 20.0, n_slots)
    value_lower[2] = value_upper[2] = np.inf
    return grid, values, lower, upper, value_lower, value_upper


def test_kernel_general_landing_is_the_general_rule_bit_for_bit():
    """The kernel's general rule per slot against ``boundary_line_1d``, at landings chosen to
    break it.

    Landings on and within the tolerance of each slot's lines, on nodes and
    within the snap of them, next to the hole, uniformly spread, and in an empty
    slot: the compiled pass finishes the landings next to a line or an infinite
    node with this rule, so it must give the numpy rule's value to the last bit
    (and +inf where that one does).
    """
    from hevopt.dp.engine._kernels import lines as line_kernels
    from hevopt.dp.engine.costtogo import LineCostToGo
    from hevopt.dp.hev._kernels import inertia_tables as tables_kernel

    rng = np.random.default_rng(11)
    grid, values, lower, upper, value_lower, value_upper = _line_map(rng)
    tol = 1e-12
    rule = LineCostToGo(values, grid, lower, upper, value_lower, value_upper, tol)
    # the kernel's per-slot lines, as the compiled pass forms them
    rules = tables_kernel.slot_rules(grid, lower, upper, value_lower, value_upper)
    inv_step = 1.0 / ((grid[-1] - grid[0]) / (grid.size - 1))
    checked = 0
    for q in range(values.shape[0]):
        special = [grid, grid + 0.3e-9, grid - 0.3e-9, rng.uniform(0.39, 0.81, 400)]
        if np.isfinite(lower[q]):
            ends = np.array([lower[q], upper[q]])
            special += [ends, ends + tol, ends - tol, ends + 2 * tol, ends - 2 * tol]
        y = np.concatenate(special)
        exact = rule._landing_general(y, np.full(y.size, q))
        lo, hi, vlo, vhi, below, above = (a[q] for a in rules[1:])
        slot_rule = (grid[0], inv_step, lo, hi, vlo, vhi, tol, below, above)
        got = line_kernels.general_one_slot(y, values[q], grid, slot_rule)
        assert np.array_equal(got, exact), q
        checked += np.isfinite(exact).sum()
    assert checked > 1000


def test_block_floor_never_exceeds_a_member_total():
    """The kernel's bound of a block of controls under every member's fuel plus landing.

    Blocks of four random powers (charging and discharging, up to past the
    current limits) at every SOC node of a map with a hole: wherever a member's
    step is accepted and lands by the interior rule, the block's bound is at most
    its fuel plus landing value; a bound of +inf only where no member is accepted.
    """
    from hevopt.dp.hev._kernels import inertia as kernel
    from hevopt.dp.hev._kernels import inertia_tables as tables_kernel

    rng = np.random.default_rng(3)
    battery = VEHICLE.battery
    params = battery.scalar_parameters()
    grid = np.linspace(0.4, 0.8, 81)
    row = rng.uniform(10.0, 20.0, grid.size)
    row[50] = np.inf
    dt, cap_Ah = 1.0, battery.capacity_Ah
    first_in, last_in = 2, grid.size - 3
    cells = (grid.size, grid[0], 1.0 / (grid[1] - grid[0]), first_in, last_in)
    minima = tables_kernel.range_minima(row, grid.size, 1e-12 / (grid[1] - grid[0]))
    limits = (battery.current_max_A, battery.current_min_A)
    cap = dt / (3600.0 * cap_Ah)
    scale = battery.current_max_A * 250.0
    checked = refused = 0
    for s in grid[5:-5]:
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        for _ in range(20):
            power = rng.uniform(-1.5, 1.5) * scale + rng.uniform(-0.05, 0.05, 4) * scale
            fuel = rng.uniform(0.0, 2.0, 4)
            bound = kernel.block_floor(
                (minima, 0, cells),
                (s, v, res, cap, limits),
                (fuel.min(), power.min(), power.max()),
            )
            accepted = False
            for p, f in zip(power, fuel, strict=True):
                d, current, y = kernel.battery_step_scalar(s, v, res, p, dt, cap_Ah)
                if not kernel.battery_current_ok_scalar(d, v, current, *limits):
                    continue
                accepted = True
                with np.errstate(invalid="ignore"):  # inf - inf next to the hole
                    land, interior = kernel._line_interior(
                        y, 0, row, grid.size, grid[0], cells[2], first_in, last_in
                    )
                if interior:
                    assert bound <= f + land, (s, p)
                    checked += 1
            if bound == np.inf:
                assert not accepted, (s, power)
                refused += 1
    assert checked > 2000 and refused > 50  # both branches of the bound exercised


@pytest.mark.parametrize("limits", [{"ratio_rate_limit_1ps": 0.3}, {"jerk_limit_mps3": 0.05}])
def test_slot_lines_of_all_ratios_at_once_are_the_loops(monkeypatch, limits):
    """The lines of every previous ratio in one array pass against the loop over ratios.

    At every stage of a solve, exactly (the same selections on the same
    preimages); the limits forbid transitions, so slots have lines of their own.
    """
    loop = hev_inertia.InertiaRecursion._slot_lines
    stages_seen = []

    def both(self, k, cand):
        fast = loop(self, k, cand)
        self.fast = False
        try:
            reference = loop(self, k, cand)
        finally:
            self.fast = True
        for a, b in zip(fast, reference, strict=True):
            np.testing.assert_array_equal(a, b)
        stages_seen.append((k, int(np.isfinite(reference[0]).sum())))
        return fast

    monkeypatch.setattr(hev_inertia.InertiaRecursion, "_slot_lines", both)
    grid = dp_hev.HEVGrid(soc_step=0.002, n_split=11, n_ratio=9)
    sol = _solve(_problem(duration_s=40.0, **limits), grid)
    assert sol.success
    assert len(stages_seen) == 40
    assert any(0 < n < 2 * grid.n_ratio for _, n in stages_seen)  # slots without lines
