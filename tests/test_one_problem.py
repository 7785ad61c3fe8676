# SPDX-License-Identifier: MIT
"""DP and NLP see one problem: same braking rule, same margins, same cost.

For random controls (split factor, CVT ratio, engine on or off) on every bundled
cycle, the DP's view is the model's numpy :func:`hevopt.model.powertrain.stage`
with :meth:`~hevopt.model.powertrain.StageResult.effective_margins` and
:func:`hevopt.model.rules.drivability_penalty_g`. The NLP's view is its own
CasADi functions (constraint rows, variable bounds, objective) evaluated with
numbers at the same point. They must agree:

* braking classification: the class the NLP imposes is ``rules.is_traction`` of
  ``T_in`` at the point's ratio, at every stage;
* margins: every margin the model returns is imposed by the NLP (as a row or a
  bound), with the same value to 1e-10 (both evaluate the same expressions; the
  slack is round-off, values are up to 1e5 in their units, so 1e-10 relative);
* feasibility per stage: the same verdict;
* cost: fuel, event and ratio-rate parts to 1e-10 relative (sums of ~400 terms).

The fixed relaxation is used, because there the engine-on decision is binary as in
the DP; the smoothed one shares the same rows for every margin that is not
engine-on only (checked too).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from coarse_maps import coarse_maps_vehicle

from hevopt import cycles
from hevopt.model import admissible, default_vehicle, rules
from hevopt.model.ems import EMSProblem
from hevopt.model.powertrain import stage
from hevopt.ocp import hev
from hevopt.ocp.hev.symbolic_model import ENGINE_ON_MIN_TORQUE_NM, exogenous

MARGIN_ATOL = 1e-10
MARGIN_RTOL = 1e-10
COST_RTOL = 1e-10
DURATION_S = 400
ALPHA_G, BETA_G_S2 = 0.5, 0.2
NOT_MARGINS = {"defect:soc", "braking_rule", "event_up", "event_down"}


def random_point(problem: EMSProblem, seed: int):
    """Random controls, the SOC path they give, and what the DP sees at each stage.

    The engine runs at random on stages where the NLP lets it run; its split
    charges the battery when the SOC is below its start, so that the path ends
    inside the SOC window (the problem's terminal SOC is then set to its end).
    """
    rng = np.random.default_rng(seed)
    cycle, vehicle = problem.cycle, problem.vehicle
    n = cycle.n_stages
    cvt = vehicle.cvt
    ratio = rng.uniform(cvt.ratio_min, cvt.ratio_max, n)
    v, a, dt = cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2, cycle.dt_s
    # the class at this ratio decides which engine decisions exist (model's rule)
    tin = np.asarray(stage(vehicle, v, a, dt, 0.6, 1.0, ratio).input_torque_Nm)
    smooth = hev.transcribe(problem, "smooth", start_ratio=ratio)
    runs = smooth.classes.engine_reachable & (tin > 10 * ENGINE_ON_MIN_TORQUE_NM)
    engine = runs & (rng.random(n) < 0.7)
    soc = np.empty(n + 1)
    soc[0] = problem.soc_initial
    split = np.empty(n)
    for k in range(n):
        if engine[k]:  # charge below the start SOC, assist above it
            low, high = (-1.0, 0.0) if soc[k] < problem.soc_initial else (0.0, 0.9)
            split[k] = rng.uniform(low, high)
        else:  # electric in traction, a random share recovered in braking
            split[k] = 1.0 if tin[k] >= 0 else rng.uniform(0.0, 1.0)
        soc[k + 1] = float(stage(vehicle, v[k], a[k], dt, soc[k], split[k], ratio[k]).soc_next)
    dp = stage(vehicle, v, a, dt, soc[:-1], split, ratio)
    return replace(problem, soc_final=float(soc[-1])), ratio, soc, dp, smooth


def dp_cost_parts(problem: EMSProblem, dp, ratio) -> dict[str, float]:
    """J's parts as the DP sums them: fuel, and the model's drivability penalty."""
    dt = problem.cycle.dt_s
    on = rules.engine_on(dp.engine_torque_Nm)
    previous_on = np.concatenate([[problem.engine_on_initial], on[:-1]])
    previous_ratio = np.concatenate([[problem.ratio_previous], ratio[:-1]])
    events = rules.engine_event_size(previous_on, on)
    rate = rules.ratio_rate_1ps(previous_ratio, ratio, dt)
    return {
        "fuel_g": float(np.sum(dp.fuel_rate_gps) * dt),
        "events_g": float(np.sum(rules.drivability_penalty_g(ALPHA_G, 0.0, events, rate))),
        "ratio_rate_g": float(np.sum(rules.drivability_penalty_g(0.0, BETA_G_S2, events, rate))),
    }


def nlp_margins(tr, x: np.ndarray) -> tuple[dict, dict]:
    """Every model margin the NLP imposes at ``x``: name -> (stages, values), and its rows.

    Rows come from the NLP's constraint function; bounds from the variable bounds
    and the model's affine form ``c v + o`` of the margin.
    """
    g = tr.constraint_values(x)
    out, rows = {}, {}
    for block in tr.constraints:
        if block in NOT_MARGINS:
            continue
        name = block.removeprefix("margin:")
        assert not name.endswith(":product"), "the fixed relaxation imposes plain margins"
        out[name] = (tr.row_stages[block], g[tr.constraints.slice(block)])
        rows[name] = block
    values = tr.variables.unpack(x)
    exo = exogenous(tr.problem)
    for name, kind in tr.model.kinds.items():
        if kind.bound_of is None or (kind.engine_on and tr.relaxation != "fixed"):
            continue
        c, o = tr.model.affine_values(name, exo)
        n = tr.n_stages
        if kind.bound_of == "soc":
            variable = values["soc"][:-1]
        elif kind.bound_of == "soc_next":
            variable = values["soc"][1:]
        else:
            variable = values[kind.bound_of]
        stages = np.flatnonzero(tr.engine_free) if kind.engine_on else np.arange(n)
        assert name not in out, f"{name} imposed twice"
        out[name] = (stages, (c * variable + o)[stages])
    return out, rows


CASES = [(name, seed, "default") for name in cycles.available() for seed in (0, 1)]
CASES.append(("udds", 2, "coarse maps"))


def check_classes(problem, tr, smooth, dp, soc, ratio) -> None:
    """The class the NLP imposes is the model's rule at the point's ratio."""
    n = problem.cycle.n_stages
    traction = np.asarray(rules.is_traction(dp.input_torque_Nm), dtype=bool)
    moving = tr.classes.moving
    np.testing.assert_array_equal(tr.classes.traction[moving], traction[moving])
    np.testing.assert_array_equal(smooth.classes.traction[moving], traction[moving])
    # where the NLP keeps the engine off for good, the DP with the engine on fails
    keep_off = moving & traction & ~smooth.classes.engine_reachable
    forced = stage(problem.vehicle, *_exo(problem), soc[:-1], np.full(n, 0.5), ratio)
    effective = forced.effective_margins()
    for k in np.flatnonzero(keep_off & (np.asarray(forced.engine_torque_Nm) > 1e-6)):
        assert min(float(np.asarray(m)[k]) for m in effective.values()) < 0, k


def nlp_point(tr, soc, dp, ratio) -> tuple[np.ndarray, np.ndarray]:
    """The NLP's full and free vectors at the DP's point (not moved into the bounds)."""
    full = tr.variables.layout.pack(
        {
            "soc": soc,
            "engine_torque_Nm": dp.engine_torque_Nm,
            "em_torque_Nm": dp.em_torque_Nm,
            "ratio": ratio,
        }
    )
    constant = np.ones(full.size, dtype=bool)
    constant[tr.variables.free] = False
    # what the NLP fixes (engine off, at rest, the end nodes) is what the DP has there
    np.testing.assert_allclose(
        full[constant], tr.variables.fixed_values[constant], rtol=0, atol=1e-12
    )
    return full, full[tr.variables.free]


def check_margins(tr, x, dp_margins, n: int) -> None:
    """Every model margin is imposed, with the DP's value where it is imposed."""
    imposed, _ = nlp_margins(tr, x)
    # the braking rule's own margins are the NLP's classes (friction row, T_e = 0 in braking)
    rule_margins = set(admissible.RULES) - set(tr.model.margin_names)
    assert set(imposed) == set(dp_margins) - rule_margins
    for margin, (stages, value) in imposed.items():
        expected = np.broadcast_to(np.asarray(dp_margins[margin], dtype=float), (n,))
        np.testing.assert_allclose(
            value, expected[stages], rtol=MARGIN_RTOL, atol=MARGIN_ATOL, err_msg=margin
        )
        # left out: void (engine off) or constant and checked when the NLP was built
        left_out = np.setdiff1d(np.arange(n), stages)
        assert np.all(expected[left_out] >= -MARGIN_ATOL), margin


def check_feasibility(tr, full, x, dp_margins, n: int) -> None:
    """Per stage, a row or bound fails exactly where the DP sees a margin < 0."""
    g = tr.constraint_values(x)
    for block in tr.constraints:
        rows = tr.constraints.slice(block)
        inside = (g[rows] >= tr.lbg[rows] - MARGIN_ATOL) & (g[rows] <= tr.ubg[rows] + MARGIN_ATOL)
        if block in NOT_MARGINS or block == "friction_brake":
            # dynamics at the DP's own SOC path, the class at its ratio, the balance
            assert inside.all(), block
            continue
        dp_value = np.broadcast_to(np.asarray(dp_margins[block.removeprefix("margin:")]), (n,))
        np.testing.assert_array_equal(
            inside, dp_value[tr.row_stages[block]] >= -MARGIN_ATOL, err_msg=block
        )
    layout = tr.variables.layout
    lower, upper = layout.unpack(tr.variables.lower), layout.unpack(tr.variables.upper)
    outside = {
        key: (value < lower[key] - MARGIN_ATOL) | (value > upper[key] + MARGIN_ATOL)
        for key, value in layout.unpack(full).items()
    }
    broken = outside["engine_torque_Nm"] | outside["em_torque_Nm"] | outside["ratio"]
    broken |= outside["soc"][1:]
    dp_broken = np.zeros(n, dtype=bool)
    for name, kind in tr.model.kinds.items():
        if kind.bound_of is not None:
            dp_broken |= np.broadcast_to(np.asarray(dp_margins[name]), (n,)) < -MARGIN_ATOL
    np.testing.assert_array_equal(broken, dp_broken)
    assert broken.any(), "the random point breaks no bound: the check is void"


@pytest.mark.parametrize(("name", "seed", "vehicle"), CASES)
def test_dp_and_nlp_see_one_problem(name, seed, vehicle):
    car = default_vehicle() if vehicle == "default" else coarse_maps_vehicle()
    cycle = cycles.load(name).head(DURATION_S)
    problem = EMSProblem(cycle, car, alpha_g=ALPHA_G, beta_g_s2=BETA_G_S2)
    problem, ratio, soc, dp, smooth = random_point(problem, seed)
    n = problem.cycle.n_stages
    on = rules.engine_on(dp.engine_torque_Nm)
    tr = hev.transcribe(problem, "fixed", schedule=on, start_ratio=ratio)

    check_classes(problem, tr, smooth, dp, soc, ratio)
    if name == "udds":  # the case the rule is about: the class depends on the ratio
        assert (~tr.classes.decided).any()
    full, x = nlp_point(tr, soc, dp, ratio)
    dp_margins = dp.effective_margins()
    check_margins(tr, x, dp_margins, n)
    if vehicle != "default":  # the tables' envelopes are margins too, and reached the NLP
        assert any("_map_" in margin for margin in dp_margins)
    check_feasibility(tr, full, x, dp_margins, n)
    report = tr.report(x)  # the NLP's objective parts at the point are the DP's
    for part, expected in dp_cost_parts(problem, dp, ratio).items():
        assert report["cost_parts"][part] == pytest.approx(expected, rel=COST_RTOL, abs=1e-12), part


def _exo(problem: EMSProblem):
    cycle = problem.cycle
    return cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2, cycle.dt_s


def test_smoothed_nlp_imposes_the_same_rows():
    """Margins that bind whatever the engine does are the same rows in both relaxations."""
    problem = EMSProblem(cycles.load("udds").head(DURATION_S), alpha_g=ALPHA_G, beta_g_s2=BETA_G_S2)
    problem, ratio, soc, dp, smooth = random_point(problem, 3)
    on = rules.engine_on(dp.engine_torque_Nm)
    fixed = hev.transcribe(problem, "fixed", schedule=on, start_ratio=ratio)
    shared = [
        b
        for b in fixed.constraints
        if b.startswith("margin:") or b in ("friction_brake", "braking_rule")
    ]
    assert shared
    for block in shared:
        np.testing.assert_array_equal(smooth.row_stages[block], fixed.row_stages[block])
        np.testing.assert_array_equal(
            smooth.lbg[smooth.constraints.slice(block)], fixed.lbg[fixed.constraints.slice(block)]
        )


@pytest.mark.parametrize("vehicle", ["default", "coarse maps"])
def test_the_model_s_bounds_are_the_nlp_s_bounds(vehicle):
    """Margins the model describes as simple bounds are NLP bounds with the same limits.

    The NLP finds bounds itself (a margin affine in one variable); it may find more
    (a speed limit is a ratio bound per stage), never fewer or different ones.
    """
    car = default_vehicle() if vehicle == "default" else coarse_maps_vehicle()
    problem = EMSProblem(cycles.load("udds").head(100), car, alpha_g=ALPHA_G, beta_g_s2=BETA_G_S2)
    tr = hev.transcribe(problem, "smooth")
    cycle = problem.cycle
    described = stage(
        car, cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2, 1.0, 0.6, 0.5, 1.0
    )
    exo = exogenous(problem)
    tagged = [m for m in described.margin_set().values() if m.is_bound]
    assert tagged
    for margin in tagged:
        assert tr.model.kinds[margin.name].bound_of == margin.kind.variable, margin.name
        low, high = tr.model.bound_values(margin.name, exo)
        # limits computed as -offset / slope: round-off of a few ulp
        np.testing.assert_allclose(low, margin.kind.lower, rtol=1e-14, err_msg=margin.name)
        np.testing.assert_allclose(high, margin.kind.upper, rtol=1e-14, err_msg=margin.name)
