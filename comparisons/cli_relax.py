# SPDX-License-Identifier: MIT
"""``hevopt relax``: the relaxation study (:mod:`hevopt.comparisons.relax_study`).

Exit codes: 0 when the study ran, the reference DP succeeded, the certified lower
bound converged (or ``--no-bound``) and no feasible answer lies below it; 1 when
the reference DP failed, the bound did not converge or was refused, or an answer
lies below the bound (a bug); the outputs are written all the same. A relaxation
that fails is a finding, not an error: its row says so and the exit code is 0.
2 for usage errors (an unknown relaxation, a bad number, a missing cycle file).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hevopt.clitools import add_problem_arguments, output_directory, problem_from_args
from hevopt.comparisons.compare import GRIDS, default_jobs
from hevopt.comparisons.relax_study import DEFAULT_RELAXATIONS, STARTS, relax_study
from hevopt.dp.cli import add_limit_arguments, with_limit_arguments
from hevopt.ocp.hev import RELAXATIONS
from hevopt.ocp.ipopt import IpoptOptions


def register(subparsers) -> None:
    """Add ``hevopt relax`` to the ``hevopt`` parser."""
    parser = subparsers.add_parser(
        "relax",
        help="relaxation study: every NLP relaxation, cold and DP-started, against DP and LB",
        description="Solve the problem by each NLP relaxation from a cold (heuristic) start "
        "and from the exact DP's answer, replay every answer through the exact model and "
        "place it between the exact DP and the certified lower bound LB. Writes "
        "OUT/relax.csv, OUT/relax.json and OUT/relax.png. Exit code 1 when the reference "
        "DP fails or the bound does not converge; a failing relaxation is a row, not an "
        "error.",
    )
    add_problem_arguments(parser)
    add_limit_arguments(parser)
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument(
        "--relaxations",
        nargs="+",
        default=list(DEFAULT_RELAXATIONS),
        metavar="NAME",
        help=f"relaxations to study, or 'all' (default: {' '.join(DEFAULT_RELAXATIONS)}; "
        f"all: {' '.join(RELAXATIONS)})",
    )
    parser.add_argument(
        "--starts",
        nargs="+",
        choices=STARTS,
        default=list(STARTS),
        help="cold (heuristic start, no DP information) and/or dp (default: both)",
    )
    parser.add_argument(
        "--grid",
        choices=tuple(GRIDS),
        default="default",
        help="grid of the reference DP (default: default)",
    )
    parser.add_argument(
        "--max-iter",
        type=int,
        default=IpoptOptions.max_iter,
        help=f"Ipopt max_iter per solve (default {IpoptOptions.max_iter})",
    )
    parser.add_argument(
        "--jobs", type=int, default=None, help=f"worker processes (default {default_jobs()})"
    )
    parser.add_argument("--no-bound", action="store_true", help="skip the certified lower bound")
    parser.add_argument("--no-figure", action="store_true", help="skip relax.png")
    parser.add_argument("--quiet", action="store_true", help="print only the files written")
    parser.set_defaults(handler=run_relax)


def _relaxations(names: list[str]) -> list[str]:
    if names == ["all"]:
        return list(RELAXATIONS)
    if "all" in names:
        raise argparse.ArgumentTypeError(
            "--relaxations: 'all' stands alone (it means every relaxation); drop it or the "
            f"other names ({', '.join(n for n in names if n != 'all')})"
        )
    unknown = [n for n in names if n not in RELAXATIONS]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"--relaxations: unknown {', '.join(map(repr, unknown))}; choose from "
            f"{', '.join(RELAXATIONS)} or 'all'"
        )
    return list(dict.fromkeys(names))


def run_relax(args: argparse.Namespace) -> int:
    """Handler of ``hevopt relax``."""
    from hevopt.model.validation import ValidationError

    try:
        relaxations = _relaxations(args.relaxations)
    except argparse.ArgumentTypeError as error:
        raise ValidationError(str(error)) from None
    problem = with_limit_arguments(problem_from_args(args), args)
    with output_directory(args.out, marker="relax.json") as tmp:
        study = relax_study(
            problem,
            relaxations=relaxations,
            starts=list(dict.fromkeys(args.starts)),
            grid=GRIDS[args.grid],
            bound=not args.no_bound,
            options=IpoptOptions(max_iter=args.max_iter),
            jobs=args.jobs,
            progress=not args.no_progress,
        )
        files = study.write(tmp, figure=not args.no_figure)
    if not args.quiet:
        print(
            f"relax on {problem.cycle.name}: alpha = {problem.alpha_g:g} g, "
            f"beta = {problem.beta_g_s2:g} g s^2, DP on the {args.grid} grid, "
            f"{study.settings['wall_time_s']:.1f} s"
        )
        print(study.table())
    print(f"wrote {', '.join(str(args.out / p.name) for p in files.values())}")
    problems = []
    if not study.dp.success:
        problems.append(f"reference DP failed ({study.dp.status})")
    if not args.no_bound and not study.bound_certified:
        why = study.settings["bound_skipped"] or study.bound.message
        problems.append(f"no certified lower bound ({why})")
    if study.below_bound():
        problems.append(f"below the lower bound: {', '.join(study.below_bound())}")
    if problems:
        print(f"FAILED: {'; '.join(problems)}")
        return 1
    return 0
