# SPDX-License-Identifier: MIT
"""The model at the stage tables' nodes: the costs of the parametrised controls, checked.

:mod:`~hevopt.comparisons.lower_bound.stage` tabulates ``fuel`` and ``D_lo`` at
the nodes ``(stage, ratio node, theta)`` of the parametrisation of its module
docstring. Here the model evaluates them, only where the bound reads them: the
ratio nodes of the kept ratio cells (a cell that does not meet the mode's
ratio range gets ``+inf`` whatever its nodes hold), and on a ratio node whose
torque interval is a single point (``hi - lo == 0``, as the engine-off set
``T_m = T_in`` of a traction stage is) once, at ``theta = 0``: every ``theta``
is then the same control (``lo + theta 0 = lo`` exactly), so the model gives
the same numbers. The nodes are gathered into one flat array and the model's
elementwise expressions evaluated there, in chunks of :data:`NODE_CHUNK` nodes
(their temporaries stay in the cache: about four times faster than one pass
over a block's million nodes), so each node value is the number the full grid
would hold. Nodes not read are 0.

Every evaluated node is checked against the model's margins that do not depend
on the SOC and the rules of :data:`hevopt.model.admissible.RULES`: the
parametrisation must stay inside the model's admissible set. The directed float32
rounding of the stored tables is here too (:func:`round_down`, :func:`round_up`).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from hevopt.comparisons.lower_bound.battery import energy_drawn_lower_J
from hevopt.comparisons.lower_bound.controls import torque_interval
from hevopt.comparisons.lower_bound.fused import round_toward
from hevopt.comparisons.lower_bound.interval import Taylor
from hevopt.model import admissible
from hevopt.model.admissible import engine_may_run
from hevopt.model.powertrain import (
    ShaftDemand,
    input_shaft_demand,
    power_flows,
    powertrain_stage,
)
from hevopt.model.rules import is_traction

MARGIN_CHECK_TOL = 1e-6
"""Model margins (N m, W, rad/s) at the tabulated nodes must be above -this."""

NODE_CHUNK = 2**15
"""Nodes the model evaluates at once (their temporaries stay in the cache)."""


def between(x, a, b):
    """``x``, a convex combination of ``a`` and ``b``, with its enclosure cut to theirs."""
    if not isinstance(x, Taylor):
        return x
    a, b = (y if isinstance(y, Taylor) else Taylor.constant(y) for y in (a, b))
    return x.within(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def stage_costs(problem, window, demand, low, high, theta, engine_on, margins=True):
    """Fuel (g) and ``D_lo`` (J) of the parametrised controls (arrays or enclosures).

    Returns ``(result, fuel_g, energy_J, discriminant)``: ``result`` the model's
    :class:`~hevopt.model.powertrain.StageResult` with every margin, or with
    ``margins=False`` its :class:`~hevopt.model.powertrain.PowerFlows` only (the
    same fuel and battery power, without the battery step and margins that an
    enclosure does not read).
    """
    vehicle, dt = problem.vehicle, problem.cycle.dt_s
    t_in = demand.input_torque_Nm
    if engine_on:
        engine_torque = between(low + theta * (high - low), low, high)
        em_torque = between(t_in - engine_torque, t_in - low, t_in - high)
    else:
        em_torque = between(low + theta * (high - low), low, high)
        engine_torque = 0.0 * em_torque
    flag = 1.0 if engine_on else 0.0
    if margins:
        result = powertrain_stage(
            vehicle, demand, engine_torque, em_torque, problem.soc_initial, dt, flag
        )
    else:
        result = power_flows(vehicle, demand, engine_torque, em_torque, flag)
    energy, discriminant = energy_drawn_lower_J(vehicle.battery, window, result.battery_power_W, dt)
    return result, result.fuel_rate_gps * dt, energy, discriminant


def node_costs(problem, window, stages, ratio, engine_on: bool, n_theta: int, kept):
    """``(fuel_g, energy_J)`` at the nodes ``(n, R, n_theta + 1)`` (module docstring).

    ``stages``: ``(v, a, still, traction, mode_ok)``, each ``(n, 1)`` (mean speed,
    acceleration, standstill flag, the stage's class, whether the mode has an
    admissible ratio); ``ratio`` the ratio nodes ``(n, R)``; ``kept`` the kept
    ratio cells ``(n, n_ratio)``, ``(R - 1) / n_ratio`` ratio steps each.
    """
    v, a, still, traction, mode_ok = stages
    vehicle = problem.vehicle
    n, n_rows = ratio.shape
    per_cell = (n_rows - 1) // kept.shape[1]
    read = np.zeros((n, n_rows), dtype=bool)
    read[:, :-1] |= np.repeat(kept, per_cell, axis=1)
    read[:, 1:] |= np.repeat(kept, per_cell, axis=1)
    with np.errstate(all="ignore"):
        demand = input_shaft_demand(vehicle, v, a, ratio)
        low, high, _ = torque_interval(vehicle, demand, engine_on, still, traction=traction)
    width = np.broadcast_to(high - low, (n, n_rows))
    single = read & (width == 0)
    k_full, r_full = np.nonzero(read & ~single)
    k_one, r_one = np.nonzero(single)
    steps = n_theta + 1
    k = np.concatenate([np.repeat(k_full, steps), k_one])
    r = np.concatenate([np.repeat(r_full, steps), r_one])
    theta = np.concatenate(
        [np.tile(np.linspace(0.0, 1.0, steps), k_full.size), np.zeros(k_one.size)]
    )
    fuel, energy = np.empty(k.size), np.empty(k.size)
    at_ratio = (demand, low, high, (n, n_rows))
    for start in range(0, k.size, NODE_CHUNK):
        # in chunks: the model's expressions make a dozen temporaries per node, which
        # stay in the cache at this size (elementwise: the same numbers as one pass)
        part = slice(start, start + NODE_CHUNK)
        nodes = (k[part], r[part], theta[part])
        fuel[part], energy[part] = _chunk_costs(problem, window, stages, engine_on, nodes, at_ratio)
    tables = []
    for values in (fuel, energy):
        full = np.zeros((n, n_rows, steps))
        split = k_full.size * steps
        full[k_full, r_full] = values[:split].reshape(k_full.size, steps)
        full[k_one, r_one] = values[split:, None]
        tables.append(full)
    return tables[0], tables[1]


def _chunk_costs(problem, window, stages, engine_on, nodes, at_ratio):
    """``(fuel_g, energy_J)`` at the nodes ``(k, r, theta)`` (flat: stage, ratio node,
    torque fraction), checked. ``at_ratio``: the shaft demand and the torque interval
    ``(demand, low, high, (n, R))`` at every (stage, ratio node), the model's numbers there
    (the same elementwise expressions as at each node: taken, not evaluated again for
    each of its theta steps)."""
    v, a, still, traction, mode_ok = stages
    k, r, theta = nodes
    *values, shape = at_ratio
    demand, low, high = (_at_nodes(x, k, r, shape) for x in values)
    result, fuel, energy, _ = stage_costs(problem, window, demand, low, high, theta, engine_on)
    t_in = np.broadcast_to(np.asarray(demand.input_torque_Nm, float), k.shape)
    node_ok = mode_ok[k, 0] & (high - low >= 0)
    if engine_on:
        node_ok &= engine_may_run(is_traction(t_in))
    # the stages whose class is not proved constant admit friction in traction
    check_model_margins(result, node_ok, {"friction_in_traction": ~traction[k, 0]})
    return (np.broadcast_to(np.asarray(x, float), k.shape) for x in (fuel, energy))


def _at_nodes(x, k, r, shape):
    """Entries ``[k, r]`` of a ``(stage, ratio node)`` array broadcast to ``shape``, or
    of each array field of a :class:`~hevopt.model.powertrain.ShaftDemand` (scalars
    stay scalars)."""
    if isinstance(x, ShaftDemand):
        gathered = {f.name: _at_nodes(getattr(x, f.name), k, r, shape) for f in fields(x)}
        return replace(x, **gathered)
    if np.ndim(x) == 0:
        return x
    return np.broadcast_to(x, shape)[k, r]  # (n, 1) stage columns and (n, R) tables alike


def check_model_margins(result, where: np.ndarray, exempt=None) -> None:
    """Raise if a tabulated node breaks a margin of the admissible set not depending on the SOC.

    The model's margins and the rules of :data:`~hevopt.model.admissible.RULES`
    (:func:`~hevopt.model.admissible.effective_margins`); ``exempt`` maps a margin
    name to the nodes where the bound's set is a declared superset.
    """
    margins = admissible.effective_margins(result)
    kinds = result.margin_set()
    exempt = exempt or {}
    for name, value in margins.items():
        if name not in admissible.RULES and kinds[name].soc_dependent:
            continue
        value = np.broadcast_to(value, where.shape)
        bad = where & (value < -MARGIN_CHECK_TOL)
        if name in exempt:
            bad &= ~exempt[name]
        if bad.any():
            raise RuntimeError(
                f"lower_bound: the parametrised controls break the model's {name!r} "
                f"margin (by {float(-value[bad].min()):.3g}); the bound's control set "
                "no longer matches the model"
            )


ROUND_CHUNK = 2**16
"""Entries rounded at once by :func:`round_down` and :func:`round_up` (in the cache)."""


def round_down(x) -> np.ndarray:
    """float32 not above ``x`` (directed rounding of the storage)."""
    return _round_toward(x, np.float32(-np.inf), np.greater)


def round_up(x) -> np.ndarray:
    """float32 not below ``x``."""
    return _round_toward(x, np.float32(np.inf), np.less)


def _round_toward(x, toward, overshoots) -> np.ndarray:
    """The nearest float32 of each entry, moved one step ``toward`` where it ``overshoots``
    the float64 value (elementwise, in chunks of :data:`ROUND_CHUNK`; compiled in one
    pass by :func:`~hevopt.comparisons.lower_bound.fused.round_toward`, the same
    operations)."""
    compiled = round_toward(x, up=toward > 0)
    if compiled is not None:
        return compiled
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty(x.shape, np.float32)
    flat, stored = x.reshape(-1), out.reshape(-1)
    with np.errstate(over="ignore"):
        for start in range(0, flat.size, ROUND_CHUNK):
            part = flat[start : start + ROUND_CHUNK]
            y = part.astype(np.float32)
            moved = overshoots(y.astype(float), part)
            y[moved] = np.nextafter(y[moved], toward)
            stored[start : start + ROUND_CHUNK] = y
    return out
