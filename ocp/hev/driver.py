# SPDX-License-Identifier: MIT
"""Solve the HEV problem by one relaxation method, then replay the answer exactly.

The NLP is posed from the model, never re-derived (``docs/formulation.md``): the
stage of :mod:`hevopt.model` on CasADi symbols gives dynamics, cost and every
margin, sorted into variable bounds and rows. A relaxation method
(:mod:`hevopt.ocp.relaxations.methods`) replaces the binary engine-on decision
``e_k`` by something Ipopt can differentiate, rounds and polishes; the last
iterate's torques and ratio are replayed through the exact numpy model
(:func:`hevopt.model.evaluate.evaluate`), whose cost J and margins are the ones
reported, so the NLP's own objective is only a diagnostic
(``metrics["objective_gap"]``).

Starting points: any :class:`~hevopt.solution.Solution` (DP or NLP) gives SOC,
torques and ratio, and the first solve of the smoothed and fixed-schedule
relaxations uses ``mu_init = 1e-4`` (a large initial barrier would push the good
point away; the convexified ones start with Ipopt's default barrier); the
heuristic start is the cold one. The starting point's ratio also decides the class
(traction or braking) of the stages whose class depends on the ratio.

A failed Ipopt solve gives a Solution with ``success=False``, never an exception.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hevopt.model import admissible, rules
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import trajectory_demand
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.model.validation import check_solver_supports
from hevopt.ocp.hev.nlp import HEVTranscription
from hevopt.ocp.hev.start import guess_from
from hevopt.ocp.hev.symbolic_model import engine_schedule_values, with_inertia
from hevopt.ocp.ipopt import IpoptOptions, IpoptOutcome
from hevopt.ocp.nlp_blocks import status_word
from hevopt.ocp.relaxations.convexified import DEFAULT_SCHOLTES_SCHEDULE
from hevopt.ocp.relaxations.homotopy import numbers
from hevopt.ocp.relaxations.methods import METHODS, Fixed, Method, Schedules, method_named
from hevopt.ocp.relaxations.solves import (
    DEFAULT_EPS_SCHEDULE_NM,
    ROUNDING_THRESHOLD,
    Run,
    default_speed_relaxation,
    replay,
    with_model_tolerances,
)
from hevopt.progress import Progress
from hevopt.solution import Solution

RELAXATIONS = tuple(METHODS)
"""Relaxation names, in table order (:data:`hevopt.ocp.relaxations.methods.METHODS`)."""

INERTIA_RELAXATIONS = tuple(name for name, method in METHODS.items() if method.inertia)
"""Relaxations whose transcription passes the previous ratio to the model (inertia on)."""


def _schedules(problem, name, method: Method, sequences, schedule):
    """The method's sequences, checked at the door (one line each, before any solve).

    ``sequences`` is ``(eps_schedule, speed_relaxation, scholtes_schedule)``; ``delta``
    defaults exact last for a bare smoothing. An engine ``schedule`` is taken by
    ``"fixed"`` only, one 0/1 value per stage.
    """
    eps_schedule, speed_relaxation, scholtes_schedule = sequences
    eps_values = numbers("eps_schedule", eps_schedule)
    deltas = (
        default_speed_relaxation(eps_values, exact_last=method == METHODS["smooth"])
        if speed_relaxation is None
        else numbers("speed_relaxation", speed_relaxation)
    )
    t_values = numbers("scholtes_schedule", scholtes_schedule)
    if schedule is not None:
        if not isinstance(method, Fixed):
            raise ValueError(
                f"NLP {name}: an engine schedule is taken by the relaxation 'fixed' only "
                "(the others find their own)"
            )
        schedule = engine_schedule_values(problem, schedule, f"NLP {name}")
    schedules = Schedules(eps_values, deltas, t_values, schedule)
    method.check(schedules)
    return schedules


def _settings(problem: EMSProblem, name: str, method: Method, schedules, options, source):
    """``Solution.settings`` of one solve: what was built and how it was solved."""
    settings: dict[str, Any] = {
        "relaxation": name,
        "eps_schedule_Nm": [],
        "speed_relaxation": [],
        "indicator": "tanh(T_e / eps)",
        "event_abs": "slacks t_k >= +-(sigma_k - sigma_k-1)",
        "engine_on_margins": (
            "smooth: plain where they hold with the engine off, else "
            "(T_e / T_ref) margin >= -delta; fixed: plain on on stages, T_e = 0 on off stages; "
            "on stages run at least at engine_on_min_torque_Nm (the map's edge)"
        ),
        "braking_rule": "model's is_traction(T_in); ratio-dependent stages: at the start ratio, "
        f"kept with |T_in| >= {admissible.SOLVER_CLASS_MARGIN_NM:g} N m",
        "rounding_threshold": ROUNDING_THRESHOLD,
        "engine_on_min_torque_Nm": engine_running_torque_min_Nm(problem.vehicle),
        "warm_start": source,
        "ipopt": options.as_dict(),
        "problem": problem.describe(),
        "transcriptions": {},
    }
    method.describe(settings, schedules)
    return settings


def solve(
    problem: EMSProblem,
    *,
    relaxation: str | Method = "smooth+polish",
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
    relaxation : str or method
        One of :data:`RELAXATIONS`, or a method of
        :mod:`hevopt.ocp.relaxations.methods` (e.g. ``Costate(Polished(Smoothed()))``).
    warm_start : Solution, mapping, "heuristic" or None
        A Solution (DP or NLP) supplies SOC, engine and EM torques and ratio (a
        solution with only split and ratio is replayed first); a mapping gives those
        arrays by name; ``None`` or ``"heuristic"`` use the heuristic start.
    eps_schedule : sequence of float
        Indicator widths (N m) of the continuation, solved in order.
    options : IpoptOptions, optional
        Ipopt settings for every solve; the continuation solves after the first add
        ``warm_start_init_point`` and the continuation options (user ``extra``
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
    name, method = method_named(relaxation)
    sequences = (eps_schedule, speed_relaxation, scholtes_schedule)
    schedules = _schedules(problem, name, method, sequences, schedule)
    check_solver_supports(problem, "NLP")
    if with_inertia(problem) and not method.inertia:
        raise ValueError(
            f"NLP {name}: the input-side inertia (vehicle inertia = 'on') is modelled "
            f"by the relaxations {', '.join(INERTIA_RELAXATIONS)} only"
        )
    options = with_model_tolerances(options or IpoptOptions())
    start = time.perf_counter()
    guess, source = guess_from(problem, warm_start)
    settings = _settings(problem, name, method, schedules, options, source)
    run = Run(problem, options, source != "heuristic", settings)
    with Progress(method.n_solves(schedules), f"NLP {name}", enabled=progress) as bar:
        final = method.run(run, guess, schedules, bar)
    return _result(run, name, final, start)


def _class_mismatches(problem: EMSProblem, tr: HEVTranscription, ratio: np.ndarray) -> int:
    """Stages whose braking class at ``ratio`` differs from the one the NLP imposed."""
    demand = trajectory_demand(problem, ratio)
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
