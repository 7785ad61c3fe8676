# SPDX-License-Identifier: MIT
"""Pieces shared by the ``hevopt`` subcommands: problem arguments and outputs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hevopt import cycles
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.model.vehicle_io import load_vehicle
from hevopt.solution import Solution

SUMMARY_METRICS = (
    "fuel_g",
    "fuel_l_per_100km",
    "fuel_corrected_g",
    "fuel_corrected_l_per_100km",
    "engine_events",
    "ratio_rate_ms",
    "ratio_rate_max",
    "soc_final",
    "soc_error",
)
"""Replay metrics every summary reports (plus cost, solve time, success, status)."""


def add_problem_arguments(parser: argparse.ArgumentParser) -> None:
    """``--cycle``, ``--vehicle``, ``--alpha``, ``--beta``, ``--duration``, SOC options."""
    parser.add_argument(
        "--cycle", default="udds", help="bundled cycle name or path to a CSV (default: udds)"
    )
    parser.add_argument("--vehicle", help="vehicle TOML file (default: the built-in vehicle)")
    parser.add_argument(
        "--alpha",
        type=float,
        default=None,
        help=f"engine-event weight, g per event (default {DEFAULT_ALPHA_G})",
    )
    parser.add_argument(
        "--beta",
        type=float,
        default=None,
        help=f"ratio-rate weight, g s^2 (default {DEFAULT_BETA_G_S2})",
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="use only the first DURATION seconds"
    )
    parser.add_argument("--soc-initial", type=float, default=0.6)
    parser.add_argument(
        "--soc-tolerance", type=float, default=1e-4, help="terminal SOC half-width (default 1e-4)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def problem_from_args(args: argparse.Namespace, weighted: bool = True) -> EMSProblem:
    """Build the problem; ``weighted=False`` forces alpha = beta = 0 (basic DP)."""
    cycle = cycles.load(args.cycle)
    if args.duration is not None:
        cycle = cycle.head(args.duration)
    vehicle = load_vehicle(args.vehicle) if args.vehicle else None
    alpha = DEFAULT_ALPHA_G if args.alpha is None else args.alpha
    beta = DEFAULT_BETA_G_S2 if args.beta is None else args.beta
    if not weighted:
        alpha = beta = 0.0
    kwargs = {"vehicle": vehicle} if vehicle is not None else {}
    return EMSProblem(
        cycle,
        alpha_g=alpha,
        beta_g_s2=beta,
        soc_initial=args.soc_initial,
        soc_tolerance=args.soc_tolerance,
        **kwargs,
    )


def summary(solution: Solution) -> dict:
    """The standard figures of a solution (the fields of ``hevopt dp --json``)."""
    m = solution.metrics
    out = {name: m.get(name) for name in SUMMARY_METRICS}
    out["cost"] = solution.cost
    out["cost_parts"] = solution.cost_parts
    out["success"] = bool(solution.success)
    out["status"] = solution.status
    out["message"] = solution.message
    out["solve_time_s"] = m.get("solve_time_s", solution.timings_s.get("total"))
    return out


def write_outputs(solution: Solution, json_path: str | Path, extra: dict | None = None) -> Path:
    """Write the summary JSON at ``json_path`` and the full solution beside it.

    ``out.json`` gets the summary fields (plus ``extra``); ``out_solution.json``,
    ``out_solution_nodes.csv`` and ``out_solution_stages.csv`` hold everything.
    """
    json_path = Path(json_path)
    stem = json_path.with_suffix("")
    files = solution.save(stem.with_name(stem.name + "_solution"))
    data = {**summary(solution), **(extra or {})}
    data["files"] = {k: p.name for k, p in files.items()}
    data["settings"] = solution.settings
    json_path.write_text(json.dumps(_clean(data), indent=2) + "\n")
    return json_path


def print_summary(solution: Solution, title: str) -> None:
    s = summary(solution)
    print(f"{title}: {'success' if s['success'] else 'FAILED'} ({s['status']})")
    if not s["success"]:
        print(f"  {s['message']}")
    if s.get("fuel_g") is None:
        return
    print(
        f"  fuel {s['fuel_g']:.2f} g ({s['fuel_l_per_100km']:.3f} l/100 km), "
        f"engine events {s['engine_events']}, ratio-rate {s['ratio_rate_ms']:.3g} 1/s^2, "
        f"SOC_N - s0 {s['soc_error']:+.2e}, cost J {s['cost']:.3f} g, "
        f"{s['solve_time_s']:.1f} s"
    )


def _clean(value):
    from hevopt.solution import _jsonable

    return _jsonable(value)
