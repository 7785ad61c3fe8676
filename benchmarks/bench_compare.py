# SPDX-License-Identifier: MIT
"""Wall time of ``hevopt compare`` (DP exact + NLP + grid-error DP + outputs) on a cycle.

Each run is the real command in a fresh interpreter (start-up and imports
included), with default settings unless told otherwise; the median over
``--repeat`` runs is printed, with the phases read from ``summary.json``.
Target: under 20 s on 2 cores for UDDS at the default grid (the bound included).

Run: ``.venv/bin/python benchmarks/bench_compare.py [--cycle udds] [--repeat 3]
[--quick] [-- extra compare arguments]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _checks import check_arguments

TARGET_S = 20.0


def run_once(cycle: str, extra: list[str]) -> tuple[float, int, dict]:
    with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "hevopt.cli", "compare", "--cycle", cycle, "--out", str(out)]
        cmd += ["--no-progress", *extra]
        env = {**os.environ, "MPLBACKEND": "Agg"}
        start = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        summary_path = out / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        if proc.returncode not in (0, 1):
            print(proc.stdout, proc.stderr, sep="\n", file=sys.stderr)
        return wall, proc.returncode, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="pass --quick to compare")
    parser.add_argument("extra", nargs="*", help="further compare arguments (after --)")
    args = parser.parse_args(argv)
    check_arguments(parser, args, cycle_names=[args.cycle])
    extra = (["--quick"] if args.quick else []) + args.extra
    walls = []
    print(f"hevopt compare --cycle {args.cycle} {' '.join(extra)}  ({os.cpu_count()} CPUs)")
    for k in range(args.repeat):
        wall, code, summary = run_once(args.cycle, extra)
        walls.append(wall)
        solvers = summary.get("solvers", {})
        phases = ", ".join(
            f"{name} {rec.get('solve_time_s') or float('nan'):.1f} s"
            for name, rec in solvers.items()
        )
        gap = summary.get("gap_rel")
        gap_text = f"{gap:+.3%} (lower: {summary.get('lower')})" if gap is not None else "-"
        print(
            f"run {k + 1}: {wall:6.1f} s wall, exit {code}; solves: {phases}; "
            f"DP-NLP gap {gap_text}; checks {'pass' if summary.get('passed') else 'FAIL'}"
        )
    median = statistics.median(walls)
    verdict = "within" if median <= TARGET_S else "OVER"
    print(f"median {median:.1f} s over {len(walls)} run(s): {verdict} the {TARGET_S:.0f} s target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
