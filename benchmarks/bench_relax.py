# SPDX-License-Identifier: MIT
"""Cold-start relaxations of the engine on/off decision against the exact DP.

For each cycle and each weight setting (``default``: alpha 0.5 g, beta 0.2 g s^2;
``zero``: alpha = beta = 0), every relaxation of :data:`hevopt.ocp.hev.RELAXATIONS`
asked for (default: ``smooth+costate``, ``poc+costate``) is solved from
the heuristic cold start (no DP information), its answer replayed by the exact
model; the table gives the replayed J, its gap to the exact DP's J on the default
grid, the events, Ipopt iterations, wall time and the replayed J of the first
fixed-schedule polish (before any costate re-scheduling), and per case the best feasible
cold-start answer. Target: best within 1 % of the DP's J.

The DP references are computed once and cached (``--dp-cache``, a JSON of costs)
because they take 40-140 s per cycle. Run::

    python benchmarks/bench_relax.py [--cycles udds hwfet nedc wltc]
        [--weights default zero] [--relaxations poc complementarity]
        [--duration S] [--dp-cache dp_refs.json] [--json out.json]

``--study`` times the command ``hevopt relax --cycle C --out DIR`` with its
defaults instead (one subprocess per repeat, per cycle of ``--cycles``; target:
under 3 minutes on UDDS with 2 cores) and prints each wall time and their median::

    python benchmarks/bench_relax.py --study --cycles udds [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _checks import check_arguments

from hevopt import cycles
from hevopt.dp import hev as dp_hev
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev

WEIGHTS = {"default": (DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2), "zero": (0.0, 0.0)}


def problem_of(name: str, weights: str, duration: float | None) -> EMSProblem:
    cycle = cycles.load(name)
    if duration:
        cycle = cycle.head(duration)
    alpha, beta = WEIGHTS[weights]
    return EMSProblem(cycle, alpha_g=alpha, beta_g_s2=beta)


def dp_reference(problem: EMSProblem, key: str, cache: Path | None) -> dict:
    """The exact DP's J on the default grid, from the cache or computed (and cached)."""
    refs = json.loads(cache.read_text()) if cache and cache.is_file() else {}
    if key not in refs:
        start = time.perf_counter()
        dp = dp_hev.solve(problem, "exact", dp_hev.HEVGrid(), progress=False)
        refs[key] = {
            "cost": dp.cost,
            "success": bool(dp.success),
            "events": dp.metrics["engine_events"],
            "time_s": time.perf_counter() - start,
        }
        if cache:
            cache.write_text(json.dumps(refs, indent=1))
    return refs[key]


def run_case(problem: EMSProblem, relaxation: str, dp_cost: float) -> dict:
    start = time.perf_counter()
    solution = hev.solve(problem, relaxation=relaxation, warm_start="heuristic")
    elapsed = time.perf_counter() - start
    polished = [
        ph["replay_cost"]
        for ph in solution.diagnostics.get("phases", [])
        if ph["name"] == "polish" and ph["replay_success"]
    ]
    return {
        "relaxation": relaxation,
        "start": "heuristic",
        "feasible": bool(solution.success),
        "cost": float(solution.cost),
        "gap_to_dp_rel": (solution.cost - dp_cost) / dp_cost,
        "engine_events": int(solution.metrics["engine_events"]),
        "iterations": int(solution.iterations),
        "time_s": elapsed,
        "polish_cost": polished[0] if polished else float("nan"),
        "phases": [ph["name"] for ph in solution.diagnostics.get("phases", [])],
    }


STUDY_TARGET_S = 180.0
"""``hevopt relax --cycle udds`` with its defaults must finish within 3 minutes."""


def time_study(name: str, repeats: int, extra: list[str]) -> list[float]:
    """Wall and CPU times (s) of ``hevopt relax --cycle name`` (defaults), one process each.

    The CPU time is the command's and its worker processes' (user + system): on a
    machine shared with other jobs the wall time grows, this does not much, and
    half of it is what two idle cores need at best.
    """
    times, cpu = [], []
    for repeat in range(repeats):
        with tempfile.TemporaryDirectory(prefix="hevopt-bench-relax-") as tmp:
            command = [sys.executable, "-m", "hevopt.cli", "relax", "--cycle", name]
            command += ["--out", f"{tmp}/out", "--no-progress", *extra]
            start = time.perf_counter()
            cpu_before = _children_cpu_s()
            done = subprocess.run(command, capture_output=True, text=True, check=False)
            times.append(time.perf_counter() - start)
            cpu.append(_children_cpu_s() - cpu_before)
        if repeat == 0:
            print(done.stdout, end="", flush=True)
        status = "ok" if done.returncode == 0 else f"exit {done.returncode}"
        print(
            f"{name}: repeat {repeat + 1}: {times[-1]:.1f} s wall, {cpu[-1]:.1f} s CPU ({status})",
            flush=True,
        )
        if done.returncode not in (0, 1):
            print(done.stderr, file=sys.stderr)
    return times, cpu


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # waited-for descendants too
    return usage.ru_utime + usage.ru_stime


def main_study(args) -> None:
    extra = ["--duration", f"{args.duration:g}"] if args.duration else []
    for name in args.cycles:
        times, cpu = time_study(name, args.repeats, extra)
        median = statistics.median(times)
        verdict = "ok" if median < STUDY_TARGET_S else "MISSED"
        print(
            f"hevopt relax --cycle {name}: median {median:.1f} s wall over {len(times)} "
            f"run(s) (min {min(times):.1f}, max {max(times):.1f}), median CPU "
            f"{statistics.median(cpu):.1f} s; target < {STUDY_TARGET_S:g} s wall: {verdict}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", nargs="+", default=["udds", "hwfet", "nedc", "wltc"])
    parser.add_argument("--weights", nargs="+", choices=list(WEIGHTS), default=list(WEIGHTS))
    parser.add_argument(
        "--relaxations",
        nargs="+",
        choices=hev.RELAXATIONS,
        default=["smooth+costate", "poc+costate"],
    )
    parser.add_argument("--duration", type=float, default=None, help="first S seconds only")
    parser.add_argument("--dp-cache", default=None, help="JSON cache of the DP references")
    parser.add_argument("--json", help="write the rows here")
    parser.add_argument(
        "--study", action="store_true", help="time `hevopt relax --cycle C` (defaults) instead"
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs per cycle with --study")
    args = parser.parse_args()
    check_arguments(
        parser,
        args,
        cycle_names=args.cycles,
        outputs=[("--json", args.json), ("--dp-cache", args.dp_cache)],
    )
    if args.study:
        main_study(args)
        return
    cache = Path(args.dp_cache) if args.dp_cache else None

    header = (
        f"{'cycle':6s} {'weights':8s} {'relaxation':16s} {'start':9s} {'ok':3s} "
        f"{'J g':>10s} {'vs DP':>8s} {'events':>6s} {'iter':>5s} {'time s':>7s} "
        f"{'J polish':>9s}"
    )
    print(header)
    print("-" * len(header), flush=True)
    rows, best = [], []
    for name in args.cycles:
        for weights in args.weights:
            problem = problem_of(name, weights, args.duration)
            key = f"{name}:{weights}" + (f":{args.duration:g}s" if args.duration else "")
            dp = dp_reference(problem, key, cache)
            case = []
            for relaxation in args.relaxations:
                r = {"cycle": name, "weights": weights, "dp_cost": dp["cost"]}
                r.update(run_case(problem, relaxation, dp["cost"]))
                case.append(r)
                print(
                    f"{name:6s} {weights:8s} {r['relaxation']:16s} {r['start']:9s} "
                    f"{'yes' if r['feasible'] else 'NO':3s} {r['cost']:10.3f} "
                    f"{100 * r['gap_to_dp_rel']:+7.2f}% {r['engine_events']:6d} "
                    f"{r['iterations']:5d} {r['time_s']:7.1f} {r['polish_cost']:9.3f}",
                    flush=True,
                )
            feasible = [r for r in case if r["feasible"]]
            if feasible:
                top = min(feasible, key=lambda r: r["cost"])
                best.append(top)
                print(
                    f"{name:6s} {weights:8s} DP J {dp['cost']:.3f} g ({dp['events']} events); "
                    f"best cold start {top['relaxation']}: {100 * top['gap_to_dp_rel']:+.2f}%",
                    flush=True,
                )
            rows.extend(case)
    print("\nbest cold-start pipeline per case (target: within 1 % of the DP's J):")
    for r in best:
        mark = "ok" if r["gap_to_dp_rel"] <= 0.01 else "MISSED"
        print(
            f"  {r['cycle']:6s} {r['weights']:8s} {r['relaxation']:16s} "
            f"{100 * r['gap_to_dp_rel']:+.2f}% {mark}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "best": best}, indent=1))


if __name__ == "__main__":
    main()
