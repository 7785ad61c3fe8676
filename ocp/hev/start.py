# SPDX-License-Identifier: MIT
"""Starting points of the HEV NLP: a rule-based cold start and any earlier answer.

:func:`heuristic_start` is the cold start; :func:`guess_from` turns a
:class:`~hevopt.solution.Solution` (DP or NLP), a mapping of arrays, ``None`` or
``"heuristic"`` into the arrays the NLP starts from (SOC at the nodes, engine and
EM torques and ratio per stage).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.model.powertrain import input_shaft_demand
from hevopt.ocp.hev.bounds import GUESS_KEYS
from hevopt.solution import Solution

HEURISTIC_ENGINE_POWER_W = 8000.0
"""Cold start: input-shaft power above which the heuristic runs the engine."""

HEURISTIC_ENGINE_SPEED_RADPS = 1800.0 * 2.0 * math.pi / 60.0
"""Cold start: input-shaft speed the heuristic's CVT ratio aims for (1800 rpm)."""


def heuristic_start(
    problem: EMSProblem,
    *,
    engine_power_W: float = HEURISTIC_ENGINE_POWER_W,
    engine_speed_radps: float = HEURISTIC_ENGINE_SPEED_RADPS,
) -> dict[str, np.ndarray]:
    """A simple rule-based start (the cold start the DP warm start is compared with).

    The CVT ratio aims the input shaft at ``engine_speed_radps`` (clipped to the
    ratio range; ``ratio_max`` at standstill). The engine runs, supplying the whole
    input torque up to its full load, where the input-shaft power exceeds
    ``engine_power_W`` and the shaft turns fast enough; otherwise the EM supplies
    (or recovers) the torque within its peak torque and power. SOC is held at its
    initial value. The guess need not be feasible.

    Returns
    -------
    dict
        ``soc`` (N+1), ``engine_torque_Nm``, ``em_torque_Nm``, ``ratio`` (N).
    """
    cycle, vehicle = problem.cycle, problem.vehicle
    engine, em, cvt = vehicle.engine, vehicle.em, vehicle.cvt
    v, a = cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2
    output_speed = np.asarray(input_shaft_demand(vehicle, v, a, 1.0).input_speed_radps)
    moving = output_speed > 0
    ratio = np.where(
        moving,
        np.clip(
            engine_speed_radps / np.where(moving, output_speed, 1.0), cvt.ratio_min, cvt.ratio_max
        ),
        cvt.ratio_max,
    )
    demand = input_shaft_demand(vehicle, v, a, ratio)
    omega = np.asarray(demand.input_speed_radps, dtype=float)
    torque = np.asarray(demand.input_torque_Nm, dtype=float)
    full_load = np.asarray(engine.max_torque_Nm(omega), dtype=float)
    em_limit = np.minimum(em.peak_torque_Nm, em.peak_power_W / np.maximum(omega, 1e-9))
    runs = (
        moving
        & ((torque * omega > engine_power_W) | (torque > em_limit))
        & (omega >= engine.min_speed_radps)
        & (omega <= engine.max_speed_radps)
    )
    engine_torque = np.where(
        runs, np.clip(torque, engine_running_torque_min_Nm(vehicle), full_load), 0.0
    )
    em_torque = np.where(moving, np.clip(torque - engine_torque, -em_limit, em_limit), 0.0)
    return {
        "soc": np.full(cycle.n_stages + 1, problem.soc_initial),
        "engine_torque_Nm": engine_torque,
        "em_torque_Nm": em_torque,
        "ratio": ratio,
    }


def guess_from(problem: EMSProblem, warm_start: Any) -> tuple[dict[str, np.ndarray], str]:
    """Guess arrays and their source from a Solution, a mapping, "heuristic" or None."""
    n = problem.cycle.n_stages
    if warm_start is None or (isinstance(warm_start, str) and warm_start == "heuristic"):
        return heuristic_start(problem), "heuristic"
    if isinstance(warm_start, str):
        raise ValueError(f"warm_start must be a Solution, None or 'heuristic', got {warm_start!r}")
    if isinstance(warm_start, Solution):
        stages, nodes = warm_start.stages, warm_start.nodes
        source = f"solution:{warm_start.solver}"
        if "engine_torque_Nm" not in stages or "em_torque_Nm" not in stages:
            if "split" not in stages or "ratio" not in stages:
                raise ValueError(
                    "warm_start: the solution has neither torques nor split and ratio per stage"
                )
            replay = evaluate(problem, stages["ratio"], split=stages["split"])
            stages, nodes = replay.stages, replay.nodes
        guess = {
            "soc": nodes.get("soc"),
            "engine_torque_Nm": stages["engine_torque_Nm"],
            "em_torque_Nm": stages["em_torque_Nm"],
            "ratio": stages["ratio"],
        }
        if guess["soc"] is None:
            guess["soc"] = evaluate(
                problem,
                guess["ratio"],
                engine_torque_Nm=guess["engine_torque_Nm"],
                em_torque_Nm=guess["em_torque_Nm"],
            ).nodes["soc"]
    elif isinstance(warm_start, Mapping):
        missing = [k for k in GUESS_KEYS if k not in warm_start]
        if missing:
            raise ValueError(f"warm_start: the mapping lacks {missing}")
        guess, source = {k: warm_start[k] for k in GUESS_KEYS}, "dict"
    else:
        raise TypeError(
            f"warm_start must be a Solution, a mapping, None or 'heuristic', got {type(warm_start)}"
        )
    out = {}
    for key in GUESS_KEYS:
        value = np.asarray(guess[key], dtype=float).ravel()
        expected = n + 1 if key == "soc" else n
        if value.size != expected:
            raise ValueError(f"warm_start: {key} has {value.size} values, expected {expected}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"warm_start: {key} is not finite")
        out[key] = value
    return out, source
