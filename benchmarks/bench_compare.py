# SPDX-License-Identifier: MIT
"""Wall time of ``hevopt compare`` (DP exact + NLP + grid-error DP + outputs) on a cycle.

Each run is the real command in a fresh interpreter (start-up and imports
included), with default settings unless told otherwise; the median over
``--repeat`` runs is printed, with the CPU time of the command and its workers
(user + system: the figure to compare on a shared machine) and the phases read
from the files it writes: the compared DP (tables, backward pass), the NLP
(build, derivatives, Ipopt setup and solves), the grid study's DPs and the bound
(wall time of each, in the process that ran it). On 2 cores the bound runs in a
worker, then the coarser DP, beside the DP and the NLP in the main process; then
the worker builds the polish's NLP on the DP's schedule and solves it there when
the polish's NLP is that one (``hevopt.ocp.hev.twins``); last it draws three of
the six figures while the main process draws the other three.
``benchmarks/profile_compare.py`` shows the critical path (phases per process).
Target (issue 28): at most 15 s on 2 quiet cores for UDDS at the default grid
(the bound included).

Run: ``.venv/bin/python benchmarks/bench_compare.py [--cycle udds] [--repeat 3]
[--quick] [-- extra compare arguments]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _checks import check_arguments

TARGET_S = 15.0
PHASES = {
    "dp": ("precompute", "backward", "forward"),
    "nlp": ("build", "derivatives", "setup", "solve"),
}


def run_once(cycle: str, extra: list[str]) -> tuple[float, float, int, dict, dict]:
    """``(wall_s, cpu_s, exit code, summary, phases)`` of one ``hevopt compare``."""
    with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "hevopt.cli", "compare", "--cycle", cycle, "--out", str(out)]
        cmd += ["--no-progress", *extra]
        env = {**os.environ, "MPLBACKEND": "Agg"}
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # its workers included
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        summary_path = out / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        if proc.returncode not in (0, 1):
            print(proc.stdout, proc.stderr, sep="\n", file=sys.stderr)
        return wall, cpu, proc.returncode, summary, _phases(out, summary)


def _phases(out: Path, summary: dict) -> dict[str, float]:
    """Wall seconds per phase, from the solutions' ``timings_s`` and the summary."""
    nan = float("nan")
    phases: dict[str, float] = {}
    for name, parts in PHASES.items():
        path = out / f"{name}.json"
        timings = json.loads(path.read_text()).get("timings_s", {}) if path.exists() else {}
        phases[name] = timings.get("total", nan)
        phases.update({f"{name}.{part}": timings.get(part, nan) for part in parts})
    for level in summary.get("grid_study", {}).get("levels", []):
        if level.get("spacing") != 1.0:
            phases[f"grid {level['spacing']:g}"] = level.get("solve_time_s", nan)
    bound = summary.get("bound") or {}
    phases["bound"] = (bound.get("timings_s") or {}).get("total", nan)
    return phases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="pass --quick to compare")
    parser.add_argument("extra", nargs="*", help="further compare arguments (after --)")
    args = parser.parse_args(argv)
    check_arguments(parser, args, cycle_names=[args.cycle])
    extra = (["--quick"] if args.quick else []) + args.extra
    walls, cpus, phases = [], [], []
    print(f"hevopt compare --cycle {args.cycle} {' '.join(extra)}  ({os.cpu_count()} CPUs)")
    for k in range(args.repeat):
        wall, cpu, code, summary, phase = run_once(args.cycle, extra)
        walls.append(wall)
        cpus.append(cpu)
        phases.append(phase)
        gap = summary.get("gap_rel")
        gap_text = f"{gap:+.3%} (lower: {summary.get('lower')})" if gap is not None else "-"
        print(
            f"run {k + 1}: {wall:6.1f} s wall, {cpu:6.1f} s CPU, exit {code}; "
            f"DP-NLP gap {gap_text}; checks {'pass' if summary.get('passed') else 'FAIL'}"
        )
        print("  phases (wall s): " + _phase_text(phase))
    median = statistics.median(walls)
    verdict = "within" if median <= TARGET_S else "OVER"
    print(f"median phases (wall s): {_phase_text(_median_phases(phases))}")
    print(
        f"median {median:.1f} s wall ({statistics.median(cpus):.1f} s CPU) over {len(walls)} "
        f"run(s): {verdict} the {TARGET_S:.0f} s target"
    )
    return 0


def _median_phases(runs: list[dict[str, float]]) -> dict[str, float]:
    names = [name for name in runs[0] if all(name in run for run in runs)] if runs else []
    return {name: statistics.median(run[name] for run in runs) for name in names}


def _phase_text(phases: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.2f}" for name, value in phases.items())


if __name__ == "__main__":
    sys.exit(main())
