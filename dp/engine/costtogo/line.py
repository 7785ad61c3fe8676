# SPDX-License-Identifier: MIT
"""DPM's boundary lines as a cost-to-go (``boundary="line"``, one continuous state).

The rule is described in :mod:`hevopt.dp.engine.costtogo` (``line`` and ``holes``).
"""

from __future__ import annotations

import math

import numpy as np

from hevopt.dp import interp, kernels
from hevopt.dp.engine._kernels import lines as line_kernels
from hevopt.dp.engine._kernels import policy as policy_kernels
from hevopt.dp.engine.costtogo.base import CostToGo
from hevopt.dp.engine.costtogo.cubic import catmull_rom
from hevopt.dp.engine.evaluation import read_only
from hevopt.dp.engine.grids import grid_steps

# smaller blocks stay in numpy, where the kernel's gain would be below its call overhead; the
# kernel wins from one landing on (measured: 18 us against 84 us for the one landing of a
# policy step on DPM's fishery, on a loaded machine)
KERNEL_MIN_LANDINGS = 1

#: The one-slot general rule of a boundary-line landing, compiled (numba) where
#: available, and the compile of its registry: for the compiled passes of other
#: packages that take the same rule (the HEV's inertia pass) instead of a copy.
general_one_slot_rule = line_kernels.general_one_slot_into
compile_line_rules = line_kernels.compile_kernels


class LineCostToGo(CostToGo):
    """Cost-to-go between DPM's boundary lines (``boundary="line"``, one continuous state).

    Parameters
    ----------
    values : numpy.ndarray
        ``values[slot, i]`` at the grid nodes.
    grid : numpy.ndarray
        The continuous grid.
    lower, upper : numpy.ndarray
        Boundary lines per slot (``nan`` where the slot's feasible set is empty).
    value_lower, value_upper : numpy.ndarray
        Cost-to-go on the lines.
    tol : float
        Absolute landing tolerance (state units).
    policy, policy_lower, policy_upper : numpy.ndarray of int, optional
        Policy map at the nodes and on the lines.
    """

    method = "line"
    compiled = True  # landings by the kernel of hevopt.dp.kernels where it applies

    def __init__(
        self,
        values,
        grid,
        lower,
        upper,
        value_lower,
        value_upper,
        tol: float,
        policy=None,
        *,
        policy_lower=None,
        policy_upper=None,
    ):
        super().__init__(values, [grid], policy)
        self.lower = lower
        self.upper = upper
        self.value_lower = value_lower
        self.value_upper = value_upper
        self.tol = float(tol)
        self.policy_lower = policy_lower
        self.policy_upper = policy_upper

    def landing(self, points, slot):
        y = np.asarray(points[0], dtype=float)
        # the regular rule's conditions are checked once per map (kernel_arguments)
        arguments = self.kernel_arguments() if y.ndim > 0 else None
        if arguments is not None:
            return self._landing_regular(y, slot, arguments)
        return self._landing_general(points[0], slot)

    def general_landing(self, y: np.ndarray, slot) -> np.ndarray:
        """Cost-to-go at the landings ``y`` by the general rule (any grid, lines per slot).

        The rule :meth:`landing` falls back on next to a line or an infinite node,
        without its regular-grid shortcut; ``slot`` is the slot of each landing.
        """
        return self._landing_general(y, slot)  # subclasses redefine the private rule

    def _landing_general(self, y, slot):
        compiled = self.compiled and kernels.AVAILABLE and np.ndim(y) == 1
        rule = self._general_rule() if compiled else None
        if rule is not None:
            # one slot on a regular grid: the same rule compiled (a few points per call)
            return line_kernels.general_one_slot(np.asarray(y, dtype=float), *rule)
        return interp.boundary_line_1d(
            self.values,
            self.grids[0],
            y,
            slot,
            lower=self.lower,
            upper=self.upper,
            value_lower=self.value_lower,
            value_upper=self.value_upper,
            tol=self.tol,
        )

    def _landing_regular(self, y, slot, arguments):
        """Index arithmetic on a regular grid when every slot has the same lines.

        Landings between two finite nodes strictly inside the lines are
        interpolated directly; the few next to a line or an infinite node go
        through :func:`hevopt.dp.interp.boundary_line_1d`. The result is that
        function's, except that a landing within :data:`~hevopt.dp.interp.SNAP`
        of a cell from a node is not snapped onto it: a difference below 1e-9 of
        the value step across the cell (snapping only matters next to an
        infinite node, and those landings take the general path).
        """
        flat, n, origin, inv_step, lower, upper, tol, first_in, last_in = arguments
        slot = np.asarray(slot, dtype=np.intp)
        big = y.ndim == 2 and y.size >= KERNEL_MIN_LANDINGS
        if self.compiled and kernels.AVAILABLE and big:
            return self._landing_compiled(y, slot, arguments)
        pos = (y - origin) * inv_step
        j = pos.astype(np.intp)
        np.minimum(np.maximum(j, 0, out=j), n - 2, out=j)  # np.clip, without its overhead
        t = pos - j
        base = j + slot * n if self.values.shape[0] > 1 else j
        va = flat.take(base)
        vb = flat.take(base + 1)
        with np.errstate(invalid="ignore"):
            out = va + t * (vb - va)
        # cells strictly inside the lines: first_in <= j and j + 1 <= last_in
        inside = (y >= lower - tol) & (y <= upper + tol)
        slow = inside & ((j < first_in) | (j >= last_in) | ~np.isfinite(out))
        out[~inside | slow] = np.inf
        if slow.any():
            out[slow] = self._landing_general(y[slow], read_only(slot, y.shape)[slow])
        return out

    def general_rule(self):
        """``(row, grid, rule)`` of the compiled one-slot general rule, or None.

        :func:`hevopt.dp.engine._kernels.lines.general_one_slot`'s arguments after
        ``y`` for a map of one slot with finite lines on a regular grid (None
        otherwise; computed once per map).
        """
        return self._general_rule()

    def _general_rule(self):
        """``(row, grid, rule)`` of the compiled ``general_one_slot``, or None.

        For one slot with finite lines on a regular grid (used with numba and the
        map's ``compiled`` switch on); the numbers of ``boundary_line_1d``'s
        one-slot path, formed as it forms them.
        """
        if "_general" not in self.__dict__:
            rule = None
            arguments = self.kernel_arguments()
            one = self.values.shape[0] == 1 and self.lower.size == 1
            if one and arguments is not None:
                grid = np.ascontiguousarray(self.grids[0], dtype=float)
                lo, hi = float(self.lower[0]), float(self.upper[0])
                fixed = (
                    arguments.origin,
                    arguments.inv_step,
                    lo,
                    hi,
                    float(self.value_lower[0]),
                    float(self.value_upper[0]),
                    self.tol,
                    int(np.searchsorted(grid, lo, side="right")) - 1,
                    int(np.searchsorted(grid, hi, side="left")),
                )
                rule = (np.ascontiguousarray(self.values[0], dtype=float), grid, fixed)
            self._general = rule
        return self._general

    def kernel_arguments(self):
        """The table and rule of the interior landings as the kernels take them, or None.

        A :class:`hevopt.dp.kernels.LineRule` when the regular rule applies
        (every slot has the same finite lines, a regular grid); None otherwise.
        """
        if "_kernel_arguments" not in self.__dict__:
            grid = self.grids[0]
            step, regular, _ = grid_steps(grid)
            lines = self.lower, self.upper
            common = lines[0].size == 1 or all(np.all(line == line[0]) for line in lines)
            lower, upper = float(lines[0][0]), float(lines[1][0])
            arguments = None
            if common and regular and math.isfinite(lower) and math.isfinite(upper):
                arguments = kernels.LineRule(
                    self.values.reshape(-1),
                    grid.size,
                    float(grid[0]),
                    1.0 / step,
                    lower,
                    upper,
                    self.tol,
                    int(np.searchsorted(grid, lower, side="left")),
                    int(np.searchsorted(grid, upper, side="right")) - 1,
                )
            self._kernel_arguments = arguments
        return self._kernel_arguments

    def _landing_compiled(self, y, slot, arguments):
        # the same rule by the kernel of hevopt.dp.kernels (one pass, no temporaries)
        out, slow = kernels.line_landing(
            y, read_only(slot.astype(np.int64, copy=False), y.shape), arguments
        )
        if slow.any():
            out[slow] = self._landing_general(y[slow], read_only(slot, y.shape)[slow])
        return out

    def smooth_landing(self, points, slot):
        linear = self.landing(points, slot)
        return self.cubic_on(points[0], slot, linear)

    def cubic_on(self, y, slot, linear):
        """:func:`.cubic.catmull_rom` from the linear landing ``linear`` at ``y``.

        The rule of :meth:`smooth_landing`; compiled on a regular grid of three
        nodes or more (:func:`hevopt.dp.engine._kernels.lines.cubic_points`, the same
        numbers), in numpy otherwise.
        """
        tables = self._cubic_tables() if self.compiled and kernels.AVAILABLE else None
        if tables is None:
            return catmull_rom(self.values, self.grids, [y], slot, self.usable_nodes(), linear)
        linear = np.asarray(linear, dtype=float)
        shape = linear.shape
        y = read_only(np.asarray(y, dtype=float), shape).reshape(-1)
        slot = read_only(np.asarray(slot, dtype=np.int64), shape).reshape(-1)
        out = line_kernels.cubic_points(y, slot, linear.reshape(-1), *tables)
        return out.reshape(shape)

    def _cubic_tables(self):
        # (values, usable, rule) of line_kernels.cubic_points, once per map (None: numpy)
        if "_cubic" not in self.__dict__:
            grid = self.grids[0]
            tables = None
            step, regular, _ = grid_steps(grid)
            if grid.size >= 3 and regular:
                usable = self.usable_nodes().reshape(-1)  # finite and between the lines
                multi = self.values.shape[0] > 1
                rule = (int(grid.size), float(grid[0]), float(1.0 / step), multi)
                tables = (np.ascontiguousarray(self.values, dtype=float).reshape(-1), usable, rule)
            self._cubic = tables
        return self._cubic

    def _smooth_valid(self):
        # nodes between the lines: a cell that a line cuts keeps the line rule
        grid = self.grids[0][None, :]
        slack = 1e-9 * grid_steps(self.grids[0])[2]  # a line on a node keeps it
        with np.errstate(invalid="ignore"):
            inside = (grid >= self.lower[:, None] - slack) & (grid <= self.upper[:, None] + slack)
        return inside.reshape(self.values.shape) & np.isfinite(self.values)

    def control(self, points, slot, control_values, nearest=frozenset()):
        one = np.ndim(points[0]) == 0 and np.ndim(slot) == 0
        if self.compiled and kernels.AVAILABLE and policy_kernels.ENABLED and one:
            found = self._control_compiled(float(points[0]), int(slot), control_values, nearest)
            if found is not None:
                return found
        tables = self._policy_tables(control_values)
        valid = np.isfinite(self.values) & (self.policy >= 0)
        slot = np.asarray(slot, dtype=np.intp)
        partners = interp.boundary_line_weights_1d(
            valid, self.grids[0], points[0], slot, self.lower, self.upper
        )
        result = {}
        for name, table in tables.items():
            grid_values = np.asarray(control_values[name])
            on_line = {
                1: _policy_value(grid_values, self.policy_lower),
                2: _policy_value(grid_values, self.policy_upper),
            }
            parts = []
            for kind, index, weight in partners:
                value = table[slot, index]
                value = np.where(kind == 1, on_line[1][slot], value)
                value = np.where(kind == 2, on_line[2][slot], value)
                parts.append((np.where(weight > 0.0, value, 0.0), weight))
            (va, wa), (vb, wb) = parts
            if name in nearest:
                value = np.where(wa >= wb, va, vb)
            else:
                value = wa * va + wb * vb
            result[name] = np.where(wa + wb > 0.0, value, np.nan)
        return result

    def _control_compiled(self, y, slot, control_values, nearest):
        """:meth:`control` at one state by :func:`.._kernels.policy.line_control`, or None."""
        lines = (self.lower, self.upper, self.policy_lower, self.policy_upper)
        if self.policy is None or any(v is None for v in lines[2:]):
            return None  # the numpy rule says what is missing
        names = list(control_values)
        table = np.array([np.asarray(control_values[n], dtype=float) for n in names])
        near = np.array([n in nearest for n in names], dtype=bool)
        n_slots = self.values.shape[0]
        maps = (self.values.reshape(n_slots, -1), self.policy.reshape(n_slots, -1))
        grid = np.asarray(self.grids[0], dtype=float)
        out = policy_kernels.line_control(y, slot, maps, lines, grid, (table, near))
        if out is None:
            return None
        return {name: np.asarray(out[k]) for k, name in enumerate(names)}


def _policy_value(grid_values: np.ndarray, policy) -> np.ndarray:
    policy = np.asarray(policy)
    return np.where(policy >= 0, grid_values[np.where(policy >= 0, policy, 0)], np.nan)


def bridge_holes(
    values: np.ndarray,
    grid: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    value_lower: np.ndarray,
    value_upper: np.ndarray,
) -> tuple[np.ndarray, int]:
    """Fill the infinite nodes strictly between the boundary lines of each slot.

    The rule and its justification are in the module docstring (``holes``). A
    hole takes the linear interpolation between the nearest finite points of its
    slot, the line points (with their cost-to-go) included.

    Parameters
    ----------
    values : numpy.ndarray
        ``values[slot, i]`` at the grid nodes (not modified).
    grid : numpy.ndarray
        The continuous grid.
    lower, upper : numpy.ndarray
        Boundary lines per slot (``nan`` for an empty slot).
    value_lower, value_upper : numpy.ndarray
        The cost-to-go on the lines per slot.

    Returns
    -------
    values : numpy.ndarray
        A copy with the holes filled (the input itself when there is none).
    count : int
        Number of (slot, node) holes filled.
    """
    with np.errstate(invalid="ignore"):
        inside = (grid[None, :] > lower[:, None]) & (grid[None, :] < upper[:, None])
    holes = inside & ~np.isfinite(values)
    if not holes.any():
        return values, 0
    values = values.copy()
    for q in np.flatnonzero(holes.any(axis=1)):
        finite = np.isfinite(values[q]) & inside[q]
        xs = np.concatenate([[lower[q]], grid[finite], [upper[q]]])
        ys = np.concatenate([[value_lower[q]], values[q, finite], [value_upper[q]]])
        ok = np.isfinite(ys)
        if ok.any():
            values[q, holes[q]] = np.interp(grid[holes[q]], xs[ok], ys[ok])
    return values, int(holes.sum())
