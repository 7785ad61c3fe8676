# SPDX-License-Identifier: MIT
"""One result type for every solver (DP, NLP, replay), and its schema.

Modelled on python-control's ``OptimalControlResult``: success flag, status,
cost and its parts, time series, timings and the settings that produced it.
A solution saves as plain files: ``<stem>.json`` (scalars, settings, diagnostics)
plus ``<stem>_nodes.csv`` (quantities at the N+1 time nodes, e.g. SOC) and
``<stem>_stages.csv`` (quantities of the N stages, e.g. controls, fuel rate).

The schema
----------
Every producer (the DP engines, the NLP, the replay, every command) returns the
same shape, documented field by field in ``docs/solution_schema.md`` and checked
by :meth:`Solution.check_schema`:

- ``status`` is one of :data:`STATUSES`; ``success`` is True only with
  ``"solved"``; the solver's native words (Ipopt's return status, the DP's first
  infeasible stage) go in ``message``;
- ``cost_parts`` has the keys :data:`GENERIC_COST_PARTS` (a generic
  :class:`~hevopt.problem.Problem`, possibly with further named terms) or
  exactly :data:`HEV_COST_PARTS` (the HEV problem);
- ``metrics`` holds only scalars (numbers, strings, bools; ``None`` for a figure
  that could not be formed);
- ``diagnostics["feasible_set"]`` is a dict of equal-length lists (columns, one
  entry per stage); ``diagnostics["phases"]`` a list of dicts (one per solver
  phase, e.g. a continuation step).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np

from hevopt.jsonio import to_jsonable

_jsonable = to_jsonable  # the name older callers import; new code uses hevopt.jsonio

STATUSES = ("solved", "infeasible", "max_iterations", "failed")
"""Every value ``Solution.status`` may take.

``"solved"``: the solver converged and its answer is feasible (terminal set met);
``"infeasible"``: no feasible answer exists or was found (DP: the feasible set
empties; NLP: Ipopt reports local infeasibility; replay: a margin or the terminal
set is violated); ``"max_iterations"``: an iteration or time limit stopped the
solver; ``"failed"``: anything else (a numerical failure, an exception).
"""

SUCCESS_STATUS = "solved"
"""The only status with ``success=True``."""

GENERIC_COST_PARTS = ("stage", "terminal")
"""``cost_parts`` keys of a generic Problem's solution: summed stage cost, terminal cost."""

HEV_COST_PARTS = ("fuel_g", "events_g", "ratio_rate_g")
"""``cost_parts`` keys of an HEV solution: fuel, alpha x engine events, beta x ratio-rate sum."""

_IPOPT_STATUS = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "solved",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iterations",
    "Maximum_CpuTime_Exceeded": "max_iterations",
    "Maximum_WallTime_Exceeded": "max_iterations",
}


class SchemaError(ValueError):
    """A solution that does not follow the result schema; the message lists every problem."""


def status_from_ipopt(return_status: str) -> str:
    """The schema status of an Ipopt return status (``"Solve_Succeeded"`` -> ``"solved"``).

    Parameters
    ----------
    return_status : str
        Ipopt's ``return_status`` as CasADi reports it.

    Returns
    -------
    str
        One of :data:`STATUSES`; statuses not listed (restoration failure, an
        error in a user function, ...) are ``"failed"``.
    """
    return _IPOPT_STATUS.get(str(return_status), "failed")


def _is_scalar(value: Any) -> bool:
    # None stands for a figure that could not be formed (nan, as JSON stores it)
    return value is None or (
        isinstance(value, Real | str | bool | np.generic) and np.ndim(value) == 0
    )


def _json_float(value: Any) -> float:
    """A float read back from :func:`~hevopt.jsonio.to_jsonable` (``None`` and ``"inf"``)."""
    return math.nan if value is None else float(value)


@dataclass
class Solution:
    """Result of a DP solve, an NLP solve or a replay.

    Attributes
    ----------
    solver : str
        ``"dp"``, ``"nlp"`` or ``"replay"`` (free text for user solvers).
    success : bool
        True only when ``status`` is ``"solved"`` and the solution meets its own
        terminal constraint (and, for a replay, every model margin).
    status : str
        One of :data:`STATUSES`: ``"solved"``, ``"infeasible"``,
        ``"max_iterations"``, ``"failed"``.
    message : str
        Human-readable explanation in the solver's native words (Ipopt's return
        status, the DP's first infeasible stage), naming the stage or limit when
        something failed.
    cost : float
        Objective value as the solver defines it (``nan`` when there is none).
    cost_parts : dict[str, float]
        Additive parts of ``cost``: ``stage`` and ``terminal`` for a generic
        Problem (:data:`GENERIC_COST_PARTS`), ``fuel_g``, ``events_g`` and
        ``ratio_rate_g`` for the HEV problem (:data:`HEV_COST_PARTS`).
    time_s : numpy.ndarray
        The N+1 time nodes.
    nodes : dict[str, numpy.ndarray]
        Series of length N+1 (states at the time nodes).
    stages : dict[str, numpy.ndarray]
        Series of length N (controls and stage outputs).
    metrics : dict[str, Any]
        Scalar figures only (numbers, strings, bools: fuel, events, final-state
        error, ...).
    timings_s : dict[str, float]
        Wall time per phase in seconds.
    iterations : int or None
        Solver iterations (Ipopt) where meaningful.
    settings : dict[str, Any]
        Grid or relaxation settings that produced the result.
    diagnostics : dict[str, Any]
        Anything else worth keeping. Shapes fixed by the schema:
        ``feasible_set`` a dict of equal-length lists (one entry per stage),
        ``phases`` a list of dicts (one per solver phase, e.g. continuation step).
    """

    solver: str
    success: bool
    status: str
    message: str = ""
    cost: float = math.nan
    cost_parts: dict[str, float] = field(default_factory=dict)
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nodes: dict[str, np.ndarray] = field(default_factory=dict)
    stages: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    iterations: int | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def n_stages(self) -> int:
        return max(len(self.time_s) - 1, 0)

    def check_schema(self) -> Solution:
        """Raise :class:`SchemaError` unless the solution follows the result schema.

        Checks the status word, ``success`` against it, the cost-part keys, that
        every metric is a scalar, the lengths of the time series (N+1 nodes, N
        stages) and the shapes of ``diagnostics["feasible_set"]`` and
        ``diagnostics["phases"]`` (see :func:`schema_problems`).

        Returns
        -------
        Solution
            ``self``, so that a producer can ``return solution.check_schema()``.

        Raises
        ------
        SchemaError
            One line naming the solver and every problem found.
        """
        problems = schema_problems(self)
        if problems:
            raise SchemaError(
                f"{self.solver} solution breaks the result schema: " + "; ".join(problems)
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """Scalars, settings and diagnostics as a JSON-ready dict (no time series)."""
        return to_jsonable(
            {
                "solver": self.solver,
                "success": bool(self.success),
                "status": self.status,
                "message": self.message,
                "cost": float(self.cost),
                "cost_parts": self.cost_parts,
                "metrics": self.metrics,
                "timings_s": self.timings_s,
                "iterations": self.iterations,
                "settings": self.settings,
                "diagnostics": self.diagnostics,
                "n_stages": self.n_stages,
            }
        )

    def save(self, stem: str | Path) -> dict[str, Path]:
        """Write ``<stem>.json``, ``<stem>_nodes.csv`` and ``<stem>_stages.csv``.

        Returns the paths written, keyed ``json``, ``nodes``, ``stages``.
        """
        stem = Path(stem)
        if stem.suffix == ".json":
            stem = stem.with_suffix("")
        stem.parent.mkdir(parents=True, exist_ok=True)
        paths = {
            "json": stem.with_name(stem.name + ".json"),
            "nodes": stem.with_name(stem.name + "_nodes.csv"),
            "stages": stem.with_name(stem.name + "_stages.csv"),
        }
        data = self.to_dict()
        data["files"] = {"nodes": paths["nodes"].name, "stages": paths["stages"].name}
        paths["json"].write_text(json.dumps(data, indent=2) + "\n")
        t = np.asarray(self.time_s, dtype=float)
        _write_csv(paths["nodes"], {"time_s": t, **self.nodes})
        _write_csv(paths["stages"], {"time_s": t[:-1] if t.size else t, **self.stages})
        return paths

    @classmethod
    def load(cls, path: str | Path) -> Solution:
        """Read a solution written by :meth:`save` (give the ``.json`` path or the stem)."""
        path = Path(path)
        if path.suffix != ".json":
            path = path.with_name(path.name + ".json")
        if not path.is_file():
            raise FileNotFoundError(f"solution file not found: {path}")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path}: not a solution file ({error})") from None
        if not isinstance(data, dict):
            kind = type(data).__name__
            raise ValueError(f"{path}: not a solution file (a JSON {kind}, not an object)")
        missing = [key for key in ("solver", "success", "status") if key not in data]
        if missing:
            raise ValueError(f"{path}: not a solution file (no {', '.join(map(repr, missing))})")
        files = data.get("files", {})
        nodes = _read_csv(path.with_name(files.get("nodes", path.stem + "_nodes.csv")))
        stages = _read_csv(path.with_name(files.get("stages", path.stem + "_stages.csv")))
        time_s = nodes.pop("time_s", np.zeros(0))
        stages.pop("time_s", None)
        cost = data.get("cost")
        return cls(
            solver=data["solver"],
            success=bool(data["success"]),
            status=data["status"],
            message=data.get("message", ""),
            cost=math.nan if cost is None else float(cost),
            cost_parts={k: _json_float(v) for k, v in data.get("cost_parts", {}).items()},
            time_s=time_s,
            nodes=nodes,
            stages=stages,
            metrics=data.get("metrics", {}),
            timings_s=data.get("timings_s", {}),
            iterations=data.get("iterations"),
            settings=data.get("settings", {}),
            diagnostics=data.get("diagnostics", {}),
        )

    @classmethod
    def from_exception(
        cls,
        solver: str,
        error: BaseException,
        time_s: np.ndarray,
        elapsed_s: float,
        settings: dict | None = None,
    ) -> Solution:
        """A ``failed`` Solution for a solve that raised, naming the exception.

        Harnesses that run many solves (``compare``, the relaxation study) keep
        going after one fails; this is the record they keep of it.
        """
        return cls(
            solver=solver,
            success=False,
            status="failed",
            message=f"{solver.upper()} raised {type(error).__name__}: {error}",
            time_s=np.asarray(time_s, dtype=float).copy(),
            timings_s={"total": float(elapsed_s)},
            settings=dict(settings or {}),
        )


def schema_problems(solution: Solution) -> list[str]:
    """Every way ``solution`` departs from the result schema (empty when it follows it).

    Parameters
    ----------
    solution : Solution

    Returns
    -------
    list of str
        One short sentence per problem, naming the field and the offending value.
    """
    problems: list[str] = []
    if solution.status not in STATUSES:
        problems.append(f"status {solution.status!r} is not one of {', '.join(STATUSES)}")
    if not isinstance(solution.success, bool | np.bool_):
        problems.append(f"success must be a bool, got {type(solution.success).__name__}")
    elif solution.success and solution.status != SUCCESS_STATUS:
        problems.append(f"success is True but status is {solution.status!r}, not 'solved'")
    problems += _cost_part_problems(solution.cost_parts)
    for name, value in solution.metrics.items():
        if not _is_scalar(value):
            problems.append(
                f"metrics[{name!r}] is a {type(value).__name__}, not a scalar "
                "(per-stage or nested data belongs in diagnostics)"
            )
    for name, value in solution.timings_s.items():
        if not isinstance(value, Real | np.floating):
            problems.append(f"timings_s[{name!r}] is not a number")
    problems += _series_problems(solution)
    problems += _diagnostics_problems(solution.diagnostics)
    return problems


def _cost_part_problems(parts: Mapping[str, Any]) -> list[str]:
    out = [f"cost_parts[{k!r}] is not a number" for k, v in parts.items() if not _is_number(v)]
    keys = set(parts)
    if keys and not (set(GENERIC_COST_PARTS) <= keys or keys == set(HEV_COST_PARTS)):
        out.append(
            f"cost_parts keys {sorted(keys)} are neither {list(GENERIC_COST_PARTS)} (plus named "
            f"terms) nor {list(HEV_COST_PARTS)}"
        )
    return out


def _is_number(value: Any) -> bool:
    return (
        isinstance(value, Real | np.number) and not isinstance(value, bool) and np.ndim(value) == 0
    )


def _series_problems(solution: Solution) -> list[str]:
    out = []
    time_s = np.asarray(solution.time_s)
    if time_s.ndim != 1:
        return [f"time_s must be 1-D, got shape {time_s.shape}"]
    if time_s.size == 0:
        return []
    n = time_s.size - 1
    for where, series, length in (("nodes", solution.nodes, n + 1), ("stages", solution.stages, n)):
        for name, values in series.items():
            shape = np.shape(values)
            if shape != (length,):
                out.append(f"{where}[{name!r}] has shape {shape}, expected ({length},)")
    return out


def _diagnostics_problems(diagnostics: Mapping[str, Any]) -> list[str]:
    out = []
    feasible_set = diagnostics.get("feasible_set")
    if feasible_set is not None:
        if not isinstance(feasible_set, Mapping):
            out.append(
                f"diagnostics['feasible_set'] is a {type(feasible_set).__name__}, "
                "expected a dict of equal-length lists (one column per quantity)"
            )
        else:
            lengths = {
                k: len(v) if isinstance(v, list | tuple | np.ndarray) else None
                for k, v in feasible_set.items()
            }
            if None in lengths.values() or len(set(lengths.values())) > 1:
                out.append(
                    f"diagnostics['feasible_set'] columns must be equal-length lists, got "
                    f"lengths {lengths}"
                )
    phases = diagnostics.get("phases")
    if phases is not None and not (
        isinstance(phases, list | tuple) and all(isinstance(p, Mapping) for p in phases)
    ):
        out.append("diagnostics['phases'] must be a list of dicts (one per solver phase)")
    return out


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float).ravel() for n in names]
    length = arrays[0].size if arrays else 0
    for n, a in zip(names, arrays, strict=True):
        if a.size != length:
            raise ValueError(f"{path.name}: column {n!r} has {a.size} rows, expected {length}")
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for row in zip(*arrays, strict=True):
            writer.writerow([repr(float(v)) for v in row])


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    """The columns of a time-series CSV; a ValueError names the file, row and column."""
    if not path.is_file():
        raise FileNotFoundError(f"solution time series not found: {path}")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as error:
        raise ValueError(f"{path}: not a solution time series (unreadable: {error})") from None
    if not rows:
        return {}
    names, body = rows[0], rows[1:]
    values = np.empty((len(body), len(names)))
    for i, row in enumerate(body):
        if len(row) != len(names):
            raise ValueError(
                f"{path}: line {i + 2} (data row {i + 1}) has {len(row)} cells, "
                f"the header {len(names)}"
            )
        for j, cell in enumerate(row):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise ValueError(
                    f"{path}: line {i + 2} (data row {i + 1}), column {names[j]!r}: "
                    f"{cell!r} is not a number"
                ) from None
    return {n: values[:, j] for j, n in enumerate(names)}
