# SPDX-License-Identifier: MIT
"""How the default drivability weights were picked (fuel versus drivability).

Runs basic DP and exact-drivability DP over a grid of (alpha, beta) on a cycle
and prints fuel increase, engine events and ratio-rate criterion for each pair.
The rule behind ``hevopt.model.ems.DEFAULT_ALPHA_G`` / ``DEFAULT_BETA_G_S2``:
among the pairs whose fuel increase over basic DP is at most 3 % (well inside the
4.5 % of the paper, Advances in Mechanical Engineering 2019,
doi:10.1177/1687814018824811), take the one with the fewest engine events, ties broken by the
lower ratio-rate criterion. Run::

    python benchmarks/tradeoff.py --cycle udds [--soc-step 0.002]

Measured on UDDS at soc_step 0.002 (41 x 41 controls), 2026-12-13: basic
339.8 g / 158 events / 0.0473 s^-2. Within 3 %: alpha = 0.25 keeps 46-48 events
(+1.6 to +2.3 %); alpha = 0.5, beta = 0.05 gives 38 events (+2.3 %); alpha = 0.5,
beta = 0.2 gives 36 events, 0.0086 s^-2 at +2.9 % (the pick); beta = 0.5 and
alpha = 1 cross 3 % (+3.4 % and +5.7 % at beta = 0.05).
"""

from __future__ import annotations

import argparse
import json

from _checks import check_arguments

from hevopt import cycles
from hevopt.clitools import float_list
from hevopt.dp.hev import HEVGrid, solve
from hevopt.model.ems import EMSProblem


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--soc-step", type=float, default=0.002)
    parser.add_argument("--alpha", type=float_list, default=[0.25, 0.5, 1.0, 2.0])
    parser.add_argument("--beta", type=float_list, default=[0.05, 0.2, 0.5, 2.0])
    parser.add_argument("--max-fuel-increase", type=float, default=3.0, help="percent")
    parser.add_argument("--json", help="write the table here")
    args = parser.parse_args()
    check_arguments(parser, args, cycle_names=[args.cycle], outputs=[("--json", args.json)])
    grid = HEVGrid(soc_step=args.soc_step)
    problem = EMSProblem(cycles.load(args.cycle))
    basic = solve(problem, "basic", grid, progress=False)
    base = basic.metrics
    print(
        f"basic: fuel {base['fuel_g']:.2f} g, events {base['engine_events']}, "
        f"ratio-rate {base['ratio_rate_ms']:.4g}"
    )
    rows = []
    print(f"{'alpha':>6} {'beta':>6} {'fuel g':>8} {'+%':>6} {'events':>6} {'ratio-rate':>10}")
    for alpha in args.alpha:
        for beta in args.beta:
            m = solve(problem.with_weights(alpha, beta), "exact", grid, progress=False).metrics
            increase = 100.0 * (m["fuel_g"] / base["fuel_g"] - 1.0)
            rows.append(
                {
                    "alpha_g": alpha,
                    "beta_g_s2": beta,
                    "fuel_g": m["fuel_g"],
                    "fuel_increase_pct": increase,
                    "engine_events": m["engine_events"],
                    "ratio_rate_ms": m["ratio_rate_ms"],
                }
            )
            print(
                f"{alpha:6.2f} {beta:6.2f} {m['fuel_g']:8.2f} {increase:6.2f} "
                f"{m['engine_events']:6d} {m['ratio_rate_ms']:10.4g}",
                flush=True,
            )
    ok = [r for r in rows if r["fuel_increase_pct"] <= args.max_fuel_increase]
    if ok:
        pick = min(ok, key=lambda r: (r["engine_events"], r["ratio_rate_ms"]))
        print(f"pick: alpha = {pick['alpha_g']}, beta = {pick['beta_g_s2']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"basic": base, "rows": rows}, f, indent=2, default=str)


if __name__ == "__main__":
    main()
