# SPDX-License-Identifier: MIT
"""``hevopt compare``, ``hevopt sweep``, ``hevopt reproduce`` and ``hevopt replay``.

Exit codes: 0 when every cross-validation check passed, 1 when one failed (the
outputs are written all the same), 2 for usage errors (bad arguments, unreadable
files, a missing optional dependency, an output another command is writing).

``compare`` and ``reproduce`` write into a fresh directory beside ``--out`` and
move their files into it at the end, replacing only the files they wrote there
before (:func:`hevopt.outputs.output_directory`), so ``--out`` never mixes files
of two runs and keeps every file of the user's; ``sweep`` keeps its directory
(it resumes) and holds a lock on it while it runs.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from hevopt.clitools import (
    add_problem_arguments,
    float_list,
    limit_list,
    output_directory,
    output_lock,
    problem_from_args,
    write_json_bundle,
)
from hevopt.comparisons import checks as ck
from hevopt.comparisons.compare import GRIDS, QUICK_DURATION_S, compare, default_jobs
from hevopt.comparisons.comparison import warm_up_figures
from hevopt.comparisons.workers import Workers, keep_freed_memory
from hevopt.dp.cli import add_limit_arguments, with_limit_arguments


def register(subparsers) -> None:
    """Add the comparison subcommands to the ``hevopt`` parser."""
    _register_compare(subparsers)
    _register_sweep(subparsers)
    _register_reproduce(subparsers)
    _register_replay(subparsers)


def _name_list(text: str) -> list[str]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected at least one cycle")
    return names


def _add_terminal_tolerance(parser) -> None:
    parser.add_argument(
        "--terminal-tolerance",
        type=float,
        default=None,
        metavar="TOL",
        help="terminal SOC check |SOC_N - SOC_0| <= TOL (default: --soc-tolerance, the "
        "problem's own terminal set)",
    )


def _progress(args) -> bool:
    return not args.no_progress


# ------------------------------------------------------------------ compare


def _register_compare(subparsers) -> None:
    parser = subparsers.add_parser(
        "compare",
        help="solve by DP and NLP, replay both, cross-check, write table and figures",
        description="DP (exact drivability formulation; basic when both weights are 0), then "
        "the NLP warm-started from it; both replayed through the exact model and "
        "cross-checked (terminal SOC, DP-NLP gap, NLP no worse than DP beyond its grid "
        "error, DP grid convergence). Writes OUT/summary.json, OUT/timeseries.csv, each "
        "solution and PNG figures. Exit code 1 when a check fails.",
    )
    add_problem_arguments(parser)
    add_limit_arguments(parser)
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"first {QUICK_DURATION_S:g} s of the cycle on the coarse grid (a first run "
        "in seconds)",
    )
    parser.add_argument(
        "--refine",
        action="store_true",
        help="also solve the DP on the grid refined by two for the convergence check "
        "(expensive: about ten times the DP)",
    )
    parser.add_argument(
        "--grid",
        choices=tuple(GRIDS),
        default=None,
        help="DP grid (default: default; coarse with --quick)",
    )
    parser.add_argument(
        "--relaxation", choices=("smooth+polish", "smooth", "fixed"), default="smooth+polish"
    )
    parser.add_argument("--no-nlp", action="store_true", help="DP only")
    parser.add_argument(
        "--no-bound",
        action="store_true",
        help="skip the certified lower bound (and the bracket LB <= J* <= UB)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--jobs",
        type=int,
        default=None,
        help=f"processes (default {default_jobs()}): the grid-study DPs run in parallel",
    )
    _add_terminal_tolerance(parser)
    parser.add_argument(
        "--gap-tolerance",
        type=float,
        default=None,
        metavar="REL",
        help=f"DP-NLP relative gap allowed (default {ck.GAP_TOLERANCE_REL:g}; "
        f"{ck.COARSE_GAP_TOLERANCE_REL:g} on the coarse grid), plus one DP SOC step as fuel",
    )
    parser.add_argument(
        "--grid-tolerance", type=float, default=ck.GRID_TOLERANCE_REL, metavar="REL"
    )
    parser.set_defaults(handler=run_compare)


def run_compare(args: argparse.Namespace) -> int:
    """Handler of ``hevopt compare``."""
    keep_freed_memory()  # this process's DP allocates the same arrays at every stage
    if args.quick and args.duration is None:
        args.duration = QUICK_DURATION_S
    grid_name = args.grid or ("coarse" if args.quick else "default")
    problem = with_limit_arguments(problem_from_args(args), args)
    _check_grids(problem, GRIDS[grid_name], args.refine)
    # the workers outlive the solves: one draws figures while this process draws others
    # (each imports matplotlib while it would wait: the worker after the bound, this
    # process while the worker solves the polish)
    prepare = None if args.no_figures else warm_up_figures
    with Workers(prepare, prepare) as workers, output_directory(args.out) as tmp:
        result = compare(
            problem,
            grid=GRIDS[grid_name],
            refine=args.refine,
            nlp=not args.no_nlp,
            bound=not args.no_bound,
            relaxation=args.relaxation,
            terminal_tolerance=args.terminal_tolerance,
            gap_tolerance_rel=args.gap_tolerance,  # None: the grid's (compare.grid_gap_tolerance)
            grid_tolerance_rel=args.grid_tolerance,
            jobs=args.jobs,
            progress=_progress(args),
            workers=workers,
        )
        files = result.write(tmp, figures=not args.no_figures, workers=workers)
    print(
        f"compare on {problem.cycle.name}: alpha = {problem.alpha_g:g} g, "
        f"beta = {problem.beta_g_s2:g} g s^2, DP {result.settings['formulation']} on the "
        f"{grid_name} grid"
    )
    print(result.table())
    skipped = result.settings.get("nlp_skipped")
    if skipped and not args.no_nlp:
        print(f"warning: NLP skipped: {skipped}", file=sys.stderr)
    print(f"wrote {args.out / files['summary'].name} ({len(files)} files in {args.out})")
    if not result.passed:
        failed = ", ".join(c.name for c in result.checks if not c.passed)
        print(f"FAILED checks: {failed}")
        return 1
    return 0


def _check_grids(problem, grid, refine: bool) -> None:
    """Refuse before any solve a grid (or its refinement) the DP cannot use (memory, limits)."""
    from hevopt.comparisons.compare import formulation_for
    from hevopt.dp.hev.grid import check_grid, check_memory

    formulation = formulation_for(problem)
    check_grid(problem, grid, formulation, "a finer --grid")
    if refine:
        check_memory(problem, grid.refined(2), formulation)


# ------------------------------------------------------------------ sweep


def _register_sweep(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="fuel-versus-drivability trade-off over the weights (resumable)",
        description="Exact DP for every (cycle, alpha, beta), plus each cycle's fuel-only "
        "basic DP as reference. Each finished case is written to OUT/cases/<key>.json and "
        "never recomputed: rerun the same command to resume. Writes OUT/tradeoff.csv, "
        "OUT/tradeoff.json and OUT/tradeoff.png (fuel increase against engine events and "
        "against the ratio-rate criterion).",
    )
    parser.add_argument("--cycles", type=_name_list, default=["udds"], help="e.g. udds,nedc")
    parser.add_argument(
        "--alpha", type=float_list, default=[0.0, 0.5, 1.0, 2.0], help="g per event, e.g. 0,1,2"
    )
    parser.add_argument(
        "--beta", type=float_list, default=[0.0, 1.0, 2.0], help="g s^2, e.g. 0,1,2"
    )
    for flag, unit in (("--ratio-rate-limit", "1/s"), ("--jerk-limit", "m/s^3")):
        parser.add_argument(
            flag, type=limit_list, default=[None], help=f"hard limits, {unit}, e.g. none,0.1"
        )
    parser.add_argument("--out", required=True, type=Path, help="sweep directory")
    parser.add_argument("--jobs", type=int, default=1, help="local worker processes")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask distributed scheduler address (e.g. tcp://10.0.0.1:8786); needs dask",
    )
    parser.add_argument("--grid", choices=tuple(GRIDS), default="default")
    parser.add_argument(
        "--duration", type=float, default=None, help="use only the first DURATION seconds"
    )
    parser.add_argument("--nlp", action="store_true", help="add the NLP cross-check per case")
    parser.add_argument(
        "--relaxation", choices=("smooth+polish", "smooth", "fixed"), default="smooth+polish"
    )
    parser.add_argument("--vehicle", help="vehicle TOML file (default: the built-in vehicle)")
    parser.add_argument(
        "--max-cases", type=int, default=None, help="solve at most N new cases, then stop"
    )
    parser.add_argument("--no-figure", action="store_true", help="skip tradeoff.png")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(handler=run_sweep_command)


def run_sweep_command(args: argparse.Namespace) -> int:
    """Handler of ``hevopt sweep``."""
    from hevopt.comparisons.sweep import (
        SweepConfig,
        format_rows,
        make_cases,
        run_sweep,
        validate_cases,
    )

    config = SweepConfig(
        grid=args.grid,
        duration_s=args.duration,
        nlp=args.nlp,
        relaxation=args.relaxation,
        vehicle=args.vehicle,
    )
    cases = make_cases(
        args.cycles,
        args.alpha,
        args.beta,
        ratio_rate_limits=args.ratio_rate_limit,
        jerk_limits=args.jerk_limit,
    )
    # every case is checked before any is solved (run_sweep repeats it; cheap), and
    # each cycle must be drivable by the vehicle
    validate_cases(cases, config)
    _check_drivable(cases, config)
    if args.vehicle:
        from hevopt.model.plausibility import vehicle_warnings
        from hevopt.model.vehicle_io import load_vehicle

        for line in vehicle_warnings(load_vehicle(args.vehicle)):
            print(f"warning: {args.vehicle}: {line}", file=sys.stderr)
    try:
        with output_lock(args.out):
            result = run_sweep(
                cases,
                config,
                args.out,
                jobs=args.jobs,
                scheduler=args.scheduler,
                max_cases=args.max_cases,
                progress=_progress(args),
                figure=not args.no_figure,
            )
    except ImportError as error:
        print(f"hevopt sweep: error: {error}", file=sys.stderr)
        return 2
    print(format_rows(result.rows))
    print(
        f"{len(result.computed)} case(s) solved, {len(result.reused)} reused from "
        f"{args.out / 'cases'}; table {result.files['csv']}"
    )
    for key, message in result.failed.items():
        print(f"case {key} failed: {message}", file=sys.stderr)
    if result.missing:
        if result.failed:
            print(f"{len(result.missing)} case(s) not finished ({len(result.failed)} failed)")
        else:
            print(f"{len(result.missing)} case(s) not finished: rerun the command to resume")
        return 1
    return 0 if all(r["checks_passed"] for r in result.rows) else 1


def _check_drivable(cases, config) -> None:
    """Refuse a sweep whose vehicle cannot drive one of its cycles (first stage named)."""
    from hevopt.comparisons.sweep import problem_for
    from hevopt.model.feasibility import first_infeasible_stage
    from hevopt.model.validation import ValidationError

    seen = set()
    for case in cases:
        if case.cycle in seen:
            continue
        seen.add(case.cycle)
        problem = problem_for(case, config)
        found = first_infeasible_stage(problem)
        if found is not None:
            raise ValidationError(f"cycle {problem.cycle.name!r}: {found['message']}")


# ------------------------------------------------------------------ reproduce


def _register_reproduce(subparsers) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="the paper's study: basic DP vs the drivability-weighted optimum, as a report",
        description="On UDDS, NEDC, HWFET and WLTC: basic DP, exact DP with the default "
        "weights and the NLP cross-check; writes OUT/report.md (tables, figures, DP-NLP "
        "gaps, and whether the paper's UDDS claim holds) and OUT/report.json.",
    )
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"first {QUICK_DURATION_S:g} s of each cycle on the coarse grid (a preview)",
    )
    parser.add_argument(
        "--cycles", type=_name_list, default=None, help="default: udds,nedc,hwfet,wltc"
    )
    parser.add_argument("--no-nlp", action="store_true", help="DP only")
    parser.add_argument("--jobs", type=int, default=None, help="processes per comparison")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.set_defaults(handler=run_reproduce)


def run_reproduce(args: argparse.Namespace) -> int:
    """Handler of ``hevopt reproduce``."""
    from hevopt import cycles
    from hevopt.comparisons.report import REPORT_CYCLES, reproduce

    for name in args.cycles or ():  # an unknown or bad cycle is refused before any solve
        cycles.load(name)
    with output_directory(args.out, marker="report.json") as tmp:
        path, passed = reproduce(
            tmp,
            quick=args.quick,
            cycle_names=tuple(args.cycles or REPORT_CYCLES),
            nlp=not args.no_nlp,
            jobs=args.jobs,
            progress=_progress(args),
        )
    print(f"wrote {args.out / Path(path).relative_to(tmp)}")
    if not passed:
        print("some cross-validation checks FAILED: see the report's Checks section")
        return 1
    return 0


# ------------------------------------------------------------------ replay


def _register_replay(subparsers) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="replay a CSV of controls through the exact model",
        description="Replay a CSV of per-stage controls (columns split,ratio or "
        "engine_torque_Nm,em_torque_Nm,ratio; one row per stage) and report true fuel "
        "(raw and SOC-corrected), drivability figures, violations and the terminal SOC. "
        "Exit code 1 when the terminal SOC check or a model margin fails.",
    )
    parser.add_argument("controls", type=Path, help="CSV file of controls")
    add_problem_arguments(parser)
    add_limit_arguments(parser)  # the replay judges the limits the problem sets
    _add_terminal_tolerance(parser)
    parser.add_argument("--json", type=Path, help="write the summary here (series beside it)")
    parser.set_defaults(handler=run_replay)


def run_replay(args: argparse.Namespace) -> int:
    """Handler of ``hevopt replay``."""
    from hevopt.comparisons.compare import solution_record
    from hevopt.comparisons.replay import replay_csv, replay_text

    _check_controls_header(args.controls)
    problem = with_limit_arguments(_replay_problem(args), args)
    solution = replay_csv(problem, args.controls)
    tolerance = problem.soc_tolerance  # one tolerance: the verdict's and the check's
    checks = [
        ck.terminal_soc(solution, "replay", tolerance),
        ck.feasible(solution, "replay"),
    ]
    print(replay_text(solution))
    for c in checks:
        print(f"[{'PASS' if c.passed else 'FAIL'}] {c.name}: {c.note}")
    if args.json:
        record = {**solution_record(solution), "checks": [c.to_dict() for c in checks]}
        write_json_bundle(args.json, solution, record)
        print(f"wrote {args.json}")
    # the exit code agrees with the verdict printed above and with every check
    return 0 if ck.all_passed(checks) and solution.success else 1


def _replay_problem(args: argparse.Namespace):
    """The replay's problem; ``--terminal-tolerance`` is its terminal tolerance.

    The replay's verdict, its terminal check and its exit code all read
    ``problem.soc_tolerance``; a ``--soc-tolerance`` that says otherwise is refused.
    """
    import dataclasses

    from hevopt.model.ems import EMSProblem
    from hevopt.model.validation import ValidationError

    tolerance = args.terminal_tolerance
    if tolerance is not None and args.soc_tolerance not in (EMSProblem.soc_tolerance, tolerance):
        raise ValidationError(
            f"--terminal-tolerance {tolerance:g} and --soc-tolerance {args.soc_tolerance:g} "
            "disagree: the replay has one terminal tolerance (give one of them)"
        )
    problem = problem_from_args(args, feasibility=False)
    if tolerance is not None:
        problem = dataclasses.replace(problem, soc_tolerance=tolerance)
    return problem


def _check_controls_header(path: Path) -> None:
    """Refuse a controls CSV whose header repeats a column (which one would count?)."""
    from hevopt.model.validation import ValidationError

    if not path.is_file():
        return  # the reader names a missing file
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            for line_number, row in enumerate(csv.reader(f), start=1):
                if not row or not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                names = [c.strip().lower() for c in row]
                repeated = sorted({n for n in names if n and names.count(n) > 1})
                if repeated:
                    raise ValidationError(
                        f"{path}: line {line_number} (header): column(s) {repeated} appear "
                        "more than once"
                    )
                return
    except (UnicodeDecodeError, csv.Error):
        return  # the reader reports an unreadable file
