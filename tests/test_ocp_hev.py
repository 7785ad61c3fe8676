# SPDX-License-Identifier: MIT
"""The HEV NLP (hevopt.ocp.hev) against the exact replay and the DP.

References: the replay through the numpy model (self-consistency: with a binary
engine schedule the NLP objective *is* the model's cost J), the DP's replayed cost
on the same cycle (the NLP optimises continuous controls from the DP's answer, so
it must not do worse), the hard terminal constraint. Ipopt runs at tol = 1e-8;
the checks use 1e-6 relative on costs (about 100x looser), 1e-6 on the NLP's
terminal SOC and the problem's 1e-4 after replay.

Kept fast: the first 250 s of UDDS (a third of its first hill, 7 engine events in
the DP answer) and a coarse DP grid.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hevopt import cycles
from hevopt.cli import main
from hevopt.dp import hev as dp_hev
from hevopt.model import rules
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev
from hevopt.ocp.ipopt import IpoptOptions
from hevopt.solution import Solution

COST_RTOL = 1e-6
SOC_REPLAY_TOL = 1e-4
DURATION_S = 250
COARSE = dp_hev.HEVGrid(soc_step=0.005, n_split=21, n_ratio=21)


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def problem() -> EMSProblem:
    cycle = cycles.load("udds").head(DURATION_S)
    return EMSProblem(cycle, alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2)


@pytest.fixture(scope="module")
def dp(problem) -> Solution:
    solution = dp_hev.solve(problem, "exact", COARSE, progress=False)
    assert solution.success, solution.message
    return solution


@pytest.fixture(scope="module")
def fixed(problem, dp) -> Solution:
    return hev.solve(problem, relaxation="fixed", warm_start=dp)


@pytest.fixture(scope="module")
def polished(problem, dp) -> Solution:
    return hev.solve(problem, relaxation="smooth+polish", warm_start=dp)


@pytest.fixture(scope="module")
def cold(problem) -> Solution:
    return hev.solve(problem, relaxation="smooth+polish", warm_start="heuristic")


# ---------------------------------------------------------------- fixed schedule


def test_fixed_objective_is_the_replayed_cost(fixed):
    """With the DP's binary schedule the NLP evaluates fuel exactly as the model does."""
    assert fixed.success, fixed.message
    objective = fixed.metrics["objective_nlp"]
    assert fixed.cost == pytest.approx(objective, rel=COST_RTOL)
    assert fixed.metrics["objective_gap"] == pytest.approx(0.0, abs=COST_RTOL * objective)
    assert fixed.cost_parts["fuel_g"] == pytest.approx(
        fixed.diagnostics["nlp_cost_parts"]["fuel_g"], rel=COST_RTOL
    )


def test_fixed_is_no_worse_than_dp(fixed, dp):
    """Same schedule, continuous controls: the NLP improves on the gridded DP."""
    assert fixed.metrics["engine_events"] == dp.metrics["engine_events"]
    np.testing.assert_array_equal(fixed.stages["engine_on"], dp.stages["engine_on"])
    assert fixed.cost <= dp.cost * (1 + COST_RTOL)


@pytest.mark.parametrize("name", ["fixed", "polished"])
def test_terminal_soc_and_success(name, request):
    solution = request.getfixturevalue(name)
    assert solution.success, solution.message
    assert solution.status == "solved"
    assert solution.metrics["ipopt_status"] == "Solve_Succeeded"
    # the NLP's last node lies in the terminal set (not on s_0: the DP has the same set),
    # inside by the margin its replay needs
    inner = SOC_REPLAY_TOL * (1 - rules.SOLVER_TERMINAL_SOC_MARGIN_REL)
    assert abs(solution.metrics["soc_error_nlp"]) <= inner * (1 + 1e-9)
    assert abs(solution.metrics["soc_error"]) <= SOC_REPLAY_TOL
    assert solution.diagnostics["violations"] == {}
    assert solution.solver == "nlp"
    assert solution.iterations == solution.metrics["iterations"] > 0


# ---------------------------------------------------------------- smoothed relaxation


def test_smooth_polish_reports_every_stage(polished):
    stages = polished.diagnostics["phases"]
    names = [s["name"] for s in stages]
    assert names == ["smooth"] * len(hev.DEFAULT_EPS_SCHEDULE_NM) + ["polish"]
    assert [s["eps"] for s in stages[:-1]] == list(hev.DEFAULT_EPS_SCHEDULE_NM)
    for stage in stages:
        assert np.isfinite(stage["objective"]) and np.isfinite(stage["replay_cost"])
        assert stage["status"] == "Solve_Succeeded"
        assert stage["iterations"] > 0 and stage["time_s"] > 0
        assert abs(stage["replay_soc_error"]) <= SOC_REPLAY_TOL
    # the smoothed iterates meet the speed limits only within the relaxation delta;
    # the polish imposes them exactly
    assert stages[-1]["replay_success"]
    assert sum(s["iterations"] for s in stages) == polished.metrics["iterations"]
    # the polish is a fixed-schedule NLP: objective = replay
    assert polished.cost == pytest.approx(stages[-1]["objective"], rel=COST_RTOL)
    assert polished.diagnostics["violations"] == {}
    assert polished.settings["relaxation"] == "smooth+polish"
    assert polished.settings["eps_schedule_Nm"] == list(hev.DEFAULT_EPS_SCHEDULE_NM)


def test_smooth_polish_is_no_worse_than_dp(polished, dp):
    assert polished.cost <= dp.cost * (1 + COST_RTOL)


def test_smooth_alone_replays_cleanly(problem, dp):
    """The rounded smoothed answer (exact speed rows in the last solve) meets every limit."""
    solution = hev.solve(problem, relaxation="smooth", warm_start=dp)
    assert solution.success, solution.message
    assert [s["name"] for s in solution.diagnostics["phases"]] == ["smooth"] * 3
    assert solution.settings["speed_relaxation"][-1] == 0.0
    indicator = solution.stages["engine_indicator"]
    on = solution.stages["engine_on"] > 0.5
    assert np.all(indicator[on] > hev.ROUNDING_THRESHOLD)
    assert np.all(indicator[~on] <= hev.ROUNDING_THRESHOLD)
    # the relaxation gap: how far the smoothed objective is from the rounded truth
    assert abs(solution.metrics["objective_gap"]) < 1e-2 * solution.cost


def test_warm_start_needs_fewer_iterations(polished, cold):
    assert cold.success, cold.message
    assert polished.metrics["iterations"] < cold.metrics["iterations"]
    assert polished.settings["warm_start"] == "solution:dp"
    assert cold.settings["warm_start"] == "heuristic"


def test_warm_start_from_an_nlp_solution(problem, polished):
    """Restarting the fixed relaxation from its own answer converges at once."""
    again = hev.solve(problem, relaxation="fixed", warm_start=polished)
    assert again.success, again.message
    assert again.settings["warm_start"] == "solution:nlp"
    assert again.cost == pytest.approx(polished.cost, rel=1e-6)
    assert again.metrics["iterations"] <= polished.diagnostics["phases"][-1]["iterations"]


def test_default_warm_start_is_the_heuristic(problem):
    solution = hev.solve(problem.with_weights(0.0, 0.0), relaxation="fixed")
    assert solution.settings["warm_start"] == "heuristic"
    assert solution.success, solution.message


# ---------------------------------------------------------------- failures


@pytest.mark.parametrize("relaxation", hev.RELAXATIONS)
def test_failed_solve_is_a_result(problem, dp, relaxation):
    solution = hev.solve(
        problem, relaxation=relaxation, warm_start=dp, options=IpoptOptions(max_iter=1)
    )
    assert not solution.success
    assert solution.status == "max_iterations"
    assert solution.metrics["ipopt_status"] == "Maximum_Iterations_Exceeded"
    assert all(s["iterations"] <= 1 for s in solution.diagnostics["phases"])


def test_schedule_must_be_runnable(problem):
    standstill = np.flatnonzero(problem.cycle.stage_mean_speed_mps == 0)
    schedule = np.zeros(problem.cycle.n_stages)
    schedule[standstill[0]] = 1.0
    with pytest.raises(ValueError, match=f"stage {standstill[0]}"):
        hev.transcribe(problem, "fixed", schedule=schedule)
    with pytest.raises(ValueError, match="relaxation"):
        hev.solve(problem, relaxation="mixed-integer")


# ---------------------------------------------------------------- transcription


def test_standstill_and_unreachable_stages_are_constants(problem):
    tr = hev.transcribe(problem, "smooth")
    classes = tr.classes
    x = np.clip(np.zeros(tr.n_variables), tr.lbx, tr.ubx)
    values = tr.unpack(x)
    still = ~classes.moving
    assert still.any() and (classes.moving & ~classes.engine_reachable).any()
    np.testing.assert_array_equal(values["engine_torque_Nm"][~tr.engine_free], 0.0)
    np.testing.assert_array_equal(values["em_torque_Nm"][still], 0.0)
    # fixed entries are not NLP variables: SOC at the start (the last node moves in the
    # terminal set), torques at standstill
    n = problem.cycle.n_stages
    expected = 4 * n + 1 - 1 - int(still.sum()) - int((~tr.engine_free).sum())
    assert tr.n_variables == expected + tr.slack_stages.size
    low, high = rules.terminal_soc_interval(
        problem.soc_target, problem.soc_tolerance, rules.SOLVER_TERMINAL_SOC_MARGIN_REL
    )
    assert values["soc"][0] == problem.soc_initial and low <= values["soc"][-1] <= high
    assert tr.dropped_rows["margin:em_power_max"] == int(still.sum())


def test_indicator_tends_to_the_step(problem):
    tr = hev.transcribe(problem, "smooth")
    guess = hev.heuristic_start(problem)
    x = tr.initial_point(guess, 1.0)
    on = tr.unpack(x)["engine_torque_Nm"] > 5.0
    assert on.any()
    for eps, floor in ((1.0, 0.9999), (0.1, 1 - 1e-12)):
        sigma = tr.report(x, eps)["engine_indicator"]
        assert np.all(sigma[on] >= floor)
        assert np.all(sigma[~tr.engine_free] == 0.0)


def test_zero_weights_basic_dp(problem):
    basic = problem.with_weights(0.0, 0.0)
    start = dp_hev.solve(basic, "basic", COARSE, progress=False)
    solution = hev.solve(basic, relaxation="fixed", warm_start=start)
    assert solution.success, solution.message
    assert solution.cost == pytest.approx(solution.metrics["objective_nlp"], rel=COST_RTOL)
    assert solution.cost <= start.cost * (1 + COST_RTOL)
    assert solution.cost_parts["events_g"] == 0.0


# ---------------------------------------------------------------- command line


def test_cli_writes_summary_and_series(tmp_path, capsys):
    out = tmp_path / "nlp.json"
    code = main(
        [
            "nlp",
            "--duration",
            "150",
            "--relaxation",
            "fixed",
            "--warm-start",
            "heuristic",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().out
    data = json.loads(out.read_text())
    for key in (
        "fuel_g",
        "fuel_l_per_100km",
        "engine_events",
        "ratio_rate_ms",
        "soc_final",
        "soc_error",
        "cost",
        "solve_time_s",
        "success",
        "ipopt_status",
        "iterations",
        "objective_nlp",
        "phases",
    ):
        assert key in data, key
    assert data["success"] is True
    assert data["ipopt_status"] == "Solve_Succeeded" and data["warm_start"] == "heuristic"
    loaded = Solution.load(tmp_path / data["files"]["json"])
    assert loaded.n_stages == 150
    assert "engine_torque_Nm" in loaded.stages and "soc" in loaded.nodes


def test_cli_failure_exit_code(tmp_path):
    code = main(
        [
            "nlp",
            "--duration",
            "150",
            "--warm-start",
            "heuristic",
            "--max-iter",
            "1",
            "--no-progress",
        ]
    )
    assert code == 1


@pytest.mark.parametrize("relaxation", ["smooth", "smooth+polish"])
def test_smoothed_relaxations_without_event_weight(relaxation):
    """alpha = 0 leaves the indicator jumps symbolic but unpenalised: must still solve."""
    from hevopt import cycles as _cycles
    from hevopt.model.ems import EMSProblem as _Problem

    p = _Problem(_cycles.load("udds").head(150), alpha_g=0.0, beta_g_s2=0.2)
    sol = hev.solve(p, relaxation=relaxation, warm_start="heuristic")
    assert sol.success, sol.message
    assert sol.cost == pytest.approx(sol.metrics["objective_nlp"], rel=1e-6)
