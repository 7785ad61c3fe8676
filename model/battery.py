# SPDX-License-Identifier: MIT
"""The battery's step within a stage: current, next SOC and the current margins.

The static equivalent circuit (open-circuit voltage and internal resistance,
both functions of the SOC) at a terminal power: :func:`battery_step` on numpy
arrays or CasADi symbols, :func:`battery_step_scalar` and
:func:`battery_current_ok_scalar` on floats for the compiled DP kernels (the
same expressions, operation for operation; the tests check them bit for bit),
and :func:`battery_power_for_current_W`, the step's inverse on its branch.
:mod:`hevopt.model.powertrain` composes the step into the stage function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from hevopt import backend as bk
from hevopt.model.components import Battery
from hevopt.model.margins import battery_table_margins


@dataclass
class BatteryStep:
    """Battery current and next SOC for a terminal power (static equivalent circuit)."""

    open_circuit_voltage_V: Any
    resistance_ohm: Any
    discriminant_V2: Any
    current_A: Any
    soc_next: Any
    table_margins: dict[str, Any] = field(default_factory=dict)

    def current_margins(self, battery: Battery) -> dict[str, Any]:
        """Power and current margins (>= 0 feasible), without the SOC window.

        The battery current limit lives here and nowhere else. The envelope
        margins of battery tables (SOC inside the table, ``extrapolation =
        "infeasible"``) are included: like the current, they depend on the SOC
        node and on nothing a solver controls within the stage.
        """
        return {
            "battery_power_discriminant": self.discriminant_V2
            / (self.open_circuit_voltage_V * self.open_circuit_voltage_V),
            "battery_current_max": battery.current_max_A - self.current_A,
            "battery_current_min": self.current_A - battery.current_min_A,
            **self.table_margins,
        }

    def margins(self, battery: Battery) -> dict[str, Any]:
        """Battery margins (>= 0 feasible): power limit, current limits, SOC window."""
        return {
            **self.current_margins(battery),
            "soc_next_max": battery.soc_max - self.soc_next,
            "soc_next_min": self.soc_next - battery.soc_min,
        }


def battery_step(battery: Battery, soc, power_W, dt_s: float) -> BatteryStep:
    """Ampere-hour integration of one stage at terminal power ``power_W``.

    ``I = (V_oc - sqrt(V_oc^2 - 4 R P_b)) / (2 R)``, ``s+ = s - I dt / (3600 Q)``.
    ``soc`` and ``power_W`` broadcast (the DP passes a column of SOC nodes and a
    row of candidate powers). Where ``V_oc^2 < 4 R P_b`` the power cannot be
    delivered: the square root is clamped so no NaN appears, and the
    ``battery_power_discriminant`` margin reports the violation.
    """
    v_oc = battery.open_circuit_voltage_V(soc)
    resistance = battery.internal_resistance_ohm(soc)
    discriminant = v_oc * v_oc - 4.0 * resistance * power_W
    current = (v_oc - bk.sqrt(bk.fmax(discriminant, 0.0))) / (2.0 * resistance)
    soc_next = soc - current * dt_s / (3600.0 * battery.capacity_Ah)
    return BatteryStep(
        v_oc, resistance, discriminant, current, soc_next, battery_table_margins(battery, soc)
    )


def battery_power_for_current_W(battery: Battery, soc, current_A):
    """Terminal power at which :func:`battery_step` draws ``current_A``: ``V_oc I - R I^2``.

    The inverse of the step's current on its branch ``I <= V_oc / (2 R)`` (where
    the current rises with the power); ``soc`` and ``current_A`` broadcast. To
    round-off only: a solver that needs the exact side of a limit checks it with
    :func:`battery_step`.
    """
    v_oc = battery.open_circuit_voltage_V(soc)
    resistance = battery.internal_resistance_ohm(soc)
    return v_oc * current_A - resistance * current_A * current_A


def battery_step_scalar(
    soc: float,
    v_oc: float,
    resistance: float,
    power_W: float,
    dt_s: float,
    capacity_Ah: float,
) -> tuple[float, float, float]:
    """:func:`battery_step` at one operating point: ``(discriminant_V2, current_A, soc_next)``.

    The same expressions as :func:`battery_step`, operation for operation, on
    floats (``v_oc`` and ``resistance`` are the battery's at ``soc``), so that a
    compiled DP kernel (:mod:`hevopt.dp.kernels`, numba) can evaluate the step at
    every (node, control) pair without arrays; the tests check it against
    :func:`battery_step` bit for bit.
    """
    discriminant = v_oc * v_oc - 4.0 * resistance * power_W
    current = (v_oc - math.sqrt(max(discriminant, 0.0))) / (2.0 * resistance)
    soc_next = soc - current * dt_s / (3600.0 * capacity_Ah)
    return discriminant, current, soc_next


def battery_current_ok_scalar(
    discriminant_V2: float,
    v_oc: float,
    current_A: float,
    current_max_A: float,
    current_min_A: float,
) -> bool:
    """Every margin of :meth:`BatteryStep.current_margins` ``>= 0`` at one operating point.

    Those margins' expressions on floats (a battery without tables: no envelope
    margins), for the compiled DP kernels; ``tests/test_dp_hev.py`` checks it
    against the array margins.
    """
    return (
        (discriminant_V2 / (v_oc * v_oc) >= 0)
        & (current_max_A - current_A >= 0)
        & (current_A - current_min_A >= 0)
    )
