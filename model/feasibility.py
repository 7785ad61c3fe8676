# SPDX-License-Identifier: MIT
"""Feasibility pre-check of a cycle: the first stage that no control can drive.

:func:`first_infeasible_stage` screens every stage of a problem's cycle against
every limit of the model (SOC window and terminal constraint aside) and names the
first stage no (split, ratio) can drive, with the limits the closest control
misses and by how much. The CLIs run it before a solver is started, so that an
impossible cycle gets one line naming the stage instead of a solver failure.
"""

from __future__ import annotations

from typing import Any

from hevopt.model.validation import INF

_MARGIN_UNITS = (
    ("engine_torque", "N m"),
    ("em_torque", "N m"),
    ("friction_brake", "N m"),
    ("friction_in_traction", "N m"),
    ("engine_on_while_braking", "N m"),
    ("em_power", "W"),
    ("engine_speed", "rad/s"),
    ("em_speed", "rad/s"),
    ("battery_current", "A"),
    ("ratio", ""),
)


REPORT_RTOL = 1e-9
"""Relative shortfalls below this are round-off, not named as the failing limit."""


def _margin_scale(vehicle: Any, name: str) -> float:
    """A size of each limit, so violations of different units compare."""
    scales = {
        "engine_torque": 100.0,
        "em_torque": vehicle.em.peak_torque_Nm,
        "friction_brake": 100.0,
        "friction_in_traction": 100.0,
        "engine_on_while_braking": 100.0,
        "em_power": vehicle.em.peak_power_W,
        "engine_speed": vehicle.engine.max_speed_radps,
        "em_speed": vehicle.em.max_speed_radps,
        "battery_current": vehicle.battery.current_max_A,
    }
    return next((v for k, v in scales.items() if name.startswith(k)), 1.0)


def _unit(name: str) -> str:
    return next((u for k, u in _MARGIN_UNITS if name.startswith(k)), "")


def _stage_violations(problem: Any, rows, split, ratio, socs):
    """Relative violation of every limit at each (stage, split, ratio), ignoring SOC.

    ``rows`` selects stages; a limit counts as met if it is at one of ``socs``
    (the current limits depend on SOC a little; the SOC window itself is the
    solver's business).
    """
    import numpy as np

    from hevopt.model import powertrain as pt

    vehicle, cycle = problem.vehicle, problem.cycle
    uu, rr = (m.ravel() for m in np.meshgrid(split, ratio, indexing="ij"))
    v = cycle.stage_mean_speed_mps[rows, None]
    a = cycle.stage_acceleration_mps2[rows, None]
    violations: dict[str, Any] = {}
    for soc in socs:
        with np.errstate(all="ignore"):
            res = pt.stage(vehicle, v, a, cycle.dt_s, soc, uu[None, :], rr[None, :])
            margins = res.effective_margins()
            finite = np.isfinite(res.fuel_rate_gps) & np.isfinite(res.battery_power_W)
        margins["map_range"] = np.where(finite, 0.0, -np.inf)
        for name, value in margins.items():
            if name in ("soc_next_max", "soc_next_min"):
                continue
            value = np.broadcast_to(value, (v.shape[0], uu.size))
            viol = np.where(value >= 0, 0.0, np.where(np.isnan(value), np.inf, -value))
            rel = viol / _margin_scale(vehicle, name)
            violations[name] = rel if name not in violations else np.minimum(violations[name], rel)
    return violations, uu, rr


def first_infeasible_stage(
    problem: Any, n_split: int = 81, n_ratio: int = 81, chunk: int = 256
) -> dict[str, Any] | None:
    """The first stage that no (split, ratio) can drive, whatever the SOC.

    Every limit of the model is checked, the SOC window and the terminal
    constraint ignored: first on a coarse screen (21 x 21 controls at mid-window
    SOC, cheap), then, for the stages the screen does not clear, on a
    ``n_split x n_ratio`` grid (finer than the DP's default) at three SOC values
    of the window, and last on a grid four times finer again. A stage found
    infeasible here has no feasible control on any DP grid of the same range (the
    DP's default grid is a subset of the fine one) and, up to the finest grid's
    resolution, none for the NLP either.

    Returns
    -------
    dict or None
        ``None`` when every stage has a feasible control; otherwise ``stage``,
        ``time_s`` (start, end), ``speed_kmh``, ``accel_mps2``, ``limits`` (the
        limits violated at the control closest to feasible, each with its
        shortfall), ``split``, ``ratio`` of that control and ``message``.
    """
    import numpy as np

    cycle, battery, cvt = problem.cycle, problem.vehicle.battery, problem.vehicle.cvt
    mid = (0.5 * (battery.soc_min + battery.soc_max),)
    socs = (battery.soc_min, mid[0], battery.soc_max)
    coarse = (np.linspace(-1.0, 1.0, 21), np.linspace(cvt.ratio_min, cvt.ratio_max, 21))
    fine = (np.linspace(-1.0, 1.0, n_split), np.linspace(cvt.ratio_min, cvt.ratio_max, n_ratio))
    finest = tuple(np.linspace(g[0], g[-1], 4 * (g.size - 1) + 1) for g in fine)
    for start in range(0, cycle.n_stages, chunk):
        rows = slice(start, min(start + chunk, cycle.n_stages))
        violations, _, _ = _stage_violations(problem, rows, *coarse, mid)
        worst = np.max(np.stack(list(violations.values())), axis=0)
        for i in np.flatnonzero(~np.any(worst == 0.0, axis=1)):
            k = start + int(i)
            for grid in (fine, finest):  # a narrow feasible window must not be missed
                violations, uu, rr = _stage_violations(problem, slice(k, k + 1), *grid, socs)
                worst = np.max(np.stack(list(violations.values())), axis=0)[0]
                if np.any(worst == 0.0):
                    break
            if np.any(worst == 0.0):
                continue
            best = int(np.argmin(worst))
            limits = {}
            for name, rel in violations.items():
                if rel[0, best] > REPORT_RTOL:  # round-off is not the limit that fails
                    shortfall = rel[0, best] * _margin_scale(problem.vehicle, name)
                    limits[name] = (float(shortfall), _unit(name))
            return _infeasible_record(problem, k, limits, float(uu[best]), float(rr[best]))
    return None


def _shortfall(name: str, amount: float, unit: str) -> str:
    if amount == INF:
        return f"{name} (outside the map)"
    if unit == "W" and amount >= 1000.0:
        amount, unit = amount / 1000.0, "kW"
    return f"{name} by {amount:.3g} {unit}".rstrip()


def _infeasible_record(problem, k: int, limits: dict, split: float, ratio: float) -> dict:
    cycle = problem.cycle
    t0, t1 = float(cycle.time_s[k]), float(cycle.time_s[k + 1])
    speed_kmh = float(cycle.stage_mean_speed_mps[k]) * 3.6
    accel = float(cycle.stage_acceleration_mps2[k])
    order = sorted(limits.items(), key=lambda item: -item[1][0])
    words = ", ".join(_shortfall(name, amount, unit) for name, (amount, unit) in order)
    message = (
        f"stage {k} (t = {t0:g}-{t1:g} s, mean speed {speed_kmh:.1f} km/h, acceleration "
        f"{accel:.2f} m/s^2) is infeasible for every split and ratio; the closest control "
        f"(split {split:+.2f}, ratio {ratio:.3f}) misses {words}"
    )
    return {
        "stage": k,
        "time_s": (t0, t1),
        "speed_kmh": speed_kmh,
        "accel_mps2": accel,
        "limits": {name: amount for name, (amount, _) in limits.items()},
        "split": split,
        "ratio": ratio,
        "message": message,
    }
