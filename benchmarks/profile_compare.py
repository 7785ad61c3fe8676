# SPDX-License-Identifier: MIT
"""Critical path of one ``hevopt compare``: each phase's wall span and CPU, per process.

The command runs in a fresh interpreter (``--child``) whose phases are timed by
wrapping hevopt's functions from the outside (hevopt itself is not changed): the
imports, the problem, the DP (tables, backward, forward), the NLP (build,
derivatives, Ipopt set-up and each solve), the replays, the outputs (JSON and
CSV files; the figures drawn here are part of ``write``), and in the worker its
start-up, the bound, the figures' warm-up, the grid-study DP, the polish's NLP
built ahead and solved there (``job:twin-build``, ``job:twin-solve``) and its figures;
last the exit (from the command's return to the end of the process). Each line
gives the process (``main`` or ``w1``...), the wall start and end (s since the
interpreter started), the wall span and the CPU time of the span in that
process (all its threads): where the main process waits, its CPU falls behind its
wall span. On a shared machine the wall spans stretch; the CPU column is the one
to compare. The last lines give the exit's wall time, the main process's CPU up
to the command's return and the command's wall time.

Run: ``.venv/bin/python benchmarks/profile_compare.py [--cycle udds]
[-- extra compare arguments]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STARTED = time.time()
LOG_ENV = "HEVOPT_PROFILE_LOG"

# (module, attribute, span name); a "Class.method" attribute wraps a method
WRAPPED = [
    ("hevopt.dp.hev", "solve", "dp"),
    ("hevopt.comparisons.compare", "replay", "replay"),
    ("hevopt.ocp.hev", "solve", "nlp"),
    ("hevopt.ocp.relaxations.solves", "transcribe", "nlp.build"),
    ("hevopt.ocp.relaxations.solves", "run_ipopt", "nlp.ipopt"),
    ("hevopt.ocp.nlp_blocks", "SolverCache.derivatives", "nlp.derivatives"),
    ("hevopt.ocp.nlp_blocks", "SolverCache.solver", "nlp.setup"),
    ("hevopt.comparisons.lower_bound", "lower_bound", "bound"),
    ("hevopt.comparisons.comparison", "Comparison.write", "write"),
    ("hevopt.comparisons.comparison", "write_timeseries", "write.timeseries"),
    ("hevopt.solution", "Solution.save", "write.solution"),
    ("hevopt.comparisons.figures", "comparison_figures", "figures"),
    ("hevopt.comparisons.figures", "warm_up", "figures.warm-up"),
    ("hevopt.comparisons.cli", "problem_from_args", "problem"),
]
LAZY = {"hevopt.comparisons.figures"}  # imported by the command when it draws
# (module, function, span name): jobs a worker runs, wrapped where they are submitted
WORKER_JOBS = [
    ("hevopt.comparisons.compare", "solve_bound", "job:bound"),
    ("hevopt.comparisons.compare", "solve_level", "job:grid-level"),
    ("hevopt.ocp.hev.twins", "prebuild", "job:twin-build"),
    ("hevopt.ocp.hev.twins", "solve_prebuilt", "job:twin-solve"),
]


def _log(name: str, t0: float, t1: float, cpu_s: float) -> None:
    record = {"pid": os.getpid(), "name": name, "t0": t0, "t1": t1, "cpu": cpu_s}
    with open(os.environ[LOG_ENV], "a") as fh:
        fh.write(json.dumps(record) + "\n")


def _timed(name: str, function):
    @functools.wraps(function)
    def timed(*args, **kwargs):
        t0, c0 = time.time(), time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            _log(name, t0, time.time(), time.process_time() - c0)

    return timed


def _instrument(worker: bool = True) -> None:
    """Wrap the phases (in this process; the worker's jobs wrap them there too).

    The main process's figures are left in ``write``: wrapping them would import
    matplotlib ahead of the command, which imports it when it draws.
    """
    import importlib

    if getattr(_instrument, "done", False):
        return
    _instrument.done = True
    for module_name, attribute, name in WRAPPED:
        if module_name in LAZY and not worker:
            continue
        owner = importlib.import_module(module_name)
        *classes, last = attribute.split(".")
        for cls in classes:
            owner = getattr(owner, cls)
        if hasattr(owner, last):  # a phase hevopt no longer has is left out
            setattr(owner, last, _timed(name, getattr(owner, last)))
    for module_name, attribute, _ in WORKER_JOBS:
        try:
            module = importlib.import_module(module_name)
        except ImportError:  # an older hevopt (the profile compares trees)
            continue
        if hasattr(module, attribute):  # a job hevopt no longer has is left out
            setattr(module, f"_profiled_{attribute}", getattr(module, attribute))
            setattr(module, attribute, globals()[f"job_{attribute}"])
    workers = importlib.import_module("hevopt.comparisons.workers")
    workers._profiled_init = workers.worker_init
    workers.worker_init = worker_init


def worker_init(parent_pid: int) -> None:
    """The worker's initializer: its start-up so far, then the phases wrapped."""
    _log("worker start-up", STARTED, time.time(), time.process_time())
    _instrument()
    from hevopt.comparisons import workers

    workers._profiled_init(parent_pid)


def _job(attribute: str, *args, **kwargs):
    import importlib

    _instrument()
    module_name, _, name = next(job for job in WORKER_JOBS if job[1] == attribute)
    module = importlib.import_module(module_name)
    return _timed(name, getattr(module, f"_profiled_{attribute}"))(*args, **kwargs)


def job_solve_bound(*args, **kwargs):
    return _job("solve_bound", *args, **kwargs)


def job_solve_level(*args, **kwargs):
    return _job("solve_level", *args, **kwargs)


def job_prebuild(*args, **kwargs):
    return _job("prebuild", *args, **kwargs)


def job_solve_prebuilt(*args, **kwargs):
    return _job("solve_prebuilt", *args, **kwargs)


def child(argv: list[str]) -> int:
    """Run ``hevopt compare`` here, instrumented."""
    import hevopt.cli

    t_cli, c_cli = time.time(), time.process_time()
    _log("start-up, imports", STARTED, t_cli, c_cli)
    _instrument(worker=False)  # imports the wrapped modules now: timed apart
    _log("the profile's imports", t_cli, time.time(), time.process_time() - c_cli)
    sys.argv = ["hevopt", *argv]  # main() without arguments: as the installed command
    t_command, c_command = time.time(), time.process_time()

    def returned() -> None:
        _log("command", t_command, time.time(), time.process_time() - c_command)
        _log("command returned", time.time(), time.time(), time.process_time())

    end_now = getattr(hevopt.cli, "_end_now", None)
    if end_now is not None:  # the installed script ends the process itself: so does this
        sys.modules["__main__"].main = hevopt.cli.main

        def logged_end(code: int) -> None:
            returned()
            end_now(code)

        hevopt.cli._end_now = logged_end
    code = hevopt.cli.main()
    returned()
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="udds")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("extra", nargs="*", help="further compare arguments (after --)")
    args = parser.parse_args(argv)
    if args.child:
        return child(args.extra)
    from _checks import check_arguments

    check_arguments(parser, args, cycle_names=[args.cycle])
    with tempfile.TemporaryDirectory(prefix="profile_compare_") as tmp:
        log = Path(tmp) / "spans.jsonl"
        command = ["compare", "--cycle", args.cycle, "--out", str(Path(tmp) / "out")]
        command += ["--no-progress", *args.extra]
        env = {**os.environ, LOG_ENV: str(log), "MPLBACKEND": "Agg"}
        t0 = time.time()
        proc = subprocess.run(
            [sys.executable, __file__, "--child", "--", *command], env=env, capture_output=True
        )
        t1 = time.time()
        if proc.returncode not in (0, 1):
            print(proc.stderr.decode()[-3000:], file=sys.stderr)
        spans = [json.loads(line) for line in log.read_text().splitlines()]
    print(f"hevopt {' '.join(command[:3] + command[5:])}  ({os.cpu_count()} CPUs)")
    _report(spans, t0, t1)
    return 0


def _report(spans: list[dict], t0: float, t1: float) -> None:
    main_pid = spans[0]["pid"]
    names = {main_pid: "main"}
    for span in spans:
        names.setdefault(span["pid"], f"w{len(names)}")
    print(f"{'process':8s} {'phase':24s} {'start':>7s} {'end':>7s} {'wall':>6s} {'CPU':>6s}")
    for span in sorted(spans, key=lambda s: s["t0"]):
        if span["t1"] - span["t0"] < 0.005 and span["name"] != "command returned":
            continue  # a cached call (a solver's derivatives built already)
        print(
            f"{names[span['pid']]:8s} {span['name']:24s} {span['t0'] - t0:7.2f} "
            f"{span['t1'] - t0:7.2f} {span['t1'] - span['t0']:6.2f} {span['cpu']:6.2f}"
        )
    returned = next((s for s in spans if s["name"] == "command returned"), None)
    if returned is not None:
        print(f"main exit: {t1 - returned['t0']:.2f} s wall from the command's return")
        print(f"main CPU to the return: {returned['cpu']:.2f} s; command wall {t1 - t0:.2f} s")


if __name__ == "__main__":
    sys.exit(main())
