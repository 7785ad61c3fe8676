# SPDX-License-Identifier: MIT
"""One result type for every solver (DP, NLP, replay).

Modelled on python-control's ``OptimalControlResult``: success flag, status,
cost and its parts, time series, timings and the settings that produced it.
A solution saves as plain files: ``<stem>.json`` (scalars, settings, diagnostics)
plus ``<stem>_nodes.csv`` (quantities at the N+1 time nodes, e.g. SOC) and
``<stem>_stages.csv`` (quantities of the N stages, e.g. controls, fuel rate).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Path):
        return str(value)
    return value


@dataclass
class Solution:
    """Result of a DP solve, an NLP solve or a replay.

    Attributes
    ----------
    solver : str
        ``"dp"``, ``"nlp"`` or ``"replay"`` (free text for user solvers).
    success : bool
        True when the solver reports success *and* the solution meets its own
        terminal constraint within the stated tolerance.
    status : str
        Short machine-readable status (e.g. ``"solved"``, ``"infeasible"``,
        Ipopt's return status).
    message : str
        Human-readable explanation, naming the stage or limit when something failed.
    cost : float
        Objective value as the solver defines it (``nan`` when there is none).
    cost_parts : dict[str, float]
        Additive parts of ``cost`` (e.g. ``fuel_g``, ``events_g``, ``ratio_rate_g``).
    time_s : numpy.ndarray
        The N+1 time nodes.
    nodes : dict[str, numpy.ndarray]
        Series of length N+1 (states at the time nodes).
    stages : dict[str, numpy.ndarray]
        Series of length N (controls and stage outputs).
    metrics : dict[str, Any]
        Scalar figures (fuel, events, final-state error, ...).
    timings_s : dict[str, float]
        Wall time per phase in seconds.
    iterations : int or None
        Solver iterations (Ipopt) where meaningful.
    settings : dict[str, Any]
        Grid or relaxation settings that produced the result.
    diagnostics : dict[str, Any]
        Anything else worth keeping (per-stage feasible-set summary, stage objectives).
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

    def to_dict(self) -> dict[str, Any]:
        """Scalars, settings and diagnostics as a JSON-ready dict (no time series)."""
        return _jsonable(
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
        data = json.loads(path.read_text())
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
            cost_parts=data.get("cost_parts", {}),
            time_s=time_s,
            nodes=nodes,
            stages=stages,
            metrics=data.get("metrics", {}),
            timings_s=data.get("timings_s", {}),
            iterations=data.get("iterations"),
            settings=data.get("settings", {}),
            diagnostics=data.get("diagnostics", {}),
        )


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
    if not path.is_file():
        raise FileNotFoundError(f"solution time series not found: {path}")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    names, body = rows[0], rows[1:]
    values = np.array([[float(v) for v in r] for r in body], dtype=float).reshape(len(body), -1)
    return {n: values[:, j] for j, n in enumerate(names)}
