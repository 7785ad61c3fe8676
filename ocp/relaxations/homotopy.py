# SPDX-License-Identifier: MIT
"""The one homotopy loop of the relaxations, and its sequences checked at the door.

:func:`run_homotopy` walks a sequence of solves of one NLP, each started primal
and dual from the previous answer (or, once after the first solve, from a
restart point the caller computes). The generic Scholtes homotopy
(:func:`hevopt.ocp.relaxations.mi_methods.solve_relaxed`), the HEV's
complementarity homotopy and the HEV's ``eps`` continuation
(:mod:`hevopt.ocp.relaxations.convexified`, :mod:`~hevopt.ocp.relaxations.solves`)
are this loop; what legitimately differs between them is data of the caller
(:class:`Homotopy`): the parameter per solve (``t`` or ``eps``), the Ipopt
options of the first and of the warm-started solves, the restart and the stop
rule, and the solve itself (how the parameter reaches the NLP, what is recorded).

A continuation width ``eps``, a Scholtes ``t`` schedule or a ``delta`` per solve
comes from a caller (the command line, :func:`hevopt.ocp.hev.solve`,
:func:`~hevopt.ocp.relaxations.mi_methods.solve_relaxed`); each is refused here
(:func:`numbers`), in one line naming the argument, the position and the allowed
values, before any solve reads it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hevopt.ocp.ipopt import IpoptOptions, IpoptOutcome


class Step(NamedTuple):
    """One solve of a homotopy, as the caller's ``solve`` receives it.

    Attributes
    ----------
    index : int
        Position in the sequence (0: the first solve).
    value : object
        The homotopy parameter of this solve (``t``, ``(eps, delta)``; ``None`` for a
        single solve without one).
    options : IpoptOptions
        :attr:`Homotopy.first_options` for the first solve and the one after a
        restart, else :attr:`Homotopy.warm_options`.
    x0 : numpy.ndarray
        The start: the caller's, the previous answer, or the restart point.
    duals : dict
        ``lam_x0`` and ``lam_g0`` of the previous answer; empty on a cold start.
    start : str or None
        The restart's name for the solve right after it, else ``None``.
    """

    index: int
    value: Any
    options: IpoptOptions
    x0: np.ndarray
    duals: dict[str, np.ndarray]
    start: str | None


@dataclass(frozen=True)
class Homotopy:
    """What one caller's homotopy differs in, as data.

    Attributes
    ----------
    values : sequence
        The parameter of each solve, in order.
    first_options, warm_options : IpoptOptions
        Ipopt options of a cold solve (the first, and the one after a restart) and
        of a solve warm-started primal and dual from its predecessor.
    stop : callable
        ``stop(outcome) -> bool``: no further solve after this outcome (the
        caller's ``accept`` is not called for it).
    restart : callable, optional
        ``restart(outcome) -> (x0, name) or None``, asked once after the first
        solve: the cold start of the second one (``None``: the first answer,
        warm, as for every later solve).
    """

    values: Sequence[Any]
    first_options: IpoptOptions
    warm_options: IpoptOptions
    stop: Callable[[IpoptOutcome], bool]
    restart: Callable[[IpoptOutcome], tuple[np.ndarray, str] | None] | None = None


def run_homotopy(
    homotopy: Homotopy,
    x0: np.ndarray,
    solve: Callable[[Step], IpoptOutcome],
    accept: Callable[[Step, IpoptOutcome], None] | None = None,
) -> IpoptOutcome | None:
    """Solve along ``homotopy.values``; returns the last outcome (``None``: no solve).

    ``solve(step)`` runs one Ipopt solve (and records it as the caller wishes);
    ``accept(step, outcome)`` sees each outcome the stop rule lets through, before
    the next solve starts from it.
    """
    duals: dict[str, np.ndarray] = {}
    start: str | None = None
    outcome = None
    for j, value in enumerate(homotopy.values):
        cold = j == 0 or start is not None
        options = homotopy.first_options if cold else homotopy.warm_options
        step = Step(j, value, options, x0, duals, start)
        outcome = solve(step)
        if homotopy.stop(outcome):
            break
        if accept is not None:
            accept(step, outcome)
        x0, duals, start = outcome.x, {"lam_x0": outcome.lam_x, "lam_g0": outcome.lam_g}, None
        if j == 0 and homotopy.restart is not None:
            restarted = homotopy.restart(outcome)
            if restarted is not None:
                (x0, start), duals = restarted, {}
    return outcome


def failed(outcome: IpoptOutcome) -> bool:
    """Stop rule: Ipopt did not converge."""
    return not outcome.success


def not_finite(outcome: IpoptOutcome) -> bool:
    """Stop rule: the answer has non-finite values (a failed but finite one goes on)."""
    return not np.all(np.isfinite(outcome.x))


def numbers(name: str, values, *, minimum: float | None = None, strict: bool = False) -> list:
    """``values`` as a list of finite floats, each ``>= minimum`` (``> minimum`` if ``strict``).

    Parameters
    ----------
    name : str
        The argument's name, first word of the message.
    values : iterable of numbers
    minimum : float, optional
        The least allowed value (none by default).
    strict : bool
        ``minimum`` itself is not allowed.

    Raises
    ------
    ValueError
        For a string or a single number instead of a sequence, a value that is no
        finite number, or one outside the range (its position and value).
    """
    allowed = "finite numbers"
    if minimum is not None:
        allowed += f" {'>' if strict else '>='} {minimum:g}"
    if isinstance(values, str | bytes) or not isinstance(values, Iterable):
        raise ValueError(f"{name} must be a sequence of {allowed}, got {values!r}")
    out = []
    for j, value in enumerate(values):
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = math.nan
        low_ok = minimum is None or (number > minimum if strict else number >= minimum)
        if not (math.isfinite(number) and low_ok):
            raise ValueError(f"{name}: value {j} is {value!r}; allowed: {allowed}")
        out.append(number)
    return out


def checked_t_values(name: str, values) -> list:
    """A Scholtes ``t`` schedule: a non-empty sequence of finite values ``>= 0``.

    Raises
    ------
    ValueError
        As :func:`numbers`, or for an empty schedule.
    """
    t_values = numbers(name, values, minimum=0.0)
    if not t_values:
        raise ValueError(f"{name} must be a non-empty sequence of finite numbers >= 0")
    return t_values
