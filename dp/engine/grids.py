# SPDX-License-Identifier: MIT
"""State and control grids of the generic DP engine."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property

import numpy as np

from hevopt.problem import Problem

# (grid, steps) by id of a read-only grid: every stage's map shares the state grid, so its
# steps are measured once, not per stage (the grid is kept so that its id stays unique;
# read-only, it cannot change under the entry: the problem API freezes its grids)
_STEPS: dict[int, tuple] = {}


def grid_steps(grid: np.ndarray) -> tuple[float, bool, float]:
    """``(mean_step, regular, min_step)`` of a grid of two nodes or more.

    ``regular``: every step within 1e-12 of the mean step (relative), the
    condition of the engine's index-arithmetic interpolation and of its cubic.
    """
    known = _STEPS.get(id(grid))
    if known is not None and known[0] is grid:
        return known[1]
    diff = np.diff(grid)
    step = (grid[-1] - grid[0]) / (grid.size - 1)
    steps = (step, bool(np.all(np.abs(diff - step) <= 1e-12 * step)), float(np.min(diff)))
    if not grid.flags.writeable:
        if len(_STEPS) > 64:
            _STEPS.clear()  # grids of finished solves
        _STEPS[id(grid)] = (grid, steps)
    return steps


class StateSpace:
    """The state grid of a problem: continuous grids and discrete slots.

    Flat node index ``n = slot * n_cont + c`` with ``c`` the C-order index over the
    continuous grids and ``slot`` the C-order index over the discrete values.
    """

    def __init__(self, problem: Problem):
        self.names = [s.name for s in problem.states]
        self.continuous = problem.continuous_states
        self.discrete = problem.discrete_states
        self.grids = [s.grid for s in self.continuous]
        self.cont_shape = tuple(g.size for g in self.grids)
        self.slot_shape = tuple(s.values.size for s in self.discrete)
        self.n_cont = int(np.prod(self.cont_shape, dtype=np.int64)) if self.grids else 1
        self.n_slots = int(np.prod(self.slot_shape, dtype=np.int64)) if self.discrete else 1
        self.n_nodes = self.n_cont * self.n_slots
        self.table_shape = (self.n_slots, *self.cont_shape)
        self.steps = [float(np.min(np.diff(g))) for g in self.grids]
        self.largest_steps = [float(np.max(np.diff(g))) for g in self.grids]
        self._sorted = []
        for s in self.discrete:
            order = np.argsort(s.values, kind="stable")
            self._sorted.append((order, s.values[order]))

    @cached_property
    def landing_bounds(self) -> tuple[tuple[float, float, float, float], ...]:
        """``(first - slack, last + slack, first, last)`` of each continuous grid.

        A landing within ``slack`` (1e-9 of the grid's least step: round-off) beyond
        a grid end lands on it; Python floats, so that a grid end near the float
        maximum overflows to inf without a warning.
        """
        bounds = []
        for grid, step in zip(self.grids, self.steps, strict=True):
            slack = float(1e-9 * step)
            first, last = float(grid[0]), float(grid[-1])
            bounds.append((first - slack, last + slack, first, last))
        return tuple(bounds)

    def slot_values(self, slot) -> dict[str, np.ndarray]:
        """Discrete state values of the given slots."""
        slot = np.asarray(slot, dtype=np.intp)
        if not self.discrete:
            return {}
        index = np.unravel_index(slot, self.slot_shape)
        return {s.name: s.values[i] for s, i in zip(self.discrete, index, strict=True)}

    def node_values(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """State values at flat node indices ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        slot, cont = np.divmod(rows, self.n_cont)
        values = self.slot_values(slot)
        if self.grids:
            index = np.unravel_index(cont, self.cont_shape)
            for s, i in zip(self.continuous, index, strict=True):
                values[s.name] = s.grid[i]
        return {n: values[n] for n in self.names}  # problem order, for messages

    def slot_of(self, discrete_values: Mapping[str, float]) -> int:
        """Slot of given discrete state values (which must be nodes)."""
        index = []
        for s in self.discrete:
            value = float(discrete_values[s.name])
            match = np.flatnonzero(np.abs(s.values - value) <= 1e-9 * (1.0 + abs(value)))
            if match.size == 0:
                raise ValueError(
                    f"discrete state {s.name!r}: {value!r} is not one of {s.values.tolist()}"
                )
            index.append(int(match[0]))
        return int(np.ravel_multi_index(index, self.slot_shape)) if index else 0

    def match_discrete(self, position: int, value: np.ndarray):
        """Index of each ``value`` among the values of discrete state ``position``.

        Returns ``(index, is_node)``; ``index`` is meaningless where ``is_node`` is False.
        """
        order, ordered = self._sorted[position]
        pos = np.clip(np.searchsorted(ordered, value), 0, ordered.size - 1)
        below = np.clip(pos - 1, 0, ordered.size - 1)
        with np.errstate(invalid="ignore"):
            pick_below = np.abs(ordered[below] - value) < np.abs(ordered[pos] - value)
        pos = np.where(pick_below, below, pos)
        with np.errstate(invalid="ignore"):
            is_node = np.abs(ordered[pos] - value) <= 1e-9 * (1.0 + np.abs(ordered[pos]))
        return order[pos], is_node

    def to_state_order(self, table: np.ndarray) -> np.ndarray:
        """Reshape ``table[..., slot, i_1..i_m]`` to ``[..., <states in problem order>]``."""
        lead = table.shape[: table.ndim - 1 - len(self.cont_shape)]
        full = table.reshape(*lead, *self.slot_shape, *self.cont_shape)
        internal = [s.name for s in self.discrete] + [s.name for s in self.continuous]
        axes = list(range(len(lead))) + [len(lead) + internal.index(n) for n in self.names]
        return np.transpose(full, axes)


class ControlGrid:
    """The full tensor grid of the controls, flattened in C order."""

    def __init__(self, problem: Problem):
        self.names = [c.name for c in problem.controls]
        self.grids = [c.grid for c in problem.controls]
        self.shape = tuple(g.size for g in self.grids)
        self.size = int(np.prod(self.shape, dtype=np.int64)) if self.grids else 1
        mesh = np.meshgrid(*self.grids, indexing="ij")
        self.flat = {n: m.ravel() for n, m in zip(self.names, mesh, strict=True)}

    def row(self) -> dict[str, np.ndarray]:
        """The control grid as arrays of shape ``(1, size)``."""
        return {n: v[None, :] for n, v in self.flat.items()}

    def at(self, index) -> dict[str, np.ndarray]:
        """Control values at flat indices."""
        return {n: v[index] for n, v in self.flat.items()}


def control_points(problem: Problem) -> dict[str, np.ndarray]:
    """The flattened control grid the engine passes to the model, shape ``(1, n_controls)``.

    Use it to precompute control-dependent quantities in a ``stage_model`` hook.
    """
    return ControlGrid(problem).row()
