# SPDX-License-Identifier: MIT
"""Relax, round, fix: the pipelines for the integer controls of any problem, as objects.

A pipeline is a relaxation (:class:`Hull`, :class:`Convexified`, either with the
Scholtes homotopy) and a rounding (:class:`SumUp`, :class:`Nearest`, :class:`CIA`), composed as
:class:`Pipeline`; :data:`PIPELINES` names the compositions the command line
accepts. ``Pipeline.run(problem)`` solves the relaxed NLP (:mod:`.mi_relax`),
rounds its mode multipliers (:mod:`.mi_rounding`), then solves the NLP with the
integer controls fixed to the rounded values when continuous controls remain
(:func:`fixed_integers`; otherwise the rounded controls are the answer), and
replays both through the model (:func:`~.mi_replay.replay`).

The roundings are shared with the HEV's relaxations (:mod:`hevopt.ocp.relaxations`):
its convexified engine multiplier is rounded by ``CIA(norm="sum")``, its smoothed
indicator by :class:`Nearest`; :class:`Nearest` is no :data:`PIPELINES` entry.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hevopt.ocp.ipopt import IpoptOptions, run_ipopt
from hevopt.ocp.relaxations.homotopy import Homotopy, Step, checked_t_values, failed, run_homotopy
from hevopt.ocp.relaxations.mi_fixed import ProblemFixedNLP, fix_and_resolve
from hevopt.ocp.relaxations.mi_polish import polish_switches
from hevopt.ocp.relaxations.mi_relax import (
    SCHOLTES_T,
    Relaxed,
    fractional_stages,
    transcribe_relaxed,
)
from hevopt.ocp.relaxations.mi_replay import Replay, replay
from hevopt.ocp.relaxations.mi_rounding import cia, deviation, nearest_rounding, sum_up_rounding
from hevopt.problem import IntegerControl, Problem

SCHOLTES_SCHEDULE: tuple[float, ...] = (0.25, 0.05, 0.01, 1e-3, 1e-4)
"""Scholtes ``t`` in order; 0.25 leaves the rows inactive (``omega (1 - omega) <= 1/4``)."""

WARM_IPOPT = {"warm_start_init_point": "yes", "mu_init": 1e-5}
"""Ipopt options of the homotopy's later solves, each started from the previous answer."""


@dataclass(frozen=True)
class Answer:
    """One answer of a pipeline (relaxed or rounded).

    Attributes
    ----------
    name : str
    controls : dict
        Control name -> ``(N,)`` trajectory (fractional for a relaxed answer).
    objective : float
        The NLP's objective (relaxed: a lower bound of the stage-wise integer
        problem when Ipopt found the global optimum); ``nan`` for a rounding replayed only.
    replay : Replay or None
        The answer on the model; ``None`` for a convexified relaxed answer (no control
        trajectory to replay: the multipliers are not control values).
    success : bool
    message : str
    time_s : float
    extra : dict
        Figures of the step (CIA deviation and status, Ipopt iterations, ...).
    """

    name: str
    controls: dict[str, np.ndarray]
    objective: float
    replay: Replay | None
    success: bool
    message: str
    time_s: float
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Hull:
    """Integer controls continuous on the hull of their values (model at fractional values)."""

    scholtes: bool = False
    kind = "hull"


@dataclass(frozen=True)
class Convexified:
    """Partial outer convexification: the model in every mode, simplex multipliers."""

    scholtes: bool = False
    kind = "convexified"


@dataclass(frozen=True)
class SumUp:
    """Sum-up rounding (switching rules ignored).

    A rounding's ``round(omega, problem, modes, admissible=None)`` takes the ``(N,
    M)`` multipliers, the problem (or a :class:`~.mi_rounding.Horizon`), the modes
    and optionally the ``(N, M)`` modes each stage may take; it returns the mode
    index per stage and its figures. The HEV's engine rounding is one of these
    objects too (:mod:`.rounding`).
    """

    name = "sur"

    def round(self, omega, problem, modes, admissible=None) -> tuple[np.ndarray, dict[str, Any]]:
        index = sum_up_rounding(omega, admissible)
        return index, {"deviation_s": deviation(omega, index, problem.dt_s)}


@dataclass(frozen=True)
class Nearest:
    """Each stage to its largest multiplier (switching rules ignored; the HEV's smoothed one)."""

    name = "nearest"

    def round(self, omega, problem, modes, admissible=None) -> tuple[np.ndarray, dict[str, Any]]:
        index = nearest_rounding(omega, admissible)
        return index, {"deviation_s": deviation(omega, index, problem.dt_s)}


@dataclass(frozen=True)
class CIA:
    """Combinatorial integral approximation with the switching rules (HiGHS MILP).

    ``norm`` and ``stage_weight`` are :func:`~.mi_rounding.cia`'s: the largest
    deviation (default), or the priced sum with the control's switch cost.
    """

    time_limit_s: float = 10.0
    norm: str = "max"
    stage_weight: float = 1.0
    name = "cia"

    def round(self, omega, problem, modes, admissible=None) -> tuple[np.ndarray, dict[str, Any]]:
        result = cia(
            omega,
            problem,
            modes,
            self.time_limit_s,
            norm=self.norm,
            stage_weight=self.stage_weight,
            admissible=admissible,
        )
        return result.index, {
            "deviation_s": result.theta,
            "cia_status": result.status,
            "cia_optimal": result.optimal,
            "cia_time_s": result.time_s,
        }


Rounding = SumUp | Nearest | CIA
"""Any rounding of mode multipliers (each has ``name`` and ``round``)."""


def _objective_scaled(options: IpoptOptions, start_objective: float) -> IpoptOptions:
    """Scale a small objective to about 1 at the start (unless the caller set a scaling).

    Ipopt's tolerances are absolute on the scaled problem: an objective of 1e-5
    (Fuller's problem) stops it at 1 % of the optimum (measured: 1.4640e-5 against
    1.4483e-5 with the objective scaled by 1e3). Objectives of order 1 and above
    are left to Ipopt's own gradient-based scaling.
    """
    magnitude = abs(float(start_objective))
    if "obj_scaling_factor" in options.extra or not 0 < magnitude < 1 or not np.isfinite(magnitude):
        return options
    return replace(options, extra={**options.extra, "obj_scaling_factor": 1.0 / magnitude})


def _vertex_start(relaxed: Relaxed, values: dict[str, np.ndarray]) -> np.ndarray | None:
    """The start of the Scholtes solves: the first answer's sum-up rounding, replayed.

    The multipliers at the vertices (one-hot modes, or the integer values on the
    hull), the continuous controls kept and the states of the model's replay of
    them; ``None`` when the replay has no finite trajectory (the first answer is
    then the start).
    """
    problem, tr = relaxed.problem, relaxed.transcription
    index = sum_up_rounding(relaxed.multipliers(values))
    integers = relaxed.modes.control_values(index)
    controls = {c.name: values[c.name] for c in problem.controls if c.name in values}
    controls.update(integers)
    result = replay(problem, controls)
    nodes = {s.name: np.asarray(result.nodes[s.name], dtype=float) for s in problem.states}
    if not all(np.all(np.isfinite(v)) for v in nodes.values()):
        return None
    start = {k: v for k, v in values.items() if k in tr.variables and k != SCHOLTES_T}
    start.update(nodes)
    if relaxed.kind == "convexified":
        for j, name in enumerate(relaxed.modes.names):
            start[name] = (index == j).astype(float)
    else:
        start.update(integers)
    return tr.initial_point(start)[0]


def solve_relaxed(
    relaxed: Relaxed, options: IpoptOptions | None = None, schedule=SCHOLTES_SCHEDULE
) -> tuple[dict[str, np.ndarray], Any, list[dict[str, Any]]]:
    """Solve a relaxed NLP (along the Scholtes ``t`` values when it has the rows).

    With the Scholtes rows, the first solve (``t = 0.25``: rows inactive) is the
    relaxation itself; the later ones start from its sum-up rounding
    (:func:`_vertex_start`, the record's ``"start": "sum-up rounding"``), not from
    the relaxed answer: followed from a fractional answer, the homotopy drives the
    multipliers to a vertex with few switches, a poor local point (fishing, 0.05 s
    stages: 1.43658 from the relaxed answer, 1.34472 from its rounding; the relaxed
    optimum is 1.34427).

    Returns
    -------
    (values, outcome, phases)
        The unpacked variables of the last answer, its Ipopt outcome, one record per
        solve (``t``, status, iterations, objective).

    Raises
    ------
    ValueError
        For a ``schedule`` that is no non-empty sequence of finite ``t >= 0``.
    """
    t_values = checked_t_values("solve_relaxed: schedule", schedule) if relaxed.scholtes else [None]
    options = options or IpoptOptions()
    tr = relaxed.transcription
    guess: dict[str, Any] = {}
    if relaxed.kind == "convexified":
        guess = {name: 1.0 / relaxed.modes.size for name in relaxed.modes.names}
    x0, _ = tr.initial_point(guess)
    options = _objective_scaled(options, tr.evaluate(x0)["objective"])
    phases: list[dict[str, Any]] = []

    def solve(step: Step):
        if relaxed.scholtes:
            relaxed.set_scholtes_t(step.value)
        solver = tr.solver(step.options, name="homotopy" if step.duals else "relaxed")
        outcome = run_ipopt(solver, **tr.solver_args(step.x0, **step.duals))
        record = {
            "t": step.value,
            "status": outcome.status,
            "iterations": int(outcome.iterations),
            "objective": float(outcome.objective),
        }
        if step.start is not None:
            record["start"] = step.start
        phases.append(record)
        return outcome

    def restart(outcome):
        vertex = _vertex_start(relaxed, tr.variables.unpack(np.asarray(outcome.x, dtype=float)))
        return None if vertex is None else (vertex, "sum-up rounding")

    homotopy = Homotopy(
        values=t_values,
        first_options=options,
        warm_options=replace(options, extra={**WARM_IPOPT, **options.extra}),
        stop=failed,
        restart=restart if relaxed.scholtes else None,
    )
    outcome = run_homotopy(homotopy, x0, solve)
    return tr.variables.unpack(np.asarray(outcome.x, dtype=float)), outcome, phases


def fixed_integers(
    problem: Problem,
    integers: Mapping[str, np.ndarray],
    start: Mapping[str, np.ndarray] | None = None,
    options: IpoptOptions | None = None,
) -> tuple[dict[str, np.ndarray], str, bool, int]:
    """The continuous controls re-optimised with the integer controls fixed.

    The generic step :func:`.mi_fixed.fix_and_resolve` with the problem's hook
    (:class:`.mi_fixed.ProblemFixedNLP`), the same step the HEV's polish takes.

    Returns
    -------
    (controls, message, success, iterations)
        Every control's trajectory. Without continuous controls, ``integers``
        itself ("nothing to re-optimise", no solve).
    """
    result = fix_and_resolve(ProblemFixedNLP(problem, options), integers, start)
    return result.controls, result.message, result.success, result.iterations


@dataclass(frozen=True)
class Pipeline:
    """A relaxation, then a rounding, then the fixed-integer NLP; replayed."""

    relaxation: Hull | Convexified
    rounding: Rounding
    polish: bool = False
    """Move the switches while the replayed cost falls (:mod:`.mi_polish`); only when no
    continuous control remains (otherwise the fixed-integer NLP has the last word)."""

    def run(
        self, problem: Problem, options: IpoptOptions | None = None, name: str = ""
    ) -> tuple[Answer, Answer]:
        """``(relaxed, rounded)`` answers of ``problem``.

        Raises
        ------
        ValueError
            A relaxation the problem cannot take (:func:`.mi_relax.check_relaxable`).
        """
        name = name or pipeline_name(self)
        start = time.perf_counter()
        relaxed = transcribe_relaxed(problem, self.relaxation.kind, self.relaxation.scholtes)
        values, outcome, phases = solve_relaxed(relaxed, options)
        omega = relaxed.multipliers(values)
        relaxed_time = time.perf_counter() - start
        controls = {c.name: values[c.name] for c in problem.controls if c.name in values}
        relaxed_answer = Answer(
            name=f"{name}:relaxed",
            controls=controls,
            objective=float(outcome.objective) if outcome.success else math.nan,
            replay=replay(problem, controls) if relaxed.kind == "hull" else None,
            success=bool(outcome.success),
            message=f"Ipopt: {outcome.status}",
            time_s=relaxed_time,
            extra={"phases": phases, "fractional_stages": fractional_stages(omega)},
        )
        if not outcome.success:
            return relaxed_answer, _failed(f"{name}:rounded", "the relaxed NLP failed")
        start = time.perf_counter()
        try:
            index, extra = self.rounding.round(omega, problem, relaxed.modes)
        except ValueError as error:
            return relaxed_answer, _failed(f"{name}:rounded", str(error))
        integers = relaxed.modes.control_values(index)
        final, message, success, iterations = fixed_integers(problem, integers, values, options)
        result = replay(problem, final)
        continuous = any(not isinstance(c, IntegerControl) for c in problem.controls)
        if self.polish and not continuous:
            cost_before = result.cost
            index, result, replays = polish_switches(problem, relaxed.modes, index, {})
            final = relaxed.modes.control_values(index)
            extra.update(polish_replays=replays, cost_before_polish=cost_before)
        rounded = Answer(
            name=f"{name}:rounded",
            controls=final,
            objective=result.cost,
            replay=result,
            success=success and result.feasible,
            message=message if result.feasible else "; ".join(result.violations),
            time_s=time.perf_counter() - start,
            extra={**extra, "fixed_nlp_iterations": iterations},
        )
        return relaxed_answer, rounded


def _failed(name: str, message: str) -> Answer:
    return Answer(name, {}, math.nan, None, False, message, 0.0)


PIPELINES: dict[str, Pipeline] = {
    "hull+sur": Pipeline(Hull(), SumUp()),
    "hull+cia": Pipeline(Hull(), CIA(), polish=True),
    "poc+sur": Pipeline(Convexified(), SumUp()),
    "poc+cia": Pipeline(Convexified(), CIA(), polish=True),
    "scholtes+sur": Pipeline(Convexified(scholtes=True), SumUp()),
}
"""Every pipeline name of ``hevopt problem compare --pipelines``."""


def pipeline_name(pipeline: Pipeline) -> str:
    """The name of a pipeline in :data:`PIPELINES`, else its ``repr``."""
    names = [n for n, p in PIPELINES.items() if p == pipeline]
    return names[0] if names else repr(pipeline)
