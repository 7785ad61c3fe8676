# SPDX-License-Identifier: MIT
"""Variable bounds of the HEV NLP from the model's bound-type margins.

A margin affine in one decision variable (:func:`hevopt.ocp.nlp_blocks.
affine_bound`) is a per-stage bound on it; margins of the next state bound the
next SOC node. The bounds of every margin are intersected, then the entries the
NLP fixes (engine off, at rest, the end nodes) are set.
"""

from __future__ import annotations

import numpy as np

from hevopt.model import rules
from hevopt.model.ems import EMSProblem
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.ocp.hev.symbolic_model import StageClasses, engine_schedule_values, exogenous

GUESS_KEYS = ("soc", "engine_torque_Nm", "em_torque_Nm", "ratio")
"""The variable blocks a starting point gives (SOC at the nodes, controls per stage)."""

_NODE_OF = {"soc": 0, "soc_next": 1}  # node offset of a stage's SOC symbols


def check_schedule(problem: EMSProblem, schedule, classes: StageClasses) -> np.ndarray:
    """The fixed relaxation's schedule as 0/1 floats, refused where the engine cannot run.

    Its form is checked first (:func:`~hevopt.ocp.hev.symbolic_model.engine_schedule_values`).
    """
    sched = engine_schedule_values(problem, schedule, "transcribe")
    bad = np.flatnonzero((sched == 1) & ~classes.engine_reachable)
    if bad.size:
        raise ValueError(
            f"transcribe: the schedule runs the engine at stage {int(bad[0])} "
            f"(t = {problem.cycle.time_s[bad[0]]:g} s), where the model's engine-on "
            f"margins or braking rule hold at no CVT ratio ({bad.size} such stage(s))"
        )
    return sched


def variable_bounds(plan, gated_bounds: bool):
    """Lower and upper bounds of every variable block of a plan's NLP, by name.

    ``plan`` is the transcription's :class:`~hevopt.ocp.hev.plan.StagePlan`. The
    model's bound-type margins (engine-on ones only with ``gated_bounds``, on
    the ``engine_free`` stages), the fixed end nodes, ``T_e = 0`` where the engine
    is off (and the running floor where ``gated_bounds``), ``T_e = T_m = 0`` at
    rest, the ratio fixed at rest when ``beta = 0`` and no drivability limit is
    set (a limit couples the ratio at rest to its neighbours), and the event slacks.

    Raises
    ------
    ValueError
        Naming the stage or index where a margin cannot hold or bounds are empty.
    """
    problem, model, classes, engine_free = plan.problem, plan.model, plan.classes, plan.engine_free
    n = problem.cycle.n_stages
    exo = exogenous(problem)
    lower = {"soc": np.full(n + 1, -np.inf)}
    upper = {"soc": np.full(n + 1, np.inf)}
    for key in GUESS_KEYS[1:]:
        lower[key], upper[key] = np.full(n, -np.inf), np.full(n, np.inf)
    for name, kind in model.kinds.items():
        if kind.bound_of is None or (kind.engine_on and not gated_bounds):
            continue
        low, high = model.bound_values(name, exo)
        stages = np.arange(n) if not kind.engine_on else np.flatnonzero(engine_free)
        _tighten(problem, (lower, upper), kind.bound_of, stages, (low[stages], high[stages]), name)
    # s_0 fixed; s_N in the problem's terminal set (its tolerance, not an equality),
    # shrunk by the margin its replay needs (hevopt.model.rules)
    terminal = rules.terminal_soc_interval(
        problem.soc_target, problem.soc_tolerance, rules.SOLVER_TERMINAL_SOC_MARGIN_REL
    )
    for node, (low, high), what in (
        (0, (problem.soc_initial, problem.soc_initial), "initial"),
        (n, terminal, "terminal"),
    ):
        low, high = max(low, lower["soc"][node]), min(high, upper["soc"][node])
        if not low <= high + 1e-12:
            raise ValueError(
                f"transcribe: {what} SOC {problem.soc_initial if node == 0 else terminal} "
                f"outside the window [{lower['soc'][node]:g}, {upper['soc'][node]:g}] "
                "the model's margins give"
            )
        lower["soc"][node], upper["soc"][node] = low, max(low, high)
    # a fixed schedule's on stages run the engine: its torque is in the on-mode set
    te_floor = engine_running_torque_min_Nm(problem.vehicle) if gated_bounds else 0.0
    lower["engine_torque_Nm"] = np.where(
        engine_free, np.maximum(lower["engine_torque_Nm"], te_floor), 0.0
    )
    upper["engine_torque_Nm"] = np.where(engine_free, upper["engine_torque_Nm"], 0.0)
    rest = classes.at_rest
    lower["em_torque_Nm"][rest] = upper["em_torque_Nm"][rest] = 0.0
    if problem.beta_g_s2 == 0 and not problem.has_limits:  # the ratio affects nothing at rest
        lower["ratio"][rest] = upper["ratio"][rest]
    if plan.use_slacks:
        lower["event_slack"] = np.zeros(plan.slack_stages.size)
        upper["event_slack"] = np.full(plan.slack_stages.size, np.inf)
    for key in lower:
        bad = np.flatnonzero(~(lower[key] <= upper[key]))
        if bad.size:
            raise ValueError(
                f"transcribe: {key} at index {int(bad[0])} has empty bounds "
                f"[{lower[key][bad[0]]:g}, {upper[key][bad[0]]:g}] ({bad.size} such)"
            )
    return lower, upper


def _tighten(problem, bounds, variable, stages, values, name):
    """Intersect the bounds of ``variable`` at ``stages`` with ``values = (low, high)``."""
    (lower, upper), (low, high) = bounds, values
    if np.any(np.isnan(low)):
        k = int(stages[np.flatnonzero(np.isnan(low))[0]])
        raise ValueError(
            f"transcribe: stage {k} (t = {problem.cycle.time_s[k]:g} s): margin {name} "
            "is negative whatever the controls"
        )
    if variable in _NODE_OF:
        nodes = stages + _NODE_OF[variable]
        lower["soc"][nodes] = np.maximum(lower["soc"][nodes], low)
        upper["soc"][nodes] = np.minimum(upper["soc"][nodes], high)
    else:
        lower[variable][stages] = np.maximum(lower[variable][stages], low)
        upper[variable][stages] = np.minimum(upper[variable][stages], high)
