# SPDX-License-Identifier: MIT
"""Fix the integer controls and re-solve: the one polish step of every relaxation.

A rounded answer fixes the integer controls; the continuous controls are then
re-optimised by the NLP with the integers fixed, started from the rounded answer.
:func:`fix_and_resolve` is that step, for any problem; how an NLP fixes its
integers is its transcription's business, the *hook* (:class:`FixedNLP`):

* a :class:`~hevopt.problem.Problem` (:class:`ProblemFixedNLP`): the hull
  transcription with the integer blocks fixed by their bounds;
* the HEV (:class:`hevopt.ocp.relaxations.solves.HEVFixedNLP`): its fixed-schedule
  transcription, where the schedule is data (the engine torque is no variable on
  the off stages, the events are a constant, the engine-on margins bind on the on
  stages only).

Without a continuous control there is nothing to re-optimise: the rounded
controls are the answer, and no NLP is built.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hevopt.ocp.generic import solve as solve_nlp
from hevopt.ocp.generic import transcribe
from hevopt.ocp.ipopt import IpoptOptions
from hevopt.ocp.relaxations.mi_relax import hull_problem
from hevopt.problem import IntegerControl, Problem

NOTHING_TO_SOLVE = "no continuous controls: the rounded controls are the answer"
"""The message of a fixed-integer step without continuous controls (no solve)."""


@dataclass(frozen=True)
class Resolved:
    """What the fixed-integer step returns.

    Attributes
    ----------
    controls : dict
        Every control's trajectory (the integers as fixed); empty when the NLP
        returned no finite point.
    message : str
    success : bool
    iterations : int
    detail : Any
        What the hook keeps of its solve (the HEV: its phase's result).
    """

    controls: dict[str, np.ndarray]
    message: str
    success: bool
    iterations: int
    detail: Any = None


class FixedNLP(Protocol):
    """A problem's hook for the NLP with its integer controls fixed."""

    def continuous_controls(self) -> list[str]:
        """The controls the fixed NLP re-optimises."""
        ...

    def transcribe_fixed(self, integers: Mapping[str, np.ndarray], start: Mapping[str, Any]):
        """The NLP with ``integers`` fixed (``start``: the answer it will start from)."""
        ...

    def solve_fixed(
        self, transcription, integers: Mapping[str, np.ndarray], start: Mapping[str, Any]
    ) -> Resolved:
        """Solve ``transcription`` from ``start``."""
        ...


def fix_and_resolve(
    hook: FixedNLP, integers: Mapping[str, Any], start: Mapping[str, Any] | None = None
) -> Resolved:
    """Fix the integer controls and re-optimise the continuous ones (module docstring).

    Parameters
    ----------
    hook : FixedNLP
        The problem's fixed-integer transcription and solve.
    integers : dict
        Integer control name -> ``(N,)`` values (admissible ones).
    start : dict, optional
        The answer the NLP starts from (the rounded one).
    """
    if not hook.continuous_controls():
        fixed = {name: np.asarray(series, dtype=float) for name, series in integers.items()}
        return Resolved(fixed, NOTHING_TO_SOLVE, True, 0)
    start = {} if start is None else start
    # the hook reads the values as given: it is the one to refuse malformed ones, in its words
    return hook.solve_fixed(hook.transcribe_fixed(integers, start), integers, start)


@dataclass(frozen=True)
class ProblemFixedNLP:
    """The fixed-integer hook of a :class:`~hevopt.problem.Problem`: its hull NLP, fixed."""

    problem: Problem
    options: IpoptOptions | None = None

    def continuous_controls(self) -> list[str]:
        return [c.name for c in self.problem.controls if not isinstance(c, IntegerControl)]

    def transcribe_fixed(self, integers, start):
        tr = transcribe(hull_problem(self.problem))
        for name, series in integers.items():
            block = tr.variables.slice(name)
            tr.lbx[block] = series
            tr.ubx[block] = series
        return tr

    def solve_fixed(self, transcription, integers, start) -> Resolved:
        integers = {name: np.asarray(series, dtype=float) for name, series in integers.items()}
        guess = {k: v for k, v in start.items() if k in transcription.variables}
        solution = solve_nlp(
            transcription, initial_guess={**guess, **integers}, options=self.options
        )
        controls = dict(integers)
        for name in self.continuous_controls():
            controls[name] = np.asarray(solution.stages[name], dtype=float)
        return Resolved(
            controls, solution.message, bool(solution.success), int(solution.iterations), solution
        )
