# SPDX-License-Identifier: MIT
"""The ``hevopt`` command line.

Each subpackage contributes its subcommands through its module ``hevopt.<pkg>.cli``,
which defines ``register(subparsers)``; the handler it sets with
``parser.set_defaults(handler=...)`` returns the process exit code.

Exit codes: 0 success, 1 a solve or check failed (outputs written all the
same), 2 bad input (one line on stderr naming the file, key or option), 130
interrupted (Ctrl-C), 141 output pipe closed (e.g. piped to ``head``). Options
are checked and output paths tested before any solve. An unexpected exception
is reported in one line too (exit 1); ``HEVOPT_DEBUG=1`` shows its traceback.
"""

from __future__ import annotations

import argparse
import gc
import os
import re
import signal
import sys

EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141


class _UsageError(Exception):
    """An argparse error, carried out of ``parse_args`` as one line."""


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block) and exit 2.

    A value such as ``-1e-4`` or ``-1,2`` is a (list of) negative number(s), not an
    option (argparse's own pattern knows no exponent nor list and said "expected
    one argument"); its range is then checked like any other value's. No option
    of hevopt starts with ``-`` and a digit, so the pattern takes no option.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)

    def error(self, message: str):
        raise _UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="hevopt",
        description="Optimal energy management of CVT hybrid electric vehicles "
        "(dynamic programming and CasADi/Ipopt, cross-validated).",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    # imported here, not at the top: `hevopt --help` and errors in the options then
    # cost no more than the commands' own modules
    from hevopt.comparisons import cli as comparisons_cli
    from hevopt.comparisons import cli_problem as problem_cli
    from hevopt.comparisons import cli_relax as relax_cli
    from hevopt.cycles import cli as cycles_cli
    from hevopt.dp import cli as dp_cli
    from hevopt.model import cli as model_cli
    from hevopt.ocp import cli as ocp_cli

    for module in (cycles_cli, model_cli, dp_cli, ocp_cli, comparisons_cli, relax_cli, problem_cli):
        module.register(subparsers)
    return parser


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text or type(error).__name__


def _silence_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so the exit flush cannot fail."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _stop_children() -> None:
    """Terminate this process's worker processes (pools of the DP grid study, sweeps)."""
    import multiprocessing

    for child in multiprocessing.active_children():
        child.terminate()


def _release_semaphores() -> None:
    """Unlink the pools' named semaphores, as a normal exit would.

    ``os._exit`` skips multiprocessing's finalizers, and its resource tracker
    then warns of "leaked semaphore objects" after the process has gone. Only
    the semaphores' own finalizers run here (they unlink a name; they cannot
    block), not the pools' (those join threads).
    """
    import multiprocessing.synchronize
    import multiprocessing.util

    cleanup = multiprocessing.synchronize.SemLock._cleanup
    registry = getattr(multiprocessing.util, "_finalizer_registry", None) or {}
    for finalizer in list(registry.values()):
        if getattr(finalizer, "_callback", None) is cleanup:
            try:
                finalizer()
            except Exception:  # noqa: BLE001, S110 - exiting anyway; a name left is harmless
                pass


def _is_the_script() -> bool:
    """Whether this process is hevopt's command line (the installed script, ``-m hevopt.cli``)."""
    return getattr(sys.modules.get("__main__"), "main", None) is main


def _end_now(code: int) -> None:
    """As the installed script, once the command is done: end the process at once.

    Every output is written and closed; what is left is the interpreter's teardown,
    which frees every object of numba, casadi, matplotlib and the solves one by one
    (0.25-0.4 s after a compare). Output flushed and the workers' semaphores
    released (what that teardown would do), then ``os._exit``; if the output cannot
    be flushed (a closed pipe) the ordinary exit reports it.
    """
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return
    _release_semaphores()
    os._exit(code)


def _remove_temporaries() -> bool:
    """Remove half-written outputs; False while outputs are being moved into place."""
    outputs = sys.modules.get("hevopt.outputs")
    if outputs is None:
        return True
    if outputs.interrupt_deferred():
        return False  # the move finishes in a moment, then raises KeyboardInterrupt
    outputs.remove_temporaries()
    return True


def _exit_on_interrupt(command: str) -> None:
    """As the installed script: Ctrl-C ends the process at once, in one line.

    A solver library may catch ``KeyboardInterrupt`` (Ipopt through CasADi turns
    it into a warning and goes on), and worker threads or pools delay the exit;
    so the handler itself stops the workers and leaves with ``os._exit(130)``,
    after removing the temporary outputs and the workers' semaphores (the
    clean-up a normal exit does). While a command moves its finished outputs
    into place, the interrupt waits for the move (milliseconds).
    """

    def handler(signum, frame):
        if not _remove_temporaries():
            return
        try:
            sys.stderr.write(f"{command}: interrupted\n")
            sys.stderr.flush()
            _stop_children()
            _release_semaphores()
        finally:
            os._exit(EXIT_INTERRUPTED)

    signal.signal(signal.SIGINT, handler)


def main(argv: list[str] | None = None) -> int:
    """Run the ``hevopt`` command line; returns the exit code.

    Called without ``argv`` (the installed script), Ctrl-C ends the process at
    once (:func:`_exit_on_interrupt`) and the collector is frozen once the command
    is done (the process is ending); as the process's own script
    (:func:`_is_the_script`) it then ends the process itself (:func:`_end_now`)
    instead of returning. Called with ``argv`` (tests, embedding) it raises no
    further than here: ``KeyboardInterrupt`` gives exit code 130.
    """
    from hevopt.model.validation import ValidationError

    command = "hevopt"
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exit_:  # --help, --version
            return int(exit_.code or 0)
        command = f"hevopt {args.command}" if getattr(args, "command", None) else "hevopt"
        handler = getattr(args, "handler", None)
        if handler is None:
            parser.print_help()
            return 2
        from hevopt.clitools import check_options, check_output_paths

        if argv is None and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            _exit_on_interrupt(command)

        check_options(args)
        check_output_paths(args)
        code = int(handler(args) or 0)
        if argv is None:
            # the process ends now: its collector would walk every object of numba,
            # casadi, matplotlib and the solves once more (0.5-1 s after a compare);
            # objects still alive are not garbage, and every file is closed by now
            gc.freeze()
            if _is_the_script():
                _end_now(code)
        return code
    except _UsageError as error:
        print(_one_line(error), file=sys.stderr)
        return 2
    except (ValidationError, ValueError, OSError, ImportError) as error:
        if isinstance(error, BrokenPipeError):
            _silence_stdout()
            return EXIT_BROKEN_PIPE
        print(f"{command}: error: {_one_line(error)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        _stop_children()
        _remove_temporaries()
        return EXIT_INTERRUPTED
    except Exception as error:  # noqa: BLE001 - a bug must still end in one line
        if os.environ.get("HEVOPT_DEBUG"):
            raise
        print(
            f"{command}: internal error: {type(error).__name__}: {_one_line(error)} "
            "(please report it)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
