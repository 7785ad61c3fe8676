# SPDX-License-Identifier: MIT
"""The HEV's engine on/off decision as an integer control, rounded by the generic CIA.

The engine-on indicator is a binary :class:`~hevopt.problem.IntegerControl`
(:func:`engine_control`): values 0 (off) and 1 (on), the event weight ``alpha``
as its switch cost, the problem's initial engine state, no switch limit and no
dwell (the HEV's formulation has neither). Its relaxed multiplier ``sigma_k in
[0, 1]`` (:mod:`hevopt.ocp.hev.convexified`) is rounded by the priced
combinatorial integral approximation of :func:`hevopt.ocp.relaxations.mi_rounding.cia`
(Sager, Jung and Kirches 2011, with the events priced as in the cost J)::

    minimise  w * sum_k |D_k|  +  alpha * sum_k |b_k - b_k-1|,   D_k = sum_{j<=k} (sigma_j - b_j)

with ``b_k = 0`` where the engine cannot run and ``b_k = 1`` where only it can
(the HEV's admissibility, :func:`engine_schedule`'s ``allowed`` and
``required``), ``b_-1`` the initial engine state. The exact recursion of
:mod:`hevopt.ocp.relaxations.mi_cia_binary` solves it; the same code rounds the
binary controls of every other problem.
"""

from __future__ import annotations

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.ocp.relaxations.mi_relax import Modes
from hevopt.ocp.relaxations.mi_rounding import Horizon
from hevopt.problem import IntegerControl

ENGINE_CONTROL = "engine_on"
"""Name of the engine-on integer control (and of the convexified NLP's multiplier block)."""


def engine_control(problem: EMSProblem) -> IntegerControl:
    """The engine-on indicator of ``problem`` as a binary integer control.

    Its switch cost is the event weight ``alpha_g`` (g per event), its initial value
    the engine state before the first stage.
    """
    return IntegerControl(
        ENGINE_CONTROL,
        np.array([0.0, 1.0]),
        switch_cost=float(problem.alpha_g),
        initial=float(problem.engine_on_initial),
    )


def engine_modes(problem: EMSProblem) -> Modes:
    """The two modes of the engine-on control (off, on), as :mod:`.mi_relax` builds them."""
    return Modes.of_controls([engine_control(problem)])


def engine_multipliers(sigma) -> np.ndarray:
    """``(N, 2)`` mode multipliers of the engine-on multiplier: the simplex ``(1 - sigma, sigma)``.

    The HEV's convexified NLP keeps one multiplier per stage, the other mode's
    eliminated by the simplex row ``omega_off + omega_on = 1``.
    """
    sigma = np.asarray(sigma, dtype=float).ravel()
    return np.column_stack([1.0 - sigma, sigma])


def engine_horizon(problem: EMSProblem) -> Horizon:
    """What the generic rounding reads of the HEV problem: name, stage length, stages."""
    cycle = problem.cycle
    return Horizon(f"{cycle.name} (HEV engine on/off)", float(cycle.dt_s), int(cycle.n_stages))


def engine_schedule(problem: EMSProblem, sigma, allowed=None, required=None, *, rounding):
    """The engine schedule of the engine-on multiplier by a generic rounding.

    Parameters
    ----------
    problem : EMSProblem
        Its ``alpha_g`` (the switch cost) and ``engine_on_initial``.
    sigma : array_like
        Relaxed multiplier per stage, in [0, 1].
    allowed : array_like of bool, optional
        Stages where the engine may run (default all).
    required : array_like of bool, optional
        Stages where it must run (the engine-off mode is infeasible there).
    rounding : SumUp or CIA
        A rounding of :mod:`hevopt.ocp.relaxations.mi_methods`; the HEV's is the
        priced CIA (module docstring), ``CIA(norm="sum", stage_weight=w)`` with ``w``
        the weight of one stage of accumulated deviation (same unit as ``alpha_g``).

    Returns
    -------
    numpy.ndarray
        The schedule (0/1 floats). Ties go to the engine off.

    Raises
    ------
    ValueError
        For a malformed input, or no schedule meeting both masks.
    """
    sigma = np.asarray(sigma, dtype=float).ravel()
    n = sigma.size
    on = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool).ravel()
    must = np.zeros(n, bool) if required is None else np.asarray(required, bool).ravel()
    index, _ = rounding.round(
        engine_multipliers(sigma),
        engine_horizon(problem),
        engine_modes(problem),
        np.column_stack([~must, on]),
    )
    return np.asarray(index, dtype=float)


def scheduled_torques(values, on, applied_Nm, floor_Nm: float) -> dict[str, np.ndarray]:
    """The torques of a relaxed answer under a binary engine schedule, balance kept.

    The one step from a relaxed HEV answer to the controls of its rounded schedule
    (the smoothed relaxation's :func:`~hevopt.ocp.relaxations.solves.rounded`, the
    convexified one's :func:`~hevopt.ocp.hev.convexified.applied_torques`): on, the
    engine runs at least at ``floor_Nm`` (the model's least running torque); the EM
    takes what the relaxed engine applied (``applied_Nm``: ``T_e`` of the smoothed
    relaxation, ``sigma T_e`` of the convexified one) less what the engine now gives.

    Parameters
    ----------
    values : mapping
        The relaxed answer: ``soc`` (nodes), ``engine_torque_Nm``, ``em_torque_Nm``,
        ``ratio`` (stages).
    on : array_like of bool
        The schedule.
    applied_Nm : array_like
        The engine torque the relaxed answer applies to the shaft, per stage.
    floor_Nm : float

    Returns
    -------
    dict
        ``soc``, ``engine_torque_Nm``, ``em_torque_Nm``, ``ratio`` and ``engine_on``
        (0/1 floats).
    """
    on = np.asarray(on, dtype=bool)
    te = np.asarray(values["engine_torque_Nm"], dtype=float)
    tm = np.asarray(values["em_torque_Nm"], dtype=float)
    running = np.maximum(te, floor_Nm)  # the on mode's torque set starts at the floor
    return {
        "soc": np.asarray(values["soc"], dtype=float),
        "engine_torque_Nm": np.where(on, running, 0.0),
        "em_torque_Nm": np.where(on, tm + applied_Nm - running, tm + applied_Nm),
        "ratio": np.asarray(values["ratio"], dtype=float),
        "engine_on": on.astype(float),
    }
