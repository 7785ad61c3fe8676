# SPDX-License-Identifier: MIT
"""Argument checks shared by the benchmark scripts, with the command line's rules.

A benchmark runs for minutes, so a mistake in its arguments must stop it at
once: one line naming the option and its allowed range, exit code 2 (argparse's
``error``), never a traceback after the first solves. The ranges are those of
``hevopt``'s own options (:data:`hevopt.clitools.OPTION_RANGES`) plus the
benchmarks' counts and limits below; cycle names or files are loaded as the
command line loads them.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from pathlib import Path

from hevopt import cycles
from hevopt.clitools import check_options, check_output_file
from hevopt.model.validation import NON_NEGATIVE, POSITIVE, Range

RUNS = Range(1, 10**6, integer=True)
BENCH_RANGES = {
    "repeat": RUNS,
    "repeats": RUNS,
    "cold_repeat": RUNS,
    "dp_repeat": RUNS,
    "baseline_duration": NON_NEGATIVE,  # 0: the whole cycle
    "rate_limit": NON_NEGATIVE,  # 0: no rate-limited row
    "jerk_limit": POSITIVE,
    "max_fuel_increase": POSITIVE,
}
"""Ranges of the benchmarks' own numeric options (by ``argparse`` dest)."""


def check_arguments(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    cycle_names: Iterable[str] = (),
    outputs: Iterable[tuple[str, str | None]] = (),
    inputs: Iterable[tuple[str, str | None]] = (),
) -> None:
    """Refuse bad arguments through ``parser.error`` (one line, exit 2).

    Parameters
    ----------
    parser, args : the script's parser and its parsed arguments
        Every numeric option is checked for finiteness and, where
        :data:`BENCH_RANGES` or the command line's ranges name it, its range.
    cycle_names : iterable of str
        Bundled cycle names or CSV paths; each must load.
    outputs : iterable of (option, path or None)
        Files the script writes (``("--json", args.json)``): their folder must
        exist and be writable.
    inputs : iterable of (option, path or None)
        Files the script reads: each must exist.
    """
    try:
        check_options(args, BENCH_RANGES)
        for name in cycle_names:
            cycles.load(name)
        for option, path in outputs:
            if path:
                check_output_file(option, path)
                if not Path(path).resolve().parent.is_dir():
                    raise ValueError(f"{option} {path}: the folder does not exist")
        for option, path in inputs:
            if path and not Path(path).is_file():
                raise ValueError(f"{option} {path}: no such file")
    except (ValueError, OSError) as error:
        parser.error(str(error))
