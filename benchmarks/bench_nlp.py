# SPDX-License-Identifier: MIT
"""HEV NLP speed and quality on a full cycle: DP warm start against the cold start.

Default weights, full UDDS. Measured:

* the exact-formulation DP on its default grid (the warm start), ``--dp-repeat`` runs;
* for each relaxation (``fixed``, ``smooth``, ``smooth+polish``), the whole NLP
  solve from the DP answer (every continuation stage, transcription, derivatives,
  solver setup, Ipopt, replay), ``--repeat`` runs;
* the same from the heuristic cold start, ``--cold-repeat`` runs.

Times are medians over the repetitions (the process is warm: the first solve of a
run pays CasADi's and Ipopt's loading, a few tenths of a second, which the median
hides). Target: under 15 s for the warm-started NLP on UDDS on the 2-core
machine. Also printed: replayed cost J against the NLP objective, against the DP's
cost, engine events, Ipopt iterations per stage and the time breakdown. Run::

    python benchmarks/bench_nlp.py [--cycle udds] [--repeat 3] [--dp-cache dp.json]
                                   [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from _checks import check_arguments

from hevopt import cycles
from hevopt.dp import hev as dp_hev
from hevopt.jsonio import to_jsonable
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev
from hevopt.solution import Solution


def timed(function, repeat: int):
    """Median wall time of ``repeat`` calls and the last result."""
    times, result = [], None
    for _ in range(max(repeat, 1)):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times, result


def row(label: str, start: str, solution, median_s: float, dp_cost: float) -> dict:
    m = solution.metrics
    return {
        "relaxation": label,
        "start": start,
        "success": bool(solution.success),
        "cost": solution.cost,
        "objective_nlp": m.get("objective_nlp"),
        "gap_rel": (solution.cost - m["objective_nlp"]) / solution.cost,
        "vs_dp_rel": (solution.cost - dp_cost) / dp_cost,
        "fuel_g": m.get("fuel_g"),
        "engine_events": m.get("engine_events"),
        "ratio_rate_ms": m.get("ratio_rate_ms"),
        "soc_error_nlp": m.get("soc_error_nlp"),
        "soc_error": m.get("soc_error"),
        "iterations": m.get("iterations"),
        "stage_iterations": [s["iterations"] for s in solution.diagnostics["phases"]],
        "stage_objectives": [s["objective"] for s in solution.diagnostics["phases"]],
        "median_s": median_s,
        "timings_s": {k: round(v, 3) for k, v in solution.timings_s.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--duration", type=float, default=None, help="first S seconds only")
    parser.add_argument("--repeat", type=int, default=3, help="warm-started NLP repetitions")
    parser.add_argument("--cold-repeat", type=int, default=1, help="cold-start repetitions")
    parser.add_argument("--dp-repeat", type=int, default=1, help="DP repetitions")
    parser.add_argument(
        "--relaxations", nargs="+", choices=hev.RELAXATIONS, default=list(hev.RELAXATIONS)
    )
    parser.add_argument("--no-cold", action="store_true", help="skip the cold starts")
    parser.add_argument(
        "--dp-cache",
        help="load the DP warm start from this solution JSON if it exists, else save it there "
        "(the DP time is then not measured again)",
    )
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    check_arguments(
        parser,
        args,
        cycle_names=[args.cycle],
        outputs=[("--json", args.json), ("--dp-cache", args.dp_cache)],
    )

    cycle = cycles.load(args.cycle)
    if args.duration:
        cycle = cycle.head(args.duration)
    problem = EMSProblem(cycle, alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2)
    print(
        f"{cycle.name}: {cycle.n_stages} stages, alpha {problem.alpha_g:g} g, "
        f"beta {problem.beta_g_s2:g} g s^2"
    )

    if args.dp_cache and Path(args.dp_cache).is_file():
        try:
            dp = Solution.load(args.dp_cache)
        except (ValueError, OSError) as error:
            parser.error(f"--dp-cache: {error}")
        # a cache of another cycle, duration or vehicle would warm-start the wrong problem
        wanted = json.loads(json.dumps(to_jsonable(problem.describe())))
        if dp.settings.get("problem") != wanted:
            parser.error(
                f"--dp-cache {args.dp_cache}: a DP solution of another problem than "
                f"{cycle.name!r} with these settings; remove it or name another file"
            )
        dp_s = float(dp.timings_s.get("total", float("nan")))
        dp_times = [dp_s]
        origin = f"loaded from {args.dp_cache}, measured then"
    else:
        dp_s, dp_times, dp = timed(
            lambda: dp_hev.solve(problem, "exact", dp_hev.HEVGrid(), progress=False),
            args.dp_repeat,
        )
        origin = f"median of {len(dp_times)}"
        if args.dp_cache:
            dp.save(args.dp_cache)
    print(
        f"DP exact, default grid: {dp_s:.1f} s ({origin}), cost "
        f"{dp.cost:.4f} g, events {dp.metrics['engine_events']}, success {dp.success}"
    )

    rows = []
    for relaxation in args.relaxations:
        runs = [("dp", dp, args.repeat)]
        if not args.no_cold:
            runs.append(("heuristic", "heuristic", args.cold_repeat))
        for start, warm, repeat in runs:
            median_s, _, solution = timed(
                lambda r=relaxation, w=warm: hev.solve(problem, relaxation=r, warm_start=w), repeat
            )
            rows.append(row(relaxation, start, solution, median_s, dp.cost))

    header = (
        f"{'relaxation':14s} {'start':9s} {'ok':3s} {'cost J g':>10s} {'objective':>10s} "
        f"{'gap rel':>9s} {'vs DP':>8s} {'events':>6s} {'iter':>5s} {'time s':>7s}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['relaxation']:14s} {r['start']:9s} {'yes' if r['success'] else 'NO':3s} "
            f"{r['cost']:10.4f} {r['objective_nlp']:10.4f} {r['gap_rel']:9.1e} "
            f"{100 * r['vs_dp_rel']:+7.2f}% {r['engine_events']:6d} {r['iterations']:5d} "
            f"{r['median_s']:7.2f}"
        )
    print()
    for r in rows:
        print(
            f"{r['relaxation']} from {r['start']}: iterations per solve {r['stage_iterations']}, "
            f"timings {r['timings_s']}"
        )
    warm = [r for r in rows if r["start"] == "dp" and r["relaxation"] == "smooth+polish"]
    if warm:
        print(
            f"\nwarm-started smooth+polish NLP: {warm[0]['median_s']:.2f} s "
            f"(target < 15 s); with its DP warm start: {dp_s + warm[0]['median_s']:.1f} s"
        )
    if args.json:
        figures = {
            "cycle": cycle.name,
            "dp": {"median_s": dp_s, "times_s": dp_times, "cost": dp.cost},
            "rows": rows,
        }
        with open(args.json, "w") as f:
            json.dump(to_jsonable(figures), f, indent=2)


if __name__ == "__main__":
    main()
