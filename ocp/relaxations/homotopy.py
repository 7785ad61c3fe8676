# SPDX-License-Identifier: MIT
"""Sequences of the relaxations' homotopies, checked at the door.

A continuation width ``eps``, a Scholtes ``t`` schedule or a ``delta`` per solve
comes from a caller (the command line, :func:`hevopt.ocp.hev.solve`,
:func:`hevopt.ocp.relaxations.mi_methods.solve_relaxed`); each is refused here, in
one line naming the argument, the position and the allowed values, before any
solve reads it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable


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
