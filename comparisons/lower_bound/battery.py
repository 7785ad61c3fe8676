# SPDX-License-Identifier: MIT
"""The battery side of the certified lower bound: chemical energy drawn in a stage.

With the open-circuit voltage ``V(s)`` and ``F`` an antiderivative of it, the
chemical energy a stage draws from the pack is

    D_k = 3600 Q (F(s_k) - F(s_k+1)),    s_k+1 = s_k - I dt / (3600 Q)

(ampere-hour integration, the model's :func:`~hevopt.model.battery.battery_step`),
so that ``sum_k D_k = 3600 Q (F(s_0) - F(s_N))`` telescopes to a terminal term.
:func:`energy_drawn_lower_J` bounds ``D_k`` from below by a function of the
battery's terminal power ``P`` alone, valid for every SOC in the window:

1. ``D_k >= V(s_k) I dt - L_V I^2 dt^2 / (2 3600 Q)``, ``L_V`` a Lipschitz
   constant of ``V`` over the window (``V(s_k) - V(sigma) <= L_V |s_k - sigma|``
   integrated over the step; both ends of the step lie in the window);
2. ``V I = 2 P / (1 + sqrt(1 - 4 x))`` with ``x = R P / V^2`` (the model's
   equivalent circuit rearranged); it increases with ``x`` for ``P > 0`` and
   decreases with ``x`` for ``P < 0``, so over the box ``[V_min, V_max] x
   [R_min, R_max]`` of the window its least value is at ``(V_max, R_min)``: the
   battery frozen at that corner, evaluated by the model's ``battery_step``;
3. ``|I| <= I_u(P)`` at every SOC of the window: ``I = P / (V - R I)`` (the
   circuit), so for ``P >= 0`` the current is largest at ``(V_min, R_max)`` and
   for ``P < 0`` its size is largest at ``(V_min, R_min)``: the frozen battery at
   those corners, by the model's ``battery_step``. Both currents vanish at
   ``P = 0`` with the same slope ``1 / V_min``, so ``I_u^2`` is C1 there and
   smooth elsewhere while the discriminant ``V_min^2 - 4 R_max P`` stays
   positive (``P < 99 kW`` on the default pack): ``D_lo`` has no kink at the
   current limits (the bound does not use them) nor anywhere a feasible power
   can reach; a cell whose powers reach the discriminant's zero is not given
   a second-order bound.

Lemma (battery window, :func:`battery_window`). ``V_min``, ``V_max``, ``R_min``,
``R_max`` enclose ``V_oc`` and ``R`` on ``[s_min, s_max]`` and ``L_V`` bounds
``|V_oc'|`` there. *Proof*: for the polynomial OCV the extremes of a
polynomial on an interval are at its ends or at real roots of its derivative
(so the range is attained), and ``|V'|`` likewise with the roots of ``V''``; the
parametric resistance is a parabola (ends and its vertex). For a tabulated
curve, the convex hull of its B-spline's coefficients on the window encloses
it and the hull of its derivative's coefficients encloses the slope
(:class:`~hevopt.comparisons.lower_bound.bspline_box.SplineBoxes`); the model's
values at the window's ends are added, which covers the table's extension
outside its grid (linear or constant, so monotone between the edge and the
window's end). Each end is moved outwards by four units in the last place.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hevopt.comparisons.lower_bound.bspline_box import SplineBoxes
from hevopt.comparisons.lower_bound.interval import Taylor, choose
from hevopt.model.components import Battery
from hevopt.model.powertrain import battery_step


@dataclass(frozen=True)
class BatteryWindow:
    """Bounds of the battery over the SOC window (what the lower bound relies on)."""

    voltage_min_V: float
    voltage_max_V: float
    resistance_min_ohm: float
    resistance_max_ohm: float
    voltage_lipschitz_V: float
    charge_C: float  # 3600 Q

    def to_dict(self) -> dict[str, float]:
        return {
            "voltage_min_V": self.voltage_min_V,
            "voltage_max_V": self.voltage_max_V,
            "resistance_min_ohm": self.resistance_min_ohm,
            "resistance_max_ohm": self.resistance_max_ohm,
            "voltage_lipschitz_V": self.voltage_lipschitz_V,
        }


def _polynomial_extremes(coefficients, low: float, high: float, order: int) -> np.ndarray:
    """The ends and the real roots in ``(low, high)`` of the ``order``-th derivative."""
    poly = np.polynomial.Polynomial(coefficients).deriv(order)
    points = [low, high]
    if poly.degree() >= 1:
        roots = poly.roots()
        real = roots[np.abs(roots.imag) <= 1e-12 * (1 + np.abs(roots.real))].real
        points += [float(r) for r in real if low < r < high]
    return np.array(points)


def _curve_range(model, table, coefficients, low: float, high: float, scale: float):
    """``(min, max, max |slope|)`` of a battery curve on ``[low, high]`` (proved, lemma)."""
    ends = np.asarray(model(np.array([low, high])), dtype=float)
    if table is None:
        candidates = _polynomial_extremes(coefficients, low, high, 1)
        values = np.asarray(model(candidates), dtype=float)
        slope_points = _polynomial_extremes(coefficients, low, high, 2)
        slope = np.polynomial.Polynomial(coefficients).deriv(1)(slope_points)
        return float(values.min()), float(values.max()), float(np.abs(slope).max())
    boxes = SplineBoxes(table.spline)
    inside = (max(low, boxes.lower[0]), min(high, boxes.upper[0]))
    v_lo, v_hi = boxes.enclose((), [np.array(inside[0])], [np.array(inside[1])])
    d_lo, d_hi = boxes.enclose((0,), [np.array(inside[0])], [np.array(inside[1])])
    lowest = min(float(v_lo) * scale, float(ends.min()))
    highest = max(float(v_hi) * scale, float(ends.max()))
    return lowest, highest, abs(scale) * max(abs(float(d_lo)), abs(float(d_hi)))


def battery_window(battery: Battery) -> BatteryWindow:
    """Proved ranges of ``V_oc`` and ``R`` and a Lipschitz constant of ``V_oc`` on the window.

    See the module docstring (lemma); the polynomial ranges are attained.
    """
    low, high = battery.soc_min, battery.soc_max
    n = battery.n_series
    ocv = tuple(n * c for c in battery.ocv_coefficients_V)
    d = battery.resistance_reference_soc
    r0, r2 = battery.resistance_ohm, battery.resistance_curvature_ohm
    resistance = (n * (r0 + r2 * d * d), -2.0 * n * r2 * d, n * r2)
    v_min, v_max, lipschitz = _curve_range(
        battery.open_circuit_voltage_V, battery.ocv_table, ocv, low, high, n
    )
    r_min, r_max, _ = _curve_range(
        battery.internal_resistance_ohm, battery.resistance_table, resistance, low, high, n
    )
    if not (np.isfinite([v_min, v_max, r_min, r_max]).all() and v_min > 0 and r_min > 0):
        raise ValueError("lower_bound: V_oc and R must be finite and positive over the window")
    widen = 4.0 * np.finfo(float).eps
    return BatteryWindow(
        voltage_min_V=v_min * (1 - widen),
        voltage_max_V=v_max * (1 + widen),
        resistance_min_ohm=r_min * (1 - widen),
        resistance_max_ohm=r_max * (1 + widen),
        voltage_lipschitz_V=lipschitz * (1 + widen),
        charge_C=3600.0 * battery.capacity_Ah,
    )


_FROZEN: dict[tuple[int, float, float], tuple[Battery, Battery]] = {}


def frozen_battery(battery: Battery, voltage_V: float, resistance_ohm: float) -> Battery:
    """The pack with its open-circuit voltage and resistance held at given values.

    Lets the model's own :func:`~hevopt.model.battery.battery_step` evaluate the
    equivalent circuit at a corner of the window's ``(V, R)`` box. Built and
    checked once per pack and corner (the bound asks for the same three corners
    in every enclosure and node chunk).
    """
    key = (id(battery), float(voltage_V), float(resistance_ohm))
    known = _FROZEN.get(key)
    if known is not None and known[0] is battery:
        return known[1]
    frozen = _frozen_battery(battery, voltage_V, resistance_ohm)
    _FROZEN[key] = (battery, frozen)
    return frozen


def _frozen_battery(battery: Battery, voltage_V: float, resistance_ohm: float) -> Battery:
    """:func:`frozen_battery`, built and checked."""
    n = battery.n_series
    frozen = replace(
        battery,
        ocv_coefficients_V=(voltage_V / n,),
        resistance_ohm=resistance_ohm / n,
        resistance_curvature_ohm=0.0,
        ocv_table=None,
        resistance_table=None,
    )
    probe = np.array([battery.soc_min, battery.soc_max])
    if not (
        np.allclose(frozen.open_circuit_voltage_V(probe), voltage_V, rtol=1e-12)
        and np.allclose(frozen.internal_resistance_ohm(probe), resistance_ohm, rtol=1e-12)
    ):
        raise RuntimeError("lower_bound: cannot hold the battery model at a fixed (V_oc, R)")
    return frozen


def energy_drawn_lower_J(battery: Battery, window: BatteryWindow, power_W, dt_s: float):
    """A lower bound ``D_lo(P)`` of the chemical energy a stage draws, for any SOC in the window.

    See the module docstring (steps 1-3). ``power_W`` is an array or a
    :class:`~hevopt.comparisons.lower_bound.interval.Taylor` enclosure (the same
    expressions evaluate on both). Returns ``(D_lo, discriminant)``: the
    discriminant of the frozen battery ``(V_min, R_max)``, the smallest of the
    three, which must be positive for ``D_lo`` to be smooth there.
    """

    def current(voltage_V, resistance_ohm):
        step = battery_step(frozen_battery(battery, voltage_V, resistance_ohm), 0.5, power_W, dt_s)
        return step.current_A, step.discriminant_V2

    best_A, _ = current(window.voltage_max_V, window.resistance_min_ohm)
    discharge_A, discriminant = current(window.voltage_min_V, window.resistance_max_ohm)
    charge_A, _ = current(window.voltage_min_V, window.resistance_min_ohm)
    chemical_J = window.voltage_max_V * best_A * dt_s
    if isinstance(power_W, Taylor):
        current_sq = choose(power_W, discharge_A * discharge_A, charge_A * charge_A)
    else:
        p = np.asarray(power_W, dtype=float)
        current_sq = np.where(p >= 0, discharge_A**2, charge_A**2)
    k = window.voltage_lipschitz_V * dt_s * dt_s / (2.0 * window.charge_C)
    return chemical_J - k * current_sq, discriminant


def terminal_energy_lower_J(soc_initial: float, soc_low: float, window: BatteryWindow) -> float:
    """``3600 Q min (F(s_N) - F(s_0))`` over ``s_N >= soc_low`` (F increasing)."""
    d = soc_low - soc_initial
    voltage = window.voltage_max_V if d < 0 else window.voltage_min_V
    return window.charge_C * d * voltage
