# SPDX-License-Identifier: MIT
"""What the HEV NLP asks the model: one stage on symbols, its margins, the braking rule.

Nothing here re-derives a limit from vehicle parameters. The model
(:func:`hevopt.model.powertrain.powertrain_stage`, the stage the DP evaluates for
its split factor, here for engine and EM torques) is evaluated once on symbols for
one stage, and every margin it returns is sorted by what it depends on
(:class:`StageModel`, :func:`hevopt.ocp.nlp_blocks.affine_bound`):

* a margin affine in a single decision variable, with a coefficient that depends
  only on the cycle data, is a *bound* on that variable (per stage: ``T_e >= 0``,
  ``|T_m| <= T_peak``, the CVT ratio range, the EM speed limit as a ratio bound);
  margins of the next state are evaluated at the next SOC node (under the dynamics
  constraint they are equal), so the SOC window becomes node bounds;
* every other margin is an inequality row.

Which margins bind only while the engine runs is the model's tag
(``StageResult.margin_set()``, :data:`hevopt.model.components.ENGINE_ON_MARGINS`
for a model without tags); how the NLP gates them is the relaxation's business
(:mod:`hevopt.ocp.hev.nlp`). A margin added to a component reaches the NLP with no
edit here.

Where the model's result cannot be expressed at the next SOC node (a model whose
expressions CasADi cannot substitute in), margins of the next state stay rows on
the stage expression: equivalent, with more rows.

The braking rule (:func:`hevopt.model.rules.is_traction`, on the CVT input torque
``T_in``) depends on the CVT ratio, a decision variable. The NLP does not relax it:
each stage gets one class (:class:`StageClasses`). Where the model's rule gives the
same answer at every ratio of a dense grid over the ratio range, that is the class;
on the other stages (on UDDS, 90 of 1369) the class is the rule at the starting
point's ratio, and a row on the sign of ``T_in`` keeps the NLP's ratio where the
class holds, so the answer's replay classifies every stage as the NLP did.
Traction: ``T_e + T_m = T_in`` (no friction), the engine may run. Braking: engine
off, ``T_e + T_m - T_in >= 0`` (friction takes the rest), as
:func:`hevopt.model.powertrain.split_torques` states it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hevopt.model import admissible, rules
from hevopt.model.components import ENGINE_ON_MARGINS
from hevopt.model.ems import EMSProblem
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.model.powertrain import input_shaft_demand, powertrain_stage
from hevopt.model.rules import ENGINE_ON_MIN_TORQUE_NM  # noqa: F401 (re-exported)
from hevopt.ocp.nlp_blocks import affine_bound

STAGE_VARIABLES = ("soc", "engine_torque_Nm", "em_torque_Nm", "ratio", "soc_next")
"""Symbols of one stage: SOC at its start, the three controls, SOC at its end (node k+1)."""

FRICTION_MARGIN = "friction_brake"
"""The model's margin ``T_e + T_m - T_in``: zero in traction, >= 0 in braking."""

RATIO_GRID_POINTS = 201
"""Ratios at which the braking rule and the engine-on margins are checked per stage."""


@dataclass(frozen=True)
class MarginKind:
    """How one model margin enters the NLP.

    Attributes
    ----------
    name : str
    engine_on : bool
        Binds only where the engine is on.
    depends : frozenset of str
        The :data:`STAGE_VARIABLES` it depends on.
    bound_of : str or None
        The variable it bounds, when it is affine in that variable alone with a
        coefficient set by the cycle data; ``None`` for an inequality row.
    """

    name: str
    engine_on: bool
    depends: frozenset
    bound_of: str | None


@dataclass(eq=False)
class StageModel:
    """One stage of the model on SX symbols and the kind of each of its margins.

    ``function(x, s1, w, on) -> (soc_next, fuel_rate_gps, input_torque_Nm, margins)``
    with ``x = (soc, T_e, T_m, i)`` (and ``i_k-1`` fifth with the inertia on,
    :func:`with_inertia`), ``s1`` the next SOC node, ``w = (v, a)`` and ``on`` the
    engine-on factor multiplying the fuel rate.
    """

    function: ca.Function
    margin_names: list[str]
    kinds: dict[str, MarginKind]
    _affine: dict[str, ca.Function] = field(repr=False)

    def row(self, name: str) -> int:
        """Position of margin ``name`` in the ``margins`` output."""
        return self.margin_names.index(name)

    def affine_values(self, name: str, exo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per stage ``(c, o)`` of a bound-type margin ``c v + o`` (``v`` its variable)."""
        values = self._affine[name].map(exo.shape[1])(exo)
        return tuple(np.asarray(v, dtype=float).ravel() for v in values)

    def bound_values(self, name: str, exo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per stage ``(lower, upper)`` the bound-type margin ``name`` puts on its variable.

        The margin is ``c v + o >= 0``: ``v >= -o / c`` for ``c > 0``, ``v <= -o / c``
        for ``c < 0``; with ``c = 0`` it is the constant ``o`` (``-inf``/``+inf`` when
        it holds, ``nan`` in both when it cannot, for the caller to report).
        """
        coefficient, offset = self.affine_values(name, exo)
        n = coefficient.size
        lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = -offset / coefficient
        lower = np.where(coefficient > 0, limit, lower)
        upper = np.where(coefficient < 0, limit, upper)
        broken = (coefficient == 0) & ~(offset >= 0)
        return np.where(broken, np.nan, lower), np.where(broken, np.nan, upper)


def with_inertia(problem: EMSProblem) -> bool:
    """Whether the stage has the previous ratio as a fifth symbol (inertia on)."""
    return getattr(problem.vehicle, "inertia", "off") == "on"


def _margin_expressions(problem: EMSProblem, x, w, on):
    """The model's stage for engine and EM torques on MX symbols, and its margins.

    With the inertia on, ``x[4]`` is the previous ratio ``i_k-1``: the model's
    inertia torque (:func:`~hevopt.model.powertrain.input_shaft_demand` with
    ``ratio_previous``) is then part of the shaft demand, as in the replay.
    """
    vehicle, dt = problem.vehicle, problem.cycle.dt_s
    if with_inertia(problem):
        demand = input_shaft_demand(vehicle, w[0], w[1], x[3], ratio_previous=x[4], dt_s=dt)
    else:
        demand = input_shaft_demand(vehicle, w[0], w[1], x[3])
    result = powertrain_stage(vehicle, demand, x[1], x[2], x[0], dt, engine_on=on)
    return result, demand, dict(result.margins)


def _engine_on_only(result, name: str) -> bool:
    """The model's tag: does margin ``name`` bind only while the engine runs?"""
    describe = getattr(result, "margin_set", None)
    if describe is None:
        return name in ENGINE_ON_MARGINS
    return bool(describe()[name].engine_on_only)


def stage_model(problem: EMSProblem) -> StageModel:
    """Evaluate one stage of the model on symbols and sort its margins (module docstring)."""
    n_x = 5 if with_inertia(problem) else 4  # (soc, T_e, T_m, i[, i_k-1])
    x, s1, w, on = ca.MX.sym("x", n_x), ca.MX.sym("s1"), ca.MX.sym("w", 2), ca.MX.sym("on")
    result, demand, margins = _margin_expressions(problem, x, w, on)
    names = list(margins)
    column = ca.vertcat(*[ca.MX(margins[n]) for n in names])
    try:  # margins of the next state, evaluated at the next node
        column = ca.graph_substitute(column, [ca.MX(result.soc_next)], [s1])
    except (RuntimeError, NotImplementedError):
        pass  # kept as rows on the stage expression: equivalent, with more rows
    mx = ca.Function(
        "hev_stage",
        [x, s1, w, on],
        [result.soc_next, result.fuel_rate_gps, demand.input_torque_Nm, column],
        ["x", "s1", "w", "on"],
        ["soc_next", "fuel_rate_gps", "input_torque_Nm", "margins"],
    )
    function = mx.expand()
    xs, s1s, ws, ons = function.sx_in()
    outputs = function(xs, s1s, ws, ons)
    symbols = dict(zip(STAGE_VARIABLES, [xs[0], xs[1], xs[2], xs[3], s1s], strict=True))
    # the previous ratio is another stage's variable: a margin that has it is a row
    previous = xs[4] if n_x == 5 else None
    others = ons if previous is None else ca.vertcat(ons, previous)
    kinds, affine = {}, {}
    for j, name in enumerate(names):
        m = outputs[3][j]
        depends = frozenset(v for v, s in symbols.items() if ca.depends_on(m, s))
        if previous is not None and ca.depends_on(m, previous):
            depends = depends | {"ratio_previous"}
        found = affine_bound(m, symbols, ws, others=others)
        if found is not None:
            affine[name] = found[1]
        bound_of = None if found is None else found[0]
        kinds[name] = MarginKind(name, _engine_on_only(result, name), depends, bound_of)
    return StageModel(function=function, margin_names=names, kinds=kinds, _affine=affine)


def exogenous(problem: EMSProblem) -> np.ndarray:
    """The cycle data of every stage, ``(2, N)``: mean speed and acceleration."""
    cycle = problem.cycle
    return np.vstack([cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2]).astype(float)


# ---------------------------------------------------------------- stage classes


def _numbers(given, must: str) -> np.ndarray:
    """``given`` as floats, or a ValueError ``must`` + what it is instead (one line)."""
    if isinstance(given, str | bytes):
        raise ValueError(f"{must}, got a string")
    try:
        return np.asarray(given, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{must}; it holds a value that is not a number") from None


def start_ratio_values(problem: EMSProblem, start_ratio, where: str) -> np.ndarray:
    """A starting point's CVT ratio per stage as ``(N,)`` floats, refused at the door.

    Raises
    ------
    ValueError
        In one line: not numbers, not one value per stage (expected and given
        length), or a value that is not finite or not positive (its stage).
    """
    n = problem.cycle.n_stages
    expected = f"{n} ratios, one per stage"
    values = _numbers(start_ratio, f"{where}: the start ratio must be {expected}")
    if values.ndim != 1 or values.size != n:
        raise ValueError(f"{where}: the start ratio must be {expected}, got shape {values.shape}")
    bad = np.flatnonzero(~(np.isfinite(values) & (values > 0.0)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"{where}: the start ratio is {values[k]:g} at stage {k} "
            f"(t = {problem.cycle.time_s[k]:g} s); a ratio is a finite positive number"
        )
    return values


def engine_schedule_values(problem: EMSProblem, schedule, where: str) -> np.ndarray:
    """An engine schedule (on/off per stage) as ``(N,)`` floats 0/1, refused at the door.

    Parameters
    ----------
    problem : EMSProblem
    schedule : array_like
        One value per stage of ``problem.cycle``: 0 (engine off) or 1 (on).
    where : str
        The caller, first word of the message.

    Raises
    ------
    ValueError
        In one line: not numbers, not one value per stage (expected and given
        length), or a value other than 0 and 1 (the first such stage, its time and
        value, and how many).
    """
    n = problem.cycle.n_stages
    expected = f"{n} values 0 (engine off) or 1 (on), one per stage"
    if schedule is None:
        raise ValueError(f"{where}: the engine schedule is missing; expected {expected}")
    values = _numbers(schedule, f"{where}: the engine schedule must be {expected}")
    if values.size != n or (values.ndim > 1 and max(values.shape) != n):
        shape = "one value" if values.ndim == 0 else f"{values.size} values"
        raise ValueError(f"{where}: the engine schedule must be {expected}, got {shape}")
    values = values.ravel()
    bad = np.flatnonzero((values != 0) & (values != 1))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"{where}: the engine schedule is {values[k]:g} at stage {k} "
            f"(t = {problem.cycle.time_s[k]:g} s); allowed values 0 (engine off) and 1 (on) "
            f"({bad.size} such stage(s))"
        )
    return values


@dataclass(frozen=True)
class StageClasses:
    """What the model's rules decide about each stage (numpy, length N).

    Attributes
    ----------
    at_rest : numpy.ndarray of bool
        Standstill with ``T_in = 0`` at every ratio: ``T_e = T_m = 0`` whatever the
        split (so the torque balance holds identically).
    traction : numpy.ndarray of bool
        The class the NLP imposes: :func:`hevopt.model.rules.is_traction` of ``T_in``.
    decided : numpy.ndarray of bool
        The rule gives the same class at every ratio of the grid; elsewhere the class
        is the rule at the starting ratio, kept by a row on the sign of ``T_in``.
    engine_reachable : numpy.ndarray of bool
        Some ratio of the grid, or the starting ratio, is in traction and meets every
        engine-on margin with the engine running at its least torque
        (:func:`~hevopt.model.margins.engine_running_torque_min_Nm`).
    """

    at_rest: np.ndarray
    traction: np.ndarray
    decided: np.ndarray
    engine_reachable: np.ndarray

    @property
    def moving(self) -> np.ndarray:
        return ~self.at_rest

    @classmethod
    def of(cls, problem: EMSProblem, start_ratio=None, schedule=None) -> StageClasses:
        """Classify the stages of ``problem``.

        Parameters
        ----------
        problem : EMSProblem
        start_ratio : array_like, optional
            The starting point's ratio per stage; decides the class of stages whose
            class depends on the ratio (default: ``ratio_max``).
        schedule : array_like of 0/1, optional
            A fixed engine schedule: its on stages are traction where the ratio can
            make them so.

        Raises
        ------
        ValueError
            For a malformed schedule (:func:`engine_schedule_values`) or start
            ratio (:func:`start_ratio_values`).
        """
        vehicle, cycle = problem.vehicle, problem.cycle
        grid = ratio_grid(problem)
        rule = grid.traction
        decided = rule.all(axis=1) | ~rule.any(axis=1)
        at_rest = ~grid.moving & grid.no_input_torque
        n = cycle.n_stages
        if start_ratio is None:
            ratio = np.full(n, vehicle.cvt.ratio_max)
        else:
            ratio = start_ratio_values(problem, start_ratio, "stage classes")
        at_start = input_shaft_demand(
            vehicle, cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2, ratio
        )
        traction = np.where(
            decided, rule[:, 0], np.asarray(rules.is_traction(at_start.input_torque_Nm), bool)
        )
        if schedule is not None:
            on = engine_schedule_values(problem, schedule, "stage classes") == 1
            traction = traction | (~decided & on)
        # the engine may run only where the model's admissible set lets it (traction)
        runs_at_start = _engine_runs(problem, at_start) & admissible.engine_may_run(
            rules.is_traction(at_start.input_torque_Nm)
        )
        somewhere = (admissible.engine_may_run(rule) & grid.engine_runs).any(axis=1)
        reachable = grid.moving & (somewhere | runs_at_start) & admissible.engine_may_run(traction)
        return cls(at_rest=at_rest, traction=traction, decided=decided, engine_reachable=reachable)


@dataclass(frozen=True, eq=False)
class RatioGrid:
    """The model at every stage and every ratio of a dense grid (numpy, ``(N, R)``).

    Attributes
    ----------
    ratios : numpy.ndarray
        ``R`` ratios spanning the CVT range.
    no_input_torque : numpy.ndarray of bool
        Per stage, ``T_in = 0`` at every ratio.
    traction : numpy.ndarray of bool
        :func:`hevopt.model.rules.is_traction` of ``T_in``.
    moving : numpy.ndarray of bool
        Per stage, the model's ``moving`` flag.
    engine_runs : numpy.ndarray of bool
        Every engine-on margin holds with the engine at its least running torque.
    engine_off_holds : dict
        Engine-on margin name -> does it hold with ``T_e = 0`` (EM supplying ``T_in``)?
    """

    ratios: np.ndarray
    no_input_torque: np.ndarray
    traction: np.ndarray
    moving: np.ndarray
    engine_runs: np.ndarray
    engine_off_holds: dict


_GRIDS: dict[int, tuple[EMSProblem, RatioGrid]] = {}


def _engine_runs(problem: EMSProblem, demand) -> np.ndarray:
    """Where every engine-on margin holds with the engine at its least running torque.

    The least running torque is the model's (:func:`~hevopt.model.margins.
    engine_running_torque_min_Nm`): with a bench map that starts above zero torque,
    no engine runs below the map, and a stage is reachable only where it can run there.
    """
    floor = engine_running_torque_min_Nm(problem.vehicle)
    t_in = np.asarray(demand.input_torque_Nm, dtype=float)
    dt, soc = problem.cycle.dt_s, problem.soc_initial
    running = powertrain_stage(problem.vehicle, demand, floor, t_in - floor, soc, dt, 1.0)
    runs = np.ones(t_in.shape, dtype=bool)
    for name in running.margins:
        if _engine_on_only(running, name):
            runs &= np.broadcast_to(np.asarray(running.margins[name], dtype=float), t_in.shape) >= 0
    return runs


def ratio_grid(problem: EMSProblem) -> RatioGrid:
    """The :class:`RatioGrid` of ``problem`` (computed once per problem object)."""
    cached = _GRIDS.get(id(problem))
    if cached is not None and cached[0] is problem:
        return cached[1]
    vehicle, cycle = problem.vehicle, problem.cycle
    n = cycle.n_stages
    ratios = np.linspace(vehicle.cvt.ratio_min, vehicle.cvt.ratio_max, RATIO_GRID_POINTS)
    v = np.asarray(cycle.stage_mean_speed_mps, dtype=float)[:, None]
    a = np.asarray(cycle.stage_acceleration_mps2, dtype=float)[:, None]
    demand = input_shaft_demand(vehicle, v, a, ratios[None, :])
    shape = (n, ratios.size)
    t_in = np.broadcast_to(np.asarray(demand.input_torque_Nm, dtype=float), shape)
    off = powertrain_stage(vehicle, demand, 0.0, t_in, problem.soc_initial, cycle.dt_s, 0.0)
    engine_on = [m for m in off.margins if _engine_on_only(off, m)]
    runs = np.broadcast_to(_engine_runs(problem, demand), shape)
    grid = RatioGrid(
        ratios=ratios,
        no_input_torque=np.all(t_in == 0.0, axis=1),
        traction=np.asarray(rules.is_traction(t_in), dtype=bool),
        moving=np.asarray(demand.moving, dtype=float).reshape(n, -1)[:, 0] > 0,
        engine_runs=runs,
        engine_off_holds={
            m: np.broadcast_to(np.asarray(off.margins[m], dtype=float), shape) >= 0
            for m in engine_on
        },
    )
    if len(_GRIDS) >= 2:  # a solve builds up to two NLPs of one problem
        _GRIDS.clear()
    _GRIDS[id(problem)] = (problem, grid)
    return grid


def holds_when_off(problem: EMSProblem, name: str, ratio_low, ratio_high) -> np.ndarray:
    """Per stage: does engine-on margin ``name`` hold with ``T_e = 0`` at every grid ratio?

    Only the grid ratios within the stage's ratio bounds ``[ratio_low, ratio_high]``
    count. Where it holds, the NLP may impose the margin plainly whatever the engine does.
    """
    grid = ratio_grid(problem)
    r = grid.ratios[None, :]
    inside = (r >= np.asarray(ratio_low)[:, None]) & (r <= np.asarray(ratio_high)[:, None])
    return np.all(grid.engine_off_holds[name] | ~inside, axis=1)
