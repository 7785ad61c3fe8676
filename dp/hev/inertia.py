# SPDX-License-Identifier: MIT
"""The exact DP with the input-side inertia: stage tables per previous ratio.

With ``vehicle.inertia = "on"`` the shaft demand of stage ``k`` contains the
inertia torque ``J_in i0 / r_w ((i_k - i_k-1) / dt v + i_k a)``
(:func:`hevopt.model.powertrain.input_shaft_demand` with ``ratio_previous``), so
the stage's fuel, battery power, engine state and SOC-independent feasibility
depend on the previous ratio as well as on the control. The exact formulation's
state carries ``i_k-1`` as a node of the ratio grid (its slot ``p = (e_k-1,
i_k-1)``), so the model is evaluated exactly, once per (control, previous-ratio
node), and the recursion stays Bellman's:

* **tables per stage and previous ratio**: :meth:`InertiaStages.load_stage`
  evaluates stage ``k`` at every (previous ratio ``r``, control) pair through the
  model (``R x C`` values, ``R`` ratio nodes, ``C`` controls) when the backward
  pass reaches it and drops it after (a stage of the last one's speed and
  acceleration keeps its rows); the ``N x C x R`` tables are never stored.
  The forward pass evaluates only the row of the previous ratio it holds;
* **the separable penalty pass once per previous ratio**: the stage cost and the
  landing SOC depend on ``(u, r)``, so for each ``r`` the group minimum
  ``G_r(x, q) = min_{u: slot(u) = q} c_r(x, u)`` is computed over the controls
  feasible after ``r`` and the penalty pass gives the two slots ``(e, r)``,
  ``e = 0, 1`` (the event factor does not change the tables: the engine state of
  the previous stage does not enter the demand);
* **boundary lines per slot** (:class:`hevopt.dp.hev.limits.LimitedRecursion`):
  the landing depends on the slot's previous ratio, so each slot has its own
  lines, found from the candidates feasible after its ratio; the landings take
  the fast interior rule on the union of the lines (:class:`SlotLineCostToGo`).

The cost is ``R`` times the landings of the exact DP without the inertia
(:func:`inertia_cost`, in the solution's ``settings["inertia"]``). The Bellman
minimum of all previous ratios runs in one compiled pass
(:func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum`: no
``nodes x controls`` block, groups, blocks and single controls skipped where a
cost-to-go bound shows they cannot win, repeated controls of a standstill
dropped, the landings next to a line by the slots' general rule inside the
pass) and the lines of all previous ratios in one pass
(:func:`hevopt.dp.hev.inertia_share.slot_lines_all`, a few compiled preimages
per (previous ratio, next slot) group); both reproduce the three passes and
the line loop per previous ratio (``InertiaRecursion.fast = False``, the
reference) bit for bit. What the previous ratios share is computed once per
stage (:mod:`hevopt.dp.hev.inertia_share`): the bounds' tables, the candidates
by next slot in power order, and at standstill (no inertia torque) with alike
ratio factors the whole minimum, which one ratio computes for all.
Timings and counts: ``benchmarks/bench_inertia.py``. Not yet seconds: the serial
work around the parallel minimum (the model's rows, 4 ms a stage in numpy, the
slot lines, the bounds' tables) and blocks whose landings do not order by power.
Hard drivability limits combine (they forbid transitions in the penalty factors,
per stage for the jerk bound). ``basic`` and ``single`` refuse the inertia (no ``i_k-1``),
and so does the ``policy`` forward pass (it steps the model with interpolated,
off-grid ratios, whose previous ratio is no slot of the recursion).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hevopt.dp.engine.options import DPInfeasibleError
from hevopt.dp.hev._kernels import lines as hev_lines
from hevopt.dp.hev._kernels.inertia import member_floors, previous_ratio_minimum
from hevopt.dp.hev._kernels.inertia_lines import PreviousRows, slot_members
from hevopt.dp.hev.grid import HEVGrid, StageTables, all_hold
from hevopt.dp.hev.inertia_share import copy_first, rows_like_first, slot_lines_all
from hevopt.dp.hev.limits import LimitedRecursion
from hevopt.dp.hev.slot_lines import SlotLineCostToGo
from hevopt.dp.hev.stages import HEVStages
from hevopt.dp.tabled.recursion import PARALLEL_MIN_ELEMENTS
from hevopt.model.ems import EMSProblem
from hevopt.model.powertrain import (
    BATTERY_MARGINS,
    battery_step,
    input_shaft_demand,
    powertrain_stage,
    split_torques,
)

PARTS_PER_THREAD = 3  # parts of the previous ratios a thread in the compiled minimum
LARGE_STAGE_PAIRS = 4_000_000
"""A stage's (node, feasible control) pairs from which :data:`PARTS_PER_THREAD` and the
bounds' tables over the pool pay (reference grid: about 28 million; coarse: 1.5)."""

INERTIA_FORMULATIONS = ("exact",)
"""The DP formulations that model the input-side inertia (their state has ``i_k-1``)."""

ANY = -1
"""``InertiaStages.previous[k]`` when no previous ratio is selected (the union of rows)."""


def has_inertia(problem) -> bool:
    """Does the problem's vehicle carry the input-side inertia torque?"""
    return getattr(problem.vehicle, "inertia", "off") == "on"


def check_inertia_supported(problem, formulation: str, forward: str) -> None:
    """Refuse the inertia where the DP cannot model it (one line)."""
    if not has_inertia(problem):
        return
    if formulation not in INERTIA_FORMULATIONS:
        raise ValueError(
            f"DP {formulation}: vehicle inertia = 'on' needs the exact formulation, whose "
            "state carries the previous ratio the inertia torque depends on"
        )
    if forward != "value":
        raise ValueError(
            "DP exact with vehicle inertia = 'on': use forward='value' (the policy forward "
            "pass steps the model with off-grid ratios the recursion has no slot for)"
        )


def inertia_cost(n_stages: int, grid: HEVGrid, n_soc: int | None = None) -> dict:
    """Table memory and landing evaluations of the exact DP without and with the inertia.

    Parameters
    ----------
    n_stages : int
    grid : HEVGrid
    n_soc : int, optional
        SOC nodes (default: ``0.4 / soc_step + 1``, the default battery window).

    Returns
    -------
    dict
        ``tables_bytes`` and ``landings`` for ``"off"`` (fuel and power of every
        stage and control; one landing per node and control) and ``"on"`` (fuel
        and power of one stage at a time, per previous ratio and control; one
        landing per node, previous ratio and control), and ``work_ratio`` (on /
        off landings, the ratio nodes ``R``).
    """
    controls = grid.n_split * grid.n_ratio
    nodes = n_soc if n_soc is not None else int(round(0.4 / grid.soc_step)) + 1
    off_landings = n_stages * nodes * controls
    on_landings = off_landings * grid.n_ratio
    return {
        "off": {"tables_bytes": 2 * 8 * n_stages * controls, "landings": off_landings},
        "on": {"tables_bytes": 2 * 8 * grid.n_ratio * controls, "landings": on_landings},
        "work_ratio": on_landings / off_landings,
    }


@dataclass
class StageRows:
    """SOC-independent quantities of one stage per (previous ratio, control): ``(R', C)``."""

    fuel_g: np.ndarray
    power_W: np.ndarray
    engine_on: np.ndarray
    feasible: np.ndarray


def stage_rows(
    problem: EMSProblem, tables: StageTables, ratios: np.ndarray, k: int, previous: np.ndarray
) -> StageRows:
    """Evaluate stage ``k`` at every control after each previous ratio ``ratios[previous]``.

    The same quantities and margins as :func:`hevopt.dp.hev.grid.stage_tables`
    (every margin the model returns with its engine-on rule, except the
    SOC-dependent ones), with ``ratio_previous`` passed to the model.
    """
    vehicle, dt = problem.vehicle, problem.cycle.dt_s
    speed_mps, acceleration_mps2 = stage_key(problem, k)
    demand = input_shaft_demand(
        vehicle,
        speed_mps,
        acceleration_mps2,
        tables.ratio[None, :],
        ratio_previous=ratios[np.asarray(previous, np.intp)][:, None],
        dt_s=dt,
    )
    te, tm = split_torques(demand, tables.split[None, :])
    res = powertrain_stage(vehicle, demand, te, tm, problem.soc_initial, dt)
    shape = (np.size(previous), tables.split.size)
    per_node = set(BATTERY_MARGINS) | {m.name for m in res.margin_set().select(soc_dependent=True)}
    ok = np.ones(shape, dtype=bool)
    for name, margin in res.effective_margins().items():
        if name not in per_node:
            ok &= np.broadcast_to(margin >= 0, shape)
    fuel = np.broadcast_to(res.fuel_rate_gps * dt, shape).copy()
    power = np.broadcast_to(res.battery_power_W, shape).copy()
    if not (np.all(np.isfinite(fuel[ok])) and np.all(np.isfinite(power[ok]))):
        raise DPInfeasibleError(f"the model returned NaN or inf at stage {k}")
    on = np.broadcast_to(np.asarray(res.engine_on, dtype=bool), shape).copy()
    return StageRows(fuel, power, on, ok)


def stage_key(problem: EMSProblem, k: int) -> tuple[float, float]:
    """Stage ``k``'s own inputs, all :func:`stage_rows` reads of it: equal keys, equal rows."""
    cycle = problem.cycle
    return float(cycle.stage_mean_speed_mps[k]), float(cycle.stage_acceleration_mps2[k])


class _SelectedRows:
    """``table[k, cand]`` read from stage ``k``'s row of the selected previous ratio.

    :class:`InertiaStages` puts these in place of the ``N x C`` tables, so every
    hook of :class:`~hevopt.dp.hev.stages.HEVStages` (including its compiled fused
    pass) reads the inertia's values without a second copy of the hook.
    """

    def __init__(self, stages: InertiaStages, field: str):
        self._stages, self._field = stages, field

    def __getitem__(self, key):
        k, cand = key if isinstance(key, tuple) else (key, slice(None))
        return self._stages.row(int(k), self._field)[cand]


ROW_FIELDS = ("fuel_g", "power_W", "engine_on", "feasible", "slot")


class InertiaStages(HEVStages):
    """The exact formulation with the inertia: the hooks read stage ``k``'s row of ``previous[k]``.

    ``previous[k]`` is the previous-ratio node under which the hooks of stage
    ``k`` evaluate (``self.t.fuel_g[k, cand]`` and the other tables are
    :class:`_SelectedRows`). The backward pass sets it for each node in turn
    (:class:`InertiaRecursion`); the forward pass sets ``previous[0]`` with
    :meth:`begin_forward` and every later one through :meth:`previous_of` (the
    chosen control's ratio), which also holds when the pass steps back: stage
    ``k``'s entry is only rewritten by a new choice at ``k - 1``. With
    ``previous[k] == ANY`` the feasibility is the union over the loaded rows and
    the other tables are the model's without the ratio rate (``di/dt = 0``),
    which only the infeasibility message reads.
    """

    def __init__(self, problem: EMSProblem, grid: HEVGrid, formulation: str, tables):
        super().__init__(problem, grid, formulation, tables)
        self.common = {
            "fuel_g": tables.fuel_g,
            "power_W": tables.power_W,
            "engine_on": tables.engine_on,
            "feasible": tables.feasible,
            "slot": self.slot_of_control,
        }
        self.controls = tables  # split, ratio and ratio index of every flat control
        self.ratio_index = tables.ratio_index
        self.t = replace(tables, **{f: _SelectedRows(self, f) for f in ROW_FIELDS[:4]})
        self.slot_of_control = _SelectedRows(self, "slot")
        self.previous = np.full(self.n_stages + 1, ANY, dtype=np.intp)
        self._rows: dict[tuple[int, int], dict] = {}
        self._loaded: int | None = None
        self.arrays = None  # the loaded stage's (fuel, power, engine, feasible), (R, C)
        self._groups = None  # their slot_members, on first use
        self._last = None  # (stage_key, StageRows) of the last stage loaded

    def member_groups(self, pool=None, threads=1):
        """The loaded stage's candidates by next slot in power order (compiled, once;
        ``pool`` and ``threads`` as :func:`slot_members`'s)."""
        if self._groups is None:
            fuel, power, engine, feasible = self.arrays
            rows = PreviousRows(power, fuel, engine, feasible, self.ratio_index)
            self._groups = slot_members(rows, pool=pool, threads=threads)
        return self._groups

    def _store(self, k: int, previous: np.ndarray, rows=None) -> None:
        if rows is None:
            rows = stage_rows(self.problem, self.controls, self.ratios, k, previous)
        slot = rows.engine_on.astype(np.intp) * self.n_ratio + self.ratio_index[None, :]
        if np.size(previous) == self.n_ratio:
            if self.arrays is None or self.arrays[0] is not rows.fuel_g:
                self._groups = None  # new rows (the same rows keep their groups)
            self.arrays = rows.fuel_g, rows.power_W, rows.engine_on, rows.feasible
            self._last = stage_key(self.problem, k), rows
        for j, r in enumerate(previous):
            self._rows[k, int(r)] = {
                "fuel_g": rows.fuel_g[j],
                "power_W": rows.power_W[j],
                "engine_on": rows.engine_on[j],
                "feasible": rows.feasible[j],
                "slot": slot[j],
            }

    def load_stage(self, k: int) -> None:
        """Evaluate stage ``k`` after every previous ratio (backward), dropping the last stage."""
        if self._loaded is not None:
            for r in range(self.n_ratio):
                self._rows.pop((self._loaded, r), None)
        # a stage like the last one loaded (standstill, cruise: a fifth of UDDS) has its rows
        same = self._last is not None and self._last[0] == stage_key(self.problem, k)
        self._store(k, np.arange(self.n_ratio), self._last[1] if same else None)
        self._loaded = k

    def begin_forward(self, slot0: int) -> None:
        """Forget the backward rows and start the forward pass from slot ``slot0``."""
        self._rows.clear()
        self._loaded = None
        self.arrays = self._last = None
        self.previous[:] = ANY
        self.previous[0] = slot0 % self.n_ratio

    def row(self, k: int, field: str) -> np.ndarray:
        """Stage ``k``'s ``field`` per control after the selected previous ratio."""
        r = int(self.previous[k])
        if r != ANY:
            if (k, r) not in self._rows:  # forward pass: one row at a time
                self._store(k, np.array([r]))
            return self._rows[k, r][field]
        loaded = [v for (stage, _), v in self._rows.items() if stage == k]
        if field == "feasible" and loaded:
            return np.logical_or.reduce([v["feasible"] for v in loaded])
        return self.common[field][k]

    def preimage_powers(self, power, target):
        """:meth:`HEVStages.preimage` of given powers (the same operations): ``(start, ok)``."""
        cap = self.dt / (3600.0 * self.battery.capacity_Ah)
        start = np.array(target, dtype=float)
        for _ in range(hev_lines.PREIMAGE_ITERATIONS):
            start = target + battery_step(self.battery, start, power, self.dt).current_A * cap
        step = battery_step(self.battery, start, power, self.dt)
        return start, all_hold(step.current_margins(self.battery))

    def previous_of(self, k, control):
        self.previous[k + 1] = self.ratio_index[control]
        return super().previous_of(k, control)

    def advance(self, k, x, control):
        raise NotImplementedError("inertia DP: the policy forward pass is not supported")


class InertiaRecursion(LimitedRecursion):
    """The exact recursion with stage tables per previous ratio (module docstring).

    The per-slot boundary lines and the per-stage ratio factor are those of
    :class:`~hevopt.dp.hev.limits.LimitedRecursion`; this class evaluates the
    lines and the Bellman minimum once per previous-ratio node ``r``, on the
    controls feasible after ``r``, and keeps the two slots ``(e, r)`` of each.
    """

    fast = True  # the compiled pass over every previous ratio (False: the reference path)

    def __init__(self, stages: InertiaStages, **kwargs):
        super().__init__(stages, **kwargs)
        self.n_ratio = stages.n_ratio
        self.skipped_groups = 0  # (previous ratio, node) blocks of controls the bound skipped
        self.evaluated = 0  # (previous ratio, node, control) landings the compiled pass evaluated
        self.spared = 0  # (previous ratio, node, control) landings the per-member bound skipped
        self._few_preimages = None  # the lines' compiled search applies (on first use)

    def _line_ctg(self, values, lower, upper, value_lower, value_upper, policy=None):
        lines = np.full(self.n_slots, lower), np.full(self.n_slots, upper)
        ctg = SlotLineCostToGo(
            values, self.grid, *lines, value_lower, value_upper, self.stages.landing_tol, policy
        )
        ctg.compiled = self.compiled
        return ctg

    def _backward_stage(self, k: int) -> None:
        self.stages.load_stage(k)
        self.stages.previous[k] = ANY
        super()._backward_stage(k)

    def _each_previous(self, k: int, rows=None):
        """Yield ``(r, candidates after r, the two slots (e, r))`` per previous ratio.

        Every ratio node, or those of ``rows``; a ratio after which no control is
        feasible is skipped.
        """
        for r in range(self.n_ratio) if rows is None else rows:
            r = int(r)
            self.stages.previous[k] = r
            try:
                cand = self.stages.candidates(k)
            except DPInfeasibleError:
                continue
            yield r, cand, np.array([r, self.n_ratio + r])
        self.stages.previous[k] = ANY

    def _slot_lines(self, k: int, cand: np.ndarray):
        if self.fast and self.stages.arrays is not None:
            return self._slot_lines_all(k)
        lines = [np.full(self.n_slots, np.nan), np.full(self.n_slots, np.nan)]
        values = [np.full(self.n_slots, np.inf), np.full(self.n_slots, np.inf)]
        for _r, cand_r, slots in self._each_previous(k):
            lower, upper, value_lower, value_upper = super()._slot_lines(k, cand_r)
            for out, part in zip(
                lines + values, (lower, upper, value_lower, value_upper), strict=True
            ):
                out[slots] = part[slots]
        return lines[0], lines[1], values[0], values[1]

    def _slot_lines_all(self, k: int):
        """:meth:`LimitedRecursion._slot_lines` of every previous ratio at once
        (:func:`hevopt.dp.hev.inertia_share.slot_lines_all`)."""
        if self._few_preimages is None:
            stages = self.stages
            self._few_preimages = bool(
                self.compiled
                and stages.accelerator().compiled_steps()
                and hev_lines.applies(stages.battery, stages.grid)
            )
        pool = (self.pool, self.threads) if self.pool is not None else None
        return slot_lines_all(
            self.stages, self.maps[k + 1], self.penalty_matrix, self._few_preimages, pool
        )

    def _minimise(self, k: int, cand: np.ndarray, x: np.ndarray):
        """Bellman minimum at nodes ``x``: ``(value[slot, node], policy[slot, node])``.

        One compiled pass over every previous ratio where it applies
        (:func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum`, the same
        numbers as the three passes of :meth:`_minimise_rows`, the landings next to a
        line or an infinite node by the slots' general rule inside it); without
        numba or with battery tables, :meth:`_minimise_rows`.
        """
        fast = self._compiled_minimum(k, x) if self.fast else None
        if fast is None:
            return self._minimise_rows(k, x, np.arange(self.n_ratio))
        return fast

    def _compiled_minimum(self, k: int, x: np.ndarray):
        stages = self.stages
        if not (self.compiled and stages.accelerator().compiled_steps()) or stages.arrays is None:
            return None
        nxt = self.maps[k + 1]
        line = nxt.kernel_arguments()
        if line is None:
            return None
        n_slots = self.n_slots
        slot_lines = (
            nxt.grids[0],
            np.broadcast_to(nxt.lower, n_slots),
            np.broadcast_to(nxt.upper, n_slots),
            np.broadcast_to(nxt.value_lower, n_slots),
            np.broadcast_to(nxt.value_upper, n_slots),
        )
        fuel, power, engine, feasible = stages.arrays
        tables = power, fuel, engine, feasible, stages.ratio_index
        factors = self.penalty.factors
        # ratios with ratio 0's rows and factors (standstill) take its results
        same = rows_like_first(stages.arrays, factors[1])
        rows = np.flatnonzero(~same | (np.arange(self.n_ratio) == 0))
        parts = [rows]
        pairs = x.size * feasible[rows].sum()
        large = pairs >= LARGE_STAGE_PAIRS  # worth a few parts a thread and split tables
        if self.pool is not None and pairs >= 4 * PARALLEL_MIN_ELEMENTS:
            # interleaved (neighbouring ratios cost alike); on a large stage a few per
            # thread, which the pool hands out as threads come free (the parts' costs
            # still differ), on a small one the tasks' own cost would outweigh that
            n_parts = (PARTS_PER_THREAD if large else 1) * self.threads
            parts = [p for p in (rows[i::n_parts] for i in range(n_parts)) if p.size]

        # the bounds' data once for all parts (it is every previous ratio's)
        groups = stages.member_groups(self.pool, self.threads)
        pool = (self.pool, self.threads) if self.pool is not None and large else None
        shared = member_floors(stages.battery, x, tables, stages.dt, line, pool), groups

        def run(part):
            return previous_ratio_minimum(
                stages.battery, x, part, tables, factors, stages.dt, line, slot_lines, shared=shared
            )

        out = list(self.pool.map(run, parts)) if len(parts) > 1 else [run(rows)]
        self.skipped_groups += sum(o[2] for o in out)
        self.evaluated += sum(o[3] for o in out)
        self.spared += sum(o[4] for o in out)
        value, policy = out[0][:2]
        for part, (v, p, *_) in zip(parts[1:], out[1:], strict=True):
            slots = np.concatenate([part, part + self.n_ratio])
            value[slots], policy[slots] = v[slots], p[slots]
        copy_first(value, policy, same)
        return value, policy

    def _minimise_rows(self, k: int, x: np.ndarray, rows: np.ndarray):
        """The three passes per previous ratio ``r`` in ``rows`` (the reference path)."""
        value = np.full((self.n_slots, x.size), np.inf)
        policy = np.full((self.n_slots, x.size), -1, dtype=np.int32)
        event, ratio = self.penalty.factors
        nodes = np.arange(x.size)
        for r, cand_r, slots in self._each_previous(k, rows):
            cost, _ = self.stage_costs(k, cand_r, x)
            best, column = self.penalty.group_minimum(cost, self.stages.control_slot(k, cand_r))
            # the separable pass for the rows of r: ratio factor first, then the event
            # (the association of SeparablePenalty.minimise, so its values are reproduced)
            w = best.reshape(nodes.size, 2, self.n_ratio) + ratio[r][None, None, :]
            ratio_arg = np.argmin(w, axis=2)
            inner = np.take_along_axis(w, ratio_arg[:, :, None], axis=2)[:, :, 0]
            at = np.arange(nodes.size)
            for e, slot in enumerate(slots):
                total = inner + event[e][None, :]
                event_arg = np.argmin(total, axis=1)
                value[slot, nodes] = total[at, event_arg]
                q = event_arg * self.n_ratio + ratio_arg[at, event_arg]
                policy[slot, nodes] = cand_r[column[at, q]]
        return value, policy


def settings(problem: EMSProblem, grid: HEVGrid) -> dict:
    """What the solution's settings say about the inertia: the model and the cost estimate."""
    cost = inertia_cost(problem.cycle.n_stages, grid, grid.soc_nodes(problem).size)
    return {
        "model": "on: stage tables per previous-ratio node (hevopt.dp.hev.inertia)",
        "previous_ratio_nodes": grid.n_ratio,
        "cost": cost,
    }


def progress_label(grid: HEVGrid) -> str:
    """The backward progress bar's label, with the work factor the user pays."""
    return f"DP exact backward (inertia on: {grid.n_ratio} x the work)"
