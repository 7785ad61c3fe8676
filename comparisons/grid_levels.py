# SPDX-License-Identifier: MIT
"""One level of the grid study: the DP on one grid, replayed through the exact model.

:func:`~hevopt.comparisons.compare.compare` runs the levels in its workers
(:func:`solve_level` is module-level so that a worker process can run it) and
judges them with :func:`~hevopt.comparisons.checks.grid_study`.
"""

from __future__ import annotations

import math
from dataclasses import asdict

from hevopt.comparisons import checks as ck
from hevopt.comparisons.replay import replay
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import HEVGrid
from hevopt.model.ems import EMSProblem
from hevopt.solution import Solution


def solve_level(
    problem: EMSProblem,
    formulation: str,
    grid: HEVGrid,
    spacing: float,
    progress: bool = False,
    threads: int | None = None,
) -> ck.GridLevel:
    """DP optimum on one grid of the grid study, replayed (module-level: runs in workers).

    Replayed like the compared DP: the study's costs are all the exact model's, and a
    feasible one is an upper bound of the optimum (:func:`~hevopt.comparisons.checks.
    grid_study`). ``threads`` as :func:`hevopt.dp.hev.solve`'s (the same optimum for any).
    """
    solution = dp_hev.solve(problem, formulation, grid, progress=progress, threads=threads)
    return level_of(spacing, grid, replay_or_failed(problem, solution))


def replay_or_failed(problem: EMSProblem, solution: Solution) -> Solution:
    """Replay a solution; one without controls (a failed solve) is kept as it is."""
    try:
        return replay(problem, solution)
    except ValueError:
        return solution


def level_of(spacing: float, grid: HEVGrid, solution: Solution) -> ck.GridLevel:
    """The grid study's record of one replayed DP ``solution`` on ``grid``."""
    m = solution.metrics
    return ck.GridLevel(
        spacing=spacing,
        grid=solution.settings.get("grid", asdict(grid)),  # as the DP ran it
        cost=float(solution.cost),
        success=bool(solution.success),
        solve_time_s=float(m.get("solve_time_s", solution.timings_s.get("total", math.nan))),
        fuel_g=float(m.get("fuel_g", math.nan)),
        engine_events=m.get("engine_events"),
        ratio_rate_ms=float(m.get("ratio_rate_ms", math.nan)),
    )
