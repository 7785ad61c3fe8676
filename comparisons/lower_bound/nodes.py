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
the same numbers. The shaft demand and the torque interval are evaluated once
per (stage, ratio node), the rest of the model at the nodes gathered into one
flat array (each taking its pair's demand and interval), in chunks of about
:data:`NODE_CHUNK` nodes (their temporaries stay in the cache: about four times
faster than one pass over a block's million nodes). The expressions are
elementwise, so each node value is the number the full grid would hold. Nodes
not read are 0.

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
    steps = n_theta + 1
    parts = (  # (stage, ratio node) pairs and the theta steps each one takes
        (*np.nonzero(read & ~single), np.linspace(0.0, 1.0, steps)),
        (*np.nonzero(single), np.zeros(1)),
    )
    tables = [np.zeros((n, n_rows, steps)), np.zeros((n, n_rows, steps))]
    for k, r, thetas in parts:
        # the demand and the torque interval of each pair, the model's numbers there (the
        # same elementwise expressions as at each of its nodes: taken, not evaluated again
        # for each theta step)
        at_pair = [_at_pairs(x, k, r, (n, n_rows)) for x in (demand, low, high)]
        values = np.empty((2, k.size, thetas.size))
        per_chunk = max(1, NODE_CHUNK // thetas.size)
        for start in range(0, k.size, per_chunk):
            # in chunks: the model's expressions make a dozen temporaries per node, which
            # stay in the cache at this size (elementwise: the same numbers as one pass)
            part = slice(start, start + per_chunk)
            count = k[part].size
            nodes = (np.repeat(k[part], thetas.size), np.tile(thetas, count))
            at_nodes = [_each_node(x, part, thetas.size) for x in at_pair]
            costs = _chunk_costs(problem, window, stages, engine_on, nodes, at_nodes)
            for out, x in zip(values, costs, strict=True):
                out[part] = x.reshape(count, thetas.size)
        for table, x in zip(tables, values, strict=True):
            table[k, r] = x  # one theta: every step of a single-point interval
    return tables[0], tables[1]


def _chunk_costs(problem, window, stages, engine_on, nodes, at_nodes):
    """``(fuel_g, energy_J)`` at the nodes ``(k, theta)`` (flat: stage, torque fraction)
    with the shaft demand and torque interval ``(demand, low, high)`` there, checked."""
    v, a, still, traction, mode_ok = stages
    k, theta = nodes
    demand, low, high = at_nodes
    result, fuel, energy, _ = stage_costs(problem, window, demand, low, high, theta, engine_on)
    t_in = np.broadcast_to(np.asarray(demand.input_torque_Nm, float), k.shape)
    node_ok = mode_ok[k, 0] & (high - low >= 0)
    if engine_on:
        node_ok &= engine_may_run(is_traction(t_in))
    # the stages whose class is not proved constant admit friction in traction
    check_model_margins(result, node_ok, {"friction_in_traction": ~traction[k, 0]})
    return (np.broadcast_to(np.asarray(x, float), k.shape) for x in (fuel, energy))


def _at_pairs(x, k, r, shape):
    """Entries ``[k, r]`` of a ``(stage, ratio node)`` array broadcast to ``shape``, or
    of each array field of a :class:`~hevopt.model.powertrain.ShaftDemand` (scalars
    stay scalars)."""
    if isinstance(x, ShaftDemand):
        return _each_field(x, _at_pairs, k, r, shape)
    if np.ndim(x) == 0:
        return x
    x = np.broadcast_to(x, shape)
    if x.strides[1] == 0:  # a stage column (n, 1)
        return x[:, 0][k]
    return x[k, r]


def _each_node(x, part, steps):
    """The pairs ``part`` of a pair array (or of each field), each repeated ``steps`` times."""
    if isinstance(x, ShaftDemand):
        return _each_field(x, _each_node, part, steps)
    if np.ndim(x) == 0:
        return x
    return np.repeat(x[part], steps)


def _each_field(demand: ShaftDemand, function, *args) -> ShaftDemand:
    """The demand with ``function(field, *args)`` in every field."""
    values = {f.name: function(getattr(demand, f.name), *args) for f in fields(demand)}
    return replace(demand, **values)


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
