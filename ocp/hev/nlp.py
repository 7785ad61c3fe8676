# SPDX-License-Identifier: MIT
"""The HEV NLP of one relaxation, built from the generic transcription pieces.

Decision variables: SOC at the N+1 nodes (``s_0`` fixed, ``s_N`` in the problem's
terminal set ``|s_N - s_target| <= soc_tolerance``, :func:`hevopt.model.rules.
terminal_soc_interval`, never an equality the DP does not impose), engine torque
``T_e``, EM torque ``T_m`` and CVT ratio ``i`` per stage, and (smoothed relaxation
with ``alpha > 0``) one event slack per stage whose engine indicator can
change. Entries that nothing can move are constants
(:class:`~hevopt.ocp.nlp_blocks.FreeVariables`): ``T_e = 0`` where the engine is
off or cannot run, ``T_e = T_m = 0`` at rest, the ratio at its upper bound at rest
when ``beta = 0``. Rows that then depend on no variable are checked and dropped
(:class:`~hevopt.ocp.nlp_blocks.Rows`).

Constraints: the dynamics (scaled to amperes by ``3600 Q / dt``) and every model
margin as :mod:`hevopt.ocp.hev.symbolic_model` sorts it, bounds or rows; the braking rule
(friction zero in traction, engine off in braking, a sign row on ``T_in`` where the
class depends on the ratio). Engine-on-only margins:

* ``"fixed"``: on the schedule's on stages, in their plain form (bounds where they
  are bounds), ``T_e >= ENGINE_ON_MIN_TORQUE_NM``;
* ``"smooth"``: where the engine may run, plainly where the margin holds with the
  engine off (``T_e = 0``) at every ratio (the full-load curve), else as the product
  ``(T_e / T_ref) margin >= -delta`` (``T_ref = 100`` N m), void without torque; a
  ratio-bound margin that holds over the whole ratio range at a stage is left out.

Hard drivability limits of the problem (``ratio_rate_limit_1ps``,
``jerk_limit_mps3``): rows on the ratio column in :func:`assemble`, so every
relaxation has them; the jerk row is the stage jerk itself (the NLP has every
ratio), not the exact DP's sufficient per-stage bound.

Objective: fuel ``sigma mdot`` plus :func:`hevopt.model.rules.drivability_penalty_g`
per stage, with the event size an NLP slack ``t_k >= +-(sigma_k - sigma_k-1)``
(``|.|`` exactly at the optimum) where the indicator can change.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from hevopt import backend as bk
from hevopt.model import admissible, driveline, rules
from hevopt.model.ems import EMSProblem
from hevopt.ocp.hev.bounds import GUESS_KEYS, check_schedule, variable_bounds
from hevopt.ocp.hev.plan import StagePlan, stage_plan, variable_layout
from hevopt.ocp.hev.symbolic_model import (
    FRICTION_MARGIN,
    StageClasses,
    StageModel,
    engine_schedule_values,
    exogenous,
    holds_when_off,
    with_inertia,
)
from hevopt.ocp.hev.twins import RemoteSolver, RemoteTwin, claim, transcription_key
from hevopt.ocp.ipopt import IpoptOptions
from hevopt.ocp.layout import Layout
from hevopt.ocp.nlp_blocks import FreeVariables, Rows, SolverCache, clipped_start, solver_args

PRODUCT_TORQUE_REFERENCE_NM = 100.0
"""``T_ref`` of the product form ``(T_e / T_ref) margin >= -delta`` of engine-on margins."""


@dataclass(eq=False)
class HEVTranscription:
    """The HEV NLP for one relaxation, with its bounds, layouts and solvers.

    Attributes
    ----------
    problem : EMSProblem
    relaxation : str
        ``"smooth"`` or ``"fixed"``.
    schedule : numpy.ndarray or None
        The fixed engine schedule (0/1 per stage), ``None`` for ``"smooth"``.
    model : StageModel
        The model's stage on symbols and the kind of each margin.
    classes : StageClasses
        The class (traction or braking) the NLP imposes per stage.
    engine_free : numpy.ndarray of bool
        Stages where ``T_e`` is a decision variable.
    variables : FreeVariables
        Full blocks ``soc`` (N+1), ``engine_torque_Nm``, ``em_torque_Nm``, ``ratio``
        (N) and ``event_slack``, and which entries are free.
    constraints : Layout
        Row blocks kept in the NLP; ``row_stages[name]`` are their stages.
    parameters : Layout
        ``eps_Nm`` (smoothed relaxation) or empty.
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``casadi.nlpsol``.
    lbg, ubg : numpy.ndarray
    slack_stages : numpy.ndarray of int
    dropped_rows : dict
        Per row block, how many stage rows were constant (checked and dropped).
    build_time_s : float
    key : tuple
        What the NLP is a function of besides the problem
        (:func:`~hevopt.ocp.hev.twins.transcription_key`).
    twin : RemoteTwin or None
        A worker's copy of this NLP (:mod:`hevopt.ocp.hev.twins`): its derivatives
        are not built here and its solvers call the worker's.
    """

    problem: EMSProblem
    relaxation: str
    schedule: np.ndarray | None
    model: StageModel
    classes: StageClasses
    engine_free: np.ndarray
    variables: FreeVariables
    constraints: Layout
    row_stages: dict[str, np.ndarray]
    parameters: Layout
    nlp: dict[str, Any]
    lbg: np.ndarray
    ubg: np.ndarray
    slack_stages: np.ndarray
    dropped_rows: dict[str, int]
    build_time_s: float
    _functions: dict[str, ca.Function] = field(repr=False)
    key: tuple = field(default=(), repr=False)
    twin: RemoteTwin | None = field(default=None, repr=False)
    solvers: SolverCache = field(init=False, repr=False)

    def __post_init__(self):
        self.solvers = SolverCache(self.nlp, f"hev_{self.relaxation}", shared_derivatives=True)

    @property
    def n_stages(self) -> int:
        return self.problem.cycle.n_stages

    @property
    def n_variables(self) -> int:
        return int(self.variables.free.size)

    @property
    def n_constraints(self) -> int:
        return int(self.constraints.size)

    @property
    def lbx(self) -> np.ndarray:
        return self.variables.lbx

    @property
    def ubx(self) -> np.ndarray:
        return self.variables.ubx

    def unpack(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Named blocks (``soc``, torques, ``ratio``, ...) of an NLP vector.

        The vector is first moved into the variable bounds: Ipopt may end up to
        ``bound_relax_factor`` (1e-8 relative) outside a bound, and a bound here is a
        model margin, which the replay checks in the margin's own units (a ratio bound
        from a speed limit scales that slack by the shaft speed).
        """
        return self.variables.unpack(clipped_start(x, self.lbx, self.ubx))

    def parameter_vector(self, eps_Nm: float | None = None) -> np.ndarray:
        """The NLP parameter vector: ``eps`` for the smoothed relaxation, else empty."""
        if "eps_Nm" in self.parameters:
            if eps_Nm is None or not eps_Nm > 0:
                raise ValueError(f"the smoothed relaxation needs eps_Nm > 0, got {eps_Nm!r}")
            return self.parameters.pack({"eps_Nm": eps_Nm})
        return np.zeros(0)

    def initial_point(self, guess: Mapping[str, Any], eps_Nm: float | None = None) -> np.ndarray:
        """NLP start vector from a guess (``soc``, torques, ``ratio``), within the bounds.

        ``eps_Nm`` is the indicator width at which the event slacks start at the
        guess's indicator jumps.
        """
        x0 = self.variables.start({k: np.asarray(guess[k], dtype=float) for k in GUESS_KEYS})
        if "event_slack" in self.variables.layout:
            sigma = self.report(x0, eps_Nm if eps_Nm is not None else 1.0)["engine_indicator"]
            previous = np.concatenate([[float(self.problem.engine_on_initial)], sigma[:-1]])
            jump = rules.engine_event_size(previous, sigma)[self.slack_stages]
            x0 = self.variables.start({**self.unpack(x0), "event_slack": jump})
        return x0

    def derivatives(self) -> dict[str, ca.Function]:
        """``grad_f``, ``jac_g`` and ``hess_lag``, built once and shared by every solver.

        Empty with a :attr:`twin`: the worker holds them (a solver built here after
        all, :meth:`solver`'s fallback, builds them then).
        """
        if self.twin is not None:
            return {}
        return self.solvers.derivatives()

    def solver(self, options: IpoptOptions | None = None) -> ca.Function | RemoteSolver:
        """An Ipopt ``nlpsol`` for this NLP, cached per option set.

        With a :attr:`twin`, a :class:`~hevopt.ocp.hev.twins.RemoteSolver` that
        calls the worker's (the same iterate; built here if the worker cannot answer).
        """
        if self.twin is not None:
            local = functools.partial(self._local_solver, options)
            return RemoteSolver(self.twin, options, local, self.n_variables)
        return self.solvers.solver(options)

    def _local_solver(self, options: IpoptOptions | None) -> ca.Function:
        self.twin = None  # the worker failed once: every later solver is this process's
        return self.solvers.solver(options)

    def solver_args(self, x0: np.ndarray, eps_Nm: float | None = None, **warm) -> dict[str, Any]:
        """Solver inputs: start, bounds, parameters and optional ``lam_x0``/``lam_g0``."""
        return solver_args(
            x0, self.lbx, self.ubx, self.lbg, self.ubg, self.parameter_vector(eps_Nm), **warm
        )

    def constraint_values(self, x: np.ndarray, eps_Nm: float | None = None) -> np.ndarray:
        """The rows ``g`` at an NLP vector (compare with :attr:`lbg`, :attr:`ubg`)."""
        if "g" not in self._functions:  # built on first use: only checks need it
            nlp = self.nlp
            self._functions["g"] = ca.Function("hev_g", [nlp["x"], nlp["p"]], [nlp["g"]])
        g = self._functions["g"](np.asarray(x, dtype=float), self.parameter_vector(eps_Nm))
        return np.asarray(g, dtype=float).ravel()

    def report(self, x: np.ndarray, eps_Nm: float | None = None) -> dict[str, Any]:
        """Objective and its parts at an NLP vector, the indicator and the fuel per stage."""
        p = self.parameter_vector(eps_Nm)
        fuel_rate, sigma, fuel_g, events_g, rate_g = self._functions["report"](x, p)
        parts = {
            "fuel_g": float(fuel_g),
            "events_g": float(events_g),
            "ratio_rate_g": float(rate_g),
        }
        return {
            "objective": sum(parts.values()),
            "cost_parts": parts,
            "engine_indicator": np.asarray(sigma, dtype=float).ravel(),
            "fuel_rate_gps": np.asarray(fuel_rate, dtype=float).ravel(),
        }

    def describe(self) -> dict[str, Any]:
        """Sizes and build figures (for :attr:`hevopt.solution.Solution.settings`)."""
        return {
            "relaxation": self.relaxation,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
            "engine_free_stages": int(self.engine_free.sum()),
            "ratio_dependent_class_stages": int((~self.classes.decided).sum()),
            "dropped_constant_rows": dict(self.dropped_rows),
            "build_time_s": self.build_time_s,
        }


# ---------------------------------------------------------------- rows


class NLPSymbols(NamedTuple):
    """The symbolic pieces a transcription has built: variables, parameters, rows, fuel.

    ``sigma`` is the formulation's engine-on factor per stage, ``fuel_rate`` its
    stage fuel rates and ``rows`` the constraint rows built so far.
    """

    variables: FreeVariables
    parameters: Layout
    p: ca.SX
    sigma: Any
    fuel_rate: Any
    rows: Rows


def assemble(cls, plan: StagePlan, symbols: NLPSymbols, start: float):
    """The end every HEV transcription shares: events, objective J, rows, report.

    ``cls`` is :class:`HEVTranscription` or a subclass (the convexified NLP's);
    ``start`` the build's ``time.perf_counter()``.
    """
    problem, sigma, rows = plan.problem, symbols.sigma, symbols.rows
    blocks = symbols.variables.blocks
    event_size = _event_terms(problem, sigma, blocks, rows, plan.slack_stages, plan.use_slacks)
    _limit_rows(problem, blocks["ratio"], rows)
    objective, fuel_g, events_g, rate_g = _objective(
        problem, symbols.fuel_rate, event_size, blocks["ratio"]
    )
    constraints, row_stages, g, lbg, ubg, dropped = rows.build()
    x, p = symbols.variables.x, symbols.p
    outputs = [symbols.fuel_rate, sigma.T, fuel_g, events_g, rate_g]
    report = ca.Function("hev_report", [x, p], outputs)
    return cls(
        **{k: v for k, v in plan._asdict().items() if k != "use_slacks"},
        variables=symbols.variables,
        constraints=constraints,
        row_stages=row_stages,
        parameters=symbols.parameters,
        nlp={"x": x, "p": p, "f": objective, "g": g},
        lbg=lbg,
        ubg=ubg,
        dropped_rows=dropped,
        build_time_s=time.perf_counter() - start,
        _functions={"report": report},
    )


def _event_terms(problem, sigma, blocks, rows, slack_stages, use_slacks):
    """Event sizes per stage (slacks where the indicator can change) and their rows."""
    n = problem.cycle.n_stages
    previous = bk.previous(float(problem.engine_on_initial), sigma)
    jump = sigma - previous
    if not use_slacks:
        if problem.alpha_g == 0.0:  # no event penalty (the jumps may still be symbolic)
            return ca.SX.zeros(n, 1)
        return ca.SX(ca.DM(ca.evalf(rules.engine_event_size(previous, sigma))))
    slack = blocks["event_slack"]
    positions = np.arange(slack_stages.size)
    jump_j = jump[slack_stages.tolist()]
    rows.add("event_up", (slack - jump_j).T, slack_stages, 0.0, np.inf, positions)
    rows.add("event_down", (slack + jump_j).T, slack_stages, 0.0, np.inf, positions)
    rest = np.setdiff1d(np.arange(n), slack_stages)
    # event size per stage: the slack where the indicator can change, else the constant jump
    place = ca.DM(
        ca.Sparsity.triplet(n, slack_stages.size, slack_stages.tolist(), positions.tolist()), 1.0
    )
    constant = np.zeros(n)
    if rest.size:
        jumps = ca.evalf(rules.engine_event_size(previous[rest.tolist()], sigma[rest.tolist()]))
        constant[rest] = np.asarray(jumps, dtype=float).ravel()
    return ca.mtimes(place, slack) + ca.DM(constant)


def _limit_rows(problem, ratio, rows) -> None:
    """The hard drivability limits as rows, each scaled by its limit to ``[-1, 1]``.

    ``(i_k - i_k-1) / (dt L_rate)`` (linear) and the stage jerk of
    :func:`hevopt.model.driveline.stage_jerk_symbolic` over ``L_jerk``: the model's
    arithmetic on the ratio column, so the replay's margins are the same function.
    Scaling makes Ipopt's relative bound relaxation a relative error of the limit.
    """
    n, dt = problem.cycle.n_stages, problem.cycle.dt_s
    stages = np.arange(n)
    if problem.ratio_rate_limit_1ps is not None:
        previous = bk.previous(problem.ratio_previous, ratio)
        rate = rules.ratio_rate_1ps(previous, ratio, dt) / problem.ratio_rate_limit_1ps
        bound = driveline.ratio_rate_bound_1ps(1.0)  # the model's allowance, as in the DP
        rows.add("limit:ratio_rate", rate.T, stages, -bound, bound)
    if problem.jerk_limit_mps3 is not None:
        jerk = driveline.stage_jerk_symbolic(
            problem.vehicle,
            problem.cycle.stage_mean_speed_mps,
            ratio,
            problem.ratio_previous,
            dt,
        )
        rows.add("limit:jerk", (jerk / problem.jerk_limit_mps3).T, stages, -1.0, 1.0)


def _margin_rows(plan: StagePlan, margins, te, rows, ratio_range):
    """Every margin that is not a bound, with the braking rule and engine-on gating."""
    problem, model, classes, engine_free = plan.problem, plan.model, plan.classes, plan.engine_free
    n = problem.cycle.n_stages
    all_stages = np.arange(n)
    on_stages = np.flatnonzero(engine_free)
    exo = exogenous(problem)
    for name in model.margin_names:
        kind = model.kinds[name]
        margin = margins[model.row(name), :]
        if name == FRICTION_MARGIN:
            stages = np.flatnonzero(classes.moving)  # the class's interval, the model's
            lower, upper = admissible.friction_brake_range_Nm(classes.traction[stages])
            rows.add(name, margin, stages, lower, upper)
        elif not kind.engine_on:
            if kind.bound_of is None:
                rows.add(f"margin:{name}", margin, all_stages, 0.0, np.inf)
        elif plan.relaxation == "fixed":
            if kind.bound_of is None:
                rows.add(name, margin, on_stages, 0.0, np.inf)
        elif kind.bound_of == "ratio":
            low, high = model.bound_values(name, exo)
            implied = (low <= ratio_range[0]) & (high >= ratio_range[1])
            stages = on_stages[~implied[on_stages]]
            product = margin * (te.T / PRODUCT_TORQUE_REFERENCE_NM)
            rows.add(f"{name}:product", product, stages, 0.0, np.inf)
        elif kind.depends <= {"engine_torque_Nm", "ratio"} and bool(
            np.all(holds_when_off(problem, name, *ratio_range)[on_stages])
        ):
            rows.add(name, margin, on_stages, 0.0, np.inf)
        else:
            product = margin * (te.T / PRODUCT_TORQUE_REFERENCE_NM)
            rows.add(f"{name}:product", product, on_stages, 0.0, np.inf)


def _stage_rows(plan: StagePlan, blocks, sigma, rows, ratio_range):
    """The model over the stages: dynamics, braking rule and margin rows; the fuel rate."""
    problem, model = plan.problem, plan.model
    n = problem.cycle.n_stages
    soc, te, tm, ratio = (blocks[k] for k in GUESS_KEYS)
    states = ca.horzcat(soc[:-1], te, tm, ratio)  # N x 4
    if with_inertia(problem):  # the previous ratio drives the model's inertia torque
        states = ca.horzcat(states, bk.previous(problem.ratio_previous, ratio))
    states = states.T
    soc_next, fuel_rate, t_in, margins = model.function.map(n)(
        states, soc[1:].T, ca.DM(exogenous(problem)), sigma.T
    )
    dynamics_and_braking_rows(plan, soc, soc_next, t_in, rows)
    _margin_rows(plan, margins, te, rows, ratio_range)
    return fuel_rate


def dynamics_and_braking_rows(plan: StagePlan, soc, soc_next, t_in, rows: Rows) -> None:
    """The SOC dynamics rows (scaled to amperes) and the braking rule's sign rows.

    ``soc_next`` is the model's next SOC per stage and ``t_in`` its CVT input torque;
    the braking rule needs a row only where the stage's class depends on the ratio.
    """
    problem, classes = plan.problem, plan.classes
    n, dt = problem.cycle.n_stages, problem.cycle.dt_s
    defect_scale = 3600.0 * problem.vehicle.battery.capacity_Ah / dt  # SOC -> ampere
    rows.add("defect:soc", (soc[1:].T - soc_next) * defect_scale, np.arange(n), 0.0, 0.0)
    undecided = np.flatnonzero(~classes.decided & classes.moving)
    sign = np.where(classes.traction[undecided], 1.0, -1.0)
    braking = t_in[:, undecided.tolist()] * ca.DM(sign).T
    # |T_in| >= the model's margin: within Ipopt's tolerance the answer is in one class
    margin = admissible.SOLVER_CLASS_MARGIN_NM
    rows.add("braking_rule", braking, undecided, margin, np.inf, np.arange(undecided.size))


def _objective(problem, fuel_rate, event_size, ratio):
    """Fuel plus the model's drivability penalty per stage; also each part."""
    dt = problem.cycle.dt_s
    previous_ratio = bk.previous(problem.ratio_previous, ratio)
    rate = rules.ratio_rate_1ps(previous_ratio, ratio, dt)
    alpha, beta = problem.alpha_g, problem.beta_g_s2
    fuel_g = ca.sum2(fuel_rate) * dt
    events_g = ca.sum1(rules.drivability_penalty_g(alpha, 0.0, event_size, rate))
    rate_g = ca.sum1(rules.drivability_penalty_g(0.0, beta, event_size, rate))
    penalty = ca.sum1(rules.drivability_penalty_g(alpha, beta, event_size, rate))
    return fuel_g + penalty, fuel_g, events_g, rate_g


def transcribe(
    problem: EMSProblem,
    relaxation: str = "smooth",
    schedule: Sequence[float] | None = None,
    start_ratio: Sequence[float] | None = None,
) -> HEVTranscription:
    """Build the NLP of ``problem`` for one relaxation (see the module docstring).

    Parameters
    ----------
    problem : EMSProblem
    relaxation : {"smooth", "fixed"}
    schedule : array_like of 0/1, optional
        Engine on/off per stage; required for ``"fixed"``.
    start_ratio : array_like, optional
        The starting point's ratio: it decides the class of the stages whose class
        depends on the ratio (default: the heuristic start's).

    Raises
    ------
    ValueError
        For an unknown relaxation, a missing or malformed schedule, a schedule that
        runs the engine where it cannot run (named stage), or a stage that no control
        can make feasible.
    """
    start = time.perf_counter()
    if relaxation not in ("smooth", "fixed"):
        raise ValueError(f"transcribe: relaxation must be 'smooth' or 'fixed', got {relaxation!r}")
    if relaxation == "fixed":  # at the door: before anything reads it
        schedule = engine_schedule_values(problem, schedule, "transcribe")
    if start_ratio is None:
        from hevopt.ocp.hev.start import heuristic_start

        start_ratio = heuristic_start(problem)["ratio"]
    cycle = problem.cycle
    classes = StageClasses.of(problem, start_ratio, schedule if relaxation == "fixed" else None)
    if relaxation == "fixed":
        sched = check_schedule(problem, schedule, classes)
        plan = stage_plan(problem, relaxation, classes, sched == 1, sched)
    else:
        plan = stage_plan(problem, relaxation, classes, classes.engine_reachable.copy())
    layout = variable_layout(plan)
    lower, upper = variable_bounds(plan, relaxation == "fixed")
    variables = FreeVariables(layout, layout.pack(lower), layout.pack(upper))
    te = variables.blocks["engine_torque_Nm"]
    parameters = Layout("parameters")
    if relaxation == "smooth":
        parameters.add("eps_Nm", 1)
    p = ca.SX.sym("p", parameters.size)
    if relaxation == "smooth":  # engine-on factor: tanh(T_e / eps) where the engine may run
        sigma = ca.tanh(te / p[0]) * ca.DM(plan.engine_free.astype(float))
    else:
        sigma = ca.SX(ca.DM(plan.schedule))
    rows = Rows(lambda k: f"transcribe: stage {k} (t = {cycle.time_s[k]:g} s)")
    ratio_range = (lower["ratio"], upper["ratio"])
    fuel_rate = _stage_rows(plan, variables.blocks, sigma, rows, ratio_range)
    symbols = NLPSymbols(variables, parameters, p, sigma, fuel_rate, rows)
    tr = assemble(HEVTranscription, plan, symbols, start)
    tr.key = transcription_key(relaxation, plan.schedule, classes)
    tr.twin = claim(problem, tr.key, tr.build_time_s)  # a worker's copy built ahead, if any
    return tr
