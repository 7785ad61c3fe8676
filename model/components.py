# SPDX-License-Identifier: MIT
"""Powertrain components as frozen dataclasses with unit-suffixed fields.

Each component owns its equations as methods written with arithmetic and
:mod:`hevopt.backend` functions only, so they evaluate on numpy arrays (DP,
replay) and on CasADi symbols (NLP). The default parameter values are the
representative vehicle of docs/formulation.md section 2; the calibration they reach is
checked in ``tests/test_model.py``.

Sign conventions: torques and powers are positive when driving the wheels
(motoring, discharging); the battery current is positive on discharge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hevopt import backend as bk
from hevopt.model.maps import Table1D, Table2D
from hevopt.model.validation import check_fields

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm


@dataclass(frozen=True)
class VehicleBody:
    """Chassis and road load (flat road, as in the paper).

    ``F = 1/2 rho C_d A v^2 + m g f_r [v > 0] + delta m a``; rotating inertia is the
    mass factor ``delta`` (``rotating_mass_factor``).
    """

    mass_kg: float = 1500.0
    rotating_mass_factor: float = 1.05
    drag_coefficient: float = 0.30
    frontal_area_m2: float = 2.2
    rolling_resistance_coefficient: float = 0.010
    air_density_kgpm3: float = 1.2
    wheel_radius_m: float = 0.30
    gravity_mps2: float = 9.81

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def tractive_force_N(self, speed_mps, accel_mps2):
        """Force at the wheels for a stage of mean speed ``speed_mps`` (exogenous data)."""
        moving = bk.where(speed_mps > 0, 1.0, 0.0)
        aero = 0.5 * self.air_density_kgpm3 * self.drag_coefficient * self.frontal_area_m2
        return (
            aero * speed_mps * speed_mps
            + self.mass_kg * self.gravity_mps2 * self.rolling_resistance_coefficient * moving
            + self.rotating_mass_factor * self.mass_kg * accel_mps2
        )


@dataclass(frozen=True)
class FinalDrive:
    """Fixed reduction with a constant efficiency (applied on the power-flow side)."""

    ratio: float = 5.0
    efficiency: float = 0.97

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def output_torque_Nm(self, wheel_torque_Nm):
        """Torque at the CVT output shaft: more when driving, less when braking."""
        return bk.where(
            wheel_torque_Nm >= 0,
            wheel_torque_Nm / (self.ratio * self.efficiency),
            wheel_torque_Nm * self.efficiency / self.ratio,
        )


@dataclass(frozen=True)
class CVT:
    """Push-belt CVT with a smooth loss model and an electric oil pump.

    Loss torque referred to the input shaft::

        T_loss = (c0 + c_T * sqrt(T^2 + T_s^2) + c_w * omega_in)
                 * (1 + c_i * ((i - i_mid) / i_half)^2) * tanh(omega_in / omega_s)

    where ``T = T_out / i`` is the loss-free input torque. It is positive whenever
    the belt turns, C-infinity in (i, omega_in, T) including through T = 0, so the
    same formula serves driving (the input supplies more) and braking (the input
    receives less). The calibration gives about 0.80 efficiency at 10 % of rated
    torque and 0.92-0.94 near rated torque at mid ratio, a point or two lower at
    the extreme ratios. The oil pump is electric (drawn from the battery whenever
    the vehicle moves), so hydraulic losses do not depend on engine speed.

    ``primary_pulley_inertia_kgm2`` (0.01 kg m^2) is a representative value for
    the primary (input) pulley set of a push-belt CVT of this torque class; it
    counts towards the input-side inertia of :mod:`hevopt.model.driveline`.
    """

    ratio_min: float = 0.45
    ratio_max: float = 2.45
    rated_input_torque_Nm: float = 200.0
    loss_constant_Nm: float = 3.0
    loss_torque_coefficient: float = 0.056
    loss_torque_smoothing_Nm: float = 5.0
    loss_speed_coefficient_Nm_per_radps: float = 0.004
    loss_ratio_coefficient: float = 0.22
    loss_speed_smoothing_radps: float = 5.0
    oil_pump_power_W: float = 150.0
    primary_pulley_inertia_kgm2: float = 0.01

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    @property
    def ratio_mid(self) -> float:
        return 0.5 * (self.ratio_min + self.ratio_max)

    def loss_torque_Nm(self, ratio, input_speed_radps, ideal_input_torque_Nm):
        t = ideal_input_torque_Nm
        ts = self.loss_torque_smoothing_Nm
        half = 0.5 * (self.ratio_max - self.ratio_min)
        x = (ratio - self.ratio_mid) / half
        base = (
            self.loss_constant_Nm
            + self.loss_torque_coefficient * bk.sqrt(t * t + ts * ts)
            + self.loss_speed_coefficient_Nm_per_radps * input_speed_radps
        )
        spin = bk.tanh(input_speed_radps / self.loss_speed_smoothing_radps)
        return base * (1.0 + self.loss_ratio_coefficient * x * x) * spin

    def efficiency(self, ratio, input_speed_radps, input_torque_Nm):
        """Driving efficiency ``T / (T + T_loss)`` at loss-free input torque ``T > 0``."""
        loss = self.loss_torque_Nm(ratio, input_speed_radps, input_torque_Nm)
        return input_torque_Nm / (input_torque_Nm + loss)


@dataclass(frozen=True)
class ParametricEMLoss:
    """Smooth EM + inverter loss, valid for motoring and generating.

    ``P_loss = k_cu T^2 + k_sw (sqrt(T^2 + T_s^2) - T_s) + k_fe omega + k_w omega^2``:
    copper, switching (~ current), iron and windage losses. Zero at standstill
    without torque; C-infinity through T = 0.
    """

    copper_W_per_Nm2: float = 0.085
    switching_W_per_Nm: float = 3.5
    switching_smoothing_Nm: float = 2.0
    iron_W_per_radps: float = 1.6
    windage_W_per_radps2: float = 0.0009
    kind: str = "parametric"

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def __call__(self, speed_radps, torque_Nm):
        ts = self.switching_smoothing_Nm
        return (
            self.copper_W_per_Nm2 * torque_Nm * torque_Nm
            + self.switching_W_per_Nm * (bk.sqrt(torque_Nm * torque_Nm + ts * ts) - ts)
            + self.iron_W_per_radps * speed_radps
            + self.windage_W_per_radps2 * speed_radps * speed_radps
        )


@dataclass(frozen=True)
class ElectricMachine:
    """Permanent-magnet machine on the CVT input shaft (turns at omega_in).

    ``P_em = T_m omega + P_loss(omega, T_m)``. Limits are separate smooth
    inequalities: ``|T_m| <= T_peak`` and ``|T_m| omega <= P_peak`` (constant
    torque, constant power), ``omega <= omega_max``.

    ``rotor_inertia_kgm2`` (0.03 kg m^2) is a representative value for a 30 kW
    permanent-magnet rotor (the class spans about 0.02-0.04 kg m^2); it counts
    towards the input-side inertia of :mod:`hevopt.model.driveline`.
    """

    peak_torque_Nm: float = 150.0
    peak_power_W: float = 30000.0
    max_speed_radps: float = 6000.0 * RPM
    rotor_inertia_kgm2: float = 0.03
    loss_map: ParametricEMLoss | Table2D = field(default_factory=ParametricEMLoss)

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def loss_W(self, speed_radps, torque_Nm):
        return self.loss_map(speed_radps, torque_Nm)

    def electric_power_W(self, speed_radps, torque_Nm):
        return torque_Nm * speed_radps + self.loss_W(speed_radps, torque_Nm)

    def margins(self, speed_radps, torque_Nm) -> dict:
        return {
            "em_torque_max": self.peak_torque_Nm - torque_Nm,
            "em_torque_min": torque_Nm + self.peak_torque_Nm,
            "em_power_max": self.peak_power_W - torque_Nm * speed_radps,
            "em_power_min": self.peak_power_W + torque_Nm * speed_radps,
            "em_speed_max": self.max_speed_radps - speed_radps,
        }


@dataclass(frozen=True)
class ParametricFuelMap:
    """Quadratic-in-torque fuel power (a Willans line with curvature).

    ``P_fuel = omega (a(omega) + b T + c T^2)``, ``a(omega) = a0 + a2 omega^2``
    (friction and pumping, rising with speed); ``mdot = P_fuel / LHV``.
    At ``T = 0+`` it is the fuel of running unloaded.
    """

    friction_Nm: float = 55.0
    friction_speed2_Nm_per_radps2: float = 2.3e-4
    marginal_Nm_per_Nm: float = 2.2
    curvature_per_Nm: float = 5.0e-4
    kind: str = "parametric"

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def fuel_power_W(self, speed_radps, torque_Nm):
        a = self.friction_Nm + self.friction_speed2_Nm_per_radps2 * speed_radps * speed_radps
        t = torque_Nm
        return speed_radps * (a + self.marginal_Nm_per_Nm * t + self.curvature_per_Nm * t * t)


@dataclass(frozen=True)
class ParametricTorqueCurve:
    """Full-load torque ``T_max(omega) = T_peak (1 - k (omega - omega_peak)^2)``."""

    peak_torque_Nm: float = 140.0
    peak_torque_speed_radps: float = 4000.0 * RPM
    curvature_per_radps2: float = 4.15e-6
    kind: str = "parametric"

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def __call__(self, speed_radps):
        d = speed_radps - self.peak_torque_speed_radps
        return self.peak_torque_Nm * (1.0 - self.curvature_per_radps2 * d * d)


@dataclass(frozen=True)
class Engine:
    """1.5 l naturally aspirated gasoline engine behind the clutch.

    Engine on: clutch engaged, ``omega_e = omega_in``, ``0 < T_e <= T_max(omega_e)``,
    ``omega_min <= omega_e <= omega_max``. Engine off: no torque, no fuel, clutch open.
    A tabulated fuel map gives the rate in g/s directly (``fuel_rate_gps`` column).

    ``inertia_kgm2`` (0.12 kg m^2, crankshaft and flywheel) is a representative
    value for a 1.5 l four-cylinder engine (the class spans about 0.1-0.15 kg m^2);
    it counts towards the input-side inertia of :mod:`hevopt.model.driveline`.
    """

    min_speed_radps: float = 1000.0 * RPM
    max_speed_radps: float = 6000.0 * RPM
    lower_heating_value_J_per_g: float = 42500.0
    inertia_kgm2: float = 0.12
    fuel_map: ParametricFuelMap | Table2D = field(default_factory=ParametricFuelMap)
    max_torque_curve: ParametricTorqueCurve | Table1D = field(default_factory=ParametricTorqueCurve)

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def fuel_rate_gps(self, speed_radps, torque_Nm):
        """Fuel rate of the running engine (g/s); the caller multiplies by engine-on."""
        if isinstance(self.fuel_map, Table2D):
            return self.fuel_map(speed_radps, torque_Nm)
        return self.fuel_map.fuel_power_W(speed_radps, torque_Nm) / self.lower_heating_value_J_per_g

    def max_torque_Nm(self, speed_radps):
        return self.max_torque_curve(speed_radps)

    def bsfc_g_per_kWh(self, speed_radps, torque_Nm):
        return 3.6e6 * self.fuel_rate_gps(speed_radps, torque_Nm) / (speed_radps * torque_Nm)

    def margins(self, speed_radps, torque_Nm) -> dict:
        """Engine margins; all but ``engine_torque_min`` apply only while the engine is on."""
        return {
            "engine_torque_min": torque_Nm,
            "engine_torque_max": self.max_torque_Nm(speed_radps) - torque_Nm,
            "engine_speed_min": speed_radps - self.min_speed_radps,
            "engine_speed_max": self.max_speed_radps - speed_radps,
        }


ENGINE_ON_MARGINS = ("engine_torque_max", "engine_speed_min", "engine_speed_max")
"""Margins that bind only while the engine is on (clutch open otherwise)."""


@dataclass(frozen=True)
class Battery:
    """Lithium-ion (NMC) pack as a static equivalent circuit.

    Per cell ``V_oc(s) = sum_k c_k s^k`` and ``R(s) = r0 + r2 (s - s_ref)^2`` (both
    smooth); the pack is ``n_series`` cells in series. Tables of ``ocv_V`` and
    ``resistance_ohm`` per cell over ``soc`` may replace them.
    """

    n_series: int = 72
    capacity_Ah: float = 6.5
    ocv_coefficients_V: tuple[float, ...] = (3.40, 0.55, 0.15)
    resistance_ohm: float = 0.0020
    resistance_curvature_ohm: float = 0.010
    resistance_reference_soc: float = 0.6
    current_max_A: float = 200.0
    current_min_A: float = -150.0
    soc_min: float = 0.4
    soc_max: float = 0.8
    ocv_table: Table1D | None = None
    resistance_table: Table1D | None = None

    def __post_init__(self):
        check_fields(self)  # type, finiteness and range of every field (one line on error)

    def open_circuit_voltage_V(self, soc):
        cell = self.ocv_table(soc) if self.ocv_table else bk.polyval(self.ocv_coefficients_V, soc)
        return self.n_series * cell

    def internal_resistance_ohm(self, soc):
        if self.resistance_table:
            return self.n_series * self.resistance_table(soc)
        d = soc - self.resistance_reference_soc
        return self.n_series * (self.resistance_ohm + self.resistance_curvature_ohm * d * d)

    def _energy_Wh(self, soc_low: float, soc_high: float, n: int = 200) -> float:
        total = 0.0
        step = (soc_high - soc_low) / n
        for k in range(n):
            s_mid = soc_low + (k + 0.5) * step
            total += self.open_circuit_voltage_V(s_mid) * step * self.capacity_Ah
        return float(total)

    @property
    def nominal_energy_Wh(self) -> float:
        """Pack energy from empty to full at open-circuit voltage (midpoint rule)."""
        return self._energy_Wh(0.0, 1.0)

    @property
    def window_energy_Wh(self) -> float:
        """Energy available in the operating window ``[soc_min, soc_max]``."""
        return self._energy_Wh(self.soc_min, self.soc_max)

    def scalar_parameters(self):
        """The equivalent circuit as one float array for compiled solvers, or None.

        ``[n_series, resistance_ohm, resistance_curvature_ohm,
        resistance_reference_soc, c_0, c_1, ...]`` for
        :func:`battery_ocv_scalar_V` and :func:`battery_resistance_scalar_ohm`,
        which repeat :meth:`open_circuit_voltage_V` and
        :meth:`internal_resistance_ohm` operation for operation. None with tables
        (their interpolation stays in numpy).
        """
        if self.ocv_table is not None or self.resistance_table is not None:
            return None
        head = (
            float(self.n_series),
            self.resistance_ohm,
            self.resistance_curvature_ohm,
            self.resistance_reference_soc,
        )
        return np.array(head + tuple(self.ocv_coefficients_V), dtype=float)


BATTERY_OCV_OFFSET = 4  # position of c_0 in Battery.scalar_parameters()


def battery_ocv_scalar_V(parameters, soc: float) -> float:
    """:meth:`Battery.open_circuit_voltage_V` at one SOC from :meth:`Battery.scalar_parameters`.

    The same Horner scheme as :func:`hevopt.backend.polyval`, operation for
    operation, on floats only, so that numba compiles it into a DP kernel; the
    tests check it against the method bit for bit.
    """
    last = parameters.size - 1
    cell = 0.0 * soc + parameters[last]
    for j in range(last - 1, BATTERY_OCV_OFFSET - 1, -1):
        cell = cell * soc + parameters[j]
    return parameters[0] * cell


def battery_resistance_scalar_ohm(parameters, soc: float) -> float:
    """:meth:`Battery.internal_resistance_ohm` at one SOC (see :func:`battery_ocv_scalar_V`)."""
    d = soc - parameters[3]
    return parameters[0] * (parameters[1] + parameters[2] * d * d)


@dataclass(frozen=True)
class Vehicle:
    """The whole CVT pre-transmission parallel HEV.

    ``aux_power_W`` is the electrical load of the rest of the vehicle, drawn at all
    times, standstill included.

    ``inertia`` selects the input-side inertia torque of
    :mod:`hevopt.model.driveline` in the model: ``"off"`` (default, the
    quasi-static model of ``docs/formulation.md`` section 2) or ``"on"`` (the
    sources also supply ``J_in d omega_in / dt``; see
    :func:`hevopt.model.powertrain.input_shaft_demand`). The jerk a solution
    implies is reported either way.
    """

    name: str = "default"
    body: VehicleBody = field(default_factory=VehicleBody)
    final_drive: FinalDrive = field(default_factory=FinalDrive)
    cvt: CVT = field(default_factory=CVT)
    em: ElectricMachine = field(default_factory=ElectricMachine)
    engine: Engine = field(default_factory=Engine)
    battery: Battery = field(default_factory=Battery)
    aux_power_W: float = 200.0
    inertia: str = "off"
    description: str = "Representative CVT parallel HEV (docs/formulation.md section 2)"

    def __post_init__(self):
        check_fields(self)
        for section, cls in _PARTS.items():
            if not isinstance(getattr(self, section), cls):
                raise ValueError(
                    f"vehicle.{section}: must be a {cls.__name__}, "
                    f"got {type(getattr(self, section)).__name__}"
                )


_PARTS = {
    "body": VehicleBody,
    "final_drive": FinalDrive,
    "cvt": CVT,
    "em": ElectricMachine,
    "engine": Engine,
    "battery": Battery,
}


def default_vehicle() -> Vehicle:
    """The representative vehicle of docs/formulation.md (1500 kg, 72 kW engine, 30 kW EM)."""
    return Vehicle()
