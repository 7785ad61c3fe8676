# SPDX-License-Identifier: MIT
"""The outcome of one DP-against-NLP comparison: its summary, its table, its files.

:class:`Comparison` is what :func:`hevopt.comparisons.compare.compare` returns:
the two replayed answers, the grid study, the checks and the certified bound. It
prints as a table (:meth:`Comparison.table`), under it the map note
(:func:`maps_note`) and the bracket ``LB <= J* <= UB`` (:func:`bracket_note`), and
writes ``summary.json``, the time series and the figures (:meth:`Comparison.write`).
"""

from __future__ import annotations

import math
from concurrent.futures import BrokenExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hevopt.comparisons import checks as ck
from hevopt.comparisons.lower_bound import LowerBound
from hevopt.comparisons.tables import format_table, solution_record, write_timeseries
from hevopt.comparisons.workers import Workers
from hevopt.jsonio import to_jsonable, write_json
from hevopt.model.ems import EMSProblem
from hevopt.solution import Solution

__all__ = [
    "WORKER_FIGURES",
    "Comparison",
    "bracket_note",
    "draw_figures",
    "maps_note",
    "warm_up_figures",
]


@dataclass
class Comparison:
    """The outcome of :func:`~hevopt.comparisons.compare.compare`.

    Attributes
    ----------
    problem : EMSProblem
    dp : Solution
        The DP optimum on the compared grid, replayed.
    nlp : Solution or None
        The NLP optimum warm-started from it, replayed (``None`` when skipped).
    grid_study : GridStudy
    checks : list of Check
    settings : dict
        Grid, formulation, relaxation, and what was skipped and why.
    bound : LowerBound or None
        The certified lower bound (``None`` when not asked for or not computable).
    """

    problem: EMSProblem
    dp: Solution
    nlp: Solution | None
    grid_study: ck.GridStudy
    checks: list[ck.Check]
    settings: dict[str, Any] = field(default_factory=dict)
    bound: LowerBound | None = None

    @property
    def lower_bound_g(self) -> float:
        """The certified lower bound of J* (g), ``nan`` when it was not computed."""
        return math.nan if self.bound is None else float(self.bound.value_g)

    @property
    def best_upper_bound(self) -> tuple[float, str]:
        """The lowest replayed feasible J (g) and the solver that found it."""
        return ck.best_upper_bound(self.solutions())

    @property
    def certified_gap_rel(self) -> float:
        """``(UB - LB) / UB``; ``nan`` without a bound or a feasible answer."""
        return ck.certified_gap_rel(self.best_upper_bound[0], self.lower_bound_g)

    def _bound_missing_reason(self) -> str | None:
        """Why there is no finite certified bound (None when there is one or none was asked)."""
        if self.bound is None:
            reason = self.settings.get("bound_skipped")
            return reason.removeprefix("lower_bound: ") if reason else reason
        if not math.isfinite(self.bound.value_g):
            return self.bound.message
        return None

    @property
    def passed(self) -> bool:
        return ck.all_passed(self.checks)

    @property
    def gap_rel(self) -> float:
        return math.nan if self.nlp is None else ck.relative_gap(self.dp, self.nlp)

    @property
    def lower(self) -> str:
        return "n/a" if self.nlp is None else ck.lower_of(self.dp, self.nlp)

    def solutions(self) -> dict[str, Solution]:
        """The replayed solutions by label (``dp``, and ``nlp`` when it ran)."""
        out = {"dp": self.dp}
        if self.nlp is not None:
            out["nlp"] = self.nlp
        return out

    def summary(self) -> dict[str, Any]:
        """Everything of ``summary.json`` except the file list."""
        return to_jsonable(
            {
                "problem": self.problem.describe(),
                "cycle": self.problem.cycle.summary(),
                "settings": self.settings,
                "solvers": {k: solution_record(s) for k, s in self.solutions().items()},
                "gap_rel": self.gap_rel,
                "lower": self.lower,
                "checks": [c.to_dict() for c in self.checks],
                "passed": self.passed,
                "grid_study": self.grid_study.to_dict(),
                "lower_bound": self.lower_bound_g,
                "best_upper_bound": self.best_upper_bound[0],
                "best_upper_bound_solver": self.best_upper_bound[1],
                "certified_gap_rel": self.certified_gap_rel,
                "bound": None if self.bound is None else self.bound.to_dict(),
            }
        )

    def table(self) -> str:
        """The comparison as a plain-text table, then the map note and the checks."""
        notes = [
            maps_note(self.settings.get("maps_differ_between_solvers", [])),
            bracket_note(
                self.lower_bound_g,
                *self.best_upper_bound,
                self.certified_gap_rel,
                skipped=self._bound_missing_reason(),
            ),
        ]
        return format_table(
            self.solutions(), self.checks, self.gap_rel, self.lower, [n for n in notes if n]
        )

    def write(
        self, out_dir: str | Path, *, figures: bool = True, workers: Workers | None = None
    ) -> dict[str, Path]:
        """Write ``summary.json``, ``timeseries.csv``, each solution and the figures.

        With ``workers`` that have a pool (those
        :func:`~hevopt.comparisons.compare.compare` ran in), the figures of
        :data:`WORKER_FIGURES` are drawn there while
        this process writes the rest: the same files either way.

        Returns
        -------
        dict
            Every path written, by role: ``summary``, ``timeseries``, ``<label>``
            (the solution's JSON), ``<label>:nodes`` and ``<label>:stages`` (its
            CSVs) and ``figure:<name>``.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        drawn = _figures(self.solutions(), out, workers) if figures else None
        files: dict[str, Path] = {}
        for label, solution in self.solutions().items():
            saved = solution.save(out / label)
            files[label] = saved["json"]
            files.update({f"{label}:{kind}": saved[kind] for kind in ("nodes", "stages")})
        files["timeseries"] = write_timeseries(out / "timeseries.csv", self.solutions())
        if drawn is not None:
            files.update({f"figure:{name}": path for name, path in drawn().items()})
        data = self.summary()
        data["files"] = {k: p.name for k, p in files.items()}
        files["summary"] = out / "summary.json"
        write_json(files["summary"], data)
        return files


WORKER_FIGURES = ("ratio", "split", "fuel")
"""The figures :meth:`Comparison.write` leaves to a worker: about 1 s of drawing on
UDDS, as much as this process's other three and its files (the worker imported
matplotlib while idle, :func:`hevopt.comparisons.figures.warm_up`; ``hevopt
compare`` has this process import it while the worker solves the polish,
:meth:`~hevopt.comparisons.workers.Workers.idle`)."""


def draw_figures(
    solutions: dict[str, Solution], out: Path, names: tuple[str, ...]
) -> dict[str, Path]:
    """:func:`~hevopt.comparisons.figures.comparison_figures` of ``names`` (for a worker).

    Module-level and light: submitting it imports no matplotlib in this process.
    """
    from hevopt.comparisons.figures import comparison_figures

    return comparison_figures(solutions, out, names=names)


def warm_up_figures() -> None:
    """In a worker that will draw figures: import matplotlib now.

    :func:`~hevopt.comparisons.figures.warm_up`, from a function that is
    module-level and light, so naming it imports no matplotlib here.
    """
    from hevopt.comparisons.figures import warm_up

    warm_up()


def _figures(solutions: dict[str, Solution], out: Path, workers: Workers | None):
    """Start the worker's share of the figures; the returned call draws the rest here.

    That call returns every figure's path in :data:`~hevopt.comparisons.figures.
    FIGURES` order. A pool that is shut down or broken leaves every figure to this
    process; an error in drawing is raised as it would be here.
    """
    pool = workers.active if workers is not None else None
    remote = None
    if pool is not None:  # first: the worker draws while matplotlib is imported here
        try:
            remote = pool.submit(draw_figures, solutions, out, WORKER_FIGURES)
        except RuntimeError:  # shut down: drawn here
            remote = None

    def draw() -> dict[str, Path]:
        from hevopt.comparisons.figures import FIGURES, comparison_figures

        here = [n for n in FIGURES if remote is None or n not in WORKER_FIGURES]
        paths = comparison_figures(solutions, out, names=here)
        if remote is not None:
            try:
                paths.update(remote.result())
            except BrokenExecutor:  # the worker died: drawn here
                paths.update(comparison_figures(solutions, out, names=WORKER_FIGURES))
        return {name: paths[name] for name in FIGURES if name in paths}

    return draw


def bracket_note(
    lower_g: float,
    upper_g: float,
    upper_solver: str,
    gap_rel: float,
    skipped: str | None = None,
) -> str:
    """One line: ``LB <= J* <= UB`` and the certified gap, or why there is no bound.

    ``skipped`` is the reason the bound was not computed (or is not finite); the
    line then says so, so that the screen and ``summary.json`` tell the same story.
    Empty when there is no bound and no reason (the bound was not requested).
    """
    if not math.isfinite(lower_g):
        return f"bracket: no certified lower bound: {skipped}" if skipped else ""
    upper = f"{upper_g:.3f} g ({upper_solver})" if math.isfinite(upper_g) else "none feasible"
    gap = f"; certified gap (UB - LB) / UB = {gap_rel:.3%}" if math.isfinite(gap_rel) else ""
    return f"bracket: LB = {lower_g:.3f} g <= J* <= UB = {upper}{gap}"


def maps_note(roles: list[str]) -> str:
    """One line saying which maps DP and NLP evaluate differently (empty when none)."""
    if not roles:
        return ""
    return (
        f"note: DP and NLP see different maps for {', '.join(roles)} (linear interpolation "
        "of the table for the DP, its spline for the NLP): the gap mixes two models"
    )
