# SPDX-License-Identifier: MIT
"""The HEV NLP with the engine-on decision outer-convexified: a multiplier sigma in [0, 1].

Partial outer convexification (Sager's method) writes the stage as the convex
combination of its two modes, engine on and engine off, with a multiplier
``sigma_k`` per stage (a decision variable, ``0`` where the engine cannot run).
The rule is the generic one of :mod:`hevopt.ocp.relaxations.mi_relax`
(:func:`~hevopt.ocp.relaxations.mi_relax.stage_in_control`, the stage written in a
declared binary control, relaxed to its hull); this module gives the HEV's
declarations (:func:`engine_declaration`) and its own stage function:

* the control scales the engine torque: ``T_e`` is the torque of the engine-on
  mode; the torque the engine applies to the shaft is ``sigma T_e`` (the off mode
  applies none), and the model's stage is evaluated with the applied torque for
  the dynamics, the braking rule and every margin that binds whatever the engine does;
* the fuel is the on mode's, weighted: ``sigma mdot(T_e, omega)`` (the model's own
  engine-on factor, affine in the control);
* the control gates the model's engine-on margins: those of the on mode,
  ``sigma m(T_e, i) >= 0`` (void with the engine off).

What the HEV's transcription adds, as it does for every relaxation: the on-mode
margins that are bounds on ``T_e`` are bounds on the on mode's torque (not gated
rows); ``T_e`` keeps the running floor
:func:`~hevopt.model.margins.engine_running_torque_min_Nm` (where the on-mode
torque set starts, the lower edge of a bench map) and is capped by the largest
full-load torque over the engine's speed range (which every binary answer meets,
so the relaxation stays a relaxation); the friction margin is held to the stage's
class; events are ``|sigma_k - sigma_k-1|``, by slacks, as in the smoothed relaxation.

With ``sigma`` binary this is exactly the model; with ``sigma`` fractional it is
its convexification in the mode, the relaxation whose integrality gap the
combinatorial integral approximation (:mod:`hevopt.ocp.relaxations.rounding`) controls.

``"complementarity"`` adds the Scholtes rows ``sigma_k (1 - sigma_k) <= t`` (``t``
a parameter): ``sigma (1 - sigma) = 0`` is the complementarity form of
``sigma in {0, 1}``; its relaxation by ``t > 0`` keeps the constraint
qualifications, and a homotopy ``t -> 0`` drives ``sigma`` to a binary value.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from hevopt.model import admissible, rules
from hevopt.model.ems import EMSProblem
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.ocp.hev.bounds import GUESS_KEYS, variable_bounds
from hevopt.ocp.hev.nlp import HEVTranscription, NLPSymbols, assemble, dynamics_and_braking_rows
from hevopt.ocp.hev.plan import StagePlan, stage_plan, variable_layout
from hevopt.ocp.hev.symbolic_model import (
    FRICTION_MARGIN,
    StageClasses,
    exogenous,
)
from hevopt.ocp.layout import Layout
from hevopt.ocp.nlp_blocks import FreeVariables, Rows
from hevopt.ocp.relaxations.mi_relax import (
    PartialConvexification,
    applied_inputs,
    scholtes_excess,
    stage_in_control,
)
from hevopt.ocp.relaxations.rounding import ENGINE_CONTROL, scheduled_torques
from hevopt.problem import StageOutput

POC_RELAXATIONS = ("poc", "complementarity")
"""Relaxations built here: the convexified stage, and the same with Scholtes rows."""

MULTIPLIER_KEY = ENGINE_CONTROL
"""Name of the multiplier block ``sigma`` among the NLP variables: the engine-on control's."""


ENGINE_SCALED = ("engine_torque_Nm",)
"""The inputs the engine on/off control multiplies: the engine applies ``sigma T_e``."""

_ENGINE = PartialConvexification(MULTIPLIER_KEY, scaled=ENGINE_SCALED)
"""The scaling part of :func:`engine_declaration` (what needs no stage model)."""


class ConvexifiedTranscription(HEVTranscription):
    """:class:`~hevopt.ocp.hev.nlp.HEVTranscription` of the convexified stage.

    The parameter is the Scholtes ``t`` (``"complementarity"``) or none (``"poc"``);
    the starting point also sets the multiplier.
    """

    def parameter_vector(self, eps_Nm: float | None = None) -> np.ndarray:
        """``[t]`` for ``"complementarity"`` (``eps_Nm`` carries ``t``), else empty."""
        if "scholtes_t" in self.parameters:
            if eps_Nm is None or not eps_Nm >= 0:
                raise ValueError(f"the complementarity relaxation needs t >= 0, got {eps_Nm!r}")
            return self.parameters.pack({"scholtes_t": eps_Nm})
        return np.zeros(0)

    def initial_point(self, guess: Mapping[str, Any], eps_Nm: float | None = None) -> np.ndarray:
        """Start from a guess: ``sigma`` from ``guess["engine_on"]`` or the guess's torque."""
        te = np.asarray(guess["engine_torque_Nm"], dtype=float)
        on = guess.get(MULTIPLIER_KEY)
        sigma = np.asarray(rules.engine_on(te), dtype=float) if on is None else np.asarray(on)
        sigma = np.where(self.engine_free, np.clip(sigma, 0.0, 1.0), 0.0)
        values = {k: np.asarray(guess[k], dtype=float) for k in GUESS_KEYS}
        # the on mode's torque where the guess has the engine off: its running floor
        values["engine_torque_Nm"] = np.maximum(te / np.maximum(sigma, 1e-3) * (te > 0), 0.0)
        values[MULTIPLIER_KEY] = sigma
        if "event_slack" in self.variables.layout:
            previous = np.concatenate([[float(self.problem.engine_on_initial)], sigma[:-1]])
            values["event_slack"] = rules.engine_event_size(previous, sigma)[self.slack_stages]
        return self.variables.start(values)


def _bounds(plan: StagePlan):
    """Variable bounds: the model's plain ones, the on mode's floor, sigma in [0, 1]."""
    problem, model, engine_free = plan.problem, plan.model, plan.engine_free
    lower, upper = variable_bounds(plan, False)
    exo = exogenous(problem)
    free = np.flatnonzero(engine_free)
    for name, kind in model.kinds.items():  # engine-on bounds on T_e hold for the on mode
        if kind.engine_on and kind.bound_of == "engine_torque_Nm":
            low, high = model.bound_values(name, exo)
            lower["engine_torque_Nm"][free] = np.maximum(lower["engine_torque_Nm"][free], low[free])
            upper["engine_torque_Nm"][free] = np.minimum(
                upper["engine_torque_Nm"][free], high[free]
            )
    lower["engine_torque_Nm"][free] = np.maximum(
        lower["engine_torque_Nm"][free], engine_running_torque_min_Nm(problem.vehicle)
    )
    # a cap on the on mode's torque: its full-load margin is gated by sigma, and with
    # sigma -> 0 an unbounded T_e would reach the fuel map's extrapolation (negative
    # fuel: a relaxation unbounded below, seen on WLTC)
    engine = problem.vehicle.engine
    speeds = np.linspace(engine.min_speed_radps, engine.max_speed_radps, 201)
    cap = float(np.max(np.asarray(engine.max_torque_Nm(speeds), dtype=float)))
    upper["engine_torque_Nm"][free] = np.minimum(upper["engine_torque_Nm"][free], cap)
    # the on mode's torque is free only where it can matter
    upper["engine_torque_Nm"] = np.maximum(upper["engine_torque_Nm"], lower["engine_torque_Nm"])
    lower[MULTIPLIER_KEY] = np.zeros(problem.cycle.n_stages)
    upper[MULTIPLIER_KEY] = engine_free.astype(float)
    return lower, upper


def engine_declaration(model) -> PartialConvexification:
    """The HEV's declarations of its engine on/off control (:mod:`.mi_relax`).

    The control multiplies the engine torque (the shaft sees ``sigma T_e``) and
    gates the model's engine-on margins (``model``: the :class:`StageModel`, whose
    tags say which those are); the model's fuel is ``on mdot`` with ``on`` its
    engine-on factor, affine in the control.
    """
    gated = tuple(n for n in model.margin_names if model.kinds[n].engine_on)
    return PartialConvexification(MULTIPLIER_KEY, scaled=ENGINE_SCALED, gated=gated)


def _stage_rows(plan: StagePlan, blocks, rows):
    """The stage in the engine control (:func:`.mi_relax.stage_in_control`) as rows; the fuel.

    Rows of its plain margins (friction by the stage's class), of its gated ones
    (those that are not bounds on the on mode's ``T_e``), the dynamics and the
    braking rule.
    """
    problem, model, classes = plan.problem, plan.model, plan.classes
    n = problem.cycle.n_stages
    soc, te, tm, ratio = (blocks[k] for k in GUESS_KEYS)
    sigma = blocks[MULTIPLIER_KEY]
    exo = ca.DM(exogenous(problem))
    mapped = model.function.map(n)

    def evaluate(inputs, on):
        x = ca.vertcat(*(inputs[k] for k in GUESS_KEYS))
        soc_next, fuel_rate, t_in, margins = mapped(x, soc[1:].T, exo, on)
        rows_of = {name: margins[model.row(name), :] for name in model.margin_names}
        return StageOutput({"soc": soc_next}, fuel_rate, rows_of, outputs={"t_in": t_in})

    inputs = {"soc": soc[:-1].T, "engine_torque_Nm": te.T, "em_torque_Nm": tm.T, "ratio": ratio.T}
    stage = stage_in_control(evaluate, inputs, sigma.T, engine_declaration(model))
    dynamics_and_braking_rows(plan, soc, stage.next_state["soc"], stage.outputs["t_in"], rows)
    on_stages = np.flatnonzero(plan.engine_free)
    for name in model.margin_names:
        kind, margin = model.kinds[name], stage.margins[name]
        if name == FRICTION_MARGIN:
            stages = np.flatnonzero(classes.moving)  # the class's interval, the model's
            lower, upper = admissible.friction_brake_range_Nm(classes.traction[stages])
            rows.add(name, margin, stages, lower, upper)
        elif not kind.engine_on:
            if kind.bound_of is None:
                rows.add(f"margin:{name}", margin, np.arange(n), 0.0, np.inf)
        elif kind.bound_of != "engine_torque_Nm":  # those are bounds on the on mode's T_e
            rows.add(f"{name}:product", margin, on_stages, 0.0, np.inf)
    return stage.cost


def transcribe_convexified(
    problem: EMSProblem, relaxation: str = "poc", start_ratio=None
) -> ConvexifiedTranscription:
    """Build the outer-convexified NLP (``"poc"``) or its Scholtes form (``"complementarity"``).

    Parameters
    ----------
    problem : EMSProblem
    relaxation : {"poc", "complementarity"}
    start_ratio : array_like, optional
        Decides the class of the stages whose class depends on the ratio (default:
        the heuristic start's), as in :func:`hevopt.ocp.hev.nlp.transcribe`.
    """
    start = time.perf_counter()
    if relaxation not in POC_RELAXATIONS:
        raise ValueError(f"relaxation must be one of {POC_RELAXATIONS}, got {relaxation!r}")
    if start_ratio is None:
        from hevopt.ocp.hev.start import heuristic_start

        start_ratio = heuristic_start(problem)["ratio"]
    cycle = problem.cycle
    classes = StageClasses.of(problem, start_ratio)
    plan = stage_plan(problem, relaxation, classes, classes.engine_reachable.copy())
    engine_free = plan.engine_free
    layout = variable_layout(plan, MULTIPLIER_KEY)
    lower, upper = _bounds(plan)
    variables = FreeVariables(layout, layout.pack(lower), layout.pack(upper))
    blocks = variables.blocks
    parameters = Layout("parameters")
    if relaxation == "complementarity":
        parameters.add("scholtes_t", 1)
    p = ca.SX.sym("p", parameters.size)
    rows = Rows(lambda k: f"transcribe: stage {k} (t = {cycle.time_s[k]:g} s)")
    fuel_rate = _stage_rows(plan, blocks, rows)
    sigma = blocks[MULTIPLIER_KEY]
    free = np.flatnonzero(engine_free)
    if relaxation == "complementarity" and free.size:
        # negated (rows >= 0 here), which leaves every value and derivative bit for bit
        scholtes = (-scholtes_excess(sigma, p[0])).T
        rows.add("scholtes", scholtes, free, 0.0, np.inf)
    symbols = NLPSymbols(variables, parameters, p, sigma, fuel_rate, rows)
    return assemble(ConvexifiedTranscription, plan, symbols, start)


def applied_torques(
    values: Mapping[str, np.ndarray], schedule: np.ndarray, floor_Nm: float
) -> dict:
    """Torques of a binary schedule from a convexified answer, keeping the torque balance.

    On stages: the on mode's ``T_e`` and the EM's ``T_m`` less the torque the
    multiplier withheld, ``(1 - sigma) T_e``; off stages: the EM also takes the
    applied ``sigma T_e``. ``floor_Nm`` is the model's least running torque.
    """
    te = np.asarray(values["engine_torque_Nm"], dtype=float)
    sigma = np.asarray(values[MULTIPLIER_KEY], dtype=float)
    applied = applied_inputs({"engine_torque_Nm": te}, sigma, _ENGINE)["engine_torque_Nm"]
    return scheduled_torques(values, np.asarray(schedule) > 0.5, applied, floor_Nm)
