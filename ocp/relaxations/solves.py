# SPDX-License-Identifier: MIT
"""The HEV NLP's relaxations of the engine on/off decision: continuation, rounding, polish.

``"smooth"``
    Engine indicator ``sigma_eps(T_e) = tanh(T_e / eps)``, which tends to the step
    ``[T_e > 0]`` as ``eps -> 0`` and is exponentially close to 1 a few ``eps``
    above zero (so a running engine's fuel is not discounted). Ipopt solves a
    sequence of ``eps`` values (:func:`continuation`), each warm-started primal and
    dual from the previous one (``warm_start_init_point``, a small ``mu_init``). The
    engine-speed product rows ``(T_e / T_ref) margin >= -delta`` are relaxed by a
    ``delta`` tightened along the way (:func:`default_speed_relaxation`): the exact
    rows are degenerate where the engine is off below its minimum speed. The answer
    is rounded (:func:`rounded`: ``sigma > 0.5`` is on, below it ``T_e`` moves to the
    EM, which keeps the torque balance).
``"fixed"``
    Engine schedule fixed (:func:`fixed_solve`); fuel ``e_k mdot``, events a
    constant, so the objective is exactly the model's cost J.
Polish
    A rounded answer's schedule, then :func:`fixed_solve` from the rounded point:
    the generic fixed-integer step (:func:`.mi_fixed.fix_and_resolve`) with the
    HEV's hook (:class:`HEVFixedNLP`).

Each solve leaves one record (the common phase record, plus
``eps``, ``speed_relaxation`` and its iterate's replay) for
``Solution.diagnostics["phases"]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import VIOLATION_TOLERANCE, evaluate
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.ocp.hev.bounds import GUESS_KEYS
from hevopt.ocp.hev.nlp import HEVTranscription, transcribe
from hevopt.ocp.ipopt import IpoptOptions, run_ipopt
from hevopt.ocp.nlp_blocks import phase_record
from hevopt.ocp.relaxations.homotopy import Homotopy, Step, not_finite, run_homotopy
from hevopt.ocp.relaxations.mi_fixed import Resolved, fix_and_resolve
from hevopt.ocp.relaxations.mi_rounding import nearest_rounding
from hevopt.ocp.relaxations.rounding import ENGINE_CONTROL, engine_multipliers, scheduled_torques
from hevopt.solution import Solution

DEFAULT_EPS_SCHEDULE_NM: tuple[float, ...] = (4.0, 1.0, 0.25)
"""Continuation in the indicator width ``eps`` (N m), widest first."""

ROUNDING_THRESHOLD = 0.5
"""An indicator above this value rounds to engine on: the nearest value (:func:`rounded`)."""

SPEED_RELAXATION_PER_NM = 2.5e-3
"""Default ``delta / eps`` of the relaxed engine-speed product rows (1e-2 at eps = 4 N m)."""

WARM_PRIMAL_IPOPT = {"mu_init": 1e-4}
"""Ipopt options added (unless set by the user) to a first solve started from a solution."""

WARM_FIXED_IPOPT = {"bound_push": 1e-6, "bound_frac": 1e-6}
"""Added (unless set by the user) to a fixed-schedule solve started from a solution.

Such a start (a DP answer, a rounded smoothed one) sits on many of its bounds (the
engine-speed limits are ratio bounds there); Ipopt's default push of 1e-2 moves it
away, and on UDDS the polish then needs about 50 % more iterations.
"""

MODEL_TOLERANCE_IPOPT = {
    "constr_viol_tol": 0.1 * VIOLATION_TOLERANCE,
    "acceptable_constr_viol_tol": 0.1 * VIOLATION_TOLERANCE,
}
"""Ipopt's absolute constraint tolerances, added (unless set by the user) to every solve.

The replay counts a margin as met down to
:data:`hevopt.model.evaluate.VIOLATION_TOLERANCE` in its own units; Ipopt's
defaults (``constr_viol_tol = 1e-4``) let a converged NLP end outside that (a
friction brake of 1.5e-6 N m in traction with a 1e-6 m/s^3 jerk limit), so the
NLP's rows are held to a tenth of the replay's tolerance: an answer Ipopt calls
solved is one the replay accepts. Rows the NLP scales (the drivability limits, by
their limit) are then within a tenth of the tolerance relative to the limit.
"""

CONTINUATION_IPOPT = {
    "mu_init": 1e-5,
    "warm_start_bound_push": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}
"""Ipopt options added (unless set by the user) to the warm-started continuation solves."""


@dataclass
class Run:
    """What the solves of one :func:`hevopt.ocp.hev.solve` call share and collect."""

    problem: EMSProblem
    options: IpoptOptions
    primed: bool
    settings: dict[str, Any]
    timings: dict[str, float] = field(
        default_factory=lambda: {"build": 0.0, "derivatives": 0.0, "setup": 0.0, "solve": 0.0}
    )
    phases: list[dict[str, Any]] = field(default_factory=list)

    def timed(self, key: str, function, *args, **kwargs):
        start = time.perf_counter()
        value = function(*args, **kwargs)
        self.timings[key] += time.perf_counter() - start
        return value

    def build(self, name: str, *args, **kwargs) -> HEVTranscription:
        tr = self.timed("build", transcribe, self.problem, *args, **kwargs)
        self.timed("derivatives", tr.derivatives)
        self.settings["transcriptions"][name] = tr.describe()
        return tr


def default_speed_relaxation(eps_schedule, exact_last: bool = False) -> list[float]:
    """Default ``delta`` per continuation solve: ``SPEED_RELAXATION_PER_NM * eps``.

    ``exact_last`` sets the last ``delta`` to 0 (used when the smoothed solution is
    the answer, so that its replay meets the speed limits; the polish imposes them
    exactly anyway).
    """
    deltas = [SPEED_RELAXATION_PER_NM * float(e) for e in eps_schedule]
    if exact_last and deltas:
        deltas[-1] = 0.0
    return deltas


def with_model_tolerances(options: IpoptOptions) -> IpoptOptions:
    """``options`` with :data:`MODEL_TOLERANCE_IPOPT` (user ``extra`` entries win)."""
    return replace(options, extra={**MODEL_TOLERANCE_IPOPT, **options.extra})


def first_options(options: IpoptOptions, primed: bool, fixed: bool = False) -> IpoptOptions:
    """Options of a first solve: a small initial barrier when the start is already good."""
    if not primed:
        return options
    warm = {**WARM_PRIMAL_IPOPT, **(WARM_FIXED_IPOPT if fixed else {})}
    return replace(options, extra={**warm, **options.extra})


def continuation_options(options: IpoptOptions) -> IpoptOptions:
    """Options of a solve warm-started primal and dual from its predecessor."""
    return replace(
        options, warm_start_init_point=True, extra={**CONTINUATION_IPOPT, **options.extra}
    )


def rounded(
    values: Mapping[str, np.ndarray], sigma: np.ndarray, floor_Nm: float
) -> dict[str, np.ndarray]:
    """Torques with the indicator rounded, keeping the torque balance ``T_e + T_m``.

    The indicator is rounded to its nearest value by the generic
    :func:`~hevopt.ocp.relaxations.mi_rounding.nearest_rounding` of the engine's
    multipliers ``(1 - sigma, sigma)``: on exactly where ``sigma >``
    :data:`ROUNDING_THRESHOLD`. Off, ``T_e`` moves to the EM; on, the engine runs at
    least at ``floor_Nm`` (the model's least running torque,
    :func:`hevopt.model.margins.engine_running_torque_min_Nm`), the EM giving back
    what the engine adds.
    """
    on = nearest_rounding(engine_multipliers(sigma)) == 1
    te = np.asarray(values["engine_torque_Nm"], dtype=float)
    # the smoothed relaxation applies T_e itself (the indicator weights the fuel
    # only); rounded off, the torque it applied (never a negative one) moves to the EM
    applied = np.where(on, te, np.maximum(te, 0.0))
    return scheduled_torques(values, on, applied, floor_Nm)


def replay(problem: EMSProblem, torques: Mapping[str, np.ndarray], label: str) -> Solution:
    """The exact numpy model's verdict on engine and EM torques and ratio.

    Per-margin violation records are in ``diagnostics["violations"]``.
    """
    answer = evaluate(
        problem,
        torques["ratio"],
        engine_torque_Nm=torques["engine_torque_Nm"],
        em_torque_Nm=torques["em_torque_Nm"],
        solver="nlp",
        label=label,
    )
    return answer


def note_replay(record: dict[str, Any], answer: Solution) -> None:
    record["replay_cost"] = float(answer.cost)
    record["replay_soc_error"] = float(answer.metrics["soc_error"])
    record["replay_success"] = bool(answer.success)


def _record(name, eps, delta, outcome) -> dict[str, Any]:
    record = phase_record(name, outcome, eps=eps, speed_relaxation=delta)
    record.update(replay_cost=math.nan, replay_soc_error=math.nan, replay_success=False)
    return record


def continuation_step(run, solver, args, phase, bar, final):
    """One Ipopt solve of a continuation: timed, recorded, kept as the latest outcome.

    ``phase`` is ``(name, eps, delta)`` of the solve's record. When the solve
    returned non-finite values, ``final`` holds no values or torques (the stop rule
    :func:`~.homotopy.not_finite` then ends the continuation).
    """
    outcome = run_ipopt(solver, **args)
    run.timings["solve"] += outcome.wall_time_s
    run.phases.append(_record(*phase, outcome))
    bar.update()
    final["outcome"] = outcome
    if not_finite(outcome):
        final["values"] = final["torques"] = None
    return outcome


def continuation(run: Run, guess, eps_values, deltas, bar) -> dict[str, Any]:
    """The smoothed relaxation along the eps schedule; returns the last iterate, rounded.

    The one homotopy loop (:func:`~.homotopy.run_homotopy`) along ``(eps, delta)``,
    each solve after the first warm-started primal and dual from its predecessor.
    """
    tr = run.build("smooth", "smooth", start_ratio=guess["ratio"])
    products = [tr.constraints.slice(n) for n in tr.constraints if n.endswith(":product")]
    final: dict[str, Any] = {"transcription": tr, "values": None, "torques": None}

    def solve(step: Step):
        eps, delta = step.value
        solver = run.timed("setup", tr.solver, step.options)
        args = tr.solver_args(step.x0, eps, **step.duals)
        args["lbg"] = tr.lbg.copy()
        for rows in products:
            args["lbg"][rows] = -delta
        return continuation_step(run, solver, args, ("smooth", eps, delta), bar, final)

    def accept(step: Step, outcome) -> None:
        eps = step.value[0]
        values = tr.unpack(outcome.x)
        sigma = tr.report(outcome.x, eps)["engine_indicator"]
        answer = rounded(values, sigma, engine_running_torque_min_Nm(run.problem.vehicle))
        note_replay(run.phases[-1], replay(run.problem, answer, "smooth"))
        final.update(values=values, sigma=sigma, rounded=answer, torques=answer, eps=eps)

    homotopy = Homotopy(
        values=list(zip(eps_values, deltas, strict=True)),
        first_options=first_options(run.options, run.primed),
        warm_options=continuation_options(run.options),
        stop=not_finite,
    )
    run_homotopy(homotopy, tr.initial_point(guess, eps_values[0]), solve, accept)
    return final


@dataclass(frozen=True)
class HEVFixedNLP:
    """The HEV's hook of the generic fixed-integer step (:mod:`.mi_fixed`).

    Its NLP with the engine-on control fixed is the fixed-schedule transcription
    (:func:`hevopt.ocp.hev.nlp.transcribe`, ``"fixed"``), built and solved as one
    phase ``name`` of ``run``; ``primed``: the start is a solution (small barrier).
    """

    run: Run
    primed: bool
    name: str

    def continuous_controls(self) -> list[str]:
        return list(GUESS_KEYS[1:])

    def transcribe_fixed(self, integers, start) -> HEVTranscription:
        schedule = integers[ENGINE_CONTROL]
        return self.run.build(self.name, "fixed", schedule, start_ratio=start["ratio"])

    def solve_fixed(self, transcription, integers, start) -> Resolved:
        run, tr = self.run, transcription
        options = first_options(run.options, self.primed, fixed=True)
        solver = run.timed("setup", tr.solver, options)
        outcome = run_ipopt(solver, **tr.solver_args(tr.initial_point(start)))
        run.timings["solve"] += outcome.wall_time_s
        record = _record(self.name, None, None, outcome)
        run.phases.append(record)
        final: dict[str, Any] = {"transcription": tr, "outcome": outcome, "values": None}
        final["torques"] = None
        controls: dict[str, np.ndarray] = {}
        if np.all(np.isfinite(outcome.x)):
            values = tr.unpack(outcome.x)
            note_replay(record, replay(run.problem, values, self.name))
            final.update(values=values, sigma=tr.schedule.copy(), torques=values)
            controls = {**{k: values[k] for k in GUESS_KEYS[1:]}, **integers}
        return Resolved(
            controls, outcome.status, bool(outcome.success), int(outcome.iterations), final
        )


def fixed_solve(run: Run, guess, schedule, primed: bool, name: str) -> dict[str, Any]:
    """The fixed-schedule NLP from ``guess``: the generic fixed-integer step, the HEV's hook."""
    hook = HEVFixedNLP(run, primed, name)
    return fix_and_resolve(hook, {ENGINE_CONTROL: schedule}, guess).detail
