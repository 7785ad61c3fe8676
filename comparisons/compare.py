# SPDX-License-Identifier: MIT
"""DP against NLP on one problem: solve both, replay both, check, tabulate, write.

:func:`compare` runs the DP (exact drivability formulation with the problem's
weights; ``basic`` when both weights are 0), then the NLP warm-started from the
DP optimum, replays both through the exact model, estimates the DP's grid error
from nested grids and runs the checks of :mod:`hevopt.comparisons.checks`. The
:class:`~hevopt.comparisons.comparison.Comparison` it returns (re-exported here)
prints as a table and writes ``summary.json``, the time series and the figures.

Both solvers evaluate the same model, maps included; a table the vehicle file
asks to interpolate linearly is linear for the DP only, and then
``settings["maps_differ_between_solvers"]`` lists it and the table says so under
the gap (``settings["map_fit"]`` holds every table's fit report).

The bracket
-----------
With ``bound=True`` (the default) :func:`compare` also computes the certified
lower bound of :mod:`hevopt.comparisons.lower_bound` (in the worker process
beside the grid study when there is one) and reports the bracket
``LB <= J* <= UB``: ``UB`` is the lowest replayed feasible J of any solver,
``(UB - LB) / UB`` the certified gap, and the check ``above_lower_bound`` that
no feasible answer lies below ``LB``.

With one worker, that worker builds the polish's fixed-schedule NLP on the DP's
schedule once its jobs are done, while this process runs the smoothed NLP; the
polish solves there if its NLP is that one (:mod:`hevopt.ocp.hev.twins`: the
same numbers, bit for bit), else here as always.

Grid error
----------
The DP is always re-solved on the grid :func:`coarsened` by two (cheap: about a
quarter to an eighth of the time); with ``refine=True`` also on
``grid.refined(2)`` (expensive: about ten times the compared grid for the exact
formulation). Two grids give a Richardson estimate at an assumed order, three grids
estimate the order, only where the grids are in the asymptotic range; the NLP's
replayed J and the certified bound bracket the error whatever the estimate (see
:mod:`hevopt.comparisons.checks`).
"""

from __future__ import annotations

import functools
import math
import os
import time
from dataclasses import asdict
from typing import Any, NamedTuple

from hevopt.comparisons import checks as ck
from hevopt.comparisons.comparison import Comparison, bracket_note, maps_note
from hevopt.comparisons.grid_levels import level_of, replay_or_failed, solve_level
from hevopt.comparisons.lower_bound import LowerBound, lower_bound
from hevopt.comparisons.tables import format_table, solution_record, write_timeseries
from hevopt.comparisons.workers import Backlog, Workers, standby_starter
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import HEVGrid
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import soc_fuel_equivalent_g
from hevopt.model.maps import vehicle_fit_reports, vehicle_maps_differ_between_backends
from hevopt.ocp import hev as nlp_hev
from hevopt.ocp.hev import twins
from hevopt.solution import Solution

__all__ = [
    "GRIDS",
    "QUICK_DURATION_S",
    "Comparison",
    "bracket_note",
    "coarsened",
    "compare",
    "default_jobs",
    "format_table",
    "formulation_for",
    "grid_gap_tolerance",
    "grid_name",
    "maps_note",
    "solution_record",
    "solve_bound",
    "solve_level",
    "solve_nlp",
    "write_timeseries",
]

GRIDS: dict[str, HEVGrid] = {
    "coarse": HEVGrid(soc_step=0.005, n_split=21, n_ratio=21),
    "default": HEVGrid(),
    "fine": HEVGrid().refined(2),
}
"""Named DP grids: ``coarse`` for first runs and tests (seconds), ``default`` the
reference grid of the DP, ``fine`` its refinement by two."""

QUICK_DURATION_S = 300.0
"""``--quick``: the first 300 s of the cycle, on the ``coarse`` grid."""


def grid_name(grid: HEVGrid) -> str | None:
    """The name of ``grid`` in :data:`GRIDS` (``None`` for a grid of the user's)."""
    return next((name for name, g in GRIDS.items() if g == grid), None)


def grid_gap_tolerance(grid: HEVGrid) -> float:
    """The DP-NLP gap tolerance for a DP on ``grid``: ``compare`` and ``reproduce`` judge alike.

    It is :func:`~hevopt.comparisons.checks.gap_tolerance_for` of the grid's name.
    """
    return ck.gap_tolerance_for(grid_name(grid))


def formulation_for(problem: EMSProblem) -> str:
    """``"basic"`` when both weights are 0 and no hard limit is set, else ``"exact"``."""
    unweighted = problem.alpha_g == 0 and problem.beta_g_s2 == 0
    return "basic" if unweighted and not problem.has_limits else "exact"


def coarsened(grid: HEVGrid, factor: int = 2) -> HEVGrid:
    """The grid ``factor`` times coarser (the inverse of :meth:`HEVGrid.refined` when exact).

    Control counts become ``(n - 1) / factor + 1``, rounded, and at least 3.
    """
    return HEVGrid(
        soc_step=grid.soc_step * factor,
        n_split=max(3, int(round((grid.n_split - 1) / factor)) + 1),
        split_min=grid.split_min,
        split_max=grid.split_max,
        n_ratio=max(3, int(round((grid.n_ratio - 1) / factor)) + 1),
        split_candidates=grid.split_candidates,
    )


def solve_nlp(
    problem: EMSProblem,
    warm_start: Solution | str | None,
    *,
    relaxation: str = "smooth+polish",
    options: Any = None,
    progress: bool = False,
) -> Solution:
    """Run :func:`hevopt.ocp.hev.solve`; an exception becomes a failed Solution.

    The harness must report a crashing solver as a failed check, not crash itself;
    the exception's type and message are kept in ``message``.
    """
    kwargs: dict[str, Any] = {"relaxation": relaxation, "warm_start": warm_start}
    if options is not None:
        kwargs["options"] = options
    start = time.perf_counter()
    try:
        return nlp_hev.solve(problem, progress=progress, **kwargs)
    except Exception as error:  # noqa: BLE001 - reported as a failed solve
        elapsed_s = time.perf_counter() - start
        settings = {"relaxation": relaxation}
        return Solution.from_exception("nlp", error, problem.cycle.time_s, elapsed_s, settings)


def compare(
    problem: EMSProblem,
    *,
    grid: HEVGrid | None = None,
    formulation: str | None = None,
    refine: bool = False,
    nlp: bool = True,
    relaxation: str = "smooth+polish",
    nlp_options: Any = None,
    coarser_check: bool = True,
    terminal_tolerance: float | None = None,
    gap_tolerance_rel: float | None = None,
    grid_tolerance_rel: float = ck.GRID_TOLERANCE_REL,
    jobs: int | None = None,
    progress: bool = False,
    bound: bool = True,
    workers: Workers | None = None,
) -> Comparison:
    """Solve by DP and NLP, replay both, cross-check them and bracket them by a bound.

    Parameters
    ----------
    problem : EMSProblem
    grid : HEVGrid, optional
        The DP grid compared (default: the reference grid ``GRIDS["default"]``).
    formulation : str, optional
        DP formulation; default :func:`formulation_for` (exact, or basic at zero weights).
    refine : bool
        Also solve on ``grid.refined(2)`` for the convergence check (expensive).
    nlp : bool
        Run the NLP (``False``: DP only, ``settings["nlp_skipped"]`` says so).
    relaxation : str
        NLP relaxation (``"smooth+polish"``, ``"smooth"``, ``"fixed"``).
    nlp_options : IpoptOptions, optional
    coarser_check : bool
        Solve on :func:`coarsened` ``(grid)`` to estimate the grid error (cheap).
    terminal_tolerance, gap_tolerance_rel, grid_tolerance_rel : float
        Tolerances of the checks. Defaults: the problem's own ``soc_tolerance`` (the
        terminal set both solvers impose), :func:`grid_gap_tolerance` of ``grid``
        (looser on the coarse grid) and :data:`~hevopt.comparisons.checks.
        GRID_TOLERANCE_REL`.
    jobs : int, optional
        Processes to use (default :func:`default_jobs`): with 2 or more, the
        bound runs in a worker process of its own while this one solves DP and
        NLP; the grid-study DPs take further workers, or wait for the bound's
        worker or for this process after the NLP, whichever is free first. Each
        process runs one thread while another is busy (no more threads than
        processes); the figures are the same wherever a solve runs.
    progress : bool
        Progress bars on stderr (the worker processes show none).
    bound : bool
        Compute the certified lower bound and check every answer against it
        (``settings["bound_skipped"]`` says why when it cannot be computed).
    workers : Workers, optional
        Worker processes the caller keeps for later work and closes (default: own).

    Returns
    -------
    Comparison
    """
    grid = grid or GRIDS["default"]
    formulation = formulation or formulation_for(problem)
    pair = _Pair(formulation, grid, nlp, relaxation, nlp_options, progress)
    tol = _tolerances(problem, grid, terminal_tolerance, gap_tolerance_rel, grid_tolerance_rel)
    settings = _settings(problem, pair, refine)
    # grid study: a coarser and optionally a refined grid
    aux = [(2.0, coarsened(grid))] if coarser_check else []
    if refine:
        aux.append((0.5, grid.refined(2)))
    dp, nlp_solution, levels, lb = _solve_all(
        problem, pair, aux, settings, jobs=jobs, bound=bound, workers=workers
    )
    study = _grid_study(levels, nlp_solution, lb)
    source = ("refined grid" if refine else "coarser grid") if aux else None
    checks = _checks(dp, nlp_solution, study, source, tol, _gap_allowance(problem, grid))
    if lb is not None:
        answers = {"dp": dp} if nlp_solution is None else {"dp": dp, "nlp": nlp_solution}
        checks.append(ck.above_lower_bound(lb.value_g, answers))
    settings["grid_levels"] = [asdict(lv) for lv in study.levels]
    return Comparison(problem, dp, nlp_solution, study, checks, settings, lb)


def _tolerances(
    problem: EMSProblem,
    grid: HEVGrid,
    terminal: float | None,
    gap_rel: float | None,
    grid_rel: float,
) -> tuple[float, float, float]:
    """The terminal, gap and grid tolerances of the checks: those given, else the defaults."""
    return (
        problem.soc_tolerance if terminal is None else terminal,
        grid_gap_tolerance(grid) if gap_rel is None else gap_rel,
        grid_rel,
    )


def _grid_study(
    levels: list[ck.GridLevel], nlp: Solution | None, lb: LowerBound | None
) -> ck.GridStudy:
    """The grid study, its error bracketed by the NLP's feasible J and the bound."""
    others = {"nlp": float(nlp.cost)} if nlp is not None and nlp.success else {}
    return ck.grid_study(
        levels, others=others, lower_bound_g=math.nan if lb is None else lb.value_g
    )


class _Pair(NamedTuple):
    """What the compared DP and the NLP warm-started from it are solved with."""

    formulation: str
    grid: HEVGrid
    nlp: bool
    relaxation: str
    nlp_options: Any
    progress: bool


def _settings(problem: EMSProblem, pair: _Pair, refine: bool) -> dict[str, Any]:
    """The ``settings`` of a comparison before the solves add theirs."""
    return {
        "formulation": pair.formulation,
        "grid": asdict(pair.grid),
        "relaxation": pair.relaxation,
        "refine": refine,
        "nlp_skipped": None,
        # said plainly: a DP-only linear table makes the two solvers see different maps
        "maps_differ_between_solvers": vehicle_maps_differ_between_backends(problem.vehicle),
        "map_fit": vehicle_fit_reports(problem.vehicle),
    }


def _solve_all(
    problem: EMSProblem,
    pair: _Pair,
    aux: list[tuple[float, HEVGrid]],
    settings: dict[str, Any],
    *,
    jobs: int | None,
    bound: bool,
    workers: Workers | None = None,
) -> tuple[Solution, Solution | None, list[ck.GridLevel], LowerBound | None]:
    """The DP and NLP pair, the grid-study levels (compared grid first) and the bound.

    ``aux`` holds the grid study's ``(spacing, grid)``; records ``bound_skipped``.
    The pool comes from ``workers`` (then left running for the caller) or is this
    call's own (stopped on the way out).
    """
    own = workers is None
    workers = Workers() if own else workers
    n_workers = min(len(aux) + int(bound), max(0, (jobs or default_jobs()) - 1))
    pool = None
    futures = []
    backlog = None
    bound_future = None
    lb: LowerBound | None = None
    # the bound is the longest solve: it gets a worker to itself, submitted first. The
    # grid-study DPs take the other workers; those left over wait for the bound's worker
    # or for this process after the DP and the NLP, whichever is free first (on 2 cores:
    # the bound then the coarser DP beside DP + NLP; one thread per process, no more
    # threads than cores)
    spare = n_workers - int(bound)
    remote = aux[:spare] if n_workers else []
    if n_workers:
        pool = workers.pool(n_workers)
        if bound:
            bound_future = pool.submit(solve_bound, problem, 1)
        futures = [pool.submit(solve_level, *_level_args(problem, pair, h, g)) for h, g in remote]
        queued = [(solve_level, _level_args(problem, pair, h, g)) for h, g in aux[spare:]]
        first = [bound_future, *futures] if bound else futures
        workers.prepare()  # behind the first jobs, before the queued ones
        backlog = Backlog(pool, first, queued) if queued else None
    ahead = None
    if n_workers == 1:  # the worker, free after its jobs, builds the polish's NLP ahead
        start = standby_starter(pool, [f for f in (bound_future, *futures) if f], backlog)
        ahead = functools.partial(_ahead, problem, pair, start, pool.submit, workers.idle)
    try:
        # beside a busy worker a second DP thread only takes the bound's core (the
        # tables still take a thread of their own: a share of that core for 0.5 s)
        threads = 1 if n_workers else None
        dp, nlp_solution = _solve_pair(problem, pair, settings, threads, ahead)

        claimed = set(backlog.claim()) if backlog is not None else set(range(len(aux)))
        levels = [level_of(1.0, pair.grid, dp)] + [f.result() for f in futures]
        for k, (h, g) in enumerate(aux[len(remote) :]):
            if k in claimed:  # a second thread only while no worker is busy
                threads = 1 if backlog is not None and backlog.busy() else None
                levels.append(solve_level(problem, pair.formulation, g, h, pair.progress, threads))
            else:
                levels.append(backlog.result(k))
        if bound:
            found = bound_future.result() if bound_future is not None else solve_bound(problem)
            lb, settings["bound_skipped"] = found
    finally:
        if own:
            workers.close()  # normally idle by now; after Ctrl-C it must not linger
    return dp, nlp_solution, levels, lb


def solve_bound(
    problem: EMSProblem, threads: int | None = None
) -> tuple[LowerBound | None, str | None]:
    """The certified lower bound, or ``None`` and why not (module-level: runs in workers).

    A vehicle whose tables the DP interpolates linearly has no single model to bound,
    and the bound says so (``ValueError``); that is reported, not raised. ``threads``
    as :func:`~hevopt.comparisons.lower_bound.lower_bound`'s (the same value for any).
    """
    try:
        return lower_bound(problem, threads=threads), None
    except ValueError as error:
        return None, str(error)


def _ahead(problem: EMSProblem, pair: _Pair, start, submit, idle, dp_raw: Solution):
    """The worker builds the polish's NLP on the DP's schedule while this one runs the smoothed.

    :func:`hevopt.ocp.hev.twins.announce_fixed`: the twin is used only if the
    polish's NLP is that one, so the numbers are those of a solve here; while
    the worker solves it, this process runs ``idle`` (:meth:`Workers.idle`).
    """
    if not (pair.nlp and dp_raw.success):
        return None
    relaxation, options = pair.relaxation, pair.nlp_options
    return twins.announce_fixed(problem, dp_raw, relaxation, options, start, submit, idle)


def _solve_pair(
    problem: EMSProblem,
    pair: _Pair,
    settings: dict[str, Any],
    threads: int | None = None,
    ahead=None,
) -> tuple[Solution, Solution | None]:
    """DP on ``pair.grid`` (with ``threads``), then the NLP warm-started from it; both replayed.

    One backward thread (beside a busy worker) still computes the tables in a thread
    of its own. ``ahead(dp_raw)``, if given, starts work for the NLP in a worker
    (:func:`_ahead`). Records in ``settings`` whether the NLP ran and from which
    warm start.
    """
    progress = pair.progress
    dp_raw = dp_hev.solve(
        problem,
        pair.formulation,
        pair.grid,
        progress=progress,
        threads=threads,
        tables_thread=True if threads == 1 else None,
    )
    dp = replay_or_failed(problem, dp_raw)
    # the grid as the DP ran it (no split candidates with inertia, hevopt.dp.hev.solve)
    settings["grid"] = dp_raw.settings.get("grid", settings["grid"])
    if not pair.nlp:
        settings["nlp_skipped"] = "not requested"
        return dp, None
    warm = dp_raw if dp_raw.success else "heuristic"
    settings["nlp_warm_start"] = "dp" if dp_raw.success else "heuristic"
    twin = ahead(dp_raw) if ahead is not None else None
    try:
        nlp_raw = solve_nlp(
            problem, warm, relaxation=pair.relaxation, options=pair.nlp_options, progress=progress
        )
    finally:
        if twin is not None:
            twins.forget(twin)
    return dp, replay_or_failed(problem, nlp_raw)


def _gap_allowance(problem: EMSProblem, grid: HEVGrid) -> tuple[float, str]:
    """The DP-NLP gap's allowance for the DP grid (g) and its words (:func:`ck.cost_gap`).

    The DP's SOC-grid error does not shrink with the cycle: one SOC step of charge as
    fuel (:func:`~hevopt.model.evaluate.soc_fuel_equivalent_g`) beside the relative
    tolerance. 3 g on the coarse grid: 17 % of J on UDDS's first 60 s, where that
    DP is 0.95 g (5.4 %) above a DP on a ten times finer SOC grid.
    """
    step = grid.soc_step
    return soc_fuel_equivalent_g(problem, step), f"one DP SOC step, {step:g}, as fuel"


def _checks(
    dp: Solution,
    nlp: Solution | None,
    study: ck.GridStudy,
    grid_source: str | None,
    tolerances: tuple[float, float, float],
    gap_allowance: tuple[float, str] = (0.0, ""),
) -> list[ck.Check]:
    """The checks of one comparison; those needing a grid error only with ``grid_source``.

    ``gap_allowance`` is the DP-NLP gap's grid allowance in g and its source
    (:func:`~hevopt.comparisons.checks.cost_gap`).
    """
    terminal_tolerance, gap_tolerance_rel, grid_tolerance_rel = tolerances
    checks = [
        ck.solver_success(dp, "dp"),
        ck.feasible(dp, "dp"),
        ck.terminal_soc(dp, "dp", terminal_tolerance),
    ]
    if nlp is not None:
        checks += [
            ck.solver_success(nlp, "nlp"),
            ck.feasible(nlp, "nlp"),
            ck.terminal_soc(nlp, "nlp", terminal_tolerance),
            ck.cost_gap(dp, nlp, gap_tolerance_rel, *gap_allowance),
        ]
        if grid_source:
            estimated = math.isfinite(study.error_g)
            source = f"Richardson, {grid_source}" if estimated else "J_dp - LB, no estimate"
            checks.append(ck.nlp_no_worse(dp, nlp, study.error_bound_g, source))
    if grid_source:
        checks.append(ck.grid_convergence(study, grid_tolerance_rel))
    return checks


def default_jobs() -> int:
    """Processes :func:`compare` uses by default: 2 when the machine has them, else 1."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def _level_args(problem: EMSProblem, pair: _Pair, spacing: float, grid: HEVGrid) -> tuple:
    """:func:`solve_level`'s arguments in a worker: no progress bar, one thread."""
    return (problem, pair.formulation, grid, spacing, False, 1)
