# SPDX-License-Identifier: MIT
"""A certified lower bound LB <= J* of the HEV energy-management problem.

``J* = min sum_k [fuel_k dt + alpha |e_k - e_k-1| + beta ((i_k - i_k-1)/dt)^2]``
over continuous SOC in ``[s_min, s_max]``, continuous controls in the stage's
admissible set (engine on only where ``T_in >= 0``, no friction in traction,
engine off means ``T_e = 0``, every limit and map envelope), ``e_-1 =
engine_on_initial``, ``i_-1 = ratio_previous`` and the hard terminal set
``|s_N - s_target| <= soc_tolerance``.

Theorem. For every ``mu >= 0`` the value ``L(mu)`` this module computes
satisfies ``L(mu) <= J`` for every feasible trajectory, as the model evaluates
J in float64 (the replay's J); the bound reported is the best ``L(mu)`` found.
It holds for the whole terminal band, so it is below every feasible replayed J
any solver finds (DP, NLP, a user's file), whatever their grids or relaxations.

The proof is a chain of lemmas, each keeping ``L <= J`` (each has a test in
``tests/test_lower_bound*.py`` that fails if it is false):

1. **Energy telescoping** (an identity). ``J = sum_k [c_k + mu D_k] + mu 3600 Q
   (F(s_N) - F(s_0))``, ``F' = V_oc``, ``D_k = 3600 Q (F(s_k) - F(s_k+1))`` the
   chemical energy stage k draws (:mod:`~hevopt.comparisons.lower_bound.battery`).
2. **Battery window** (lemma of :func:`~.battery.battery_window`):
   ``V_oc``, ``R`` and ``|V_oc'|`` on the SOC window lie in proved ranges
   (polynomial extremes at the ends and the real roots of the derivative, or the
   convex hull of a tabulated curve's B-spline coefficients).
3. **Terminal band**: ``F(s_N) - F(s_0)`` is replaced by its least value over
   ``s_N >= max(s_target - tol, s_min)`` (``F`` increases; ``V_oc`` in its range).
4. **SOC relaxed to the window**: ``D_k >= D_lo(P_b)``, valid at every SOC of the
   window (``mu >= 0``); the SOC-dependent battery limits are dropped, except
   ``I <= I_max`` inside ``D_lo``. ``D_lo`` is C1 and piecewise smooth in ``P``
   (no kink at the current limits or where a discriminant reaches zero).
5. **Controls**: the stage's admissible set above, the maps' envelopes included
   (:mod:`~hevopt.comparisons.lower_bound.stage`: the parametrisation by ratio and
   torque fraction covers it exactly; its nodes are checked against every model
   margin that does not depend on the SOC and every rule of
   :data:`hevopt.model.admissible.RULES`). The set is the one of
   :mod:`hevopt.model.admissible`: the engine on only where
   :func:`~hevopt.model.admissible.engine_may_run` (``T_m = T_in - T_e``); engine
   off, ``T_m - T_in`` in :func:`~hevopt.model.admissible.friction_brake_range_Nm`
   within the EM's limits (``T_m = T_in`` in traction, ``T_m >= T_in`` in
   braking). One superset, declared: engine off in a stage where ``T_in >= 0`` is
   not proved at every ratio of the mode (``T_in`` changes sign with the ratio,
   or a standstill's ``T_in = 0`` the enclosure cannot prove), the braking set
   ``T_m >= T_in`` is taken at every ratio, so those stages' traction ratios
   admit friction. The rule's allowance
   (:data:`~hevopt.model.admissible.TORQUE_BALANCE_REL`) is not in the set.
6. **Inner minimum** per stage, engine state and ratio cell: the cell-bound
   lemma of :mod:`~hevopt.comparisons.lower_bound.stage` (corners minus
   curvature from proved second-derivative enclosures, or a proved value
   enclosure), with the kink lemma for the torque interval's switches.
7. **Drivability terms kept** by a recursion over (engine state, ratio cell):
   the event term exactly, the ratio-rate term as ``beta (gap / dt)^2`` with
   ``gap`` the distance between the two ratio cells (0 for the same or
   neighbouring cells), below ``beta ((i_k - i_k-1) / dt)^2`` for any ratios in
   those cells. With ``beta = 0`` the ratio state is dropped.
8. **Rounding** (derived, no chosen tolerance): one float64 multiplier in every
   term; float32 storage rounded in the safe direction; an allowance for each
   sub-cell's float64 operations (:data:`~.kernels.ROUND64`), for the
   model's float64 evaluation (:data:`~.stage.MODEL_ROUNDING_REL`),
   and for the recursion's sum of N stages (``(N + 2) 2^-53`` times the sum of
   the stage terms' magnitudes).
9. **Dual maximisation**: every ``mu >= 0`` gives a valid bound, so the search
   decides tightness only. The relaxed problem's dual is concave (a minimum of
   functions affine in ``mu``); its certified lower estimate (the larger of two
   bounds per sub-cell, the rounding allowances) is so nearly. A chord search
   (:mod:`~.dual_search`) maximises it, stopping when the chords through the
   values found enclose nothing higher by more than ``dual_tolerance`` of the
   best (an enclosure exact for a concave function); the best value found is
   reported, with that excess (``dual_excess_g``).

What the proof does not cover is refused with the reason (``ValueError``,
which ``compare`` prints as ``bracket: no certified lower bound: <reason>``):
the input-side inertia (it couples a stage to the previous ratio), tables with
linear interpolation (the two solvers see different maps), and tables whose
extrapolation is not ``"infeasible"`` (the bound's spline enclosures cover the
table's grid only).

The problem is the one of the study at doi 10.1177/1687814018824811 (dynamic
programming with drivability penalties for a CVT pre-transmission parallel HEV).
"""

from hevopt.comparisons.lower_bound.bound import (
    RELAXATION_STEPS,
    LowerBound,
    distinct_stages,
    lower_bound,
    unsupported_reason,
)

__all__ = ["RELAXATION_STEPS", "LowerBound", "distinct_stages", "lower_bound", "unsupported_reason"]
