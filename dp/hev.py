# SPDX-License-Identifier: MIT
"""The paper's HEV problem by dynamic programming: three formulations.

State: battery SOC on a regular grid. Controls: torque split factor ``u`` and
CVT ratio ``i`` on grids. All physics and every rule come from
:mod:`hevopt.model` (operating points, margins, the engine-on indicator, the
battery step and its current limits, the drivability penalty of
:mod:`hevopt.model.rules`); this module poses the problem to the DP engine as a
tabled problem (:class:`HEVStages`, hooks of :class:`hevopt.dp.tabled.TabledStages`),
and the engine's features do the rest: precomputation per stage and control,
DPM's boundary lines with hole bridging, the separable penalty pass and exact
Pareto pruning. The method is the paper's: dynamic programming with drivability
penalties for a CVT pre-transmission parallel HEV (Advances in Mechanical
Engineering, SAGE, 2019, doi:10.1177/1687814018824811).

Formulations (see ``docs/formulation.md``)
------------------------------------------
``basic``
    Fuel only (``alpha = beta = 0`` is forced). Exact Pareto pruning on the
    battery power (:mod:`hevopt.dp.pareto`): the landing SOC falls with the
    power, the charge-current limit and the landing under the upper boundary
    line bound the power from below, so whenever the next cost-to-go is
    non-increasing in SOC the search at a node is the Pareto front of
    (power, fuel) from that node's cut. ``pareto_pruning=False`` searches every
    control (a test checks both agree).
``single``
    The paper's single-state drivability DP *as far as its text shows*: state SOC
    only; the event and ratio-rate penalties of stage k are taken against the
    engine state and ratio stored in the optimal-control map of stage k+1 at the
    landing SOC (nearest node for the engine state, linear for the ratio). **This
    is an approximation of Bellman's recursion**: the penalty depends on a future
    decision that the recursion treats as fixed. The true cost of its answer is
    whatever the replay says.
``exact``
    State (SOC, previous engine state, previous ratio on the ratio grid). The
    chosen ratio is a grid node, so the previous-ratio state is never
    interpolated. The penalty ``alpha |de| + beta (di/dt)^2`` depends on
    (e_prev, i_prev, e_k, i_k) only and separates into an event and a ratio
    factor: the engine's separable penalty pass
    (:class:`hevopt.dp.penalty.SeparablePenalty`) minimises over the controls of
    each (e, i) group first and then over the groups, factor by factor.

Terminal constraint: DPM's boundary-line method (:mod:`hevopt.dp.boundary`). The
lowest and highest SOC from which the next stage's lines are reachable are the
exact preimages of the battery step (inverted by fixed-point iteration) for
each candidate control; holes the control grid leaves strictly between the
lines are bridged (the feasible SOC set of a stage is an interval).
"""

from __future__ import annotations

import os
import time

import numpy as np

from hevopt.dp import hev_limits, hev_report, hev_stage, kernels, tabled_kernels
from hevopt.dp.hev_grid import HEVGrid, StageTables, _all_hold, stage_tables
from hevopt.dp.options import DPInfeasibleError
from hevopt.dp.penalty import SeparablePenalty
from hevopt.dp.tabled import TabledRecursion, TabledStages
from hevopt.dp.tabled_forward import MAX_BACKTRACKS, policy_forward, value_forward
from hevopt.model import rules
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.model.feasibility import first_infeasible_stage
from hevopt.model.powertrain import (
    battery_power_for_current_W,
    battery_step,
    input_shaft_demand,
    powertrain_stage,
    split_torques,
)
from hevopt.model.validation import check_solver_supports
from hevopt.solution import Solution

__all__ = [
    "FORMULATIONS",
    "MAX_BACKTRACKS",
    "DPInfeasibleError",
    "HEVGrid",
    "HEVStages",
    "StageTables",
    "solve",
    "stage_tables",
]

FORMULATIONS = ("basic", "single", "exact")
LANDING_TOL = 1e-12  # SOC units: round-off allowance at the boundary lines


class HEVStages(TabledStages):
    """The HEV formulations as a tabled problem (the hooks of the DP engine).

    Parameters
    ----------
    problem : EMSProblem
    grid : HEVGrid
    formulation : {"basic", "single", "exact"}
    tables : StageTables
        From :func:`stage_tables`.
    """

    landing_tol = LANDING_TOL

    def __init__(self, problem: EMSProblem, grid: HEVGrid, formulation: str, tables: StageTables):
        self.problem, self.formulation, self.t = problem, formulation, tables
        self.battery = problem.vehicle.battery
        self.dt = problem.cycle.dt_s
        self.grid = grid.soc_nodes(problem)
        self.soc_step = grid.soc_step
        self.n_stages = problem.cycle.n_stages
        self.ratios = grid.ratios(problem)
        self.n_ratio = grid.n_ratio
        tol = problem.soc_tolerance
        self.terminal_interval = (problem.soc_target - tol, problem.soc_target + tol)
        self.slot_of_control = tables.engine_on.astype(np.intp) * self.n_ratio + tables.ratio_index
        alpha, beta = problem.alpha_g, problem.beta_g_s2
        if formulation == "exact":
            e = np.arange(2.0)
            event = rules.drivability_penalty_g(
                alpha, beta, rules.engine_event_size(e[:, None], e[None, :]), 0.0
            )
            # ratio factor beta (di/dt)^2, +inf beyond a hard rate limit (control restriction)
            self.penalty = SeparablePenalty([event, hev_limits.ratio_factor(problem, self.ratios)])
        self.map_engine = [None] * (self.n_stages + 1)  # single: next-stage maps
        self.map_ratio = [None] * (self.n_stages + 1)

    def _penalty(self, e_prev, i_prev, e_now, i_now):
        event = rules.engine_event_size(e_prev, e_now)
        rate = rules.ratio_rate_1ps(i_prev, i_now, self.dt)
        return rules.drivability_penalty_g(
            self.problem.alpha_g, self.problem.beta_g_s2, event, rate
        )

    def stage_label(self, k: int) -> str:
        return f"stage {k} (t = {self.problem.cycle.time_s[k]:g} s)"

    # -- tables and the battery step ----------------------------------------------------
    def candidates(self, k):
        cand = np.flatnonzero(self.t.feasible[k])
        if cand.size == 0:
            raise DPInfeasibleError(
                f"{self.stage_label(k)}: no (split, ratio) on the grid meets the engine, EM "
                "and CVT limits"
            )
        return cand

    def stage_cost(self, k, cand):
        return self.t.fuel_g[k, cand]

    def transition(self, k, cand, x):
        step = battery_step(self.battery, x, self.t.power_W[k, cand][None, :], self.dt)
        return step.soc_next, _all_hold(step.current_margins(self.battery))

    def preimage(self, k, cand, target):
        """Invert the battery step: ``s = target + I(s, P) dt / 3600 Q``.

        ``dI/ds`` is tiny, so four fixed-point iterations reach round-off.
        """
        power = self.t.power_W[k, cand]
        cap = self.dt / (3600.0 * self.battery.capacity_Ah)
        start = np.full(cand.size, target)
        for _ in range(hev_stage.PREIMAGE_ITERATIONS):
            start = target + battery_step(self.battery, start, power, self.dt).current_A * cap
        step = battery_step(self.battery, start, power, self.dt)
        return start, _all_hold(step.current_margins(self.battery))

    def line_extremes(self, k, cand, lower, upper):
        # both lines' preimages, extremes and ties in one compiled call
        if not self._compiled_steps():
            return None
        return hev_stage.line_extremes(self.battery, self.t.power_W[k], cand, lower, upper, self.dt)

    def _compiled_steps(self) -> bool:
        # numba, and no battery tables (their envelope margins stay in numpy)
        battery = self.battery
        return kernels.AVAILABLE and battery.ocv_table is None and battery.resistance_table is None

    def control_slot(self, k, cand):
        return self.slot_of_control[k, cand]

    def fused_costs(self, k, cand, x, next_ctg):
        """Battery step, current limits and landing in one compiled pass (same numbers).

        Applies with numba, without battery tables (their envelope margins stay in
        numpy), to the formulations without extra costs, on maps with common lines.
        """
        battery = self.battery
        if self.formulation == "single" or not kernels.AVAILABLE:
            return None
        if battery.ocv_table is not None or battery.resistance_table is not None:
            return None
        arguments = next_ctg.kernel_arguments()
        if arguments is None:
            return None
        cost, x_next, slow = tabled_kernels.battery_line_costs(
            x,
            battery.open_circuit_voltage_V(x),
            battery.internal_resistance_ohm(x),
            self.t.power_W[k, cand],
            self.t.fuel_g[k, cand],
            self.slot_of_control[k, cand].astype(np.int64),
            float(self.dt),
            float(battery.capacity_Ah),
            float(battery.current_max_A),
            float(battery.current_min_A),
            *arguments,
        )
        if slow.any():  # next to a line or an infinite node: the general rule
            rows, cols = np.nonzero(slow)
            slot = self.slot_of_control[k, cand[cols]]
            landing = next_ctg._landing_general(x_next[rows, cols], slot)
            cost[rows, cols] = self.t.fuel_g[k, cand[cols]] + landing
        return cost, x_next

    # -- basic: Pareto pruning on the battery power -------------------------------------
    def resource(self, k, cand):
        return self.t.power_W[k, cand] if self.formulation == "basic" else None

    def resource_threshold(self, k, x, upper):
        # the power at which the current reaches the larger of the charge limit and
        # the current that lands on the upper line (the two lower bounds on the power)
        battery = self.battery
        cap = self.dt / (3600.0 * battery.capacity_Ah)
        current = np.maximum(battery.current_min_A, (x - upper) / cap)
        power = battery_power_for_current_W(battery, x, current)
        # beyond V_oc / 2R no power draws that current: nothing qualifies
        reachable = current <= 0.5 * battery.open_circuit_voltage_V(x) / (
            battery.internal_resistance_ohm(x)
        )
        return np.where(reachable, power, np.inf)

    def pruned_minimum(self, k, cand, x, upper, next_ctg):
        # the basic stage in compiled passes (no battery tables, common lines)
        if self.formulation != "basic" or not self._compiled_steps():
            return None
        if next_ctg.kernel_arguments() is None:
            return None
        return hev_stage.pruned_minimum(
            self.battery, x, *self._rows(k), cand, self.dt, upper, next_ctg
        )

    def full_minimum(self, k, cand, x, next_ctg):
        # every candidate in compiled passes, where no extra cost applies
        if self.formulation == "single" or not self._compiled_steps():
            return None
        if next_ctg.kernel_arguments() is None:
            return None
        return hev_stage.full_minimum(self.battery, x, *self._rows(k), cand, self.dt, next_ctg)

    def _rows(self, k):
        # stage k's tables as the compiled passes read them (views, no copies)
        return self.t.power_W[k], self.t.fuel_g[k], self.slot_of_control[k]

    def resource_qualifies(self, k, x, resource, upper):
        step = battery_step(self.battery, x, resource, self.dt)
        charge = step.current_margins(self.battery)["battery_current_min"]
        return (charge >= 0) & (step.soc_next <= upper)

    # -- single: penalties against the next stage's stored control map ------------------
    def after_stage(self, k, policy, feasible):
        if self.formulation != "single":
            return
        safe = np.where(policy >= 0, policy, 0)
        e = self.t.engine_on[k, safe].astype(float)
        i = self.t.ratio[safe].astype(float)
        if feasible.any() and not feasible.all():
            idx = np.flatnonzero(feasible)
            nearest = idx[np.clip(np.searchsorted(idx, np.arange(feasible.size)), 0, idx.size - 1)]
            e, i = e[nearest], i[nearest]
        self.map_engine[k], self.map_ratio[k] = e, i

    def extra_cost(self, k, cand, x_next):
        if self.formulation != "single" or k + 1 >= self.n_stages:
            return 0.0
        e_map, i_map = self.map_engine[k + 1], self.map_ratio[k + 1]
        pos = np.clip((x_next - self.grid[0]) / self.soc_step, 0, self.grid.size - 1)
        e_next = e_map[np.rint(pos).astype(np.intp)]
        i_next = np.interp(x_next, self.grid, i_map)
        e = self.t.engine_on[k, cand][None, :]
        return self._penalty(e, self.t.ratio[cand][None, :], e_next, i_next)

    # -- forward pass -----------------------------------------------------------------------
    def forward_penalty(self, k, cand, previous):
        if self.formulation != "single":
            return 0.0
        e_prev, i_prev = previous
        return self._penalty(e_prev, i_prev, self.t.engine_on[k, cand], self.t.ratio[cand])

    def tie_distance(self, k, cand, previous):
        e_prev, i_prev = previous
        return np.abs(self.t.engine_on[k, cand] - e_prev) + np.abs(self.t.ratio[cand] - i_prev)

    def previous_of(self, k, control):
        return int(self.t.engine_on[k, control]), float(self.t.ratio[control])

    def control_values(self):
        return {"split": self.t.split, "ratio": self.t.ratio}

    def advance(self, k, x, control):
        cycle, vehicle = self.problem.cycle, self.problem.vehicle
        demand = input_shaft_demand(
            vehicle,
            cycle.stage_mean_speed_mps[k],
            cycle.stage_acceleration_mps2[k],
            control["ratio"],
        )
        te, tm = split_torques(demand, control["split"])
        res = powertrain_stage(vehicle, demand, te, tm, x, self.dt)
        slot = 0
        if self.penalty is not None:
            r = int(np.argmin(np.abs(self.ratios - control["ratio"])))
            slot = int(np.asarray(res.engine_on, dtype=bool)) * self.n_ratio + r
        return float(res.soc_next), slot

    def initial_slot(self) -> int:
        """Slot of the initial (engine state, ratio); the ratio must be a grid node."""
        if self.penalty is None:
            return 0
        i_prev = self.problem.ratio_previous
        r = int(np.argmin(np.abs(self.ratios - i_prev)))
        if abs(self.ratios[r] - i_prev) > 1e-9:
            raise ValueError(
                f"exact formulation: the initial ratio {i_prev} is not on the ratio grid"
            )
        return self.problem.engine_on_initial * self.n_ratio + r

    def first_unreachable_stage(self, maps, s0: float) -> int:
        """First stage whose feasible interval the initial SOC cannot reach."""
        low = high = s0
        cap = self.dt / (3600.0 * self.battery.capacity_Ah)
        for k, ctg in enumerate(maps):
            if high < ctg.lower[0] or low > ctg.upper[0]:
                return k
            if k < self.n_stages:
                ok = self.t.feasible[k]
                if not ok.any():
                    return k
                p = self.t.power_W[k, ok]
                i_max = battery_step(self.battery, low, p.max(), self.dt).current_A
                i_min = battery_step(self.battery, high, p.min(), self.dt).current_A
                low, high = low - i_max * cap, high - i_min * cap
        return len(maps) - 1


def _run(problem, formulation, grid, forward, progress, pareto_pruning, threads, timings):
    """Tables, backward and forward pass; returns ``(rec, ctg0, split, ratio, backtracks)``."""
    if threads is None:
        threads = min(os.cpu_count() or 1, 2)
    t0 = time.perf_counter()
    tables = stage_tables(problem, grid, threads=threads)
    timings["precompute"] = time.perf_counter() - t0
    from hevopt.dp import hev_inertia  # it subclasses HEVStages

    inertia = hev_inertia.has_inertia(problem)
    stages = (hev_inertia.InertiaStages if inertia else HEVStages)(
        problem, grid, formulation, tables
    )
    slot0 = stages.initial_slot()
    # limits: forbidden transitions, per stage for the jerk bound (dp/hev_limits.py);
    # inertia: tables per previous ratio, lines per slot (dp/hev_inertia.py)
    if inertia:
        recursion = hev_inertia.InertiaRecursion
    else:
        recursion = hev_limits.LimitedRecursion if problem.has_limits else TabledRecursion
    rec = recursion(stages, pruning=pareto_pruning, threads=threads, bridge_holes=True)
    t1 = time.perf_counter()
    label = hev_inertia.progress_label(grid) if inertia else f"DP {formulation} backward"
    rec.backward(progress, label)
    timings["backward"] = time.perf_counter() - t1
    s0 = problem.soc_initial
    ctg0 = float(rec.landing(0, np.array([s0]), np.array([slot0]))[0])
    if not np.isfinite(ctg0):
        first = stages.first_unreachable_stage(rec.maps, s0)
        b = rec.maps[0]
        raise DPInfeasibleError(
            f"the initial SOC {s0} cannot reach the terminal set: the feasible SOC "
            f"interval at stage {first} excludes every SOC reachable from it "
            f"(feasible at stage 0: [{b.lower[0]:.4f}, {b.upper[0]:.4f}])"
        )
    t2 = time.perf_counter()
    backtracks = 0
    if forward == "policy":
        controls = policy_forward(rec, s0, slot0)
        split, ratio = controls["split"], controls["ratio"]
    else:
        previous = (problem.engine_on_initial, problem.ratio_previous)
        if inertia:
            stages.begin_forward(slot0)
        chosen, backtracks = value_forward(rec, s0, slot0, previous)
        split, ratio = tables.split[chosen], tables.ratio[chosen]
    timings["forward"] = time.perf_counter() - t2
    return rec, ctg0, split, ratio, backtracks


def solve(
    problem: EMSProblem,
    formulation: str = "basic",
    grid: HEVGrid | None = None,
    *,
    forward: str = "value",
    progress: bool = True,
    store_cost_to_go: bool = False,
    pareto_pruning: bool = True,
    threads: int | None = None,
) -> Solution:
    """Solve the HEV problem by DP.

    Parameters
    ----------
    problem : EMSProblem
        ``basic`` ignores its weights (fuel only); the others use them. Hard
        drivability limits (``ratio_rate_limit_1ps``, ``jerk_limit_mps3``) need
        ``exact`` with ``forward="value"`` (a control restriction on the ratio
        transitions, :mod:`hevopt.dp.hev_limits`; the jerk as the sufficient,
        conservative per-stage bound); ``basic`` and ``single`` refuse them.
        With ``vehicle.inertia == "on"`` the exact formulation models the
        input-side inertia torque exactly, at about ``n_ratio`` times the work
        (stage tables per previous ratio, :mod:`hevopt.dp.hev_inertia`; the
        estimate is in ``settings["inertia"]``); ``basic``, ``single`` and the
        ``policy`` forward pass refuse it.
    formulation : {"basic", "single", "exact"}
    grid : HEVGrid, optional
        Defaults to the reference grid (SOC step 0.001, 41 splits, 41 ratios).
    forward : {"value", "policy"}
        ``value`` re-optimises every stage from the stored cost-to-go at the actual
        SOC (default); ``policy`` interpolates the stored control maps (the paper's
        signal map).
    progress : bool
        Show a progress bar on stderr.
    store_cost_to_go : bool
        Keep the cost-to-go tables in ``solution.diagnostics["cost_to_go"]``.
    pareto_pruning : bool
        Use the exact Pareto pruning of ``basic`` (see the module docstring);
        False searches every control at every node (for checking the pruning).
    threads : int, optional
        Threads for the large per-stage blocks (default: the number of CPUs, at
        most 2; results do not depend on it).

    Returns
    -------
    Solution
        ``solver="dp"``; ``cost`` is the true multi-criteria cost J of the
        replayed trajectory (whatever approximation the formulation used),
        ``cost_parts`` its ``fuel_g``/``events_g``/``ratio_rate_g``, ``metrics``
        the replay's figures plus ``cost_to_go_initial``. Status ``"solved"``,
        or ``"infeasible"`` with the stage named in ``message`` (no feasible
        solution on the grid, or a replay that violates a constraint).
    """
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    if forward not in ("value", "policy"):
        raise ValueError(f"forward must be 'value' or 'policy', got {forward!r}")
    from hevopt.dp import hev_inertia

    hev_inertia.check_inertia_supported(problem, formulation, forward)
    check_solver_supports(problem, f"DP {formulation}")
    hev_limits.check_limits_supported(problem, formulation, forward)
    grid = grid or HEVGrid()
    if formulation == "basic":
        problem = problem.with_weights(0.0, 0.0)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    settings = hev_report.settings(problem, formulation, forward, grid, pareto_pruning)
    if hev_inertia.has_inertia(problem):
        settings["inertia"] = hev_inertia.settings(problem, grid)
    try:
        rec, ctg0, split, ratio, backtracks = _run(
            problem, formulation, grid, forward, progress, pareto_pruning, threads, timings
        )
    except DPInfeasibleError as error:
        # the backward pass meets the latest stage that empties the feasible set; the
        # pre-check names the first stage no control can drive, if there is one
        found = first_infeasible_stage(problem)
        message = str(error) if found is None else f"{found['message']} ({error})"
        timings["total"] = time.perf_counter() - t0
        return Solution(
            solver="dp",
            success=False,
            status="infeasible",
            message=message,
            time_s=problem.cycle.time_s.copy(),
            timings_s=timings,
            settings=settings,
            diagnostics={} if found is None else {"first_infeasible_stage": found["stage"]},
        )
    replay = evaluate(problem, ratio, split=split, solver="dp", label=f"DP {formulation}")
    timings["total"] = time.perf_counter() - t0
    replay.timings_s = {**timings, "replay": replay.timings_s["replay"]}
    replay.settings = settings
    replay.metrics["cost_to_go_initial"] = ctg0
    replay.metrics["solve_time_s"] = timings["total"]
    replay.diagnostics = {
        **replay.diagnostics,
        **hev_report.diagnostics(rec, backtracks, store_cost_to_go),
    }
    replay.status = "solved" if replay.success else "infeasible"
    return replay
