# SPDX-License-Identifier: MIT
"""The partial convexification of a declared binary control (:mod:`.mi_relax`).

A toy hybrid written like the HEV: an engine torque ``te`` that is the on mode's
own input, a fuel ``v (0.5 + te + 0.2 te^2)`` affine in the on/off control ``v``,
a running floor ``te >= 0.3`` that binds only while the engine runs, and a
battery ``q' = q - dt (d - te_applied)``. Declared: ``v`` scales ``te`` and gates
the floor. Independent checks:

* at ``v`` in {0, 1} the declared stage is the model (engine on) or the model with
  no engine torque, no fuel and the floor void (engine off), at random points;
* at a fractional ``v`` the battery sees the applied torque ``v te`` and the floor
  is ``v (te - 0.3)``: the partial convexification, not the combination of modes;
* in ``(v te, v)`` the relaxed NLP is convex (a perspective cost, linear rows), so
  its optimum is a true lower bound: it is below the DP's answer replayed on the
  model and below its own rounded answer, replayed;
* the HEV's convexified NLP, built by the same rule from its declarations, is the
  model at a binary multiplier: at the heuristic start replayed through the numpy
  model, its dynamics rows vanish exactly (the last node aside, which the start
  puts outside the terminal set and the NLP clips) and its fuel is the replay's;
* a control that is not binary, or a scaled input that is no continuous control,
  is refused in one line.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt import cycles
from hevopt.dp import engine
from hevopt.model.ems import EMSProblem
from hevopt.ocp.hev.convexified import engine_declaration, transcribe_convexified
from hevopt.ocp.hev.start import heuristic_start
from hevopt.ocp.relaxations import solves
from hevopt.ocp.relaxations.mi_methods import SumUp, fixed_integers, solve_relaxed
from hevopt.ocp.relaxations.mi_relax import (
    PartialConvexification,
    declared_problem,
    transcribe_relaxed,
)
from hevopt.ocp.relaxations.mi_replay import replay
from hevopt.problem import ContinuousState, Control, IntegerControl, Problem, StageOutput

N_STAGES = 30
DECLARATION = PartialConvexification("v", scaled=("te",), gated=("floor",))


def _model(x, u, w, dt_s):
    # written in the on mode's torque: only the declaration says that v switches it
    fuel = u["v"] * (0.5 + u["te"] + 0.2 * u["te"] ** 2)
    return StageOutput(
        {"q": x["q"] - dt_s * (w["d"] - u["te"])},
        cost=dt_s * fuel,
        margins={"floor": u["te"] - 0.3, "q_low": x["q"]},
    )


def _problem() -> Problem:
    k = np.arange(N_STAGES)
    return Problem(
        model=_model,
        states=[ContinuousState("q", np.linspace(0.0, 2.0, 101))],
        controls=[IntegerControl("v", [0.0, 1.0]), Control("te", np.linspace(0.0, 2.0, 41))],
        n_stages=N_STAGES,
        initial_state={"q": 1.0},
        dt_s=1.0,
        exogenous={"d": 0.6 + 0.5 * np.sin(k / 4.0)},
        terminal_box={"q": (0.95, 1.05)},
        name="toy hybrid",
    )


def test_at_its_values_the_declared_stage_is_the_model():
    declared = declared_problem(_problem(), DECLARATION)
    rng = np.random.default_rng(3)
    x, te, d = {"q": rng.random(50) * 2}, rng.random(50) * 2, {"d": 0.8, "k": 0}
    on = declared.model(x, {"v": 1.0, "te": te}, d, 1.0)
    model_on = _model(x, {"v": 1.0, "te": te}, d, 1.0)
    np.testing.assert_array_equal(on.next_state["q"], model_on.next_state["q"])
    np.testing.assert_array_equal(on.cost, model_on.cost)
    np.testing.assert_array_equal(on.margins["floor"], model_on.margins["floor"])
    off = declared.model(x, {"v": 0.0, "te": te}, d, 1.0)
    model_off = _model(x, {"v": 0.0, "te": 0.0 * te}, d, 1.0)
    np.testing.assert_array_equal(off.next_state["q"], model_off.next_state["q"])
    assert np.all(off.cost == 0.0) and np.all(off.margins["floor"] == 0.0)


def test_a_fractional_control_applies_its_share_of_the_torque():
    declared = declared_problem(_problem(), DECLARATION)
    x, d = {"q": 1.0}, {"d": 0.8, "k": 0}
    out = declared.model(x, {"v": 0.25, "te": 1.2}, d, 1.0)
    assert out.next_state["q"] == pytest.approx(1.0 - (0.8 - 0.25 * 1.2))
    assert out.cost == pytest.approx(0.25 * (0.5 + 1.2 + 0.2 * 1.44))
    assert out.margins["floor"] == pytest.approx(0.25 * (1.2 - 0.3))
    # the combination of the two modes would have the battery see 0.25 * 1.2 too,
    # but the floor of the off mode (-0.3) would count: here it is void
    assert out.margins["q_low"] == 1.0


def test_the_relaxation_is_below_every_integer_answer():
    problem = _problem()
    declared = declared_problem(problem, DECLARATION)
    relaxed = transcribe_relaxed(declared, "hull")
    values, outcome, _ = solve_relaxed(relaxed)
    assert outcome.success, outcome.status
    lower = float(outcome.objective)
    dp = engine.solve(declared, progress=False)
    dp_replay = replay(declared, {c.name: dp.stages[c.name] for c in declared.controls})
    assert dp_replay.feasible
    # the NLP is convex in (v te, v): its optimum bounds every integer answer (Ipopt's
    # tolerance 1e-8 relative, far below the 1e-6 allowed)
    assert lower <= dp_replay.cost + 1e-6
    index, _ = SumUp().round(relaxed.multipliers(values), declared, relaxed.modes)
    integers = relaxed.modes.control_values(index)
    controls, message, success, _ = fixed_integers(declared, integers, values)
    rounded = replay(declared, controls)
    assert success, message
    if rounded.feasible:
        assert lower <= rounded.cost + 1e-6
    # and the bound is not vacuous: measured 31.042 against the DP's 31.100 (its
    # grid) and the rounded answer's 31.052; 1 % allowed
    assert lower >= 0.99 * dp_replay.cost


def test_a_control_that_is_not_binary_is_refused():
    problem = _problem()
    with pytest.raises(ValueError, match="'te' must be a binary integer control"):
        declared_problem(problem, PartialConvexification("te", scaled=("v",)))
    with pytest.raises(ValueError, match=r"scaled inputs \['w'\] are not continuous controls"):
        declared_problem(problem, PartialConvexification("v", scaled=("w",)))


def test_the_hev_stage_is_the_rule_at_its_declarations():
    problem = EMSProblem(cycles.load("udds").head(120.0), alpha_g=0.5, beta_g_s2=0.2)
    start = heuristic_start(problem)
    answer = solves.replay(problem, start, "start")
    tr = transcribe_convexified(problem, "poc", start_ratio=start["ratio"])
    declaration = engine_declaration(tr.model)
    assert declaration.scaled == ("engine_torque_Nm",)
    assert set(declaration.gated) == {n for n, k in tr.model.kinds.items() if k.engine_on}
    x0 = tr.initial_point({**start, "soc": np.asarray(answer.nodes["soc"])})
    sigma = tr.unpack(x0)["engine_on"]
    assert set(np.unique(sigma)) == {0.0, 1.0}
    defects = tr.constraint_values(x0)[tr.constraints.slice("defect:soc")]
    np.testing.assert_array_equal(defects[:-1], 0.0)
    fuel = tr.report(x0)["cost_parts"]["fuel_g"]
    assert fuel == pytest.approx(float(answer.metrics["fuel_g"]), rel=1e-12)
