# SPDX-License-Identifier: MIT
"""The control set of the certified lower bound: the torque interval at each ratio.

One job: describe the stage's admissible controls (the set of step 5 of
:mod:`~hevopt.comparisons.lower_bound`) in the bound's parametrisation, on
arrays and on :class:`~hevopt.comparisons.lower_bound.interval.Taylor`
enclosures alike. :func:`torque_interval` gives, at a ratio, the exact interval
of the engine torque (engine on) or of the EM torque (engine off) from the
model's limits and the maps' envelopes, with the switching functions of its
``min``/``max`` branches; :func:`speed_range` the shaft speeds a mode allows;
``kinks`` places the pieces' ends at the switches (for tightness only: the
cell-bound lemma of :mod:`~hevopt.comparisons.lower_bound.stage` proves every
piece whatever its ends). The limits are read from the model's components and
tables (the same values the model's margins use; the tables' nodes are checked
against every model margin in :mod:`~hevopt.comparisons.lower_bound.stage`).
"""

from __future__ import annotations

import numpy as np

from hevopt.comparisons.lower_bound.interval import Taylor, choose
from hevopt.model.admissible import friction_brake_range_Nm
from hevopt.model.maps import Table1D, Table2D
from hevopt.model.powertrain import input_shaft_demand
from hevopt.model.rules import is_traction

SEGMENTS = 4
"""Pieces of each ratio cell (split at up to three switches of the torque interval)."""


def _table_range(table, axis: int):
    """``(low, high)`` of a table's axis, or ``(-inf, inf)`` for a parametric map."""
    if isinstance(table, Table1D | Table2D):
        grid = table.x if axis == 0 else table.y
        return float(grid[0]), float(grid[-1])
    return -np.inf, np.inf


def speed_range(vehicle, engine_on: bool) -> tuple[float, float]:
    """Input-shaft speeds the mode allows: machine limits and the maps' speed envelopes."""
    engine, em = vehicle.engine, vehicle.em
    low, high = _table_range(em.loss_map, 0)
    low, high = max(low, 0.0), min(high, em.max_speed_radps)
    if engine_on:
        for table in (engine.fuel_map, engine.max_torque_curve):
            t_low, t_high = _table_range(table, 0)
            low, high = max(low, t_low), min(high, t_high)
        low = max(low, engine.min_speed_radps)
        high = min(high, engine.max_speed_radps)
    return low, high


def _scalar(x) -> bool:
    return not isinstance(x, Taylor) and np.ndim(x) == 0


def _select(where, a, b):
    """``a`` where ``where`` (bool array), else ``b``, exactly (arrays or Taylor)."""
    if not isinstance(a, Taylor) and not isinstance(b, Taylor):
        return np.where(where, a, b)
    return choose(Taylor.constant(np.where(where, 1.0, -1.0)), a, b)


class Branches:
    """``min``/``max`` that record their switching functions (the kinks of the interval).

    With ``signs`` (per switching function, its values at ``i_a + delta``, the
    middle and ``i_b - delta`` of each piece), a Taylor evaluation over the
    shrunk piece ``[i_a + delta, i_b - delta]`` takes the branch those values
    prove: either the function is monotone there (its slope enclosure excludes
    0) with one sign at both ends and the middle (zero allowed), or on each half
    its end values keep it off zero by more than its largest slope times half
    the half's length. ``failed`` marks pieces where neither that nor the value
    enclosure decides a branch: they get the first-order bound.
    """

    def __init__(self, signs=None, half_length=None):
        self.deciders = []
        self.signs = signs  # point values of each switching function (three points)
        self.half_length = half_length
        self.failed = False

    def _pick(self, decider, keep, other):
        """``keep`` where ``decider >= 0``, else ``other`` (arrays or Taylor)."""
        if not isinstance(decider, Taylor) and not isinstance(keep, Taylor):
            if not isinstance(other, Taylor):
                return None
        if not isinstance(decider, Taylor):
            decider = Taylor.constant(decider)
        if self.signs is None:
            return choose(decider, keep, other)
        j = len(self.deciders) - 1
        low_value, mid_value, high_value = self.signs[j]
        decided = (decider.lo >= 0) | (decider.hi < 0)
        # monotone (slope enclosure excludes 0) with one sign at both ends and the
        # middle (a zero allowed: where the branches touch they are equal)
        monotone = (decider.d[0] > 0) | (decider.d[1] < 0)
        nonnegative = (low_value >= 0) & (mid_value >= 0) & (high_value >= 0)
        nonpositive = (low_value <= 0) & (mid_value <= 0) & (high_value <= 0)
        # or a tent: on each half, |d| >= the lesser end value - slope * length / 2
        slope = np.maximum(np.abs(decider.d[0]), np.abs(decider.d[1]))
        reach = slope * self.half_length / 2
        tent_pos = (np.minimum(low_value, mid_value) > reach) & (
            np.minimum(mid_value, high_value) > reach
        )
        tent_neg = (np.maximum(low_value, mid_value) < -reach) & (
            np.maximum(mid_value, high_value) < -reach
        )
        forced = ~decided & ((monotone & (nonnegative | nonpositive)) | tent_pos | tent_neg)
        positive = np.where(decided, decider.lo >= 0, nonnegative | tent_pos)
        self.failed = self.failed | (~decided & ~forced)
        sign = Taylor.constant(np.where(positive, 1.0, -1.0))
        return choose(sign, keep, other)

    @staticmethod
    def _terms(terms, tightest):
        """The non-constant terms and the tightest finite constant (absent limits dropped):
        two equal constant limits would make a switching function that is 0 on a range."""
        constants = [float(t) for t in terms if _scalar(t) and np.isfinite(t)]
        others = [t for t in terms if not _scalar(t)]
        return ([tightest(constants)] if constants else []) + others

    def upper(self, *terms):
        """``min`` of the terms (the running minimum stays where ``t - out >= 0``)."""
        return self._fold(terms, min, np.minimum, lambda out, t: t - out)

    def upper_where(self, where, bound, term):
        """``min(bound, term)`` where ``where``, else ``bound`` exactly (bool ``where``).

        The switching function is the constant 1 where ``where`` is False: no
        kink, no branch to decide (a term ``+inf`` would make interval NaNs).
        """
        self.deciders.append(_select(where, term - bound, 1.0))
        picked = self._pick(self.deciders[-1], bound, term)
        if picked is None or self.signs is None:
            return _select(where, np.minimum(bound, term), bound)
        a, b = (y if isinstance(y, Taylor) else Taylor.constant(y) for y in (bound, term))
        return _select(where, picked.within(np.minimum(a.lo, b.lo), np.minimum(a.hi, b.hi)), a)

    def lower(self, *terms):
        """``max`` of the terms (the running maximum stays where ``out - t >= 0``)."""
        return self._fold(terms, max, np.maximum, lambda out, t: out - t)

    def _fold(self, terms, tightest, combine, decider_of):
        terms = self._terms(terms, tightest)
        out = terms[0]
        for t in terms[1:]:
            if _scalar(t) and _scalar(out):
                out = tightest(out, t)
                continue
            self.deciders.append(decider_of(out, t))
            picked = self._pick(self.deciders[-1], out, t)
            if picked is None or self.signs is None:
                out = combine(out, t)
            else:  # min(a, b) lies in [min(a_lo, b_lo), min(a_hi, b_hi)] whatever the branch
                a, b = (y if isinstance(y, Taylor) else Taylor.constant(y) for y in (out, t))
                out = picked.within(combine(a.lo, b.lo), combine(a.hi, b.hi))
        return out


def torque_interval(vehicle, demand, engine_on: bool, standstill=0.0, branches=None, traction=None):
    """Exact torque interval at each ratio: ``(low, high, switching functions)``.

    Engine on: the engine torque (``T_m = T_in - T_e``: no friction, the engine
    runs in traction only, :func:`~hevopt.model.admissible.engine_may_run`); off:
    the EM torque, ``T_m - T_in`` in
    :func:`~hevopt.model.admissible.friction_brake_range_Nm` of the class
    ``traction`` (``T_m = T_in`` in traction) and within the EM's limits. Works on
    arrays and on :class:`~hevopt.comparisons.lower_bound.interval.Taylor`
    enclosures. ``traction`` (bool, broadcastable) is the class; ``None`` decides
    it at each point from ``T_in`` (:func:`~hevopt.model.rules.is_traction`,
    arrays only: an enclosure needs one class over its box, the caller's).
    ``standstill`` (1 where the output shaft stands still) keeps the EM's power
    limit ``P / omega`` finite where ``omega = 0`` (it does not bind there).
    """
    engine, em = vehicle.engine, vehicle.em
    omega = demand.input_speed_radps
    t_in = demand.input_torque_Nm
    branches = branches or Branches()
    power_limit = em.peak_power_W / (omega + standstill)
    em_low, em_high = _table_range(em.loss_map, 1)
    tm_hi = branches.upper(em.peak_torque_Nm, power_limit, em_high)
    tm_lo = branches.lower(-em.peak_torque_Nm, -power_limit, em_low)
    if engine_on:
        fuel_low, fuel_high = _table_range(engine.fuel_map, 1)
        t_max = branches.upper(engine.max_torque_Nm(omega), fuel_high)
        low = branches.lower(max(0.0, fuel_low), t_in - tm_hi)
        high = branches.upper(t_max, t_in - tm_lo)
    else:
        if traction is None:
            traction = is_traction(np.asarray(t_in, dtype=float))
        friction_lo, friction_hi = friction_brake_range_Nm(traction)
        low = branches.lower(t_in + friction_lo, tm_lo)
        bounded = np.isfinite(friction_hi)  # braking: no upper side, tm_hi exactly
        high = branches.upper_where(bounded, tm_hi, t_in + np.where(bounded, friction_hi, 0.0))
    return low, high, branches.deciders


def _standstill(vehicle, v, a):
    omega_out = np.asarray(input_shaft_demand(vehicle, v, a, 1.0).output_speed_radps, float)
    return omega_out, np.where(omega_out > 0, 0.0, 1.0)


def kinks(vehicle, v, a, ends, engine_on: bool, traction, iterations: int = 31):
    """Two break points per ratio cell at the switches of the torque interval.

    The switches are located by bisection on every switching function; cells
    with fewer than two are completed by even splits. Where they fall decides
    only the tightness: the cell bounds check every piece (module docstring).
    """
    left, right = ends[:, :-1], ends[:, 1:]
    _, still = _standstill(vehicle, v, a)
    per_stage = [np.broadcast_to(x, v.shape) for x in (v, a, still, traction)]

    def functions(ratio, stage=None):
        """The switching functions at ``ratio`` (n, m), or at flat points of stages ``stage``."""
        v_, a_, still_, traction_ = per_stage if stage is None else (x[stage, 0] for x in per_stage)
        demand = input_shaft_demand(vehicle, v_, a_, ratio)
        found = torque_interval(vehicle, demand, engine_on, still_, traction=traction_)[2]
        return [np.broadcast_to(np.asarray(f, float), ratio.shape) for f in found]

    f_left = np.stack(functions(left))  # (J, n, m)
    f_right = np.stack(functions(right))
    change = (np.sign(f_left) * np.sign(f_right) < 0) & (right > left)
    # bisection where a function changes sign only (the other roots are not used): its
    # points gathered, each function at its own points (elementwise: the same numbers)
    j, k, c = np.nonzero(change)
    lo, hi, sign_left = left[k, c], right[k, c], np.sign(f_left[j, k, c])
    point = np.arange(j.size)
    for _ in range(iterations if j.size else 0):
        mid = 0.5 * (lo + hi)
        own = np.stack(functions(mid, k))[j, point]
        same = np.sign(own) == sign_left
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    roots = np.full(f_left.shape, np.nan)
    roots[j, k, c] = 0.5 * (lo + hi)
    roots = np.sort(roots, axis=0)  # NaN last
    n_breaks = SEGMENTS - 1
    chosen = roots[:n_breaks] if len(roots) >= n_breaks else roots
    points = [left, *list(chosen), right]
    points = np.sort(np.stack(points), axis=0)  # NaN (missing roots) last
    # complete each cell to n_breaks breaks by halving its widest piece
    have = np.isfinite(points).sum(axis=0) - 2
    for _ in range(n_breaks):
        finite = np.where(np.isfinite(points), points, right[None])
        finite = np.sort(finite, axis=0)
        gaps = np.diff(finite, axis=0)
        widest = np.argmax(gaps, axis=0)
        mid = 0.5 * (
            np.take_along_axis(finite, widest[None], 0)[0]
            + np.take_along_axis(finite, widest[None] + 1, 0)[0]
        )
        slot = np.isnan(points).argmax(axis=0)
        need = have < n_breaks
        idx = np.where(need, slot, 0)
        cur = np.take_along_axis(points, idx[None], 0)[0]
        np.put_along_axis(points, idx[None], np.where(need, mid, cur)[None], 0)
        points = np.sort(points, axis=0)
        have = have + need
    return np.moveaxis(points[1:-1], 0, -1)


def stage_traction(vehicle, v, a, ends, intersects):
    """Per stage, whether ``T_in >= 0`` is proved at every ratio of the mode (bool ``(n, 1)``).

    An interval enclosure of ``T_in`` over each ratio cell clipped to the mode's
    range (``ends``, the cells that ``intersects`` it). Those stages are traction
    at every admissible ratio: their engine-off set is ``T_m = T_in``. The others
    (``T_in < 0`` somewhere, or not proved) take the braking formula, the set of
    braking at its ratios and a superset of traction's at the others.
    """
    low, _ = cell_input_torque(vehicle, v, a, ends)
    return np.all((low >= 0) | ~intersects, axis=1, keepdims=True)


def cell_input_torque(vehicle, v, a, ends):
    """``(low, high)`` of an enclosure of ``T_in`` over each ratio cell ``ends[:, j:j+2]``."""
    ratio = Taylor.variable(ends[:, :-1], ends[:, 1:])
    with np.errstate(all="ignore"):
        t_in = input_shaft_demand(vehicle, v, a, ratio).input_torque_Nm
    shape = ratio.lo.shape
    return (
        np.broadcast_to(np.asarray(t_in.lo, float), shape),
        np.broadcast_to(np.asarray(t_in.hi, float), shape),
    )


def mode_ratio_range(problem, v, a, engine_on):
    """Admissible ratio interval of the mode per stage (exact: ``omega_in`` is linear in i)."""
    vehicle = problem.vehicle
    cvt = vehicle.cvt
    omega_out, still = _standstill(vehicle, v, a)
    low_speed, high_speed = speed_range(vehicle, engine_on)
    moving = omega_out > 0
    safe = np.where(moving, omega_out, 1.0)
    lo_ratio = np.where(moving, np.maximum(cvt.ratio_min, low_speed / safe), cvt.ratio_min)
    hi_ratio = np.where(moving, np.minimum(cvt.ratio_max, high_speed / safe), cvt.ratio_max)
    standing_ok = (low_speed <= 0.0) & (0.0 <= high_speed)
    hi_ratio = np.where(moving | standing_ok, hi_ratio, -np.inf)
    return lo_ratio, hi_ratio, still
