# SPDX-License-Identifier: MIT
"""Relaxations of the HEV NLP's engine on/off decision, and how their answers are rounded.

A relaxation replaces the binary engine-on decision by something Ipopt can
differentiate (a smooth indicator, a convexified multiplier, Scholtes rows),
solves, rounds the answer to a schedule and polishes it with the schedule fixed;
the costate step then re-schedules by the polish's SOC costate while J falls.
Each is a method object (:class:`Smoothed`, :class:`Fixed`, :class:`Convexified`,
:class:`Polished`, :class:`Costate`); :data:`METHODS` names the compositions, e.g.
``Costate(Polished(Convexified()))`` is ``"poc+costate"``.

The integer controls of any :class:`~hevopt.problem.Problem` have their modules
here: :mod:`.mi_relax` (hull and outer convexification, Scholtes rows),
:mod:`.mi_rounding` (sum-up rounding, CIA with switching rules), :mod:`.mi_polish`,
:mod:`.mi_methods` (the pipelines), :mod:`.mi_replay` and :mod:`.mi_bonmin`. The
HEV's engine on/off indicator is one such integer control
(:func:`.rounding.engine_control`: values 0 and 1, the event weight as its switch
cost, the initial engine state). What the two share, and what stays the HEV's:

* rounding: one implementation. The HEV's :class:`Convexified` holds a rounding
  object of :mod:`.mi_methods` (the priced CIA, ``CIA(norm="sum")``, solved by the
  exact recursion of :mod:`.mi_cia_binary`), its admissibility (engine off where
  it cannot run, on where only it can) passed as per-stage admissible modes;
* the Scholtes rows: one expression (:func:`.mi_relax.scholtes_excess`);
* the homotopy: one loop (:func:`.homotopy.run_homotopy`) for the generic
  Scholtes homotopy, the HEV's complementarity homotopy and its ``eps``
  continuation; each caller gives its data (:class:`.homotopy.Homotopy`): its
  measured ``t`` or ``eps`` schedule, the Ipopt options of its first and warm
  solves, its stop rule (the generic one stops at a failed solve, the HEV's at a
  non-finite one) and its restart (the generic one restarts once from the sum-up
  rounding, the HEV's warm-starts every solve from its predecessor);
* the multipliers: the HEV's ``sigma`` is the two-mode simplex with the off mode
  eliminated (:func:`.rounding.engine_multipliers`); the smoothed indicator is
  rounded by the generic nearest-value rounding (:func:`.mi_rounding.nearest_rounding`,
  exactly ``sigma > 0.5``, in :func:`rounded`) the torques of a rounded schedule are one step
  for both HEV relaxations (:func:`.rounding.scheduled_torques`, the shaft torque
  the relaxed engine applied kept);
* the convexified stage: one rule, the *partial* convexification of a declared
  binary control (:func:`.mi_relax.stage_in_control`): the HEV declares that its
  engine control scales the engine torque and gates the engine-on margins
  (:func:`hevopt.ocp.hev.convexified.engine_declaration`), so the dynamics are at
  the applied torque ``sigma T_e`` and the on-mode margins gated ``sigma m >= 0``;
  a :class:`~hevopt.problem.Problem` with the same declarations gets the same
  relaxation (:func:`.mi_relax.declared_problem`, then its hull). Without
  declarations the generic outer convexification combines every mode's outputs
  with the combined margin ``sum omega_j c_j >= 0``, another relaxation; the
  costate step (:mod:`.costate`) prices the schedule by the SOC costate, a
  rounding the generic pipelines do not have;
* the polish: one step, "fix the integers and re-solve"
  (:func:`.mi_fixed.fix_and_resolve`), each problem giving its fixed-integer NLP as
  a hook: a :class:`~hevopt.problem.Problem` its hull NLP with the integer blocks
  fixed (:class:`.mi_fixed.ProblemFixedNLP`), the HEV its fixed-schedule
  transcription (:class:`.solves.HEVFixedNLP`: events a constant, the engine-on
  factor data).
"""

# The methods solve the HEV transcriptions: initialise that package first, so that
# importing this one on its own meets no half-initialised module.
import hevopt.ocp.hev  # noqa: F401  isort: skip
from hevopt.ocp.relaxations.costate import priced_schedule
from hevopt.ocp.relaxations.methods import (
    METHODS,
    After,
    Convexified,
    Costate,
    Fixed,
    Method,
    Polished,
    Schedules,
    Smoothed,
    method_named,
)
from hevopt.ocp.relaxations.rounding import (
    engine_control,
    engine_modes,
    engine_multipliers,
    engine_schedule,
)
from hevopt.ocp.relaxations.solves import rounded

__all__ = [
    "METHODS",
    "After",
    "Convexified",
    "Costate",
    "Fixed",
    "Method",
    "Polished",
    "Schedules",
    "Smoothed",
    "engine_control",
    "engine_modes",
    "engine_multipliers",
    "engine_schedule",
    "method_named",
    "priced_schedule",
    "rounded",
]
