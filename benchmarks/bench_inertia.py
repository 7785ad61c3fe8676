# SPDX-License-Identifier: MIT
"""The exact HEV DP with the input-side inertia: the compiled pass against the reference path.

Solves the exact DP with ``vehicle.inertia = "on"`` on a cycle (or its first
``--head`` seconds) at a DP grid (the reference grid by default), ``--repeat``
times with the compiled pass over every previous ratio
(:func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum`) and, unless
``--fast-only``, as often with the reference path (the three passes per
previous ratio, ``InertiaRecursion.fast = False``), and prints the median wall
and CPU times of each and both optima (they must agree bit for bit). With
``--counts``, one more compiled solve counts the work of the minimum: (previous
ratio, node) pairs, landings evaluated and controls the bounds skipped one by
one per pair (the same on any number of threads), and times its phases (the
compiled minimum summed over its threads, the model's rows, the bounds' tables,
the slot lines, the candidate groups; the last four are serial or partly so).
The problem has no drivability weights (``EMSProblem``'s defaults, 0 and 0);
with ``--weights`` it has the default weights of ``hevopt compare`` and
``benchmarks/bench_jerk.py --inertia`` (alpha = 0.5 g, beta = 0.2 g s^2), the
problem of issue 28's 375 s.

    python benchmarks/bench_inertia.py [--cycle udds] [--head 120] [--coarse]
                                       [--repeat 1] [--fast-only] [--counts]
                                       [--weights]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from _checks import check_arguments

from hevopt import cycles
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import inertia as hev_inertia
from hevopt.model import default_vehicle
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem

COARSE = dp_hev.HEVGrid(soc_step=0.0025, n_split=21, n_ratio=21)  # hevopt compare's grid


def _solve(problem, grid, fast: bool):
    hev_inertia.InertiaRecursion.fast = fast
    try:
        wall, cpu = time.perf_counter(), time.process_time()
        sol = dp_hev.solve(problem, "exact", grid, progress=False)
        return sol, time.perf_counter() - wall, time.process_time() - cpu
    finally:
        hev_inertia.InertiaRecursion.fast = True


def _counts(problem, grid) -> str:
    """One more compiled solve: the minimum's work per pair and the time of each phase."""
    totals = [0, 0, 0]
    seconds: dict[str, float] = {}
    minimum = hev_inertia.previous_ratio_minimum

    def counting(battery, x, rows, *args, **kwargs):
        out = minimum(battery, x, rows, *args, **kwargs)
        totals[0] += len(rows) * len(x)
        totals[1] += int(out[3])
        totals[2] += int(out[4])
        return out

    def timed(owner, name, label):
        function = getattr(owner, name)

        def run(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                seconds[label] = seconds.get(label, 0.0) + time.perf_counter() - start

        return function, run

    # the minimum's parts run on the pool's threads: its figure is their summed time
    phases = [
        (hev_inertia, "previous_ratio_minimum", "minimum (threads summed)"),
        (hev_inertia.InertiaStages, "load_stage", "model rows"),
        (hev_inertia, "member_floors", "bounds' tables"),
        (hev_inertia.InertiaRecursion, "_slot_lines", "slot lines"),
        (hev_inertia.InertiaStages, "member_groups", "candidate groups"),
    ]
    hev_inertia.previous_ratio_minimum = counting
    saved = []
    for owner, name, label in phases:
        function, run = timed(owner, name, label)
        saved.append((owner, name, function))
        setattr(owner, name, run)
    try:
        _solve(problem, grid, True)
    finally:
        for owner, name, function in saved:
            setattr(owner, name, function)
        hev_inertia.previous_ratio_minimum = minimum
    pairs, evaluated, skipped = totals
    return (
        f"counts     {pairs} (previous ratio, node) pairs; per pair {evaluated / pairs:.1f} "
        f"landings evaluated, {skipped / pairs:.1f} controls skipped one by one\n"
        "phases     " + ", ".join(f"{label} {t:.2f} s" for label, t in seconds.items())
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--head", type=float, default=None, help="first S seconds only")
    parser.add_argument("--coarse", action="store_true", help="hevopt compare's grid")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--fast-only", action="store_true", help="skip the reference path")
    parser.add_argument(
        "--counts", action="store_true", help="count the minimum's work and time its phases"
    )
    parser.add_argument(
        "--weights", action="store_true", help="the default drivability weights (0.5 g, 0.2 g s^2)"
    )
    args = parser.parse_args(argv)
    check_arguments(parser, args, cycle_names=[args.cycle])  # one line and exit 2 if bad
    cycle = cycles.load(args.cycle)
    if args.head is not None:
        try:
            cycle = cycle.head(args.head)
        except ValueError as error:  # a head shorter than one sample
            parser.error(f"--head {args.head:g}: {error}")
    vehicle = dataclasses.replace(default_vehicle(), inertia="on")
    problem = EMSProblem(cycle, vehicle=vehicle)
    if args.weights:
        problem = problem.with_weights(DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2)
    grid = COARSE if args.coarse else dp_hev.HEVGrid()
    # compile (numba cache) outside the timings
    _solve(EMSProblem(cycles.load(args.cycle).head(10.0), vehicle=vehicle), grid, True)
    paths = [("compiled", True)] + ([] if args.fast_only else [("reference", False)])
    weights = f"alpha {problem.alpha_g:g} g, beta {problem.beta_g_s2:g} g s^2"
    print(f"{cycle.name}, {cycle.n_stages} stages, grid {grid}, inertia on, {weights}")
    costs = {}
    for name, fast in paths:
        runs = [_solve(problem, grid, fast) for _ in range(args.repeat)]
        sol = runs[-1][0]
        costs[name] = sol.cost
        wall = statistics.median(r[1] for r in runs)
        cpu = statistics.median(r[2] for r in runs)
        print(
            f"{name:9s}  median wall {wall:8.2f} s  cpu {cpu:8.2f} s  J = {sol.cost!r} g"
            f"  ({'ok' if sol.success else sol.message})"
        )
    if args.counts:
        print(_counts(problem, grid))
    if len(costs) == 2:
        a, b = costs["compiled"], costs["reference"]
        print(f"optimum: identical {a == b}, relative difference {abs(a - b) / abs(b):.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
