# SPDX-License-Identifier: MIT
"""The HEV energy-management problem as an NLP: direct transcription, CasADi + Ipopt.

The public entry of the HEV NLP. The formulation (``docs/formulation.md``) is posed
from the model, never re-derived: :mod:`hevopt.ocp.hev_problem` evaluates one stage
of :mod:`hevopt.model` on symbols and sorts every margin it returns into bounds and
rows, and classifies each stage as traction or braking by the model's own rule on
the CVT input torque; :mod:`hevopt.ocp.hev_bounds` turns the bound-type margins into
variable bounds; :mod:`hevopt.ocp.hev_nlp` builds the NLP of one relaxation from
the generic pieces of :mod:`hevopt.ocp.transcription`;
:mod:`hevopt.ocp.relaxations` runs the continuation, rounding and polish;
:mod:`hevopt.ocp.hev_start` gives the starting points. Every answer is replayed
through the exact numpy model (:func:`hevopt.model.evaluate.evaluate`), whose
figures are the ones reported.

Relaxations (:data:`RELAXATIONS`): ``"smooth"`` (indicator ``tanh(T_e / eps)``
along an ``eps`` continuation, then rounded), ``"fixed"`` (engine schedule fixed,
by default the warm start's: the objective is then exactly the model's cost J) and
``"smooth+polish"`` (``"smooth"``, rounded, then ``"fixed"`` from there),
``"poc"`` (partial outer convexification: the engine-on decision as a multiplier
in [0, 1], rounded by the combinatorial integral approximation with the event
weight as switching cost, then ``"fixed"``) and ``"complementarity"`` (the same
with Scholtes rows ``sigma (1 - sigma) <= t`` along ``t -> 0``, rounded, then
``"fixed"``); ``"poc+costate"`` and ``"smooth+costate"`` then re-schedule the
engine by the polish's SOC costate (:mod:`hevopt.ocp.costate`) while J falls. See
:mod:`hevopt.ocp.poc_relaxations`. None of them needs a DP answer.

Starting points: any :class:`~hevopt.solution.Solution` (DP or NLP) gives SOC,
torques and ratio, and the first solve of the smoothed and fixed-schedule
relaxations uses ``mu_init = 1e-4`` (a large initial barrier would push the good
point away; the convexified and complementarity relaxations start with Ipopt's
default barrier, see :mod:`hevopt.ocp.poc_relaxations`); :func:`heuristic_start`
is the cold start.
The starting point's ratio also decides the class of the stages whose class
depends on the ratio (:class:`StageClasses`).

A failed Ipopt solve gives a Solution with ``success=False``, never an exception.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hevopt.model import rules
from hevopt.model.ems import EMSProblem
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.model.powertrain import input_shaft_demand
from hevopt.model.validation import check_solver_supports
from hevopt.ocp.hev_nlp import PRODUCT_TORQUE_REFERENCE_NM, HEVTranscription, transcribe
from hevopt.ocp.hev_problem import (
    ENGINE_ON_MIN_TORQUE_NM,
    StageClasses,
    stage_model,
    with_inertia,
)
from hevopt.ocp.hev_start import (
    HEURISTIC_ENGINE_POWER_W,
    HEURISTIC_ENGINE_SPEED_RADPS,
    guess_from,
    heuristic_start,
)
from hevopt.ocp.ipopt import IpoptOptions, IpoptOutcome
from hevopt.ocp.poc_relaxations import (
    CIA_DEVIATION_WEIGHT_G,
    COSTATE_ROUNDS,
    DEFAULT_SCHOLTES_SCHEDULE,
    convexified_polish,
    costate_improved,
)
from hevopt.ocp.relaxations import (
    CONTINUATION_IPOPT,
    DEFAULT_EPS_SCHEDULE_NM,
    ROUNDING_THRESHOLD,
    SPEED_RELAXATION_PER_NM,
    WARM_FIXED_IPOPT,
    WARM_PRIMAL_IPOPT,
    Run,
    continuation,
    default_speed_relaxation,
    fixed_solve,
    replay,
    with_model_tolerances,
)
from hevopt.ocp.transcription import status_word
from hevopt.progress import Progress
from hevopt.solution import Solution

RELAXATIONS = (
    "smooth",
    "fixed",
    "smooth+polish",
    "poc",
    "complementarity",
    "poc+costate",
    "smooth+costate",
)

INERTIA_RELAXATIONS = ("smooth", "fixed", "smooth+polish")
"""Relaxations whose transcription passes the previous ratio to the model (inertia on)."""

__all__ = [
    "CONTINUATION_IPOPT",
    "DEFAULT_EPS_SCHEDULE_NM",
    "ENGINE_ON_MIN_TORQUE_NM",
    "HEURISTIC_ENGINE_POWER_W",
    "HEURISTIC_ENGINE_SPEED_RADPS",
    "HEVTranscription",
    "PRODUCT_TORQUE_REFERENCE_NM",
    "RELAXATIONS",
    "ROUNDING_THRESHOLD",
    "SPEED_RELAXATION_PER_NM",
    "WARM_FIXED_IPOPT",
    "WARM_PRIMAL_IPOPT",
    "StageClasses",
    "default_speed_relaxation",
    "heuristic_start",
    "solve",
    "stage_model",
    "transcribe",
]


def _checked_schedules(relaxation, eps_schedule, speed_relaxation):
    if relaxation not in RELAXATIONS:
        raise ValueError(f"relaxation must be one of {RELAXATIONS}, got {relaxation!r}")
    eps_values = [float(e) for e in eps_schedule]
    smooth = relaxation in ("smooth", "smooth+polish", "smooth+costate")
    if smooth and (not eps_values or any(not e > 0 for e in eps_values)):
        raise ValueError(
            f"eps_schedule must be a non-empty sequence of values > 0, got {eps_schedule!r}"
        )
    deltas = (
        default_speed_relaxation(eps_values, exact_last=relaxation == "smooth")
        if speed_relaxation is None
        else [float(d) for d in speed_relaxation]
    )
    if smooth and (len(deltas) != len(eps_values) or any(d < 0 for d in deltas)):
        raise ValueError("speed_relaxation needs one value >= 0 per eps")
    return smooth, eps_values, deltas


def solve(
    problem: EMSProblem,
    *,
    relaxation: str = "smooth+polish",
    warm_start: Solution | Mapping[str, Any] | str | None = None,
    eps_schedule: Sequence[float] = DEFAULT_EPS_SCHEDULE_NM,
    options: IpoptOptions | None = None,
    schedule: Sequence[float] | None = None,
    speed_relaxation: Sequence[float] | None = None,
    scholtes_schedule: Sequence[float] = DEFAULT_SCHOLTES_SCHEDULE,
    progress: bool = False,
) -> Solution:
    """Solve the HEV problem by direct transcription and Ipopt, then replay the answer.

    Parameters
    ----------
    problem : EMSProblem
    relaxation : str
        One of :data:`RELAXATIONS`.
        See the module docstring, :mod:`hevopt.ocp.relaxations` and
        :mod:`hevopt.ocp.poc_relaxations`.
    warm_start : Solution, mapping, "heuristic" or None
        A Solution (DP or NLP) supplies SOC, engine and EM torques and ratio (a
        solution with only split and ratio is replayed first); a mapping gives those
        arrays by name; ``None`` or ``"heuristic"`` use :func:`heuristic_start`.
    eps_schedule : sequence of float
        Indicator widths (N m) of the continuation, solved in order.
    options : IpoptOptions, optional
        Ipopt settings for every solve; the continuation solves after the first add
        ``warm_start_init_point`` and :data:`CONTINUATION_IPOPT` (user ``extra``
        entries win).
    schedule : array_like of 0/1, optional
        Engine schedule for ``"fixed"``; default: the warm start's (engine torque
        above :data:`hevopt.model.rules.ENGINE_ON_TORQUE_NM`).
    speed_relaxation : sequence of float, optional
        ``delta`` of the engine-speed product rows, one per ``eps``; default
        :func:`default_speed_relaxation` (exact last row for ``"smooth"``).
    scholtes_schedule : sequence of float
        Scholtes ``t`` values of ``"complementarity"``, solved in order.
    progress : bool
        Show a progress bar (one step per Ipopt solve) on stderr.

    Returns
    -------
    Solution
        ``solver="nlp"``; ``cost`` and ``cost_parts`` are the replay's (the true J);
        ``status`` one of ``solved``, ``infeasible``, ``max_iterations``, ``failed``
        (Ipopt's words in ``message`` and ``metrics["ipopt_status"]``); ``metrics``
        the replay's figures plus ``objective_nlp``, ``iterations`` (total),
        ``objective_gap`` (replayed cost minus objective), ``soc_error_nlp`` and
        ``braking_rule_mismatches`` (stages whose class at the answer's ratio differs
        from the one the NLP imposed: 0 unless ``T_in`` ends exactly at 0);
        ``diagnostics["phases"]`` one record per Ipopt solve (``name``, ``eps``,
        ``speed_relaxation``, ``objective``, ``status``, ``success``, ``iterations``,
        ``time_s`` and the iterate's ``replay_cost``, ``replay_soc_error``,
        ``replay_success``).
    """
    smooth, eps_values, deltas = _checked_schedules(relaxation, eps_schedule, speed_relaxation)
    check_solver_supports(problem, "NLP")
    if with_inertia(problem) and relaxation not in INERTIA_RELAXATIONS:
        raise ValueError(
            f"NLP {relaxation}: the input-side inertia (vehicle inertia = 'on') is modelled "
            f"by the relaxations {', '.join(INERTIA_RELAXATIONS)} only"
        )
    options = with_model_tolerances(options or IpoptOptions())
    start = time.perf_counter()
    guess, source = guess_from(problem, warm_start)
    settings: dict[str, Any] = {
        "relaxation": relaxation,
        "eps_schedule_Nm": eps_values if smooth else [],
        "speed_relaxation": deltas if smooth else [],
        "indicator": "tanh(T_e / eps)",
        "event_abs": "slacks t_k >= +-(sigma_k - sigma_k-1)",
        "engine_on_margins": (
            "smooth: plain where they hold with the engine off, else "
            "(T_e / T_ref) margin >= -delta; fixed: plain on on stages, T_e = 0 on off stages; "
            "on stages run at least at engine_on_min_torque_Nm (the map's edge)"
        ),
        "braking_rule": "model's is_traction(T_in); ratio-dependent stages: at the start ratio",
        "rounding_threshold": ROUNDING_THRESHOLD,
        "engine_on_min_torque_Nm": engine_running_torque_min_Nm(problem.vehicle),
        "warm_start": source,
        "ipopt": options.as_dict(),
        "problem": problem.describe(),
        "transcriptions": {},
    }
    run = Run(problem, options, source != "heuristic", settings)
    convexified = relaxation in ("poc", "complementarity", "poc+costate")
    base = "poc" if relaxation == "poc+costate" else relaxation
    t_values = [float(t) for t in scholtes_schedule]
    if relaxation == "complementarity":
        if not t_values or any(not t >= 0 for t in t_values):
            raise ValueError(f"scholtes_schedule must be values >= 0, got {scholtes_schedule!r}")
        settings["scholtes_schedule"] = t_values
    if convexified:
        settings["indicator"] = "multiplier sigma in [0, 1] (partial outer convexification)"
        settings["rounding"] = (
            f"CIA, switching cost alpha, deviation weight {CIA_DEVIATION_WEIGHT_G} g"
        )
    if relaxation.endswith("+costate"):
        settings["costate_rounds"] = COSTATE_ROUNDS
    n_solves = (len(eps_values) if smooth else 0) + (relaxation != "smooth")
    n_solves += len(t_values) if relaxation == "complementarity" else int(base == "poc")
    with Progress(n_solves, f"NLP {relaxation}", enabled=progress) as bar:
        if convexified:
            final = convexified_polish(run, guess, base, t_values, bar)
        elif smooth:
            final = continuation(run, guess, eps_values, deltas, bar)
            if relaxation != "smooth" and final["values"] is not None:
                final = fixed_solve(
                    run, final["rounded"], final["rounded"]["engine_on"], True, "polish"
                )
                bar.update()
        else:
            if schedule is None:
                schedule = rules.engine_on(guess["engine_torque_Nm"])
            final = fixed_solve(run, guess, schedule, run.primed, "fixed")
            bar.update()
        if relaxation.endswith("+costate"):
            final = costate_improved(run, final, bar)
    return _result(run, relaxation, final, start)


def _class_mismatches(problem: EMSProblem, tr: HEVTranscription, ratio: np.ndarray) -> int:
    """Stages whose braking class at ``ratio`` differs from the one the NLP imposed."""
    cycle = problem.cycle
    previous = np.concatenate([[problem.ratio_previous], ratio[:-1]])
    demand = input_shaft_demand(
        problem.vehicle,
        cycle.stage_mean_speed_mps,
        cycle.stage_acceleration_mps2,
        ratio,
        previous,
        cycle.dt_s,
    )
    traction = np.asarray(rules.is_traction(demand.input_torque_Nm), dtype=bool)
    return int(np.sum((traction != tr.classes.traction) & tr.classes.moving))


def _failed(run: Run, relaxation: str, outcome: IpoptOutcome, common: dict, start) -> Solution:
    run.timings["total"] = time.perf_counter() - start
    return Solution(
        solver="nlp",
        success=False,
        status=status_word(outcome, False),
        message=f"NLP {relaxation}: Ipopt {outcome.status}; no finite iterate to replay",
        time_s=run.problem.cycle.time_s.copy(),
        metrics={**common, "solve_time_s": run.timings["total"]},
        timings_s=run.timings,
        iterations=common["iterations"],
        settings=run.settings,
        diagnostics={"phases": run.phases},
    ).check_schema()


def _result(run: Run, relaxation: str, final: dict[str, Any], start: float) -> Solution:
    """The replayed Solution of the last NLP solve."""
    problem = run.problem
    outcome: IpoptOutcome = final["outcome"]
    iterations = sum(r["iterations"] for r in run.phases)
    common = {
        "objective_nlp": float(outcome.objective),
        "ipopt_status": outcome.status,
        "iterations": iterations,
    }
    if final.get("torques") is None:
        return _failed(run, relaxation, outcome, common, start)
    torques, values = final["torques"], final["values"]
    tr: HEVTranscription = final["transcription"]
    solution = replay(problem, torques, f"NLP {relaxation}")
    solution.success = bool(outcome.success and solution.success)
    solution.status = status_word(outcome, solution.success)
    solution.message = (
        f"NLP {relaxation}: Ipopt {outcome.status} after {iterations} iterations in "
        f"{len(run.phases)} solve(s); replay: " + solution.message.split(": ", 1)[-1]
    )
    soc_nlp = values["soc"]
    solution.nodes = {**solution.nodes, "soc_nlp": soc_nlp}
    solution.stages = {
        **solution.stages,
        "engine_indicator": np.asarray(final["sigma"], dtype=float),
        "engine_torque_nlp_Nm": values["engine_torque_Nm"],
    }
    run.timings["replay"] = solution.timings_s.get("replay", 0.0)
    run.timings["total"] = time.perf_counter() - start
    solution.metrics = {
        **solution.metrics,
        **common,
        "objective_gap": float(solution.cost - outcome.objective),
        "soc_final_nlp": float(soc_nlp[-1]),
        "soc_error_nlp": float(soc_nlp[-1] - problem.soc_target),
        "braking_rule_mismatches": _class_mismatches(problem, tr, torques["ratio"]),
        "solve_time_s": run.timings["total"],
    }
    solution.timings_s = run.timings
    solution.iterations = iterations
    solution.settings = run.settings
    solution.diagnostics = {
        **solution.diagnostics,  # the replay's (violations per margin, ...)
        "phases": run.phases,
        "nlp_cost_parts": tr.report(np.asarray(outcome.x), final.get("eps"))["cost_parts"],
        "ipopt_stats": dict(outcome.stats),
    }
    return solution.check_schema()
