# SPDX-License-Identifier: MIT
"""The bound itself: the tables, the recursion and the dual maximisation.

:func:`lower_bound` builds the stage tables
(:mod:`hevopt.comparisons.lower_bound.stage`) once per distinct stage and
maximises the dual over the multiplier; the theorem it computes and the lemmas
of its proof are the package's docstring (:mod:`hevopt.comparisons.lower_bound`).
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from hevopt.comparisons.lower_bound import kernels
from hevopt.comparisons.lower_bound.battery import battery_window, terminal_energy_lower_J
from hevopt.comparisons.lower_bound.bspline_box import spline_boxes
from hevopt.comparisons.lower_bound.cells import cell_bounds
from hevopt.comparisons.lower_bound.dual_search import Search, best_multiplier
from hevopt.comparisons.lower_bound.stage import (
    THETA_GROUPS,
    ModeTable,
    mode_tables,
    ratio_cells,
)
from hevopt.model.ems import EMSProblem
from hevopt.model.maps import Table2D, vehicle_maps_differ_between_backends, vehicle_tables
from hevopt.model.rules import drivability_penalty_g

RELAXATION_STEPS = (
    "energy telescoping: J = sum(c_k + mu D_k) + mu 3600Q (F(s_N) - F(s_0)), an identity",
    "battery window: V_oc, R, |V_oc'| in proved ranges (roots of derivatives, spline hulls)",
    "terminal band: F(s_N) - F(s_0) by its least value over the tolerance band",
    "SOC relaxed to the window: D_k >= D_lo(P_b) at every SOC; battery limits dropped",
    "controls: the stage's admissible set with the maps' envelopes",
    "inner minimum: corners minus proved curvature, or a proved enclosure, per sub-cell",
    "drivability: events exact, ratio rate by the distance between ratio cells",
    "rounding: directed float32 storage, derived float64 allowances, one float64 mu",
    "dual: best mu >= 0 by a chord search on the concave dual (any mu is a valid bound)",
)
RATE_STEP = 6  # position of the drivability step in RELAXATION_STEPS


THETA_STEPS_PER_KNOT = 3
"""Torque steps per knot interval of the finest tabulated torque axis (see
:func:`theta_resolution`)."""

THETA_STEPS_MAX = 72
"""At most this many torque steps by default (a table with many knots, such as a
fine grid around a narrow island, would otherwise cost its knot count in time)."""

THETA_GROUP_STEPS = 4
"""Theta steps per enclosure on a vehicle with tabulated maps (the default
vehicle's 24 steps in :data:`THETA_GROUPS` groups are also 4 per group)."""


@dataclass
class LowerBound:
    """A certified lower bound of the optimal J (g), with how it was obtained."""

    value_g: float
    dual_multiplier_g_per_J: float
    grid_value_g: float
    inner_error_bound_g: float
    terminal_term_g: float
    relaxation_steps: tuple[str, ...]
    status: str
    message: str
    options: dict[str, Any] = field(default_factory=dict)
    battery_window: dict[str, float] = field(default_factory=dict)
    n_dual_evaluations: int = 0
    dual_excess_g: float = math.nan  # the chords' enclosure above value_g (search's end)
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready record (infinite values as strings)."""

        def num(x):
            return x if math.isfinite(x) else str(x)

        return {
            "value_g": num(self.value_g),
            "dual_multiplier_g_per_J": self.dual_multiplier_g_per_J,
            "grid_value_g": num(self.grid_value_g),
            "inner_error_bound_g": num(self.inner_error_bound_g)
            if not math.isnan(self.inner_error_bound_g)
            else None,
            "terminal_term_g": self.terminal_term_g,
            "relaxation_steps": list(self.relaxation_steps),
            "status": self.status,
            "message": self.message,
            "options": dict(self.options),
            "battery_window": dict(self.battery_window),
            "n_dual_evaluations": self.n_dual_evaluations,
            "dual_excess_g": num(self.dual_excess_g),
            "timings_s": dict(self.timings_s),
        }


@dataclass
class _Tables:
    """The mode tables of the distinct stages, and which distinct stage each stage is.

    A stage's tables depend on its mean speed and acceleration only (and on the
    problem's constants), so stages with the same pair share one row: ``on`` and
    ``off`` hold blocks of the distinct stages' rows, ``row[k]`` is the row of
    stage ``k`` in their concatenation.
    """

    on: list[ModeTable]
    off: list[ModeTable]
    row: np.ndarray


def distinct_stages(problem: EMSProblem) -> tuple[np.ndarray, np.ndarray]:
    """``(first, row)``: the first stage of each distinct (speed, acceleration) pair, in
    stage order, and for every stage the index of its pair in ``first``.

    Pairs are equal when their float64 bits are: a repeated stage is the same
    input to the same expressions, so its tables are the same numbers.
    """
    cycle = problem.cycle
    pairs = np.stack([cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2], axis=1)
    bits = np.ascontiguousarray(pairs).view(np.uint64)  # bitwise: -0.0 is not 0.0
    _, first, inverse = np.unique(bits, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # the distinct pairs in the order they first occur
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[inverse.reshape(-1)]


def theta_resolution(vehicle) -> tuple[int, int]:
    """Default ``(n_theta, theta steps per enclosure)`` of the bound for ``vehicle``.

    Only tightness depends on it (every sub-cell's bound is proved whatever its
    width). Parametric maps: 24 steps in :data:`THETA_GROUPS` groups. Tabulated
    2-D maps: the curvature allowance ``h_t^2 S_t / 8`` is set by the spline's
    second derivative, which changes from one knot interval to the next, so the
    torque steps follow the knots (:data:`THETA_STEPS_PER_KNOT` per interval of
    the finest torque axis, between 24 and :data:`THETA_STEPS_MAX`, a multiple of
    the group) and each
    enclosure covers :data:`THETA_GROUP_STEPS` steps, so that ``S_t`` is the sup
    over about one knot interval rather than a sixth of the torque range.
    Measured on the ADVISOR Prius, UDDS, default weights (22 intervals on the
    motor's torque axis): 24 steps in 6 groups 336.10 g, 48 in 6 338.52 g, 64 in
    16 339.18 g, 68 in 17 (this rule) 339.25 g; the grid minimum, the limit of
    refining theta, is 340.13 g.
    """
    intervals = [
        len(table.y) - 1 for table in vehicle_tables(vehicle).values() if isinstance(table, Table2D)
    ]
    if not intervals:
        return 24, -(-24 // THETA_GROUPS)
    n_theta = min(max(24, THETA_STEPS_PER_KNOT * max(intervals)), THETA_STEPS_MAX)
    n_theta = -(-n_theta // THETA_GROUP_STEPS) * THETA_GROUP_STEPS
    return n_theta, THETA_GROUP_STEPS


def lower_bound(
    problem: EMSProblem,
    *,
    n_ratio: int = 40,
    n_theta: int | None = None,
    keep_ratio_rate: bool = True,
    dual_iterations: int = 30,
    mu_max_g_per_J: float | None = None,
    dual_tolerance: float = 1e-8,
    block_stages: int = 200,
    threads: int | None = None,
) -> LowerBound:
    """Certified lower bound of the optimal J of ``problem`` (see the module docstring).

    Parameters
    ----------
    problem : EMSProblem
    n_ratio : int
        Ratio cells (the recursion's ratio states when ``beta > 0``).
    n_theta : int, optional
        Torque steps within the exact torque interval at each ratio; default per
        vehicle (:func:`theta_resolution`: 24 on parametric maps, finer on tables).
    keep_ratio_rate : bool
        Keep the ratio-rate term (False drops it: still a bound, looser).
    dual_iterations : int
        At most this many evaluations of the dual in each interval searched
        (:func:`~hevopt.comparisons.lower_bound.dual_search.maximise_concave`).
    mu_max_g_per_J : float, optional
        Upper end of the search; default ``1 / (0.05 LHV)`` (5 % efficiency),
        doubled while the best ``mu`` sits at the end.
    dual_tolerance : float
        Stop when the chords of the dual's values enclose nothing above the best by
        more than this share of it (tightness only: any multiplier gives a bound).
    block_stages : int
        Stages tabulated at once (memory).
    threads : int, optional
        Threads for the tables and the cell bounds (the kernels release the GIL);
        default 2 as the exact DP (at most the cores): the same bound, less wall time.

    Returns
    -------
    LowerBound
        ``status`` ``"solved"``: ``value_g`` is the certified bound at the best
        multiplier. ``"infeasible"``: either some stage has no feasible control
        (``value_g = inf``, the problem has no solution), or the dual still grows
        at the largest multiplier tried (the terminal set looks out of reach;
        ``value_g`` is then a valid but unconverged bound). ``message`` says which.

    Raises
    ------
    ValueError
        For options out of range, or a model outside what the proof covers
        (:func:`unsupported_reason`).
    """
    n_theta, steps = (n_theta, None) if n_theta is not None else theta_resolution(problem.vehicle)
    _check_options(problem, n_ratio, n_theta, dual_iterations, dual_tolerance)
    start = time.perf_counter()
    battery = problem.vehicle.battery
    window = battery_window(battery)
    first, row = distinct_stages(problem)
    blocks = [first[k : k + block_stages] for k in range(0, first.size, block_stages)]
    for table in vehicle_tables(problem.vehicle).values():
        spline_boxes(table.spline)  # built once, before the threads share them
    threads = threads or min(2, os.cpu_count() or 1)
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    run = pool.map if pool is not None else map
    try:
        jobs = [(b, on, n_ratio, n_theta, steps) for on in (True, False) for b in blocks]
        built = list(run(lambda job: mode_tables(problem, window, *job), jobs))
        tables = _Tables(on=built[: len(blocks)], off=built[len(blocks) :], row=row)
        t_tables = time.perf_counter() - start
        settings = _Settings(
            n_ratio, n_theta, keep_ratio_rate, dual_iterations, mu_max_g_per_J, dual_tolerance
        )
        return _finish(problem, _Built(tables, window, run, start, t_tables), settings)
    finally:
        if pool is not None:
            pool.shutdown()


def _check_options(problem, n_ratio, n_theta, dual_iterations, dual_tolerance) -> None:
    """Refuse options out of range and a model outside the proof (``ValueError``)."""
    if n_ratio < 1 or n_theta < 2 or dual_iterations < 1 or not 0 < dual_tolerance < 1:
        raise ValueError(
            f"lower_bound: need n_ratio >= 1, n_theta >= 2, dual_iterations >= 1, "
            f"0 < dual_tolerance < 1; got {n_ratio}, {n_theta}, {dual_iterations}, "
            f"{dual_tolerance}"
        )
    reason = unsupported_reason(problem)
    if reason:
        raise ValueError(f"lower_bound: {reason}")


class _Settings(NamedTuple):
    """The options of :func:`lower_bound` that the dual maximisation reads."""

    n_ratio: int
    n_theta: int
    keep_ratio_rate: bool
    dual_iterations: int
    mu_max_g_per_J: float | None
    dual_tolerance: float


class _Built(NamedTuple):
    """What :func:`lower_bound` built before the dual: tables, window, map, clock."""

    tables: _Tables
    window: Any
    run: Any  # map, or a thread pool's map
    start: float  # perf_counter at the call
    t_tables: float  # s spent on the tables


def _finish(problem: EMSProblem, built: _Built, settings: _Settings) -> LowerBound:
    """The dual maximisation over the built tables (the rest of :func:`lower_bound`)."""
    tables, window, run, start, t_tables = built
    battery = problem.vehicle.battery
    n = problem.cycle.n_stages
    sizes = [t.fuel_error_g.size for t in tables.on + tables.off]
    shares = [t.proved_share for t in tables.on + tables.off]
    proved_share = float(np.average(shares, weights=sizes)) if sum(sizes) else 1.0

    soc_low = max(problem.soc_target - problem.soc_tolerance, battery.soc_min)
    terminal_J = terminal_energy_lower_J(problem.soc_initial, soc_low, window)
    with_rate = settings.keep_ratio_rate and problem.beta_g_s2 > 0
    penalty = _ratio_penalty(problem, settings.n_ratio) if with_rate else None

    def dual(mu: float, rigorous: bool = True) -> float:
        value, size = _recursion(problem, tables, mu, penalty, rigorous, run)
        total = value + mu * terminal_J
        if rigorous:
            # the recursion's float64 sums: (N + 2) roundings of partial sums no
            # larger than the sum of the magnitudes of its terms
            total -= (n + 2) * 2.0**-53 * (size + abs(mu * terminal_J) + abs(total))
        return total

    search, n_grid = _maximise(problem, dual, settings)
    best_mu = max(search.values, key=lambda m: (search.values[m], -m))
    best = search.values[best_mu]
    grid_value = dual(best_mu, rigorous=False)
    elapsed = time.perf_counter() - start
    return LowerBound(
        value_g=float(best),
        dual_multiplier_g_per_J=float(best_mu),
        grid_value_g=float(grid_value),
        inner_error_bound_g=float(grid_value - best) if math.isfinite(best) else math.nan,
        terminal_term_g=float(best_mu * terminal_J),
        relaxation_steps=_steps(problem, with_rate),
        status="solved" if math.isfinite(best) and search.bounded else "infeasible",
        message=_message(best, best_mu, search),
        options={
            "n_ratio": settings.n_ratio,
            "n_theta": settings.n_theta,
            "proved_share": proved_share,
            "keep_ratio_rate": bool(with_rate),
            "dual_iterations": settings.dual_iterations,
            "dual_tolerance": settings.dual_tolerance,
        },
        battery_window=window.to_dict(),
        n_dual_evaluations=len(search.values) + n_grid + 1,
        dual_excess_g=float(search.envelope_excess_g),
        timings_s={"tables": t_tables, "dual": elapsed - t_tables, "total": elapsed},
    )


def _maximise(problem: EMSProblem, dual, settings: _Settings) -> tuple[Search, int]:
    """The best ``mu`` (:func:`~.dual_search.best_multiplier`) with the options' limits."""
    lhv = problem.vehicle.engine.lower_heating_value_J_per_g
    return best_multiplier(
        dual,
        lhv_J_per_g=lhv,
        mu_high=settings.mu_max_g_per_J or 1.0 / (0.05 * lhv),
        evaluations=settings.dual_iterations,
        tolerance=settings.dual_tolerance,
    )


def _message(best: float, best_mu: float, search: Search) -> str:
    if not math.isfinite(best):
        return "the relaxed problem has no feasible control at some stage"
    if not search.bounded:
        return (
            f"the dual still grows at mu = {search.mu_high:.3g} g/J: the terminal SOC set "
            f"looks out of reach; {best:.4f} g is a valid bound, not a converged one"
        )
    return f"certified lower bound {best:.4f} g at mu = {best_mu:.4e} g/J"


def _steps(problem: EMSProblem, with_rate: bool) -> tuple[str, ...]:
    """The relaxation steps of this problem's bound (the proof's lemmas, in order)."""
    steps = (
        RELAXATION_STEPS
        if with_rate
        else (
            RELAXATION_STEPS[:RATE_STEP]
            + ("drivability: events exact, ratio-rate term dropped",)
            + RELAXATION_STEPS[RATE_STEP + 1 :]
        )
    )
    if problem.has_limits:
        # a hard limit only removes trajectories: J* of the limited problem is at
        # least J* of the unlimited one, so the bound of the latter still holds
        steps = steps + (
            "hard drivability limits (ratio rate, jerk) dropped: a restriction raises J*, "
            "the bound stays valid",
        )
    return steps


def unsupported_reason(problem: EMSProblem) -> str | None:
    """Why the proof does not cover this problem's model, or None (module docstring)."""
    vehicle = problem.vehicle
    if getattr(vehicle, "inertia", "off") != "off":
        # the inertia torque couples a stage to the previous ratio, which the cell
        # bounds do not model: refuse rather than report a bound that is not one
        return (
            "vehicle inertia = 'on' is not supported (the cell bounds omit the "
            "input-side inertia torque); use inertia = 'off'"
        )
    linear = vehicle_maps_differ_between_backends(vehicle)
    if linear:
        return (
            f"map(s) {linear} use linear interpolation; the proof covers smooth maps "
            "(parametric or spline tables)"
        )
    outside = [
        role
        for role, table in vehicle_tables(vehicle).items()
        if table.extrapolation != "infeasible"
    ]
    if outside:
        return (
            f"map(s) {outside} extrapolate beyond their grid; the proof's spline "
            "enclosures cover a table's grid only (extrapolation = 'infeasible')"
        )
    return None


def _ratio_penalty(problem: EMSProblem, n_ratio: int):
    """Least ratio-rate penalty between cells ``(n_ratio, n_ratio)`` and from ``i_-1``."""
    edges = ratio_cells(problem, n_ratio)
    low, high = edges[:-1], edges[1:]
    gap = np.maximum(0.0, np.maximum(low[None, :] - high[:, None], low[:, None] - high[None, :]))
    dt = problem.cycle.dt_s
    between = drivability_penalty_g(0.0, problem.beta_g_s2, 0.0, gap / dt)
    i0 = problem.ratio_previous
    first_gap = np.maximum(0.0, np.maximum(low - i0, i0 - high))
    first = drivability_penalty_g(0.0, problem.beta_g_s2, 0.0, first_gap / dt)
    return between, first


def _magnitude(g_on: np.ndarray, g_off: np.ndarray, penalty, event: float) -> float:
    """Sum over the stages of the largest finite stage term and transition penalty."""

    def largest(g):
        finite = np.where(np.isfinite(g), np.abs(g), 0.0)
        return finite.max(axis=1) if finite.size else np.zeros(g.shape[0])

    per_stage = np.maximum(largest(g_on), largest(g_off))
    worst_penalty = event
    if penalty is not None:
        for p in penalty:
            finite = p[np.isfinite(p)]
            worst_penalty += float(finite.max()) if finite.size else 0.0
    return float(per_stage.sum() + g_on.shape[0] * worst_penalty)


def _stage_cells(tables: _Tables, mu: float, rigorous: bool, run=map):
    """``(g_on, g_off)``: every stage's cell bounds ``(N, n_ratio)`` at ``mu``."""
    cells = list(run(lambda t: cell_bounds(t, mu, rigorous=rigorous), tables.on + tables.off))
    g_on = np.concatenate(cells[: len(tables.on)])[tables.row]
    g_off = np.concatenate(cells[len(tables.on) :])[tables.row]
    return g_on, g_off


def _recursion(problem: EMSProblem, tables: _Tables, mu: float, penalty, rigorous: bool, run=map):
    """Forward recursion over (engine state, ratio cell) of the relaxed problem.

    Returns ``(least value, magnitude)``: the magnitude bounds every partial sum
    (for the rounding allowance of the theorem's step 8).
    """
    alpha = problem.alpha_g
    event = drivability_penalty_g(alpha, 0.0, 1.0, 0.0)
    e0 = problem.engine_on_initial
    g_on, g_off = _stage_cells(tables, mu, rigorous, run)
    size = _magnitude(g_on, g_off, penalty, event)
    if penalty is None:
        g_on, g_off = g_on.min(axis=1, keepdims=True), g_off.min(axis=1, keepdims=True)
    if kernels.available():
        between, first = penalty if penalty is not None else (np.zeros((1, 1)), np.zeros(1))
        return kernels.recursion(g_off, g_on, between, first, event, e0), size
    value = None
    for k in range(g_on.shape[0]):
        stage = np.stack([g_off[k], g_on[k]])  # (2, cells)
        if value is None:
            start = np.where(np.arange(2)[:, None] == e0, 0.0, event)
            if penalty is not None:
                start = start + penalty[1][None, :]
            value = stage + start
            continue
        switched = np.minimum(value, value[::-1] + event)  # best previous e' per e
        if penalty is not None:
            switched = (switched[:, :, None] + penalty[0][None, :, :]).min(axis=1)
        value = stage + switched
    return float(value.min()), size
