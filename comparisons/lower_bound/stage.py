# SPDX-License-Identifier: MIT
"""Stage tables of the certified lower bound: the inner minimisation, cell by cell.

For every stage, engine state ``e`` and ratio cell, the lower bound needs a number
below ``min [fuel dt + mu D_lo(P_b)]`` over every feasible control in the cell
(``D_lo``: :func:`~hevopt.comparisons.lower_bound.battery.energy_drawn_lower_J`).
Both terms are tabulated here once (they do not depend on ``mu``), with proved
error terms and enclosures that turn a grid minimum into a bound.

Parametrisation (aligned with the torque limits, so no cell straddles one)
--------------------------------------------------------------------------
The ratio range is cut into ``n_ratio`` cells; each cell is clipped to the
stage's admissible ratio interval of the mode (``omega_in = i omega_out`` is
linear in ``i``, so the speed limits and the speed sides of the maps' envelopes
are exact intervals), then cut into :data:`SEGMENTS` pieces at the ratios where
the torque interval below switches branch (located by bisection; only
tightness depends on where they fall, the proof checks every piece), each piece
evaluated at its ends and midpoint. At every ratio ``i`` the torque is a
fraction ``theta`` in ``[0, 1]`` of an exact interval (:func:`torque_interval`):

* engine on: ``T_e = lo + theta (hi - lo)``, ``lo = max(0, T_fuel,0, T_in - T_m,hi)``,
  ``hi = min(T_e,max(omega), T_fuel,n, T_in - T_m,lo)``, ``T_m = T_in - T_e``
  (traction without friction), ``[T_m,lo, T_m,hi]`` the EM's torque and power
  limits at ``omega`` intersected with the torque range of its loss table, and
  ``[T_fuel,0, T_fuel,n]`` the torque range of a tabulated fuel map (the
  envelope: a map that starts at 8.5 N m makes "on" mean ``T_e >= 8.5``);
* engine off: ``T_m = a + theta (b - a)``, ``a = max(T_in + f_lo, T_m,lo)``,
  ``b = min(T_in + f_hi, T_m,hi)`` with ``[f_lo, f_hi]`` the friction brake's
  range of the stage's class (:func:`hevopt.model.admissible.friction_brake_range_Nm`):
  ``T_m = T_in`` in traction, ``b = T_m,hi`` in braking (friction takes
  ``T_m - T_in >= 0``). The class is one per stage and mode
  (:func:`~hevopt.comparisons.lower_bound.controls.stage_traction`: ``T_in >= 0``
  proved on every ratio cell of the mode); a stage not proved traction takes
  the braking formula at every ratio, a superset where its ``T_in >= 0``.

This is the stage's admissible set (:mod:`hevopt.model.admissible`) without
the SOC-dependent battery limits: the engine on only where
:func:`~hevopt.model.admissible.engine_may_run`, off means ``T_e = 0``, every
limit and map envelope, with the one superset above. The model's margins (every
one that does not depend on the SOC) and the rules of
:data:`~hevopt.model.admissible.RULES` are evaluated at each node of that set
the bound reads (``friction_in_traction`` except on the superset's stages), and
an error is raised if one is broken: the parametrisation must stay inside the
model's set (:mod:`~hevopt.comparisons.lower_bound.nodes`: the nodes of kept
ratio cells only, once per ratio node where the torque interval is one point).

Cell bound (lemma)
------------------
Let ``g(i, theta)`` be the stage cost (``fuel`` or ``D_lo``) as the model
evaluates it on a sub-cell ``[i_a, i_b] x [t_a, t_b]`` (half a piece times one
``theta`` step, widths ``h_i``, ``h_t``). Then

    min over the sub-cell of g  >=  max(B1, B2),
    B1 = min of the 4 corner values - h_i^2/8 S_i - h_t^2/8 S_t - K,
    B2 = the lower end of an enclosure of g over the sub-cell,

with ``S_i >= sup (d2g/di2)^+`` and ``S_t >= sup (d2g/dtheta2)^+`` over the
sub-cell and ``K`` the kinks' allowance. *Proof sketch*: with ``I_i``, ``I_t``
the linear interpolations along each axis, ``g = I_i I_t g + (g - I_i g) +
I_i (g - I_t g)``; the bilinear ``I_i I_t g`` is at least its least corner, and
by the Peano kernel of linear interpolation (``g - I g = -int G g''``, ``0 <= G
<= min(x - a, b - x) <= h/4``) each remainder is at least ``-h^2/8`` times the
largest *positive* second derivative (concave parts and concave kinks only
raise ``g`` above its chord). The switches of ``lo(i)`` and ``hi(i)`` (lines
``i = i*``, the same for every ``theta``) are kinks: on the shrunk piece
``[i_a + delta, i_b - delta]`` each switching function is proved to keep one
sign (its value enclosure, or monotone with one sign at both ends and the
middle, or a "tent": end values farther from 0 than its slope bound allows it
to travel), so ``S_i`` is taken there on the branch it proves; on each of the
two slivers of width ``delta`` the remainder is at most ``2 delta max|dg/di|``
whatever it holds (integrate the kernel by parts: ``|G| <= delta`` and
``|dG/dxi| <= 1`` there), which is ``K``. ``S`` and the enclosures come from interval Taylor
arithmetic on the model's own expressions (:mod:`.interval`:
the CVT loss, the parametric maps, the battery step, and for tabulated maps
the convex hull of their B-spline coefficients and of their derivatives'
coefficients). Where some part is not proved (an undecided kink inside a
sub-cell, a box reaching outside a table, a spline of degree 1) ``B1`` is
replaced by the first-order ``min corner - (h_i L_i + h_t L_t) / 2`` (every
point is within half a width of a corner in each direction; ``L`` from the
slope enclosures, valid across kinks since ``g`` is continuous), and ``B2`` is
valid wherever the value enclosure is.

``fuel + mu D`` has ``S <= S(fuel) + mu S(D)`` and an enclosure from the two
enclosures (``mu >= 0``), so both are stored separately. A sub-cell whose
enclosures prove it empty (``T_in < 0`` throughout for the engine on, or
``hi < lo`` throughout) gets ``+inf``.

Rounding (derived): the node values are stored in float32 rounded *down*, the
errors rounded *up*, the enclosures' lower ends rounded down, so the storage
only lowers the bound. The model's float64 evaluation of a node and the
replay's of a trajectory differ from exact arithmetic by at most
:data:`MODEL_ROUNDING_REL` of the stage cost (a chain of under 64 roundings,
each at most one unit ``2^-53`` of a term no larger than four times the
cost), charged twice (node and replay).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hevopt.comparisons.lower_bound import kernels
from hevopt.comparisons.lower_bound.battery import BatteryWindow
from hevopt.comparisons.lower_bound.controls import (
    SEGMENTS,
    Branches,
    cell_input_torque,
    kinks,
    mode_ratio_range,
    speed_range,
    stage_traction,
    torque_interval,
)
from hevopt.comparisons.lower_bound.interval import Taylor
from hevopt.comparisons.lower_bound.nodes import node_costs, round_down, round_up, stage_costs
from hevopt.model.admissible import engine_may_run
from hevopt.model.ems import EMSProblem
from hevopt.model.powertrain import input_shaft_demand
from hevopt.model.rules import is_traction

KINK_OFFSET_REL = 2.0**-26
"""``delta`` of the kink lemma, relative to the cell width: the bisection places a
piece end within ``2^-31`` cell widths of its switch, well inside ``delta``."""

MODEL_ROUNDING_REL = 2.0 * 64 * 4 * 2.0**-53
"""Relative allowance for the float64 evaluation of a stage (module docstring)."""

PIECE_CHUNK = 8192
"""Pieces whose enclosures are computed at once (:func:`_tabulate`)."""

THETA_GROUPS = 6
"""Groups of theta steps that share one enclosure (a sup over a larger box is a
valid bound for each step; fewer enclosures, a little looser)."""


@dataclass
class ModeTable:
    """One engine state's tables for a block of stages.

    Shapes: nodes ``(n, 2 SEGMENTS n_ratio + 1, n_theta + 1)``, error terms per
    sub-cell ``(n, 2 SEGMENTS n_ratio, n_theta)``, enclosure ends per piece and
    theta group ``(n, SEGMENTS n_ratio, groups)`` (a piece's two sub-cells and a
    group's ``group_steps`` theta steps share one enclosure: stored once, 8x less
    to read per dual evaluation, and the cell kernel tests it once for all of
    them), cells ``(n, n_ratio)``. float32: nodes and enclosure ends rounded
    down, errors rounded up. The error terms and enclosures are computed on the
    kept cells only (+inf and -inf elsewhere, never read); ``proved_share`` is
    the share of their sub-cells where the second order is proved.
    """

    fuel_g: np.ndarray
    energy_J: np.ndarray
    fuel_error_g: np.ndarray
    energy_error_J: np.ndarray
    fuel_low_g: np.ndarray
    energy_low_J: np.ndarray
    kept: np.ndarray
    group_steps: int
    proved_share: float = 1.0

    def sub_cell_lows(self) -> tuple[np.ndarray, np.ndarray]:
        """The enclosure ends spread onto the sub-cells ``(n, 2 SEGMENTS n_ratio, n_theta)``."""
        n_theta = self.fuel_error_g.shape[2]
        return tuple(
            spread_groups(x, self.group_steps, n_theta)
            for x in (self.fuel_low_g, self.energy_low_J)
        )


def spread_groups(x: np.ndarray, group_steps: int, n_theta: int) -> np.ndarray:
    """Values per piece and theta group ``(.., pieces, groups)`` onto the sub-cells
    ``(.., 2 pieces, n_theta)``: a piece is two sub-cell rows, a group ``group_steps``
    theta steps (the last one possibly fewer)."""
    return np.repeat(np.repeat(x, 2, axis=1), group_steps, axis=2)[:, :, :n_theta]


def ratio_cells(problem: EMSProblem, n_ratio: int) -> np.ndarray:
    """The ``n_ratio + 1`` edges of the ratio cells (uniform on the CVT range)."""
    cvt = problem.vehicle.cvt
    return np.linspace(cvt.ratio_min, cvt.ratio_max, n_ratio + 1)


class _Stages(NamedTuple):
    """A block of stages as the enclosures read it: ``(n, 1, 1)`` arrays and the mode."""

    v: np.ndarray  # mean speed, m/s
    a: np.ndarray  # acceleration, m/s^2
    still: np.ndarray  # 1 where the output shaft stands still
    traction: np.ndarray  # the stage's class (stage_traction)
    engine_on: bool


def _enclose(problem, window, stages: _Stages, box, along, signs=None):
    """Enclosures over each box ``(r_lo, r_hi, theta_lo, theta_hi)``, with derivatives
    along ``along`` ("ratio" or "theta").

    ``signs``: the switching functions' point signs, for the pass over the shrunk
    pieces whose branches they decide (:class:`~hevopt.comparisons.lower_bound.controls.Branches`).
    """
    r_lo, r_hi, theta_lo, theta_hi = box
    engine_on = stages.engine_on
    ratio = (Taylor.variable if along == "ratio" else Taylor.constant)(r_lo, r_hi)
    theta = (Taylor.variable if along == "theta" else Taylor.constant)(theta_lo, theta_hi)
    demand = input_shaft_demand(problem.vehicle, stages.v, stages.a, ratio)
    # omega = i omega_out with i in the mode's ratio range lies in its speed range
    # (the rounding of that product is within the model's allowance)
    demand.input_speed_radps = demand.input_speed_radps.within(
        *speed_range(problem.vehicle, engine_on)
    )
    branches = Branches(signs, None if signs is None else 0.5 * (r_hi - r_lo))
    low, high, deciders = torque_interval(
        problem.vehicle, demand, engine_on, stages.still, branches, stages.traction
    )
    _, fuel, energy, discriminant = stage_costs(
        problem, window, demand, low, high, theta, engine_on, margins=False
    )
    return {
        "fuel": fuel,
        "energy": energy,
        "discriminant": discriminant,
        "deciders": deciders,
        "t_in": demand.input_torque_Nm,
        "width": high - low,
        "failed": branches.failed,
    }


def _point_signs(problem, stages: _Stages, r_lo, r_hi, offset):
    """Every switching function's values at ``i_a + offset``, the middle and ``i_b - offset``."""
    points = [r_lo + offset, 0.5 * (r_lo + r_hi), r_hi - offset]
    per_point = []
    for ratio in points:
        demand = input_shaft_demand(problem.vehicle, stages.v, stages.a, ratio)
        values = torque_interval(
            problem.vehicle, demand, stages.engine_on, stages.still, traction=stages.traction
        )[2]
        per_point.append(
            [np.sign(np.broadcast_to(np.asarray(f, float), ratio.shape)) for f in values]
        )
    return list(zip(*per_point, strict=True))


def mode_tables(
    problem: EMSProblem,
    window: BatteryWindow,
    stages: slice | np.ndarray,
    engine_on: bool,
    n_ratio: int,
    n_theta: int,
    group_steps: int | None = None,
) -> ModeTable:
    """Tabulate fuel, the energy bound, their proved errors and enclosures for one mode.

    ``stages``: a slice or an index array of the cycle's stages. See the module
    docstring (parametrisation, cell-bound lemma, rounding). The
    ``group_steps``: theta steps per enclosure (default ``ceil(n_theta /
    THETA_GROUPS)``; :func:`~hevopt.comparisons.lower_bound.bound.theta_resolution`). The
    stages where the mode is proved empty (no admissible ratio, or the engine on
    with ``T_in < 0`` proved on every ratio cell) are not tabulated: their cells
    are not kept (``+inf``), as the tables would give them.
    """
    cycle = problem.cycle
    v = cycle.stage_mean_speed_mps[stages][:, None]
    a = cycle.stage_acceleration_mps2[stages][:, None]
    lo_ratio, hi_ratio, _ = mode_ratio_range(problem, v, a, engine_on)
    ends, intersects = _clipped_cells(problem, lo_ratio, hi_ratio, n_ratio)
    live = intersects.any(axis=1)
    if engine_on:
        _, t_in_high = cell_input_torque(problem.vehicle, v, a, ends)
        live &= ~np.all(~engine_may_run(is_traction(t_in_high)) | ~intersects, axis=1)
    if live.all():
        return _tabulate(problem, window, v, a, engine_on, n_ratio, n_theta, group_steps)
    n = v.shape[0]
    nodes, sub = (n, 2 * SEGMENTS * n_ratio + 1, n_theta + 1), (n, 2 * SEGMENTS * n_ratio, n_theta)
    group = _group_steps(n_theta, group_steps)
    pieces = (n, SEGMENTS * n_ratio, -(-n_theta // group))
    full = ModeTable(
        *(np.zeros(shape, np.float32) for shape in (nodes, nodes, sub, sub)),
        np.full(pieces, np.inf, np.float32),  # proved empty
        np.zeros(pieces, np.float32),
        np.zeros((n, n_ratio), dtype=bool),
        group,
    )
    if live.any():
        part = _tabulate(
            problem, window, v[live], a[live], engine_on, n_ratio, n_theta, group_steps
        )
        for name in ("fuel_g", "energy_J", "fuel_error_g", "energy_error_J"):
            getattr(full, name)[live] = getattr(part, name)
        for name in ("fuel_low_g", "energy_low_J", "kept"):
            getattr(full, name)[live] = getattr(part, name)
        full.proved_share = part.proved_share
    return full


def _clipped_cells(problem, lo_ratio, hi_ratio, n_ratio):
    """The ratio cells' ends clipped to the mode's ratio range, and which cells meet it."""
    cvt = problem.vehicle.cvt
    edges = ratio_cells(problem, n_ratio)[None, :]
    clip_low = np.minimum(lo_ratio, cvt.ratio_max)  # finite even where the mode is empty
    ends = np.clip(edges, clip_low, np.maximum(hi_ratio, clip_low))
    intersects = (lo_ratio <= hi_ratio) & (edges[:, :-1] <= hi_ratio) & (edges[:, 1:] >= lo_ratio)
    return ends, intersects


def _ratio_nodes(problem, v, a, engine_on, n_ratio):
    """The mode's ratio range, cells, class and ratio nodes ``(n, 2 SEGMENTS n_ratio + 1)``.

    Returns ``(lo_ratio, hi_ratio, still, ends, intersects, traction, ratio)``.
    """
    vehicle = problem.vehicle
    n = v.shape[0]
    lo_ratio, hi_ratio, still = mode_ratio_range(problem, v, a, engine_on)
    ends, intersects = _clipped_cells(problem, lo_ratio, hi_ratio, n_ratio)
    traction = stage_traction(vehicle, v, a, ends, intersects)
    breaks = kinks(vehicle, v, a, ends, engine_on, traction)
    bounds = np.concatenate([ends[:, :-1, None], breaks, ends[:, 1:, None]], axis=2)
    ratio = np.empty((n, n_ratio, 2 * SEGMENTS))
    ratio[:, :, 0::2] = bounds[:, :, :-1]
    ratio[:, :, 1::2] = 0.5 * (bounds[:, :, :-1] + bounds[:, :, 1:])
    ratio = np.concatenate([ratio.reshape(n, -1), ends[:, -1:]], axis=1)  # (n, nodes)
    return lo_ratio, hi_ratio, still, ends, intersects, traction, ratio


def _tabulate(problem, window, v, a, engine_on, n_ratio, n_theta, group_steps=None) -> ModeTable:
    """:func:`mode_tables` on the stages of speeds ``v`` and accelerations ``a`` ``(n, 1)``."""
    lo_ratio, hi_ratio, still, ends, intersects, traction, ratio = _ratio_nodes(
        problem, v, a, engine_on, n_ratio
    )
    # node values: the model's evaluation, where the bound reads them
    mode_ok = lo_ratio <= hi_ratio
    at = (v, a, still, traction, mode_ok)
    fuel, energy = node_costs(problem, window, at, ratio, engine_on, n_theta, intersects)
    # enclosures and error terms: on the pieces of kept ratio cells only (the others
    # are +inf whatever they hold), gathered into a flat axis of pieces
    stage_of, piece = np.nonzero(np.repeat(intersects, SEGMENTS, axis=1))
    group = _group_steps(n_theta, group_steps)
    widths = np.diff(ends, axis=1)[stage_of, piece // SEGMENTS]
    parts, proved_count = [], 0
    for start in range(0, max(stage_of.size, 1), PIECE_CHUNK):
        # in chunks of pieces: the enclosures' temporaries stay few (elementwise per
        # piece: the same numbers as one pass)
        k, j = stage_of[start : start + PIECE_CHUNK], piece[start : start + PIECE_CHUNK]
        stages = _Stages(*(x[k][:, :, None] for x in (v, a, still, traction)), engine_on)
        rows = 2 * j[:, None] + np.arange(3)  # each piece's three ratio nodes
        at = (ratio[k[:, None], rows], widths[start : start + PIECE_CHUNK, None, None])
        enclosures = _enclosures(problem, window, stages, at, n_theta, group)
        node_values = (fuel[k[:, None], rows], energy[k[:, None], rows])
        errors, lows, proved_mask = _errors(enclosures, node_values, n_theta, group)
        proved_count += int(np.count_nonzero(proved_mask))
        parts.append([round_up(e) for e in errors] + [round_down(low) for low in lows])
    # the share of proved sub-cells: an exact count, whatever the chunks
    size = stage_of.size * 2 * n_theta
    proved = proved_count / size if size else 1.0
    sub = (v.shape[0], 2 * SEGMENTS * n_ratio, n_theta)
    pieces = (v.shape[0], SEGMENTS * n_ratio, -(-n_theta // group))
    stored = [np.concatenate(chunks) for chunks in zip(*parts, strict=True)]
    return ModeTable(
        round_down(fuel),
        round_down(energy),
        *(_scatter(e, sub, stage_of, piece, np.inf, 2) for e in stored[:2]),
        *(_scatter(low, pieces, stage_of, piece, -np.inf, 1) for low in stored[2:]),
        intersects,
        group,
        proved,
    )


def _group_steps(n_theta: int, group_steps: int | None) -> int:
    """Theta steps per enclosure: ``group_steps``, or ``n_theta`` in THETA_GROUPS groups."""
    return group_steps or max(1, -(-n_theta // THETA_GROUPS))


def _scatter(values, shape, stage_of, piece, fill, per_piece) -> np.ndarray:
    """The pieces' values ``(m, per_piece, last)`` into a block's table ``shape`` whose
    rows are ``per_piece`` per piece (``fill`` on the pieces of cells not kept:
    never read)."""
    full = np.full(shape, fill, np.float32)
    full.reshape(shape[0], -1, per_piece, shape[2])[stage_of, piece] = values
    return full


class _Enclosures(NamedTuple):
    """The enclosures of a block's pieces and theta groups (:func:`_enclosures`)."""

    hull_i: dict  # along the ratio, over all of theta, per piece
    along_t: dict  # along theta, per piece and group
    along_i: dict  # along the ratio on the shrunk pieces, branches decided
    offset: np.ndarray  # delta of the kink lemma, per piece
    r_lo: np.ndarray  # piece ends (m, 1, 1), m the kept pieces
    r_hi: np.ndarray
    th_lo: np.ndarray  # group ends (1, 1, groups)
    engine_on: bool


def _enclosures(problem, window, stages, at, n_theta, group) -> _Enclosures:
    """Enclosures over each piece times a group of theta steps, along the ratio and
    along theta (a sub-cell's bounds are its group's: a sup over a larger box).

    ``at``: the pieces' three ratio nodes ``(m, 3)`` and their cells' widths
    ``(m, 1, 1)``; ``stages`` the pieces' stages, ``(m, 1, 1)`` each.
    """
    ratio, cell_width = at
    r_lo, r_hi = ratio[:, 0:1, None], ratio[:, 2:3, None]
    g_edges = np.linspace(0.0, 1.0, n_theta + 1)[::group]
    g_edges = np.append(g_edges, 1.0) if g_edges[-1] < 1.0 else g_edges
    th_lo, th_hi = g_edges[None, None, :-1], g_edges[None, None, 1:]
    with np.errstate(all="ignore"):
        # along the ratio, one enclosure over all of theta per piece (the curvature
        # in the ratio varies little with the torque, and h_i^2 / 8 is small)
        zero, one = np.zeros((1, 1, 1)), np.ones((1, 1, 1))
        hull_i = _enclose(problem, window, stages, (r_lo, r_hi, zero, one), "ratio")
        along_t = _enclose(problem, window, stages, (r_lo, r_hi, th_lo, th_hi), "theta")
        offset = np.minimum(KINK_OFFSET_REL * cell_width, 0.25 * (r_hi - r_lo))
        signs = _point_signs(problem, stages, r_lo, r_hi, offset)
        shrunk = (r_lo + offset, r_hi - offset, zero, one)
        along_i = _enclose(problem, window, stages, shrunk, "ratio", signs)
    return _Enclosures(hull_i, along_t, along_i, offset, r_lo, r_hi, th_lo, stages.engine_on)


def _errors(enclosures: _Enclosures, node_values, n_theta, group):
    """``(errors, lows, proved)``: the cell-bound lemma's error terms of the sub-cells,
    the enclosure lower ends of fuel and energy per piece and theta group, and
    which sub-cells have the second order proved.

    Every term but the rounding allowance of the corners is the same on the sub-cells
    of one piece and theta group: it is computed there and spread (the same numbers).
    """
    hull_i, along_t, along_i, offset, r_lo, r_hi, th_lo, engine_on = enclosures
    valid = ~along_i["failed"] & (hull_i["discriminant"].lo > 0) & (along_t["discriminant"].lo > 0)
    h_i = 0.5 * (r_hi - r_lo)  # the sub-cells' width (both halves of a piece)
    h_t = 1.0 / n_theta
    fuel = node_values[0]
    groups_shape = (fuel.shape[0], 1, th_lo.shape[2])  # a piece's enclosure per group

    def spread(x):
        """A piece-and-group array onto the sub-cells."""
        return spread_groups(np.broadcast_to(x, np.broadcast(x, r_lo, th_lo).shape), group, n_theta)

    # sub-cells proved empty: no torque in the interval, or the engine on in braking
    empty = hull_i["width"].hi < 0
    if engine_on:  # no ratio of the piece in a class where the engine may run
        empty = empty | ~engine_may_run(is_traction(hull_i["t_in"].hi))
    errors, lows = [], []
    proved = True
    with np.errstate(all="ignore"):  # inf * 0 where unbounded: NaN, then inf below
        for key, nodes in zip(("fuel", "energy"), node_values, strict=True):
            gi, gt, hi_ = along_i[key], along_t[key], hull_i[key]
            ok = valid & gi.second_bounded() & gt.second_bounded() & hi_.second_bounded()
            proved = ok & proved
            curvature = h_i**2 * np.maximum(gi.dd[1], 0.0) / 8.0
            curvature = curvature + h_t**2 * np.maximum(gt.dd[1], 0.0) / 8.0
            # the two slivers of width delta at the piece ends, whatever switches they
            # hold: 2 delta max|g'| each (Peano kernel, integrated by parts)
            kink = 4.0 * offset * np.maximum(np.abs(hi_.d[0]), np.abs(hi_.d[1]))
            # where the second-order proof fails: first order from the nearest corner
            # (every point is within half a width of one), Lipschitz constants from the
            # slope enclosures, which hold across kinks (the function is continuous)
            slope_i = np.maximum(np.abs(hi_.d[0]), np.abs(hi_.d[1]))
            slope_t = np.maximum(np.abs(gt.d[0]), np.abs(gt.d[1]))
            first_order = 0.5 * (h_i * slope_i + h_t * slope_t)
            error = np.where(ok, curvature + kink, first_order)
            errors.append(_sub_cell_errors(np.broadcast_to(error, groups_shape), nodes, group))
            low_end = np.maximum(hi_.lo, gt.lo)
            low_end = low_end - MODEL_ROUNDING_REL * np.abs(low_end)
            low_end = np.where(np.isnan(low_end), -np.inf, low_end)
            if key == "fuel":
                low_end = np.where(empty, np.inf, low_end)
            lows.append(np.broadcast_to(low_end, groups_shape))
    return errors, lows, spread(proved)


def _sub_cell_errors(group_error, nodes, group):
    """The sub-cells' error terms ``(m, 2, n_theta)``: their piece's and theta group's
    ``(m, 1, groups)`` plus the rounding allowance of their corners (the nodes ``(m,
    3, n_theta + 1)``), +inf where unknown (NaN). Compiled in one pass where numba
    is (:func:`~hevopt.comparisons.lower_bound.kernels.sub_cell_errors`, the same
    operations)."""
    compiled = kernels.sub_cell_errors(group_error[:, 0], nodes, group, MODEL_ROUNDING_REL)
    if compiled is not None:
        return compiled
    corner = np.maximum(np.abs(nodes[:, :-1]), np.abs(nodes[:, 1:]))
    corner = np.maximum(corner[:, :, :-1], corner[:, :, 1:])
    error = spread_groups(group_error, group, nodes.shape[2] - 1) + MODEL_ROUNDING_REL * corner
    return np.where(np.isnan(error), np.inf, error)
