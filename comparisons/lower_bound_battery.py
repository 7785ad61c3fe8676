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
3. ``|I| <= I_u(P)``: the frozen battery at ``(V_min, R_max)`` for ``P >= 0``
   (the current grows as ``V`` falls and ``R`` rises) and at ``(V_min, R_min)``
   for ``P < 0``, capped by the pack's current limits (which every feasible
   point meets).

The window's ranges of ``V`` and ``R`` and ``L_V`` come from
:func:`battery_window`: ``n_samples`` model evaluations over ``[s_min, s_max]``,
each range widened by the largest change between neighbouring samples and
``L_V`` taken as the largest sampled slope plus the largest sampled change of
slope. That is exact for monotone maps (the default's ``V`` is monotone; its
``R`` is a parabola whose extremes are samples) and for any map whose slope
varies less than its sampled change between neighbouring samples.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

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


def battery_window(battery: Battery, n_samples: int = 4001) -> BatteryWindow:
    """Ranges of ``V_oc`` and ``R`` and a Lipschitz constant of ``V_oc`` on the window."""
    soc = np.linspace(battery.soc_min, battery.soc_max, n_samples)
    v = np.asarray(battery.open_circuit_voltage_V(soc), dtype=float)
    r = np.asarray(battery.internal_resistance_ohm(soc), dtype=float)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(r)) and v.min() > 0 and r.min() > 0):
        raise ValueError("lower_bound: V_oc and R must be finite and positive over the window")
    h = soc[1] - soc[0]
    dv, dr = np.abs(np.diff(v)), np.abs(np.diff(r))
    slope = dv / h
    slope_change = np.abs(np.diff(np.diff(v))) / h if v.size > 2 else np.zeros(1)
    return BatteryWindow(
        voltage_min_V=float(v.min() - dv.max()),
        voltage_max_V=float(v.max() + dv.max()),
        resistance_min_ohm=float(max(r.min() - dr.max(), 0.5 * r.min())),
        resistance_max_ohm=float(r.max() + dr.max()),
        voltage_lipschitz_V=float(slope.max() + slope_change.max()),
        charge_C=3600.0 * battery.capacity_Ah,
    )


def frozen_battery(battery: Battery, voltage_V: float, resistance_ohm: float) -> Battery:
    """The pack with its open-circuit voltage and resistance held at given values.

    Lets the model's own :func:`~hevopt.model.battery.battery_step` evaluate the
    equivalent circuit at a corner of the window's ``(V, R)`` box.
    """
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


def energy_drawn_lower_J(
    battery: Battery, window: BatteryWindow, power_W: np.ndarray, dt_s: float
) -> np.ndarray:
    """A lower bound of the chemical energy a stage draws, for any SOC in the window.

    See the module docstring (steps 1-3). Non-decreasing in ``power_W`` wherever
    the currents stay below ``V / (2 L_V dt / 3600 Q)``, i.e. always in practice.
    """
    p = np.asarray(power_W, dtype=float)
    best = frozen_battery(battery, window.voltage_max_V, window.resistance_min_ohm)
    chemical_W = window.voltage_max_V * np.asarray(battery_step(best, 0.5, p, dt_s).current_A)

    high = battery_step(
        frozen_battery(battery, window.voltage_min_V, window.resistance_max_ohm), 0.5, p, dt_s
    )
    low = battery_step(
        frozen_battery(battery, window.voltage_min_V, window.resistance_min_ohm), 0.5, p, dt_s
    )
    discharge_A = np.where(
        np.asarray(high.discriminant_V2) >= 0,
        np.minimum(np.asarray(high.current_A), battery.current_max_A),
        battery.current_max_A,
    )
    charge_A = np.minimum(np.abs(np.asarray(low.current_A)), -battery.current_min_A)
    current_bound_A = np.where(p >= 0, discharge_A, charge_A)
    correction_J = (
        window.voltage_lipschitz_V * (current_bound_A * dt_s) ** 2 / (2.0 * window.charge_C)
    )
    return chemical_W * dt_s - correction_J


def terminal_energy_lower_J(soc_initial: float, soc_low: float, window: BatteryWindow) -> float:
    """``3600 Q min (F(s_N) - F(s_0))`` over ``s_N >= soc_low`` (F increasing)."""
    d = soc_low - soc_initial
    voltage = window.voltage_max_V if d < 0 else window.voltage_min_V
    return window.charge_C * d * voltage
