# SPDX-License-Identifier: MIT
"""The paper's HEV problem by dynamic programming: three formulations.

State: battery SOC on a regular grid. Controls: torque split factor ``u`` and
CVT ratio ``i`` on grids. All physics and every rule come from
:mod:`hevopt.model` (operating points, margins, the engine-on indicator, the
battery step and its current limits, the drivability penalty of
:mod:`hevopt.model.rules`); this module poses the problem to the DP engine as a
tabled problem (:class:`~hevopt.dp.hev.stages.HEVStages`, hooks of
:class:`hevopt.dp.tabled.stages.TabledStages`),
and the engine's features do the rest: precomputation per stage and control,
DPM's boundary lines with hole bridging, the separable penalty pass and exact
Pareto pruning. The method is the paper's: dynamic programming with drivability
penalties for a CVT pre-transmission parallel HEV (Advances in Mechanical
Engineering, SAGE, 2019, doi:10.1177/1687814018824811).

Formulations (see ``docs/formulation.md``)
------------------------------------------
``basic``
    Fuel only (``alpha = beta = 0`` is forced). Exact Pareto pruning on the
    battery power (:mod:`hevopt.dp.tabled.pareto`): the landing SOC falls with the
    power, the charge-current limit and the landing under the upper boundary
    line bound the power from below, so whenever the next cost-to-go is
    non-increasing in SOC the search at a node is the Pareto front of
    (power, fuel) from that node's cut; where it rises a little towards lower
    SOC, a control stays unless it costs more than that rise above one of lower
    power (the full search's answer, ties included). ``pareto_pruning=False``
    searches every control (a test checks both agree).
``single``
    The paper's single-state drivability DP *as far as its text shows*: state SOC
    only; the event and ratio-rate penalties of stage k are taken against the
    engine state and ratio stored in the optimal-control map of stage k+1 at the
    landing SOC (nearest node for the engine state, linear for the ratio). **This
    is an approximation of Bellman's recursion**: the penalty depends on a future
    decision that the recursion treats as fixed. The true cost of its answer is
    whatever the replay says.
``exact``
    State (SOC, previous engine state, previous ratio on the ratio grid). The
    chosen ratio is a grid node, so the previous-ratio state is never
    interpolated. The penalty ``alpha |de| + beta (di/dt)^2`` depends on
    (e_prev, i_prev, e_k, i_k) only and separates into an event and a ratio
    factor: the engine's separable penalty pass
    (:class:`hevopt.dp.tabled.penalty.SeparablePenalty`) minimises over the controls of
    each (e, i) group first and then over the groups, factor by factor.

Terminal constraint: DPM's boundary-line method (:mod:`hevopt.dp.engine.costtogo.levelset`). The
lowest and highest SOC from which the next stage's lines are reachable are the
exact preimages of the battery step (inverted by fixed-point iteration) for
each candidate control; holes the control grid leaves strictly between the
lines are bridged (the feasible SOC set of a stage is an interval).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import NamedTuple

import numpy as np

from hevopt.dp.engine.options import DPInfeasibleError
from hevopt.dp.hev import inertia as hev_inertia
from hevopt.dp.hev import limits as hev_limits
from hevopt.dp.hev import report as hev_report
from hevopt.dp.hev.grid import (
    HEVGrid,
    check_memory,
    rate_limit_conflict,
    stage_tables,
)
from hevopt.dp.hev.stages import HEVStages
from hevopt.dp.tabled import TabledRecursion
from hevopt.dp.tabled.forward import policy_forward, value_forward
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.model.feasibility import first_infeasible_stage
from hevopt.model.validation import check_solver_supports
from hevopt.solution import Solution

__all__ = ["FORMULATIONS", "solve"]

FORMULATIONS = ("basic", "single", "exact")


def _grid_that_runs(problem, grid: HEVGrid, forward: str) -> HEVGrid:
    """``grid`` as the DP runs it: the settings record what ran.

    Per-stage split candidates (:mod:`hevopt.dp.hev.split_candidates`) are not used
    with inertia (the input torque then depends on the previous ratio) nor by the
    policy pass (it interpolates splits): there ``split_candidates`` is False.
    """
    from hevopt.dp.hev import inertia as hev_inertia

    if grid.split_candidates and (hev_inertia.has_inertia(problem) or forward != "value"):
        return dataclasses.replace(grid, split_candidates=False)
    return grid


class _Threads(NamedTuple):
    """The backward pass's threads and whether the stage tables take one more."""

    backward: int
    tables: bool


def _threads(threads: int | None, tables_thread: bool | None) -> _Threads:
    """:func:`solve`'s ``threads`` and ``tables_thread`` with their defaults."""
    backward = min(os.cpu_count() or 1, 2) if threads is None else threads
    return _Threads(backward, backward > 1 if tables_thread is None else bool(tables_thread))


def _run(problem, formulation, grid, forward, progress, pareto_pruning, threads, timings):
    """Tables, backward and forward pass; returns ``(rec, ctg0, split, ratio, backtracks)``.

    ``threads`` is a :class:`_Threads`.
    """
    threads, tables_thread = threads
    inertia = hev_inertia.has_inertia(problem)
    t0 = time.perf_counter()
    # in a thread of their own the tables are computed while the backward pass runs on
    # the blocks already done (last stage first): the same tables, a core otherwise idle
    # (or, beside one backward thread, a share of a core that another process keeps busy)
    tables = stage_tables(
        problem,
        grid,
        threads=threads,
        background=tables_thread and not inertia,
        candidates=grid.split_candidates,  # as _grid_that_runs left it
    )
    timings["precompute"] = time.perf_counter() - t0
    pipeline = tables.pipeline  # background tables: their own time, overlapping the backward pass
    try:
        stages = (hev_inertia.InertiaStages if inertia else HEVStages)(
            problem, grid, formulation, tables
        )
        slot0 = stages.initial_slot()
        # limits: forbidden transitions, per stage for the jerk bound (dp/hev/limits.py);
        # inertia: tables per previous ratio, lines per slot (dp/hev/inertia.py)
        if inertia:
            recursion = hev_inertia.InertiaRecursion
        else:
            recursion = hev_limits.LimitedRecursion if problem.has_limits else TabledRecursion
        rec = recursion(stages, pruning=pareto_pruning, threads=threads, bridge_holes=True)
        t1 = time.perf_counter()
        label = hev_inertia.progress_label(grid) if inertia else f"DP {formulation} backward"
        try:
            rec.backward(progress, label)
        except DPInfeasibleError:
            tables.finish()  # a NaN in the tables is reported first, as without the pipeline
            raise
        tables.finish()
        timings["backward"] = time.perf_counter() - t1
        if pipeline is not None:
            timings["precompute"] = pipeline.elapsed_s
    finally:
        tables.close()  # after a failure: stop the background rows
    s0 = problem.soc_initial
    ctg0 = float(rec.landing(0, np.array([s0]), np.array([slot0]))[0])
    if not np.isfinite(ctg0):
        first = stages.first_unreachable_stage(rec.maps, s0)
        b = rec.maps[0]
        at_start = (
            f"feasible at stage 0: [{b.lower[0]:.4f}, {b.upper[0]:.4f}]"
            if np.isfinite(b.lower[0]) and np.isfinite(b.upper[0])
            else "no SOC is feasible at stage 0"  # not the [nan, nan] of an empty interval
        )
        raise DPInfeasibleError(
            f"the initial SOC {s0} cannot reach the terminal set: the feasible SOC "
            f"interval at stage {first} excludes every SOC reachable from it ({at_start})"
        )
    t2 = time.perf_counter()
    backtracks = 0
    if forward == "policy":
        controls = policy_forward(rec, s0, slot0)
        split, ratio = controls["split"], controls["ratio"]
    else:
        previous = (problem.engine_on_initial, problem.ratio_previous)
        if inertia:
            stages.begin_forward(slot0)
        chosen, backtracks = value_forward(rec, s0, slot0, previous)
        split, ratio = tables.split_of(chosen), tables.ratio[chosen]
    timings["forward"] = time.perf_counter() - t2
    return rec, ctg0, split, ratio, backtracks


def solve(
    problem: EMSProblem,
    formulation: str = "basic",
    grid: HEVGrid | None = None,
    *,
    forward: str = "value",
    progress: bool = True,
    store_cost_to_go: bool = False,
    pareto_pruning: bool = True,
    threads: int | None = None,
    tables_thread: bool | None = None,
) -> Solution:
    """Solve the HEV problem by DP.

    Parameters
    ----------
    problem : EMSProblem
        ``basic`` ignores its weights (fuel only); the others use them. Hard
        drivability limits (``ratio_rate_limit_1ps``, ``jerk_limit_mps3``) need
        ``exact`` with ``forward="value"`` (a control restriction on the ratio
        transitions, :mod:`hevopt.dp.hev.limits`; the jerk as the sufficient,
        conservative per-stage bound); ``basic`` and ``single`` refuse them.
        With ``vehicle.inertia == "on"`` the exact formulation models the
        input-side inertia torque exactly, at about ``n_ratio`` times the work
        (stage tables per previous ratio, :mod:`hevopt.dp.hev.inertia`; the
        estimate is in ``settings["inertia"]``); ``basic``, ``single`` and the
        ``policy`` forward pass refuse it.
    formulation : {"basic", "single", "exact"}
    grid : HEVGrid, optional
        Defaults to the reference grid (SOC step 0.001, 41 splits, 41 ratios).
    forward : {"value", "policy"}
        ``value`` re-optimises every stage from the stored cost-to-go at the actual
        SOC (default); ``policy`` interpolates the stored control maps (the paper's
        signal map).
    progress : bool
        Show a progress bar on stderr.
    store_cost_to_go : bool
        Keep the cost-to-go tables in ``solution.diagnostics["cost_to_go"]``.
    pareto_pruning : bool
        Use the exact Pareto pruning of ``basic`` (see the module docstring);
        False searches every control at every node (for checking the pruning).
    threads, tables_thread : int, bool, optional
        Threads for the large per-stage blocks (default: the CPUs, at most 2), and
        the stage tables in one more beside the backward pass (default: with two).

    Returns
    -------
    Solution
        ``solver="dp"``; ``cost`` is the true multi-criteria cost J of the
        replayed trajectory (whatever approximation the formulation used),
        ``cost_parts`` its ``fuel_g``/``events_g``/``ratio_rate_g``, ``metrics``
        the replay's figures plus ``cost_to_go_initial``. Status ``"solved"``,
        or ``"infeasible"`` with the stage named in ``message`` (no feasible
        solution on the grid, or a replay that violates a constraint).
    """
    problem, grid = _checked(problem, formulation, forward, grid)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    settings = _settings(problem, formulation, forward, grid, pareto_pruning)
    threads = _threads(threads, tables_thread)  # results depend on neither
    try:
        rec, ctg0, split, ratio, backtracks = _run(
            problem, formulation, grid, forward, progress, pareto_pruning, threads, timings
        )
    except DPInfeasibleError as error:
        timings["total"] = time.perf_counter() - t0
        return _infeasible(problem, grid, error, timings, settings)
    replay = evaluate(problem, ratio, split=split, solver="dp", label=f"DP {formulation}")
    timings["total"] = time.perf_counter() - t0
    replay.timings_s = {**timings, "replay": replay.timings_s["replay"]}
    replay.settings = settings
    replay.metrics["cost_to_go_initial"] = ctg0
    replay.metrics["solve_time_s"] = timings["total"]
    replay.diagnostics = {
        **replay.diagnostics,
        **hev_report.diagnostics(rec, backtracks, store_cost_to_go),
    }
    replay.status = "solved" if replay.success else "infeasible"
    return replay


def _settings(problem, formulation, forward, grid, pareto_pruning) -> dict:
    """The solution's settings: the report's, and with inertia its estimate."""
    settings = hev_report.settings(problem, formulation, forward, grid, pareto_pruning)
    if hev_inertia.has_inertia(problem):
        settings["inertia"] = hev_inertia.settings(problem, grid)
    return settings


def _checked(problem, formulation, forward, grid):
    """The request refused at the door, or ``(problem, grid)`` as the solve uses them."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    if forward not in ("value", "policy"):
        raise ValueError(f"forward must be 'value' or 'policy', got {forward!r}")
    hev_inertia.check_inertia_supported(problem, formulation, forward)
    check_solver_supports(problem, f"DP {formulation}")
    hev_limits.check_limits_supported(problem, formulation, forward)
    grid = _grid_that_runs(problem, grid or HEVGrid(), forward)
    check_memory(problem, grid, formulation)  # before any table: a MemoryError comes late
    if formulation == "basic":
        problem = problem.with_weights(0.0, 0.0)
    return problem, grid


def _infeasible(problem, grid, error, timings, settings) -> Solution:
    """The infeasible :class:`Solution` of a solve whose DP found no feasible path."""
    # the backward pass meets the latest stage that empties the feasible set; the
    # pre-check names the first stage no control can drive, if there is one
    found = first_infeasible_stage(problem)
    message = str(error) if found is None else f"{found['message']} ({error})"
    conflict = rate_limit_conflict(problem, grid)
    if conflict is not None:  # the grid, not the problem, is then the likely cause
        message = f"{conflict}; {message}"
    return Solution(
        solver="dp",
        success=False,
        status="infeasible",
        message=message,
        time_s=problem.cycle.time_s.copy(),
        timings_s=timings,
        settings=settings,
        diagnostics={} if found is None else {"first_infeasible_stage": found["stage"]},
    )
