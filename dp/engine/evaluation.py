# SPDX-License-Identifier: MIT
"""Evaluating and checking the model on a block of (state, control) pairs."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine._kernels import checks as check_kernels
from hevopt.dp.engine.grids import StateSpace
from hevopt.dp.engine.options import DPModelError
from hevopt.problem import StageOutput


@dataclass
class StageEval:
    """The model evaluated and checked on one block of (state, control) pairs.

    Attributes
    ----------
    next_cont : list of numpy.ndarray
        Continuous next states, clamped into their grids (broadcast to ``shape``).
    next_raw : list of numpy.ndarray
        The same before clamping.
    next_slot : numpy.ndarray of int
        Slot of the discrete next state (0 where infeasible).
    cost : numpy.ndarray
        Stage cost.
    feasible : numpy.ndarray of bool
        Margins, infeasible mask, finite cost, next state inside the grid.
    output : StageOutput
        The model's raw return value (outputs not broadcast).
    shape : tuple
        Broadcast shape of the block.
    """

    next_cont: list[np.ndarray]
    next_raw: list[np.ndarray]
    next_slot: np.ndarray
    cost: np.ndarray
    feasible: np.ndarray
    output: StageOutput
    shape: tuple


def read_only(array: np.ndarray, shape) -> np.ndarray:
    """``np.broadcast_to(array, shape)``, made directly when ``array`` is already full.

    A read-only view either way, so the compiled kernels see one array type, at a
    tenth of ``broadcast_to``'s cost where nothing is broadcast (which counts on
    the small blocks of line searches and forward steps).
    """
    if array.shape != shape:
        return np.broadcast_to(array, shape)
    view = array.view()
    view.flags.writeable = False
    return view


def _point_text(values: Mapping[str, np.ndarray], shape, index) -> str:
    parts = []
    for name, value in values.items():
        v = np.broadcast_to(np.asarray(value, dtype=float), shape)[index]
        parts.append(f"{name}={float(v):.6g}")
    return ", ".join(parts)


def evaluate_stage(
    space: StateSpace,
    model_k: Callable[[dict, dict], StageOutput],
    k: int,
    x: Mapping[str, np.ndarray],
    u: Mapping[str, np.ndarray],
    *,
    margin_tol: float = 0.0,
    label: str = "problem",
    compiled: bool = False,
) -> StageEval:
    """Evaluate the stage-``k`` model on a block and check what it returns.

    Parameters
    ----------
    space : StateSpace
        The state grid (for bounds and discrete values).
    model_k : callable
        ``model_k(x, u) -> StageOutput`` for stage ``k``.
    k : int
        Stage index (for messages).
    x, u : mapping of name -> numpy.ndarray
        States and controls, broadcastable together.
    margin_tol : float
        Margins ``>= -margin_tol`` count as satisfied.
    label : str
        Problem name for messages.
    compiled : bool
        Check the stage cost and the continuous landings by the compiled loops of
        :mod:`hevopt.dp.engine._kernels.checks` (numba needed; blocks of one or two
        axes): the same outputs bit for bit, a fraction of the numpy calls on a
        small block. A NaN where it matters still raises from the numpy checks.

    Returns
    -------
    StageEval

    Raises
    ------
    DPModelError
        NaN where it matters, a missing next state, or a discrete next state that
        is not a node.
    """
    inputs = (*x.values(), *u.values())
    # np.broadcast, at a fifth of broadcast_shapes' cost, takes at most 32 arrays (numpy 1.x)
    if len(inputs) <= 32:
        shape = np.broadcast(*inputs).shape
    else:
        shape = np.broadcast_shapes(*(np.shape(v) for v in inputs))
    with np.errstate(all="ignore"):
        out = model_k(dict(x), dict(u))
    if not isinstance(out, StageOutput):
        raise DPModelError(f"{label}: stage {k}: the model must return a StageOutput")
    missing = [n for n in space.names if n not in out.next_state]
    if missing:
        raise DPModelError(f"{label}: stage {k}: the model returned no next state for {missing}")
    checks = _Checks(label, k, x, u, shape)
    feasible = _margins_feasible(checks, out, margin_tol)
    cost = checks.full(out.cost, "stage cost")
    compiled = compiled and kernels.AVAILABLE and check_kernels.ENABLED
    if compiled and 1 <= len(shape) <= 2 and not space.discrete:
        checked = _compiled_checks(checks, space, out, feasible, cost)
        if checked is not None:
            return checked
    return _numpy_checks(checks, space, out, feasible, cost)


def _numpy_checks(checks, space: StateSpace, out: StageOutput, feasible, cost) -> StageEval:
    """The numpy checks of the stage cost and the landings (raise naming a NaN that matters)."""
    finite = np.isfinite(cost)
    all_finite = finite.all()
    if not all_finite:
        bad = np.isnan(cost) | (cost == -np.inf)
        if feasible is not None:
            bad &= feasible
        if bad.any():
            checks.fail("a NaN or -inf stage cost", bad)
    if feasible is None:
        feasible = finite  # no margin: the finite costs (a fresh array)
    elif not all_finite:
        feasible &= finite
    next_cont, next_raw, feasible = _next_continuous(checks, space, out, feasible)
    slot = _next_slot(checks, space, out, feasible)
    if not isinstance(feasible, np.ndarray):  # a 0-d block: comparisons give numpy scalars
        feasible = np.asarray(feasible)
    return StageEval(next_cont, next_raw, slot, cost, feasible, out, checks.shape)


def bellman_minimum(ev: StageEval, landing: np.ndarray, compiled: bool = False):
    """``(best, best_q)``: the first minimising control of each row of a block and its value.

    The Bellman sum is ``cost + landing`` where the pair is feasible and the
    landing finite, ``+inf`` elsewhere; ``best`` is ``np.argmin`` of each row.
    With ``compiled`` (numba, a block of two axes) one loop of
    :func:`hevopt.dp.engine._kernels.checks.row_minimum` gives the same numbers.
    """
    if compiled and kernels.AVAILABLE and check_kernels.ENABLED and len(ev.shape) == 2:
        shape = ev.shape
        # the checks give full arrays (no view needed) unless the block broadcast them
        cost, feasible = ev.cost, ev.feasible
        if cost.shape != shape or feasible.shape != shape or landing.shape != shape:
            cost, landing = read_only(cost, shape), read_only(landing, shape)
            feasible = read_only(feasible, shape)
        return check_kernels.row_minimum(cost, landing, feasible)
    ok = ev.feasible & np.isfinite(landing)
    q = np.where(ok, ev.cost + np.where(ok, landing, 0.0), np.inf)
    best = np.argmin(q, axis=1)
    return best, q[np.arange(q.shape[0]), best]


def _compiled_checks(checks, space: StateSpace, out: StageOutput, allowed, cost):
    """The checks of the cost and continuous landings compiled, or None for the numpy ones.

    None when a NaN (or ``-inf`` cost) matters: the numpy checks then raise naming it.
    """
    shape = checks.shape
    two = len(shape) == 2
    bounds = space.landing_bounds
    if len(bounds) == 1:  # one continuous state: one call
        name = space.continuous[0].name
        raw = checks.full(out.next_state[name], f"next {name!r}")
        if allowed is not None and not two:
            allowed = allowed[None]
        ok, feasible, clamped = check_kernels.one_state(
            cost if two else cost[None], allowed, raw if two else raw[None], bounds[0]
        )
        if not ok:
            return None
        if not two:
            feasible, clamped = feasible[0], clamped[0]
        slot = np.zeros(shape, dtype=np.intp)
        return StageEval([clamped], [raw], slot, cost, feasible, out, shape)
    flat = shape if two else (1, shape[0])
    feasible = np.empty(flat, dtype=bool)
    given = None if allowed is None else allowed.reshape(flat)
    if not check_kernels.cost_feasible(cost.reshape(flat), given, feasible):
        return None
    next_cont, next_raw = [], []
    for s, limits in zip(space.continuous, bounds, strict=True):
        raw = checks.full(out.next_state[s.name], f"next {s.name!r}")
        clamped = np.empty(flat)
        if not check_kernels.landings(raw.reshape(flat), limits, feasible, clamped):
            return None
        next_raw.append(raw)
        next_cont.append(clamped.reshape(shape))
    slot = np.zeros(shape, dtype=np.intp)
    return StageEval(next_cont, next_raw, slot, cost, feasible.reshape(shape), out, shape)


class _Checks:
    """What one block's checks report: the model's output that failed, where, and why."""

    def __init__(self, label: str, k: int, x, u, shape):
        self.label, self.k, self.x, self.u, self.shape = label, k, x, u, shape

    def fail(self, what: str, mask: np.ndarray):
        index = tuple(np.argwhere(mask)[0])
        x, u, shape = self.x, self.u, self.shape
        raise DPModelError(
            f"{self.label}: stage {self.k}: the model returned {what} at state "
            f"({_point_text(x, shape, index)}) and control ({_point_text(u, shape, index)})"
        )

    def full(self, value, what: str) -> np.ndarray:
        shape = self.shape
        try:
            return read_only(np.asarray(value, dtype=float), shape)
        except (ValueError, TypeError):
            got = np.shape(value) if not isinstance(value, str) else "a string"
            raise DPModelError(
                f"{self.label}: stage {self.k}: the model's {what} has shape {got}, which does "
                f"not broadcast to the shape {shape} of the states and controls: return one "
                "value per (state, control), as a scalar or an array of that shape"
            ) from None


def _margins_feasible(checks: _Checks, out: StageOutput, margin_tol: float):
    """The pairs whose margins hold and that the model does not mark infeasible, or None."""
    feasible = None  # a fresh boolean array from the first condition on (updated in place)
    for name, margin in out.margins.items():
        margin = checks.full(margin, f"margin {name!r}")
        nan = np.isnan(margin)
        if nan.any():
            checks.fail(f"NaN in margin {name!r}", nan)
        if feasible is None:
            feasible = margin >= -margin_tol
        else:
            feasible &= margin >= -margin_tol
    if out.infeasible is not None:
        allowed = ~np.broadcast_to(np.asarray(out.infeasible, dtype=bool), checks.shape)
        feasible = allowed if feasible is None else feasible & allowed
    return feasible


def _next_continuous(checks: _Checks, space: StateSpace, out: StageOutput, feasible):
    """``(next_cont, next_raw, feasible)``: landings clipped to the grids, and inside them."""
    next_cont, next_raw = [], []
    for s, (low, high, first, last) in zip(space.continuous, space.landing_bounds, strict=True):
        raw = checks.full(out.next_state[s.name], f"next {s.name!r}")
        nan = np.isnan(raw)
        if nan.any():
            bad = feasible & nan
            if bad.any():
                checks.fail(f"NaN as next {s.name!r}", bad)
        feasible &= (raw >= low) & (raw <= high)
        next_raw.append(raw)
        # clip as np.clip does (no NaN is left: infeasible landings are the first node)
        next_cont.append(np.minimum(np.maximum(np.where(feasible, raw, first), first), last))
    return next_cont, next_raw, feasible


def _next_slot(checks: _Checks, space: StateSpace, out: StageOutput, feasible) -> np.ndarray:
    """The flat index of the next discrete state (0 where infeasible); a node or an error."""
    if not space.discrete:
        return np.zeros(checks.shape, dtype=np.intp)
    index = []
    for position, s in enumerate(space.discrete):
        value = checks.full(out.next_state[s.name], f"next {s.name!r}")
        bad = feasible & np.isnan(value)
        if bad.any():
            checks.fail(f"NaN as next {s.name!r}", bad)
        i, is_node = space.match_discrete(position, value)
        bad = feasible & ~is_node
        if bad.any():
            where = tuple(np.argwhere(bad)[0])
            checks.fail(
                f"next {s.name!r} = {float(value[where])!r}, which is not one of its "
                f"values {s.values.tolist()} (discrete states are never interpolated)",
                bad,
            )
        index.append(np.where(feasible, i, 0))
    return np.ravel_multi_index(index, space.slot_shape)


@dataclass
class StageInfo:
    """Bookkeeping of one backward stage."""

    evaluations: int = 0
    bellman_points: int = 0
    boundary_fallbacks: int = 0
    refinement_calls: int = 0
    bridged_nodes: int = 0
