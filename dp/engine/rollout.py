# SPDX-License-Identifier: MIT
"""The forward pass of the generic engine and the :class:`~hevopt.solution.Solution`."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from hevopt.dp import interp
from hevopt.dp.engine.costtogo import LevelSetCostToGo, TerminalLevelSet
from hevopt.dp.engine.evaluation import bellman_minimum
from hevopt.dp.engine.forward_refine import forward_evaluate, refine_controls, refine_points
from hevopt.dp.engine.options import DPModelError
from hevopt.dp.engine.recursion import BackwardResult
from hevopt.dp.engine.refine import refine
from hevopt.dp.engine.result import (
    feasible_set_summary,
    infeasible_message,
    solver_settings,
    state_text,
    stored_maps,
    terminal_tolerances,
)
from hevopt.dp.engine.reuse import default_stage_model
from hevopt.dp.engine.stage import forward_landing
from hevopt.progress import Progress
from hevopt.solution import Solution


class _Rollout:
    """State of the forward pass: the trajectory recorded so far."""

    def __init__(self, result: BackwardResult):
        problem, controls = result.problem, result.controls
        n = int(problem.n_stages)
        self.nodes = {s.name: np.full(n + 1, np.nan) for s in problem.states}
        self.stages: dict[str, np.ndarray] = {c: np.full(n, np.nan) for c in controls.names}
        self.stages["stage_cost"] = np.full(n, np.nan)
        self.path_violations: list[int] = []
        self.policy_fallbacks: list[int] = []
        self.n = n

    def record_state(self, k: int, state: Mapping[str, float]) -> None:
        for name, value in state.items():
            self.nodes[name][k] = value

    def record_stage(self, k: int, u: Mapping[str, float], ev, index) -> None:
        for name, value in u.items():
            self.stages[name][k] = value
        self.stages["stage_cost"][k] = float(ev.cost[index])
        for name, value in ev.output.outputs.items():
            if name not in self.stages:
                self.stages[name] = np.full(self.n, np.nan)
            self.stages[name][k] = float(
                np.broadcast_to(np.asarray(value, dtype=float), ev.shape)[index]
            )


def _state_dict(space, xc, slot) -> dict[str, float]:
    state = {s.name: v for s, v in zip(space.continuous, xc, strict=True)}
    state.update({name: float(v) for name, v in space.slot_values(slot).items()})
    return state


def _value_step(result: BackwardResult, k: int, model_k, x, state):
    """Re-optimise stage ``k`` at the actual state: ``(ev, index, u)`` or a failure text."""
    options, controls = result.options, result.controls
    ev = forward_evaluate(result, model_k, k, x, controls.row())
    cubic = options.interpolation == "cubic"
    landing = forward_landing(result.maps[k + 1], ev, cubic, options.compiled)
    best, best_q = bellman_minimum(ev, landing, options.compiled)
    j, q_j = int(best[0]), float(best_q[0])
    if not np.isfinite(q_j):
        return (
            f"no control at stage {k} lands in the feasible set of "
            f"stage {k + 1} from state ({state_text(state)})"
        )
    u = {name: float(v[j]) for name, v in controls.flat.items()}
    if options.refine_controls > 0:
        better = refine_controls(result, k, model_k, x, u, q_j, options.refine_controls)
        if better is not None:
            return better
    return ev, (0, j), u


def _policy_step(result: BackwardResult, k: int, model_k, x, state, xc, slot, rollout):
    """Interpolate the stored policy map at the actual state: ``(ev, index, u)`` or a failure."""
    options, controls = result.options, result.controls
    points = [np.array(v) for v in xc]
    nearest = frozenset(options.nearest_controls)
    u_map = result.maps[k].control(points, np.array(slot), controls.flat, nearest)
    if any(not np.isfinite(v) for v in u_map.values()):
        return f"the policy map of stage {k} has no feasible node near state ({state_text(state)})"
    u = {
        name: float(np.clip(u_map[name], g[0], g[-1]))
        for name, g in zip(controls.names, controls.grids, strict=True)
    }
    u_block = {name: np.full((1, 1), v) for name, v in u.items()}
    ev = forward_evaluate(result, model_k, k, x, u_block)
    index = (0, 0)
    landing = forward_landing(result.maps[k + 1], ev, False, options.compiled)
    if not (ev.feasible[index] and np.isfinite(landing[index])) or _next_to_a_miss(
        result.maps[k], points, slot
    ):
        # an interpolated control can leave the feasible set between two nodes whose
        # controls are feasible (near an edge, or as the terminal set closes): this stage
        # is re-optimised on the stored cost-to-go instead, as forward="value" does
        step = _value_step(result, k, model_k, x, state)
        if not isinstance(step, str):
            rollout.policy_fallbacks.append(k)
            return step
    if not ev.feasible[index]:
        rollout.path_violations.append(k)
        if any(np.isnan(v[index]) for v in ev.next_raw):
            return (
                f"the interpolated control at stage {k} is infeasible "
                "and the model gives no next state"
            )
    return ev, index, u


def _next_to_a_miss(ctg, points, slot) -> bool:
    """Level set: does the state's cell have a corner outside the level set?

    There the policy map holds the nearest miss's control (the one that minimises
    the level set, not the cost) and its interpolation is neither: on DPM's two-state
    problem, whose optimum rides the edge of the feasible set, the interpolated
    controls left it (8.6e-3 above the optimum, ending 0.004 outside the box).
    """
    if not isinstance(ctg, LevelSetCostToGo) or isinstance(ctg, TerminalLevelSet):
        return False
    outside = np.where(np.isfinite(ctg.level), (ctg.level > ctg.tol).astype(float), 1.0)
    share = interp.multilinear(outside, ctg.grids, points, np.array(slot))
    return bool(share > 0)


def _roll_out(result: BackwardResult, xc, slot, rollout: _Rollout):
    """Run the forward pass; returns the final state, or a ``(stage, text)`` failure."""
    problem, options, space = result.problem, result.options, result.space
    stage_model = result.stage_model or default_stage_model(problem)
    with Progress(rollout.n, f"DP forward ({problem.name})", enabled=options.progress) as bar:
        for k in range(rollout.n):
            state = _state_dict(space, xc, slot)
            rollout.record_state(k, state)
            x = {name: np.full((1, 1), value) for name, value in state.items()}
            if options.forward == "value":
                step = _value_step(result, k, stage_model(k), x, state)
            else:
                step = _policy_step(result, k, stage_model(k), x, state, xc, slot, rollout)
            if isinstance(step, str):
                return None, (k, step)
            ev, index, u = step
            rollout.record_stage(k, u, ev, index)
            xc = [float(v[index]) for v in ev.next_cont]
            slot = int(ev.next_slot[index])
            bar.update()
    state = _state_dict(space, xc, slot)
    rollout.record_state(rollout.n, state)
    return state, None


def _initial_point(result: BackwardResult):
    """Initial state (checked against the grids), its slot and continuous coordinates."""
    problem, space = result.problem, result.space
    x0 = {s.name: float(problem.initial_state[s.name]) for s in problem.states}
    for s, grid in zip(space.continuous, space.grids, strict=True):
        with np.errstate(over="ignore"):  # a grid end near the float max: the bound is inf
            low, high = grid[0] - 1e-9 * space.steps[0], grid[-1] + 1e-9 * space.steps[0]
        if not low <= x0[s.name] <= high:
            raise ValueError(
                f"{problem.name}: initial {s.name} = {x0[s.name]!r} is outside its grid "
                f"[{grid[0]!r}, {grid[-1]!r}]"
            )
    slot = space.slot_of(x0)
    xc = [min(max(x0[s.name], s.grid[0]), s.grid[-1]) for s in space.continuous]
    return x0, slot, xc


def _diagnostics(result: BackwardResult) -> dict[str, Any]:
    space = result.space
    summary = feasible_set_summary(result)
    diagnostics: dict[str, Any] = {
        "feasible_set": summary,
        "boundary_fallbacks": int(result.boundary_fallbacks),
        "bridged_nodes": int(result.bridged_nodes),
        "model_evaluations": int(result.evaluations),
        "bellman_points": int(result.bellman_points),
        "reused_stages": int(result.reused_stages),
        # which path the backward stages took (hevopt.dp.engine.runs)
        "backward_loop": {
            "compiled_runs": int(result.compiled_runs),
            "compiled_stages": int(result.compiled_stages),
            "per_stage": int(result.problem.n_stages) - int(result.compiled_stages),
        },
        "stored_maps_bytes": int(sum(m.nbytes() for m in result.maps)),
    }
    if result.method == "line":
        name = space.continuous[0].name
        diagnostics["boundary_lines"] = {
            f"{name}_lower": summary[f"{name}_min"],
            f"{name}_upper": summary[f"{name}_max"],
        }
    if result.options.store_cost_to_go:
        diagnostics.update(stored_maps(result))
    return diagnostics


def _outcome(result: BackwardResult, state, rollout: _Rollout, tolerances, metrics):
    """Cost, cost parts, success, status and message of a completed rollout."""
    problem, options = result.problem, result.options
    terminal = _terminal_cost(problem, state)
    stage_total = float(np.sum(rollout.stages["stage_cost"]))
    cost = stage_total + terminal
    parts = {"stage": stage_total, "terminal": terminal}
    for name in options.cost_parts:
        if name not in rollout.stages:
            raise ValueError(f"{problem.name}: cost_parts names unknown model output {name!r}")
        parts[name] = float(np.sum(rollout.stages[name]))
    box = problem.terminal_box or {}
    errors = {}
    for s in problem.states:
        low, high = box.get(s.name, (-np.inf, np.inf))
        value = state[s.name]
        errors[s.name] = float(max(low - value, value - high, 0.0))
        metrics[f"final_state_error_{s.name}"] = errors[s.name]
    metrics["rollout_cost"] = cost
    metrics["self_consistency_gap"] = cost - metrics["cost_to_go_initial"]
    violated = [name for name, e in errors.items() if e > tolerances[name]]
    if rollout.path_violations:
        first = rollout.path_violations[0]
        return (
            cost,
            parts,
            False,
            (
                f"path_violation: the interpolated policy violates the model's constraints at "
                f"{len(rollout.path_violations)} stage(s), first at stage {first}"
            ),
        )
    if violated:
        return (
            cost,
            parts,
            False,
            "terminal_violation: final state outside the terminal box: "
            + (
                ", ".join(
                    f"{name} off by {errors[name]:.3g} (tolerance {tolerances[name]:.3g})"
                    for name in violated
                )
            ),
        )
    return (
        cost,
        parts,
        True,
        (
            f"solved: rollout cost {cost:.6g}, cost-to-go at the initial state "
            f"{metrics['cost_to_go_initial']:.6g} "
            f"({result.method} boundary, {options.forward} forward)"
        ),
    )


def _terminal_cost(problem, state) -> float:
    if problem.terminal_cost is None:
        return 0.0
    with np.errstate(all="ignore"):
        return float(problem.terminal_cost({k: np.asarray(v) for k, v in state.items()}))


def _tail_cost(result: BackwardResult, rollout: _Rollout, tolerances):
    """``tail_cost(k0, state)``: the coarse rollout's cost from stage ``k0`` (inf if unusable)."""
    box = result.problem.terminal_box or {}

    def tail_cost(k0: int, state) -> float:
        if state is None or any(k >= k0 for k in rollout.path_violations):
            return math.inf
        for name, (low, high) in box.items():
            if max(low - state[name], state[name] - high) > tolerances[name]:
                return math.inf
        stage = float(np.sum(rollout.stages["stage_cost"][k0:]))
        return stage + _terminal_cost(result.problem, state)

    return tail_cost


def forward(result: BackwardResult) -> Solution:
    """Forward pass from the initial state; returns the :class:`~hevopt.solution.Solution`.

    ``forward="auto"`` runs the value and (with boundary lines) the policy
    rollout and returns the better (see :class:`~hevopt.dp.engine.options.DPOptions`).

    Status words: ``"solved"``; ``"infeasible"`` when the initial state lies
    outside the feasible set, the forward pass finds no feasible control, the
    rollout ends outside the terminal box (message starting
    ``terminal_violation:``) or the interpolated policy violates a constraint
    (``path_violation:``, policy forward only).

    Parameters
    ----------
    result : BackwardResult
        The output of :func:`backward`.

    Returns
    -------
    Solution
    """
    if result.options.forward == "auto":
        return _auto_forward(result)
    if result.options.refine_controls == "auto":  # per mode: see refine_points
        options = dataclasses.replace(result.options, refine_controls=refine_points(result))
        result = dataclasses.replace(result, options=options)
    m = int(result.options.refine_controls)
    if m == 0:
        sol = _forward(result)
        sol.settings["refine_controls"] = 0
        return sol
    return _refined_forward(result, m)


def _refined_forward(result: BackwardResult, m: int) -> Solution:
    """``refine_controls = m``: the refined and the grid controls' rollouts, the better kept.

    A control of lower value at one stage is not a rollout of lower cost: the value
    is the stored cost-to-go's, interpolated. On DPM's two-state problem (level set)
    the refined rollouts failed; on an analytic transfer whose optimal controls are
    grid nodes (``tests/test_dp_accuracy.py``) the grid rollout is exact and the refined
    one 1.6e-5 above. So both run, and the refined one is kept only when it is
    successful and costs strictly less on the model, or the grid one fails.
    """
    start = time.perf_counter()
    refined = _forward(result)
    grid_options = dataclasses.replace(result.options, refine_controls=0)
    grid = _forward(dataclasses.replace(result, options=grid_options))
    best = refined if _rank(refined) > _rank(grid) else grid
    best.settings["refine_controls"] = m
    best.diagnostics["refine_controls_rollouts"] = {
        "refined": {"cost": refined.cost, "success": refined.success, "kept": best is refined},
        "grid": {"cost": grid.cost, "success": grid.success, "kept": best is grid},
    }
    if best is grid and not refined.success:
        best.diagnostics["refine_controls_dropped"] = refined.message
    best.timings_s["forward"] = time.perf_counter() - start
    best.timings_s["total"] = result.time_s + best.timings_s["forward"]
    return best


def _rank(sol: Solution) -> tuple[bool, float]:
    """Success first, then the lower cost on the model (NaN, a failed rollout, never wins)."""
    return sol.success, -_nan_inf(sol.cost)


def _forward(result: BackwardResult) -> Solution:
    problem, space = result.problem, result.space
    start = time.perf_counter()
    tolerances = terminal_tolerances(problem, space, result.options)
    diagnostics = _diagnostics(result)
    x0, slot, xc = _initial_point(result)
    j0 = float(result.maps[0].landing([np.array(v) for v in xc], np.array(slot)))
    metrics: dict[str, Any] = {"cost_to_go_initial": j0}
    fields = {"cost": math.nan, "cost_parts": {}, "nodes": {}, "stages": {}}
    if not np.isfinite(j0):
        message, stage = infeasible_message(result, x0)
        diagnostics["first_infeasible_stage"] = stage
        success = False
    else:
        rollout = _Rollout(result)
        state, failure = _roll_out(result, xc, slot, rollout)
        refine_tail = int(result.options.refine_tail)
        if refine_tail > 1 and (failure is None or failure[0] >= rollout.n - refine_tail):
            state, report = refine(result, rollout, state, _tail_cost(result, rollout, tolerances))
            if report["accepted"]:
                failure = None
            diagnostics["refined_tail"] = report
            diagnostics["model_evaluations"] += report["model_evaluations"]
            diagnostics["bellman_points"] += report["bellman_points"]
        fields.update(nodes=rollout.nodes, stages=rollout.stages)
        if rollout.path_violations:
            diagnostics["policy_path_violations"] = rollout.path_violations
        if result.options.forward == "policy":
            diagnostics["policy_fallback_stages"] = rollout.policy_fallbacks
        if failure is not None:
            diagnostics["first_infeasible_stage"] = failure[0]
            success, message = False, f"forward pass failed: {failure[1]}"
        else:
            cost, parts, success, message = _outcome(result, state, rollout, tolerances, metrics)
            fields.update(cost=cost, cost_parts=parts)
    forward_time = time.perf_counter() - start
    return Solution(
        solver="dp",
        success=success,
        status="solved" if success else "infeasible",
        message=message,
        time_s=np.arange(int(problem.n_stages) + 1) * float(problem.dt_s),
        metrics=metrics,
        timings_s={
            "backward": result.time_s,
            "forward": forward_time,
            "total": result.time_s + forward_time,
        },
        iterations=None,
        settings=solver_settings(result, tolerances),
        diagnostics=diagnostics,
        **fields,
    )


def _auto_forward(result: BackwardResult) -> Solution:
    """``forward="auto"``: the better of the value and (boundary lines) policy rollouts."""
    # a discrete state is never interpolated: an interpolated control can be no node of it
    line = result.method == "line" and not result.problem.discrete_states
    modes = ("value", "policy") if line else ("value",)
    start = time.perf_counter()
    best, costs = None, {}
    for mode in modes:
        sub = dataclasses.replace(result, options=dataclasses.replace(result.options, forward=mode))
        try:
            sol = forward(sub)
        except DPModelError as error:
            if mode == "value":
                raise
            # the model refuses a control between the nodes: the value rollout stands
            costs[mode] = {"error": str(error)}
            continue
        costs[mode] = {"cost": sol.cost, "success": sol.success}
        if best is None or _rank(sol) > _rank(best):
            best = sol
    best.diagnostics["forward_rollouts"] = costs
    best.settings["forward_requested"] = "auto"
    best.timings_s["forward"] = time.perf_counter() - start
    best.timings_s["total"] = result.time_s + best.timings_s["forward"]
    return best


def _nan_inf(value: float) -> float:
    return math.inf if not np.isfinite(value) else float(value)
