# SPDX-License-Identifier: MIT
"""The ``hevopt`` command line.

Each subpackage contributes its subcommands through a module ``hevopt.<pkg>.cli``
that defines ``register(subparsers)``; the handler it sets with
``parser.set_defaults(handler=...)`` returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

COMMAND_MODULES = (
    "hevopt.cycles.cli",
    "hevopt.dp.cli",
    "hevopt.ocp.cli",
    "hevopt.comparisons.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hevopt",
        description="Optimal energy management of CVT hybrid electric vehicles "
        "(dynamic programming and CasADi/Ipopt, cross-validated).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        if importlib.util.find_spec(module_name) is None:
            continue
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except (ValueError, FileNotFoundError) as error:
        print(f"hevopt {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
