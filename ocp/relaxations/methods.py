# SPDX-License-Identifier: MIT
"""Relaxation methods of the HEV NLP as objects that compose, and the table of their names.

A method takes the starting point and returns the last solve's record (the
transcription, Ipopt's outcome, the unpacked values and the torques to replay):

* :class:`Smoothed`: the indicator ``tanh(T_e / eps)`` along the ``eps``
  continuation, the last answer rounded at ``sigma > 0.5``;
* :class:`Fixed`: the engine schedule fixed (by default the start's), so the
  objective is exactly the model's cost J;
* :class:`Convexified`: the engine-on decision as a multiplier in [0, 1] (partial
  outer convexification), with the Scholtes rows ``sigma (1 - sigma) <= t`` along
  ``t -> 0`` when ``scholtes`` is set, rounded by the combinatorial integral
  approximation;
* :class:`Polished` (``inner``): ``inner``, then the fixed-schedule NLP from its
  rounded answer;
* :class:`Costate` (``inner``): ``inner``, then the engine re-scheduled by the SOC
  costate of its answer and polished again while the replayed J falls.

:data:`METHODS` names every composition the command line accepts, e.g.
``"poc+costate"`` is ``Costate(Polished(Convexified()))``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from hevopt.model import rules
from hevopt.ocp.relaxations.convexified import (
    CIA_DEVIATION_WEIGHT_G,
    COSTATE_ROUNDS,
    ENGINE_ROUNDING,
    convexified,
    costate_improved,
)
from hevopt.ocp.relaxations.homotopy import checked_t_values, numbers
from hevopt.ocp.relaxations.mi_methods import Rounding
from hevopt.ocp.relaxations.solves import Run, continuation, fixed_solve


class Schedules(NamedTuple):
    """The sequences a method walks: continuation widths, Scholtes ``t``, engine schedule.

    Attributes
    ----------
    eps_Nm : list of float
        Indicator widths (N m) of :class:`Smoothed`, solved in order.
    speed_relaxation : list of float
        ``delta`` of the engine-speed product rows, one per ``eps``.
    scholtes_t : list of float
        Scholtes ``t`` of ``Convexified(scholtes=True)``, solved in order.
    engine_schedule : sequence of 0/1 or None
        The schedule of :class:`Fixed` (``None``: the start's).
    """

    eps_Nm: list[float]
    speed_relaxation: list[float]
    scholtes_t: list[float]
    engine_schedule: Sequence[float] | None


@dataclass(frozen=True)
class Smoothed:
    """The smoothed indicator along the ``eps`` continuation, then rounded."""

    inertia = True  # its transcription passes the previous ratio to the model
    smooth = True  # walks the eps continuation

    def check(self, schedules: Schedules) -> None:
        eps_values, deltas = schedules.eps_Nm, schedules.speed_relaxation
        if not eps_values:
            raise ValueError("eps_schedule must be a non-empty sequence of widths > 0 (N m)")
        numbers("eps_schedule", eps_values, minimum=0.0, strict=True)
        if len(deltas) != len(eps_values):
            raise ValueError(
                f"speed_relaxation needs one value >= 0 per eps: {len(eps_values)} values, "
                f"got {len(deltas)}"
            )
        numbers("speed_relaxation", deltas, minimum=0.0)

    def describe(self, settings: dict[str, Any], schedules: Schedules) -> None:
        settings["eps_schedule_Nm"] = schedules.eps_Nm
        settings["speed_relaxation"] = schedules.speed_relaxation

    def n_solves(self, schedules: Schedules) -> int:
        return len(schedules.eps_Nm)

    def run(self, run: Run, guess, schedules: Schedules, bar) -> dict[str, Any]:
        return continuation(run, guess, schedules.eps_Nm, schedules.speed_relaxation, bar)


@dataclass(frozen=True)
class Fixed:
    """The engine schedule fixed: the given one, else the starting point's."""

    inertia = True
    smooth = False

    def check(self, schedules: Schedules) -> None:
        return None

    def describe(self, settings: dict[str, Any], schedules: Schedules) -> None:
        return None

    def n_solves(self, schedules: Schedules) -> int:
        return 1

    def run(self, run: Run, guess, schedules: Schedules, bar) -> dict[str, Any]:
        schedule = schedules.engine_schedule
        if schedule is None:
            schedule = rules.engine_on(guess["engine_torque_Nm"])
        final = fixed_solve(run, guess, schedule, run.primed, "fixed")
        bar.update()
        return final


@dataclass(frozen=True)
class Convexified:
    """The outer-convexified NLP (with Scholtes rows if ``scholtes``), rounded by CIA.

    ``rounding`` is a generic rounding of :mod:`hevopt.ocp.relaxations.mi_methods`
    (default the priced CIA, :data:`~.convexified.ENGINE_ROUNDING`).
    """

    scholtes: bool = False
    rounding: Rounding = ENGINE_ROUNDING
    inertia = False
    smooth = False

    @property
    def transcription(self) -> str:
        """The relaxation name of the convexified transcription it builds."""
        return "complementarity" if self.scholtes else "poc"

    def check(self, schedules: Schedules) -> None:
        if self.scholtes:
            checked_t_values("scholtes_schedule", schedules.scholtes_t)

    def describe(self, settings: dict[str, Any], schedules: Schedules) -> None:
        if self.scholtes:
            settings["scholtes_schedule"] = schedules.scholtes_t
        settings["indicator"] = "multiplier sigma in [0, 1] (partial outer convexification)"
        settings["rounding"] = (
            f"CIA, switching cost alpha, deviation weight {CIA_DEVIATION_WEIGHT_G} g"
            if self.rounding == ENGINE_ROUNDING
            else repr(self.rounding)
        )

    def n_solves(self, schedules: Schedules) -> int:
        return len(schedules.scholtes_t) if self.scholtes else 1

    def run(self, run: Run, guess, schedules: Schedules, bar) -> dict[str, Any]:
        t_values = schedules.scholtes_t if self.scholtes else []
        return convexified(run, guess, self.transcription, t_values, bar, self.rounding)


@dataclass(frozen=True)
class After:
    """A step run after ``inner``: it checks, describes and counts what ``inner`` does."""

    inner: Smoothed | Convexified | Polished

    @property
    def inertia(self) -> bool:
        return self.inner.inertia

    @property
    def smooth(self) -> bool:
        return self.inner.smooth

    def check(self, schedules: Schedules) -> None:
        self.inner.check(schedules)

    def describe(self, settings: dict[str, Any], schedules: Schedules) -> None:
        self.inner.describe(settings, schedules)

    def n_solves(self, schedules: Schedules) -> int:
        return self.inner.n_solves(schedules)


@dataclass(frozen=True)
class Polished(After):
    """``inner``, then the fixed-schedule NLP from its rounded answer (phase ``polish``)."""

    def n_solves(self, schedules: Schedules) -> int:
        return self.inner.n_solves(schedules) + 1

    def run(self, run: Run, guess, schedules: Schedules, bar) -> dict[str, Any]:
        final = self.inner.run(run, guess, schedules, bar)
        if final["values"] is None:
            return final
        start = final["rounded"]
        polished = fixed_solve(run, start, start["engine_on"], True, "polish")
        bar.update()
        return polished


@dataclass(frozen=True)
class Costate(After):
    """``inner``, then costate-priced schedules polished while the replayed J falls.

    Its solve count is ``inner``'s: how many re-scheduling rounds run is open.
    """

    rounds: int = COSTATE_ROUNDS
    inertia = False  # shadows After.inertia: not modelled with the input-side inertia

    def describe(self, settings: dict[str, Any], schedules: Schedules) -> None:
        self.inner.describe(settings, schedules)
        settings["costate_rounds"] = self.rounds

    def run(self, run: Run, guess, schedules: Schedules, bar) -> dict[str, Any]:
        final = self.inner.run(run, guess, schedules, bar)
        return costate_improved(run, final, bar, self.rounds)


Method = Smoothed | Fixed | Convexified | Polished | Costate
"""Any relaxation method."""

METHODS: dict[str, Method] = {
    "smooth": Smoothed(),
    "fixed": Fixed(),
    "smooth+polish": Polished(Smoothed()),
    "poc": Polished(Convexified()),
    "complementarity": Polished(Convexified(scholtes=True)),
    "poc+costate": Costate(Polished(Convexified())),
    "smooth+costate": Costate(Polished(Smoothed())),
}
"""Every relaxation name of the command line and :func:`hevopt.ocp.hev.solve`, by method."""


def method_named(relaxation: str | Method) -> tuple[str, Method]:
    """``(name, method)`` of a relaxation given by name or as a method object.

    Raises
    ------
    ValueError
        For a name not in :data:`METHODS`.
    """
    if isinstance(relaxation, str):
        if relaxation not in METHODS:
            raise ValueError(f"relaxation must be one of {tuple(METHODS)}, got {relaxation!r}")
        return relaxation, METHODS[relaxation]
    names = [name for name, method in METHODS.items() if method == relaxation]
    return (names[0] if names else repr(relaxation)), relaxation
