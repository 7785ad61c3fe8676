# SPDX-License-Identifier: MIT
"""The stage function: one quasi-static backward step of the powertrain.

Written once, evaluated two ways: on broadcast numpy arrays (DP over millions of
grid points, replay) and on CasADi symbols (the NLP). The chain is

    cycle (v_k, a_k) -> wheel -> final drive -> CVT (ratio i) -> input shaft
    input shaft: T_e + T_m - T_fb = T_in  (engine behind the clutch, EM on the shaft)
    EM electric power + oil pump + auxiliaries -> battery -> next SOC

Friction braking is charged at the CVT input shaft (``friction_brake_torque_Nm``
``= T_e + T_m - T_in >= 0``) for simplicity: the brakes really act at the wheels,
but referring them to the input keeps one torque balance; the energy they
dissipate is the same.

Two entry points share all physics:

* :func:`input_shaft_demand` (cycle data and CVT ratio -> speed and torque the
  input shaft must deliver) and :func:`powertrain_stage` (given engine and EM
  torques) are what the NLP uses with its own decision variables;
* :func:`stage` composes them with the torque split factor (DP, replay).

Input-side inertia (``vehicle.inertia = "on"``, :mod:`hevopt.model.driveline`):
the sources also supply ``T_J = J_in d omega_in / dt`` with
``d omega_in / dt = i0 / r_w ((i_k - i_k-1) / dt v_k + i_k a_k)``, so the stage
depends on the previous ratio. Solvers whose state carries it (the exact DP, the
NLP) pass ``ratio_previous``; a solver that does not (basic and single-state DP,
the tabled DP) omits it, and the stage then takes ``di/dt = 0``, keeping the
vehicle-acceleration part ``J_in i0 i a / r_w``: its answer is judged by the
replay, which always passes the true previous ratio. With ``"off"`` (default)
``ratio_previous`` is ignored and every result is that of the quasi-static model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from hevopt import backend as bk
from hevopt.model import admissible, driveline, rules
from hevopt.model.battery import (  # noqa: F401 - re-exported: the import path of the solvers
    BatteryStep,
    battery_current_ok_scalar,
    battery_power_for_current_W,
    battery_step,
    battery_step_scalar,
)
from hevopt.model.components import Vehicle
from hevopt.model.margins import (  # noqa: F401 - BATTERY_MARGINS: import path kept for dp
    BATTERY_MARGINS,
    Margin,
    MarginKind,
    MarginSet,
    battery_table_margins,
    default_kind,
    em_table_margins,
    engine_table_margins,
    margin_kinds,
    ratio_margins,
)


@dataclass
class ShaftDemand:
    """What the CVT input shaft must deliver in a stage (per unit of everything)."""

    wheel_speed_radps: Any
    wheel_torque_Nm: Any
    output_speed_radps: Any
    output_torque_Nm: Any
    input_speed_radps: Any
    input_torque_Nm: Any
    cvt_loss_torque_Nm: Any
    moving: Any
    ratio: Any = None
    inertia_torque_Nm: Any = 0.0

    @property
    def inertia_power_W(self):
        """Power into the input-side inertia, ``T_J omega_in`` (0 with inertia off)."""
        return self.inertia_torque_Nm * self.input_speed_radps

    @property
    def wheel_power_W(self):
        return self.wheel_torque_Nm * self.wheel_speed_radps

    @property
    def final_drive_loss_W(self):
        return self.output_torque_Nm * self.output_speed_radps - self.wheel_power_W

    @property
    def cvt_loss_W(self):
        return self.cvt_loss_torque_Nm * self.input_speed_radps


@dataclass
class StageResult:
    """Every quantity of one stage, and each constraint as a named margin (>= 0 ok).

    ``margins`` holds the values; :meth:`margin_set` pairs each with its
    :class:`~hevopt.model.margins.MarginKind` (engine-on only? a simple bound on a
    decision variable? SOC-dependent?), the one description both solvers read.
    Engine-on-only margins bind only where the engine is on; :meth:`feasible` and
    :meth:`violations` apply that rule.
    """

    demand: ShaftDemand
    engine_torque_Nm: Any
    em_torque_Nm: Any
    engine_on: Any
    fuel_rate_gps: Any
    fuel_power_W: Any
    em_loss_W: Any
    em_power_W: Any
    eop_power_W: Any
    aux_power_W: Any
    battery_power_W: Any
    battery_current_A: Any
    open_circuit_voltage_V: Any
    resistance_ohm: Any
    soc_next: Any
    friction_brake_torque_Nm: Any
    margins: dict[str, Any] = field(default_factory=dict)
    margin_kinds: dict[str, MarginKind] = field(default_factory=dict)

    def margin_set(self) -> MarginSet:
        """Every margin of the stage with its kind (undescribed ones: always apply)."""
        return MarginSet(
            [
                Margin(name, value, self.margin_kinds.get(name) or default_kind(name))
                for name, value in self.margins.items()
            ]
        )

    # convenience views -----------------------------------------------------------
    @property
    def input_speed_radps(self):
        return self.demand.input_speed_radps

    @property
    def input_torque_Nm(self):
        return self.demand.input_torque_Nm

    @property
    def engine_speed_radps(self):
        return self.engine_on * self.demand.input_speed_radps

    @property
    def engine_power_W(self):
        return self.engine_torque_Nm * self.demand.input_speed_radps

    @property
    def engine_loss_W(self):
        return self.fuel_power_W - self.engine_power_W

    @property
    def battery_internal_power_W(self):
        """Chemical power ``V_oc I`` (what the SOC integrates)."""
        return self.open_circuit_voltage_V * self.battery_current_A

    @property
    def battery_loss_W(self):
        return self.resistance_ohm * self.battery_current_A * self.battery_current_A

    @property
    def friction_brake_power_W(self):
        return self.friction_brake_torque_Nm * self.demand.input_speed_radps

    # numpy-side feasibility --------------------------------------------------------
    def effective_margins(self) -> dict[str, np.ndarray]:
        """The stage's admissible set as margins (``>= 0`` admissible, numpy).

        :func:`hevopt.model.admissible.effective_margins`: the engine-on-only
        margins are +inf where the engine is off; the braking rule (friction in
        traction, engine on while braking) is included.
        """
        return admissible.effective_margins(self)

    def feasible(self, tolerance: float = 0.0) -> np.ndarray:
        """Boolean mask: every applicable margin >= -tolerance (and no NaN).

        The rules of :data:`~hevopt.model.admissible.EXACT_RULES` take no tolerance.
        """
        ok = None
        for name, value in self.effective_margins().items():
            # NaN compares False: infeasible
            this = value >= -admissible.margin_tolerance(name, tolerance)
            ok = this if ok is None else ok & this
        return ok

    def violations(self, tolerance: float = 0.0) -> dict[str, np.ndarray]:
        """For each margin, the amount by which it is violated (0 where satisfied).

        The rules of :data:`~hevopt.model.admissible.EXACT_RULES` take no tolerance.
        """
        out = {}
        for name, value in self.effective_margins().items():
            met = value >= -admissible.margin_tolerance(name, tolerance)
            out[name] = np.where(met, 0.0, np.where(np.isnan(value), np.inf, -value))
        return out


def input_shaft_demand(
    vehicle: Vehicle,
    speed_mps,
    accel_mps2,
    ratio,
    ratio_previous=None,
    dt_s: float | None = None,
) -> ShaftDemand:
    """Speed and torque the CVT input shaft must deliver for the stage.

    Parameters
    ----------
    vehicle : Vehicle
    speed_mps, accel_mps2 : float or array
        Stage mean speed and acceleration (exogenous cycle data).
    ratio : float, array or CasADi symbol
        CVT ratio ``i`` (``omega_in = i omega_out``).
    ratio_previous : float, array, CasADi symbol or None
        ``i_k-1``, used only with ``vehicle.inertia == "on"`` (the ratio-rate part
        of the inertia torque); ``None`` takes ``di/dt = 0`` (module docstring).
    dt_s : float or None
        Stage length; needed with ``ratio_previous``.

    Returns
    -------
    ShaftDemand
        ``input_torque_Nm`` includes ``inertia_torque_Nm`` (0 with inertia off).
    """
    body, fd, cvt = vehicle.body, vehicle.final_drive, vehicle.cvt
    force_N = body.tractive_force_N(speed_mps, accel_mps2)
    wheel_torque = force_N * body.wheel_radius_m
    wheel_speed = speed_mps / body.wheel_radius_m
    output_torque = fd.output_torque_Nm(wheel_torque)
    output_speed = fd.ratio * wheel_speed
    input_speed = ratio * output_speed
    ideal_input_torque = output_torque / ratio
    loss = cvt.loss_torque_Nm(ratio, input_speed, ideal_input_torque)
    input_torque = ideal_input_torque + loss
    inertia_torque = 0.0
    if vehicle.inertia == "on":
        rate = 0.0
        if ratio_previous is not None:
            if dt_s is None:
                raise ValueError("input_shaft_demand: ratio_previous needs dt_s")
            rate = rules.ratio_rate_1ps(ratio_previous, ratio, dt_s)
        inertia_torque = driveline.inertia_torque_Nm(vehicle, speed_mps, accel_mps2, ratio, rate)
        input_torque = input_torque + inertia_torque
    return ShaftDemand(
        wheel_speed_radps=wheel_speed,
        wheel_torque_Nm=wheel_torque,
        output_speed_radps=output_speed,
        output_torque_Nm=output_torque,
        input_speed_radps=input_speed,
        input_torque_Nm=input_torque,
        cvt_loss_torque_Nm=loss,
        moving=bk.where(speed_mps > 0, 1.0, 0.0),
        ratio=ratio,
        inertia_torque_Nm=inertia_torque,
    )


def powertrain_stage(
    vehicle: Vehicle,
    demand: ShaftDemand,
    engine_torque_Nm,
    em_torque_Nm,
    soc,
    dt_s: float,
    engine_on=None,
) -> StageResult:
    """Evaluate the powertrain for given engine and EM torques at the input shaft.

    Parameters
    ----------
    vehicle : Vehicle
    demand : ShaftDemand
        From :func:`input_shaft_demand`.
    engine_torque_Nm, em_torque_Nm : array or CasADi symbol
    soc : array or CasADi symbol
        State of charge at the start of the stage.
    dt_s : float
    engine_on : array, CasADi symbol or None
        Engine-on indicator multiplying the fuel rate. ``None`` (numpy only) means
        :func:`hevopt.model.rules.engine_on`; the NLP passes its smoothed
        indicator or a fixed schedule.

    Returns
    -------
    StageResult
        With every margin of the stage: the components', the envelope of every
        table whose extrapolation is ``"infeasible"``, the friction brake and,
        when ``demand`` carries the CVT ratio, ``ratio_min``/``ratio_max``.
        :meth:`StageResult.margin_set` describes each one.
    """
    engine, battery = vehicle.engine, vehicle.battery
    if engine_on is None:
        if bk.is_symbolic(engine_torque_Nm):
            raise ValueError("powertrain_stage: pass engine_on explicitly for CasADi symbols")
        engine_on = rules.engine_on(engine_torque_Nm)

    fuel_rate, em_loss, em_power, eop_power, aux_power, battery_power = power_flows(
        vehicle, demand, engine_torque_Nm, em_torque_Nm, engine_on
    )
    cell = battery_step(battery, soc, battery_power, dt_s)
    # T_e + T_m - T_in, written so that split_torques' traction balance gives exactly 0
    friction_brake = engine_torque_Nm - (demand.input_torque_Nm - em_torque_Nm)

    margins = _stage_margins(vehicle, demand, engine_torque_Nm, em_torque_Nm, cell, friction_brake)
    return StageResult(
        demand=demand,
        engine_torque_Nm=engine_torque_Nm,
        em_torque_Nm=em_torque_Nm,
        engine_on=engine_on,
        fuel_rate_gps=fuel_rate,
        fuel_power_W=fuel_rate * engine.lower_heating_value_J_per_g,
        em_loss_W=em_loss,
        em_power_W=em_power,
        eop_power_W=eop_power,
        aux_power_W=aux_power,
        battery_power_W=battery_power,
        battery_current_A=cell.current_A,
        open_circuit_voltage_V=cell.open_circuit_voltage_V,
        resistance_ohm=cell.resistance_ohm,
        soc_next=cell.soc_next,
        friction_brake_torque_Nm=friction_brake,
        margins=margins,
        margin_kinds=margin_kinds(vehicle, margins),
    )


class PowerFlows(NamedTuple):
    """The fuel rate and the electric power flows of a stage (:func:`power_flows`)."""

    fuel_rate_gps: Any
    em_loss_W: Any
    em_power_W: Any
    eop_power_W: Any
    aux_power_W: Any
    battery_power_W: Any


def power_flows(vehicle: Vehicle, demand: ShaftDemand, engine_torque_Nm, em_torque_Nm, engine_on):
    """Fuel rate and battery terminal power of a stage, without its battery step and margins.

    The part of :func:`powertrain_stage` that does not depend on the SOC, for a
    caller that needs only these numbers (the certified lower bound's enclosures);
    ``engine_on`` multiplies the fuel rate (as in :func:`powertrain_stage`).
    """
    omega = demand.input_speed_radps
    fuel_rate = engine_on * vehicle.engine.fuel_rate_gps(omega, engine_torque_Nm)
    em_loss = vehicle.em.loss_W(omega, em_torque_Nm)
    em_power = em_torque_Nm * omega + em_loss
    eop_power = vehicle.cvt.oil_pump_power_W * demand.moving
    aux_power = vehicle.aux_power_W + 0.0 * demand.moving
    battery_power = em_power + eop_power + aux_power
    return PowerFlows(fuel_rate, em_loss, em_power, eop_power, aux_power, battery_power)


def _stage_margins(vehicle: Vehicle, demand, engine_torque_Nm, em_torque_Nm, cell, friction_brake):
    """Every margin of a stage (>= 0 holds): components, tables, battery, brake, ratio range."""
    omega = demand.input_speed_radps
    margins = {
        **vehicle.engine.margins(omega, engine_torque_Nm),
        **engine_table_margins(vehicle, omega, engine_torque_Nm),
        **vehicle.em.margins(omega, em_torque_Nm),
        **em_table_margins(vehicle, omega, em_torque_Nm),
        **cell.margins(vehicle.battery),
        "friction_brake": friction_brake,
    }
    if demand.ratio is not None:
        margins.update(ratio_margins(vehicle, demand.ratio))
    return margins


def split_torques(demand: ShaftDemand, split):
    """Engine and EM torques from the torque split factor ``u``.

    Traction (``T_in >= 0``): ``T_m = u T_in``, ``T_e = (1 - u) T_in``; ``u = 1`` is
    electric, ``0 < u < 1`` assist, ``u = 0`` engine only, ``u < 0`` the engine
    charges the battery. Braking (``T_in < 0``): the engine is off and ``u`` is the
    fraction the EM recovers, ``T_m = u T_in`` (``0 <= u <= 1``; the friction
    brakes take the rest; ``u > 1`` is infeasible by the friction margin).
    """
    t_in = demand.input_torque_Nm
    traction = rules.is_traction(t_in)
    em_torque = split * t_in
    # T_in - T_m (not (1 - u) T_in): the friction brake T_e - (T_in - T_m) of
    # powertrain_stage is then exactly 0 in traction, not a few ulps either side
    engine_torque = bk.where(traction, t_in - em_torque, 0.0 * t_in)
    return engine_torque, em_torque


SPLIT_ZERO_TORQUE_NM = 1e-12
"""``|T_in|`` below which a stage has no split factor of its own (N m).

``u = T_m / T_in`` is undefined at ``T_in = 0``: :func:`torques_split` writes 1
(electric) there when the engine is off and 0 when it runs.
"""


def torques_split(demand: ShaftDemand, engine_torque_Nm, em_torque_Nm):
    """The split factor ``u`` of a pair of torques, the inverse of :func:`split_torques` (numpy).

    In traction ``u = 1 - T_e / T_in`` is written from the engine torque, with the
    engine's state decided by :func:`hevopt.model.rules.engine_on`: where the engine
    is off ``u`` is exactly 1, so ``split_torques`` gives back ``T_e = T_in - T_in``,
    exactly 0 (``u = T_m / T_in`` would put the friction slack a solver's balance
    leaves, about 5e-8 of ``T_in`` for the NLP, into the engine torque and turn the
    engine on). Where it runs, ``split_torques`` gives back ``T_e`` to a few ulps of
    ``T_in`` and ``T_m = T_in - T_e``: the split describes no friction brake in
    traction, so a friction slack of the torques (within
    :func:`hevopt.model.admissible.torque_allowance_Nm`) goes to the EM. In braking
    ``u = T_m / T_in`` (the engine is off there). Below
    :data:`SPLIT_ZERO_TORQUE_NM` see there. A running engine in braking or at
    ``T_in = 0`` has no split factor that describes it (``T_e`` is 0 there).
    """
    t_in = np.asarray(demand.input_torque_Nm, dtype=float)
    engine = np.asarray(engine_torque_Nm, dtype=float)
    em = np.asarray(em_torque_Nm, dtype=float)
    on = rules.engine_on(engine) > 0
    defined = np.abs(t_in) > SPLIT_ZERO_TORQUE_NM
    safe = np.where(defined, t_in, 1.0)
    traction = np.asarray(rules.is_traction(t_in), dtype=bool)
    from_engine = np.where(on, 1.0 - engine / safe, 1.0)
    split = np.where(traction, from_engine, em / safe)
    return np.where(defined, split, np.where(on, 0.0, 1.0))


def stage(
    vehicle: Vehicle,
    speed_mps,
    accel_mps2,
    dt_s: float,
    soc,
    split,
    ratio,
    ratio_previous=None,
) -> StageResult:
    """One stage from the split factor and CVT ratio (the DP's controls).

    All arguments broadcast together (numpy). Returns a :class:`StageResult`
    with every operating point, the fuel rate, battery power and current, the
    next SOC, the engine-on flag, the friction-brake torque and every constraint
    as a named margin; ``ratio_min``/``ratio_max`` margins are included.
    ``ratio_previous`` (``i_k-1``) matters only with ``vehicle.inertia == "on"``;
    solvers that do not carry it omit it (``di/dt = 0``, module docstring).
    """
    demand = input_shaft_demand(vehicle, speed_mps, accel_mps2, ratio, ratio_previous, dt_s)
    engine_torque, em_torque = split_torques(demand, split)
    return powertrain_stage(vehicle, demand, engine_torque, em_torque, soc, dt_s)


def energy_terms(result: StageResult, dt_s: float) -> dict[str, Any]:
    """Energies of one stage in J: sources, wheel work and every loss.

    ``fuel + battery_internal == wheel + losses + inertia`` holds identically (an
    energy balance of the model; tested on every bundled cycle). ``inertia_J`` is
    the work ``T_J omega_in dt`` put into the input-side inertia (negative when it
    gives energy back; 0 with ``vehicle.inertia == "off"``).
    """
    d = result.demand
    return {
        "fuel_J": result.fuel_power_W * dt_s,
        "battery_internal_J": result.battery_internal_power_W * dt_s,
        "wheel_J": d.wheel_power_W * dt_s,
        "engine_loss_J": result.engine_loss_W * dt_s,
        "em_loss_J": result.em_loss_W * dt_s,
        "battery_loss_J": result.battery_loss_W * dt_s,
        "cvt_loss_J": d.cvt_loss_W * dt_s,
        "final_drive_loss_J": d.final_drive_loss_W * dt_s,
        "friction_brake_J": result.friction_brake_power_W * dt_s,
        "oil_pump_J": result.eop_power_W * dt_s,
        "aux_J": result.aux_power_W * dt_s,
        "inertia_J": d.inertia_power_W * dt_s,
    }
