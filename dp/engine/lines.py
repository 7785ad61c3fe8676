# SPDX-License-Identifier: MIT
"""Boundary-line stage of the generic engine: refine the lines and their cost-to-go."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine import costtogo as bnd
from hevopt.dp.engine._kernels import illinois as illinois_kernels
from hevopt.dp.engine._kernels import lines as line_kernels
from hevopt.dp.engine.evaluation import StageInfo, bellman_minimum, evaluate_stage, read_only
from hevopt.dp.engine.grids import ControlGrid, StateSpace
from hevopt.dp.engine.illinois import illinois
from hevopt.dp.engine.options import DPOptions
from hevopt.problem import StageOutput


def line_candidates(
    grid: np.ndarray,
    y: np.ndarray,
    usable: np.ndarray,
    feasible: np.ndarray,
    band_low: np.ndarray,
    band_high: np.ndarray,
    tol: float,
) -> dict[str, np.ndarray]:
    """Lowest and highest state of each (slot, control) that lands on the next feasible set.

    Step 1 of the boundary-line search, from the model evaluated on the grid.
    Along the state axis, a node is *usable* when its landing has a finite
    cost-to-go. Between two path-feasible nodes whose landings are on different
    sides of the next stage's lines (below, inside, above), the landing crosses
    a line inside the cell; its position is estimated by linear interpolation
    of the landing state and later refined on the model by :func:`illinois`.

    Parameters
    ----------
    grid : numpy.ndarray
        The continuous grid (``n`` nodes).
    y : numpy.ndarray
        Landing state, shape ``(s, n, n_controls)`` for ``s`` slots.
    usable : numpy.ndarray of bool
        Landing feasible with a finite cost-to-go, same shape.
    feasible : numpy.ndarray of bool
        Path-feasible (margins, grid bounds, valid discrete landing), same shape.
    band_low, band_high : numpy.ndarray
        Boundary lines of the landing slot at the next stage, same shape
        (``nan`` where that slot is empty).
    tol : float
        Absolute landing tolerance on the lines.

    Returns
    -------
    dict of name -> numpy.ndarray of shape ``(s, n_controls)``
        ``low``/``high``: the candidate points (``+inf``/``-inf`` when none);
        ``low_cell``/``high_cell``: the cell of a crossing (-1 when the
        candidate is a node); ``low_target``/``high_target``: the line value
        the landing must reach there; ``low_ya``, ``low_yb`` (and ``high_``):
        the landings at the cell's two nodes.
    """
    with np.errstate(invalid="ignore"):
        below = feasible & (y < band_low - tol)
        above = feasible & (y > band_high + tol)
    status = np.full(y.shape, -1, dtype=np.int8)  # -1 unusable
    status[below] = 0
    status[usable] = 1
    status[above] = 2
    nodes = grid[None, :, None]
    node_low = np.where(status == 1, nodes, np.inf).min(axis=1)
    node_high = np.where(status == 1, nodes, -np.inf).max(axis=1)
    out = {}
    if grid.size < 2:
        return out
    sa, sb = status[:, :-1], status[:, 1:]
    ya, yb = y[:, :-1], y[:, 1:]
    xa, xb = grid[None, :-1, None], grid[None, 1:, None]
    same_band = (band_low[:, :-1] == band_low[:, 1:]) & (band_high[:, :-1] == band_high[:, 1:])
    both = (sa >= 0) & (sb >= 0) & same_band
    cells = {
        "sa": sa,
        "sb": sb,
        "ya": ya,
        "yb": yb,
        "xa": xa,
        "xb": xb,
        "both": both,
        "low": band_low[:, :-1],
        "high": band_high[:, :-1],
    }
    for side, node in (("low", node_low), ("high", node_high)):
        out.update(_side_candidates(side, cells, node))
    return out


def _side_candidates(side: str, cells: dict, node: np.ndarray) -> dict[str, np.ndarray]:
    """One side's extreme per slot and control: the best crossing or the outermost node."""
    sa, sb, ya, yb, both = cells["sa"], cells["sb"], cells["ya"], cells["yb"], cells["both"]
    xa, xb = cells["xa"], cells["xb"]
    if side == "low":
        to_low = both & (sa == 0) & (sb >= 1)  # rising through the lower line
        to_high = both & (sa == 2) & (sb <= 1)  # falling through the upper line
    else:
        to_low = both & (sb == 0) & (sa >= 1)  # falling through the lower line
        to_high = both & (sb == 2) & (sa <= 1)  # rising through the upper line
    target = np.where(to_low, cells["low"], cells["high"])
    crossing = to_low | to_high
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.clip((target - ya) / (yb - ya), 0.0, 1.0)
    estimate = xa + (xb - xa) * np.where(crossing, fraction, 0.0)
    if side == "low":
        cell_value = np.where(crossing, estimate, np.inf)
        cell = np.argmin(cell_value, axis=1)
        best = np.take_along_axis(cell_value, cell[:, None, :], axis=1)[:, 0, :]
        is_cell = best < node
    else:
        cell_value = np.where(crossing, estimate, -np.inf)
        cell = np.argmax(cell_value, axis=1)
        best = np.take_along_axis(cell_value, cell[:, None, :], axis=1)[:, 0, :]
        is_cell = best > node
    point = np.where(is_cell, best, node)

    def pick(array):
        return np.take_along_axis(array, cell[:, None, :], axis=1)[:, 0, :]

    return {
        side: point,
        f"{side}_cell": np.where(is_cell, cell, -1),
        f"{side}_target": pick(target),
        f"{side}_ya": pick(ya),
        f"{side}_yb": pick(yb),
    }


def block_line_candidates(space, ev, q, next_ctg, line_tol, compiled=False):
    """Step 1 of the boundary-line search on one block of whole slots (compiled or numpy)."""
    s = ev.shape[0] // space.n_cont
    shape3 = (s, space.n_cont, ev.shape[1])
    if compiled:
        # the bands and the usable mask formed inside the pass (no arrays of the block)
        slot = np.broadcast_to(np.asarray(ev.next_slot, dtype=np.int64), ev.shape)
        return line_kernels.slot_line_candidates(
            space.grids[0],
            ev.next_raw[0].reshape(shape3),
            q.reshape(shape3),
            np.broadcast_to(ev.feasible, ev.shape).reshape(shape3),
            slot.reshape(shape3),
            next_ctg.lower,
            next_ctg.upper,
            line_tol,
        )
    with np.errstate(invalid="ignore"):
        band_low = np.where(ev.feasible, next_ctg.lower[ev.next_slot], np.nan)
        band_high = np.where(ev.feasible, next_ctg.upper[ev.next_slot], np.nan)
    return line_candidates(
        space.grids[0],
        ev.next_raw[0].reshape(shape3),
        np.isfinite(q).reshape(shape3),
        ev.feasible.reshape(shape3),
        band_low.reshape(shape3),
        band_high.reshape(shape3),
        line_tol,
    )


def line_stage(
    space: StateSpace,
    controls: ControlGrid,
    model_k: Callable[[dict, dict], StageOutput],
    k: int,
    next_ctg: bnd.LineCostToGo,
    *,
    values: np.ndarray,
    policy: np.ndarray,
    found: Mapping[str, np.ndarray],
    options: DPOptions,
    info: StageInfo | None = None,
    label: str = "problem",
) -> tuple[bnd.LineCostToGo, StageInfo]:
    """Complete a boundary-line stage from the grid solution and the line candidates.

    Steps 2 and 3 of the boundary-line search (step 1 is
    :func:`line_candidates` on the grid evaluation):

    2. refine the crossings within two cells of each slot's extreme on the model
       itself (vectorised Illinois on ``f(x, u_j) - line_{k+1}``, to 1e-3 of the
       landing tolerance or a bracket of ``DPOptions.line_root_tol`` grid steps,
       at most ``DPOptions.line_max_iter`` iterations); the lower line of a slot
       is the smallest refined point over the controls, the upper line the largest;
    3. evaluate the model at each line point for every control and take the
       Bellman minimum with the landing rule of stage ``k + 1``: that is the
       cost-to-go and the policy on the line. Where that is infeasible (a margin
       edge inside the cell), fall back to the outermost feasible grid node.

    A specialised formulation that computes the grid values its own way (e.g.
    a two-pass minimisation) can call this with its own ``values``/``policy``
    and the candidates of its grid evaluation.

    Parameters
    ----------
    space, controls, model_k, k, next_ctg, options, label
        As in :func:`bellman_stage` (``next_ctg`` a
        :class:`~hevopt.dp.engine.costtogo.LineCostToGo`).
    values : numpy.ndarray
        Cost-to-go of stage ``k`` at the grid nodes, ``values[slot, i]``.
    policy : numpy.ndarray of int
        Flat optimal-control index at the nodes (-1 where infeasible).
    found : mapping
        The output of :func:`line_candidates` for all slots.
    info : StageInfo, optional
        Counters to update.

    Returns
    -------
    cost_to_go : LineCostToGo
    info : StageInfo
    """
    info = info or StageInfo()
    ctx = _LineContext(space, controls, model_k, k, options, info, label)
    lines = _refine_lines(ctx, found)
    line_values, line_policy = _lines_values(ctx, next_ctg, lines, values, policy)
    ctg = _with_lines(ctx, values, policy, lines, line_values, line_policy)
    return ctg, info


def _with_lines(ctx, values, policy, lines, line_values, line_policy) -> bnd.LineCostToGo:
    """The stage's cost-to-go from its grid values and lines (holes bridged if asked)."""
    space, options = ctx.space, ctx.options
    empty = ~(np.isfinite(lines["low"]) & np.isfinite(lines["high"]))
    for side in ("low", "high"):
        lines[side][empty] = np.nan
    if options.bridge_holes:
        bridged_values, bridged = bnd.bridge_holes(
            values.reshape(space.n_slots, -1),
            space.grids[0],
            lines["low"],
            lines["high"],
            line_values["low"],
            line_values["high"],
        )
        values = bridged_values.reshape(space.table_shape)
        ctx.info.bridged_nodes += bridged
    ctg = bnd.LineCostToGo(
        values,
        space.grids[0],
        lines["low"],
        lines["high"],
        line_values["low"],
        line_values["high"],
        options.boundary_tol * space.steps[0],
        policy,
        policy_lower=line_policy["low"],
        policy_upper=line_policy["high"],
    )
    ctg.compiled = options.compiled  # compiled=False: the landing rules in numpy throughout
    return ctg


@dataclass
class _LineContext:
    space: StateSpace
    controls: ControlGrid
    model_k: Callable[[dict, dict], StageOutput]
    k: int
    options: DPOptions
    info: StageInfo
    label: str

    def evaluate(self, state, u):
        ev = evaluate_stage(
            self.space,
            self.model_k,
            self.k,
            state,
            u,
            margin_tol=self.options.margin_tol,
            label=self.label,
            compiled=self.options.compiled,
        )
        self.info.evaluations += int(np.prod(ev.shape))
        return ev


def _refine_lines(ctx: _LineContext, found: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Step 2: the lines of each slot, crossings near the extreme refined on the model.

    Both lines in one Illinois iteration (one model call per step, on the
    crossings still iterating only): every operation is elementwise, so each
    crossing takes the steps it took alone. With the compiled kernels
    (``DPOptions.compiled``), the selection of the crossings, the bracket
    updates and the lines from the roots are loops of
    :mod:`hevopt.dp.engine._kernels.illinois`: the same lines bit for bit.
    """
    space = ctx.space
    grid, step = space.grids[0], space.steps[0]
    tol = ctx.options.boundary_tol * step
    reach = 2.0 * space.largest_steps[0]
    settings = {
        "xtol": ctx.options.line_root_tol * step,
        "ftol": 1e-3 * tol,
        "max_iter": ctx.options.line_max_iter,
        "masked": True,
    }
    if ctx.options.compiled and kernels.AVAILABLE and illinois_kernels.ENABLED:
        picked, n_low = illinois_kernels.pick(found, reach, np.ascontiguousarray(grid, float))
        d_idx, j_idx, _, target, xa, xb, fa, fb = picked
        root = xa
        if d_idx.size:
            residual = _line_residual(ctx, d_idx, j_idx, target)
            root, calls = illinois(residual, xa, xb, fa, fb, compiled=True, **settings)
            ctx.info.refinement_calls += calls
        return illinois_kernels.side_lines(found, picked, root, n_low)
    points, picked = {}, []
    with np.errstate(invalid="ignore"):  # inf - inf where a slot has no candidate
        for side in ("low", "high"):
            point = points[side] = found[side].copy()
            cell = found[f"{side}_cell"]
            extreme = point.min(axis=1) if side == "low" else point.max(axis=1)
            # only crossings within two cells of the slot's extreme can become the extreme
            near = (cell >= 0) & (np.abs(point - extreme[:, None]) <= reach)
            d_idx, j_idx = np.nonzero(near)
            c = cell[d_idx, j_idx]
            target = found[f"{side}_target"][d_idx, j_idx]
            fa = found[f"{side}_ya"][d_idx, j_idx] - target
            fb = found[f"{side}_yb"][d_idx, j_idx] - target
            picked.append((side, d_idx, j_idx, c, target, fa, fb))
    d_idx, j_idx, c, target, fa, fb = (np.concatenate([p[i] for p in picked]) for i in range(1, 7))
    if d_idx.size:
        xa, xb = grid[c], grid[c + 1]
        residual = _line_residual(ctx, d_idx, j_idx, target)
        root, calls = illinois(residual, xa, xb, fa, fb, **settings)
        ctx.info.refinement_calls += calls
        root = np.minimum(np.maximum(root, xa), xb)  # np.clip (NaN stays), without its overhead
        first = 0
        for side, d, j, *_ in picked:
            points[side][d, j] = root[first : first + d.size]
            first += d.size
    lines = {}
    with np.errstate(invalid="ignore"):
        for side in ("low", "high"):
            point = points[side]
            line = point.min(axis=1) if side == "low" else point.max(axis=1)
            lines[side] = np.where(np.isfinite(line), line, np.nan)
    return lines


def _line_residual(ctx: _LineContext, d_idx, j_idx, target):
    """``residual(x, active)`` of the crossings: landing minus line, on the active ones.

    NaN where the landing leaves the slot of the first evaluation (discrete states).
    """
    space = ctx.space
    slot_x = space.slot_values(d_idx)
    u_sel = ctx.controls.at(j_idx)
    name = space.continuous[0].name
    discrete = bool(space.discrete)
    expected_slot = None  # the landing slot of the first evaluation, per crossing

    def residual(xv, active):
        nonlocal expected_slot
        where = np.flatnonzero(active)
        state = {n: v[where] for n, v in slot_x.items()}
        state[name] = xv[where]
        ev = ctx.evaluate(state, {n: v[where] for n, v in u_sel.items()})
        r = np.full(xv.shape, np.nan)
        if not discrete:  # one slot: every landing stays in it
            r[where] = ev.next_raw[0] - target[where]
            return r
        slot = read_only(ev.next_slot, where.shape)
        if expected_slot is None:
            expected_slot = np.zeros(xv.shape, dtype=slot.dtype)
            expected_slot[where] = slot
        same = slot == expected_slot[where]
        r[where] = np.where(same, ev.next_raw[0] - target[where], np.nan)
        return r

    return residual


def _lines_values(ctx: _LineContext, next_ctg, lines, values, policy):
    """Step 3: cost-to-go and policy on both lines (the model at the lines for every control).

    One model call and one landing for both lines. Where a refined line is not
    feasible on the model (e.g. a margin edge inside the cell) it falls back to
    the outermost feasible grid node of the slot (``lines`` is updated in place).
    """
    space = ctx.space
    n_slots = space.n_slots
    table = values.reshape(n_slots, -1)
    pol = policy.reshape(n_slots, -1)
    defined = {side: np.flatnonzero(np.isfinite(lines[side])) for side in ("low", "high")}
    slots = np.concatenate([defined["low"], defined["high"]])
    value = {side: np.full(n_slots, np.inf) for side in ("low", "high")}
    best = {side: np.full(n_slots, -1, dtype=np.int32) for side in ("low", "high")}
    if slots.size:
        state = {n: v[:, None] for n, v in space.slot_values(slots).items()}
        at = np.concatenate([lines["low"][defined["low"]], lines["high"][defined["high"]]])
        state[space.continuous[0].name] = at[:, None]
        ev = ctx.evaluate(state, ctx.controls.row())
        if ctx.options.interpolation == "cubic":  # the rule of the grid nodes' minimum
            landing = next_ctg.smooth_landing(ev.next_cont, ev.next_slot)
        else:
            landing = next_ctg.landing(ev.next_cont, ev.next_slot)
        j, q_best = bellman_minimum(ev, landing, ctx.options.compiled)
        n_low = defined["low"].size
        for side, part in (("low", slice(0, n_low)), ("high", slice(n_low, None))):
            value[side][defined[side]] = q_best[part]
            best[side][defined[side]] = j[part]
    for side in ("low", "high"):
        line = lines[side]
        for d in np.flatnonzero(np.isfinite(line) & ~np.isfinite(value[side])):
            feasible_nodes = np.flatnonzero(np.isfinite(table[d]))
            ctx.info.boundary_fallbacks += 1
            if feasible_nodes.size == 0:
                line[d] = np.nan
                continue
            node = feasible_nodes[0] if side == "low" else feasible_nodes[-1]
            line[d] = space.grids[0][node]
            value[side][d] = table[d, node]
            best[side][d] = pol[d, node]
    return value, best
