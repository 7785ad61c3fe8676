# SPDX-License-Identifier: MIT
"""Tail refinement of the forward pass (``DPOptions.refine_tail``).

Near the end of the horizon a stage may move a state by a fraction of a grid
cell while the cost-to-go bends on the scale of what the remaining stages can
still move it: the last stages then run inside one or two cells next to the
terminal set, where no interpolation of node values can follow the
cost-to-go (and where the level-set method's cost at infeasible nodes, the cost
of the nearest miss, is below any feasible cost, which draws the trajectory to
arrive late and rush). A finer grid everywhere would cost the whole recursion
again; the tail refinement re-solves only the last ``m`` stages, from the state
the forward pass reached at stage ``N - m``, on local grids that span what those
``m`` stages can reach (the same number of nodes, so the cells shrink with the
span). The local solve refines its own last ``m // 2`` stages the same way, and
so on, so the total work is about ``2 m`` stages of the local grids.

The reach of a continuous state is estimated from the model at the state of
stage ``N - m`` over the whole control grid: ``m`` times the smallest and the
largest one-stage move of the feasible controls, clipped to the grid (exact for
dynamics whose moves do not depend on the state; for others the local grid may
miss part of the reachable set, which only restricts the local problem). The
refined tail replaces the coarse one only if it is feasible, ends in the
terminal box and costs less on the model (stage costs plus terminal cost), so
the refinement never makes the rollout worse; ``diagnostics["refined_tail"]``
reports what happened.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hevopt.dp.engine.evaluation import evaluate_stage
from hevopt.dp.engine.recursion import BackwardResult, backward
from hevopt.problem import ContinuousState


def local_grids(result: BackwardResult, k0: int, state: dict[str, float], m: int):
    """Local grids of the continuous states from stage ``k0`` on (``None`` if no finer).

    Parameters
    ----------
    result : BackwardResult
        The coarse recursion (grids, controls, stage model).
    k0 : int
        First stage of the tail.
    state : dict of name -> float
        The forward pass's state at stage ``k0``.
    m : int
        Number of stages of the tail.

    Returns
    -------
    dict of name -> numpy.ndarray or None
        Same node count as the coarse grid, spanning the estimated reach;
        ``None`` when no grid would be finer than the coarse one.
    """
    space, controls, options = result.space, result.controls, result.options
    model_k = result.stage_model(k0)
    x = {name: np.full((1, 1), value) for name, value in state.items()}
    ev = evaluate_stage(
        space,
        model_k,
        k0,
        x,
        controls.row(),
        margin_tol=options.margin_tol,
        label="tail",
        compiled=options.compiled,
    )
    feasible = ev.feasible[0]
    if not feasible.any():
        return None
    grids, finer = {}, False
    for s, raw in zip(space.continuous, ev.next_raw, strict=True):
        move = raw[0, feasible] - state[s.name]
        low = max(float(s.grid[0]), state[s.name] + m * min(float(move.min()), 0.0))
        high = min(float(s.grid[-1]), state[s.name] + m * max(float(move.max()), 0.0))
        coarse_step = float(np.min(np.diff(s.grid)))
        if high - low < 1e-9 * coarse_step:
            # no control moves this state: a two-node grid around it keeps it exact
            low = max(float(s.grid[0]), state[s.name] - coarse_step)
            high = min(float(s.grid[-1]), state[s.name] + coarse_step)
        grids[s.name] = np.linspace(low, high, s.grid.size)
        finer |= (high - low) / (s.grid.size - 1) < 0.999 * coarse_step
    return grids if finer else None


def solve_tail(result: BackwardResult, k0: int, state: dict[str, float]):
    """Re-solve the stages from ``k0`` on, from ``state``, on local grids (a Solution or None).

    The local problem has the coarse one's model (through the stage-model hook,
    shifted by ``k0``), controls, terminal box and terminal cost; its own forward
    pass refines the last half of it again (``refine_tail = m // 2``).
    """
    from hevopt.dp.engine.rollout import forward  # the forward pass calls this module

    problem, options = result.problem, result.options
    m = int(problem.n_stages) - k0
    grids = local_grids(result, k0, state, m)
    if grids is None:
        return None
    states = [
        ContinuousState(s.name, grids[s.name]) if isinstance(s, ContinuousState) else s
        for s in problem.states
    ]
    parent = result.stage_model
    sub_problem = dataclasses.replace(
        problem,
        states=states,
        n_stages=m,
        initial_state=dict(state),
        exogenous={key: np.asarray(v)[k0:] for key, v in problem.exogenous.items()},
        name=f"{problem.name} (tail from stage {k0})",
    )
    sub_options = dataclasses.replace(
        options,
        refine_tail=m // 2,
        progress=False,
        store_cost_to_go=False,
        store_policy=None,
        stage_model=lambda j: parent(k0 + j),
    )
    return forward(backward(sub_problem, sub_options))


def refine(result: BackwardResult, rollout, final_state, tail_cost) -> tuple[Any, dict]:
    """Replace the last ``refine_tail`` stages of a rollout by a local re-solve if it pays.

    Parameters
    ----------
    result : BackwardResult
    rollout : hevopt.dp.engine.rollout._Rollout
        The coarse forward trajectory (modified in place when the tail is replaced).
    final_state : dict or None
        Final state of the coarse rollout (None when it failed).
    tail_cost : callable
        ``tail_cost(k0, final_state) -> float``: stage costs from ``k0`` plus the
        terminal cost of the coarse rollout, ``inf`` when it is not acceptable.

    Returns
    -------
    final_state : dict or None
        The final state after refinement.
    report : dict
        ``stages``, ``accepted``, ``coarse_tail_cost``, ``refined_tail_cost``,
        ``model_evaluations`` and ``bellman_points`` (of the local solves).
    """
    n = rollout.n
    m = min(int(result.options.refine_tail), n)
    k0 = n - m
    report: dict[str, Any] = {
        "stages": m,
        "accepted": False,
        "model_evaluations": 0,
        "bellman_points": 0,
    }
    state = {name: float(values[k0]) for name, values in rollout.nodes.items()}
    if m < 2 or not all(np.isfinite(v) for v in state.values()):
        return final_state, report
    coarse = tail_cost(k0, final_state)
    sub = solve_tail(result, k0, state)
    report["coarse_tail_cost"] = coarse
    if sub is None:
        return final_state, report
    report["model_evaluations"] = int(sub.diagnostics["model_evaluations"])
    report["bellman_points"] = int(sub.diagnostics["bellman_points"])
    report["refined_tail_cost"] = float(sub.cost) if sub.success else float("inf")
    if not (sub.success and sub.cost < coarse):
        return final_state, report
    report["accepted"] = True
    for name, values in rollout.nodes.items():
        values[k0:] = sub.nodes[name]
    for name, values in rollout.stages.items():
        if name in sub.stages:
            values[k0:] = sub.stages[name]
    rollout.path_violations = [k for k in rollout.path_violations if k < k0]
    rollout.path_violations += [k0 + k for k in sub.diagnostics.get("policy_path_violations", [])]
    rollout.policy_fallbacks = [k for k in rollout.policy_fallbacks if k < k0]
    rollout.policy_fallbacks += [k0 + k for k in sub.diagnostics.get("policy_fallback_stages", [])]
    return {name: float(values[n]) for name, values in rollout.nodes.items()}, report
