# SPDX-License-Identifier: MIT
"""The backward recursion of the generic engine: every stage, last to first."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hevopt.dp.engine import costtogo as bnd
from hevopt.dp.engine import reuse, runs
from hevopt.dp.engine.evaluation import StageInfo
from hevopt.dp.engine.grids import ControlGrid, StateSpace
from hevopt.dp.engine.options import DPOptions
from hevopt.dp.engine.stage import bellman_stage
from hevopt.dp.engine.terminal import terminal_cost_to_go
from hevopt.problem import Problem, StageOutput
from hevopt.progress import Progress


@dataclass
class BackwardResult:
    """Everything the backward recursion produced.

    Attributes
    ----------
    problem : Problem
    options : DPOptions
    method : str
        The boundary method actually used.
    space : StateSpace
    controls : ControlGrid
    maps : list of CostToGo
        Cost-to-go of stages 0..N (``maps[N]`` is the terminal one).
    time_s : float
        Wall time of the recursion.
    evaluations : int
        (state, control) pairs evaluated by the model (on the grids and the
        boundary lines).
    bellman_points : int
        (state, control) pairs over which the Bellman minimum was taken (nodes
        x controls x stages; the line refinement is not counted).
    reused_stages : int
        Stages that reused an earlier stage's evaluation (:mod:`hevopt.dp.engine.reuse`).
    boundary_fallbacks : int
        Boundary points that fell back to the outermost feasible grid node.
    bridged_nodes : int
        Holes between the boundary lines filled (``DPOptions.bridge_holes``).
    compiled_stages, compiled_runs : int
        Stages computed in compiled runs over reused evaluations, and runs
        (:mod:`hevopt.dp.engine.runs`); the others took the per-stage path.
    """

    problem: Problem
    options: DPOptions
    method: str
    space: StateSpace
    controls: ControlGrid
    maps: list[bnd.CostToGo]
    time_s: float
    evaluations: int = 0
    bellman_points: int = 0
    reused_stages: int = 0
    boundary_fallbacks: int = 0
    bridged_nodes: int = 0
    compiled_stages: int = 0
    compiled_runs: int = 0
    stage_model: Callable[[int], Callable[[dict, dict], StageOutput]] | None = field(
        default=None, repr=False
    )


def resolve_boundary(problem: Problem, requested: str) -> str:
    """The boundary method used for ``requested`` (resolves ``"auto"``; checks ``"line"``)."""
    n_cont = len(problem.continuous_states)
    has_box = bool(problem.terminal_box)
    if requested == "auto":
        if not has_box or n_cont == 0:
            return "none"
        return "line" if n_cont == 1 else "levelset"
    if requested == "line" and n_cont != 1:
        raise ValueError(
            f"{problem.name}: boundary='line' needs exactly one continuous state "
            f"(got {n_cont}); use boundary='levelset'"
        )
    if requested == "levelset" and n_cont == 0:
        raise ValueError(f"{problem.name}: boundary='levelset' needs a continuous state")
    return requested


def backward(problem: Problem, options: DPOptions | None = None) -> BackwardResult:
    """Run the backward recursion and keep every stage's cost-to-go.

    Parameters
    ----------
    problem : Problem
    options : DPOptions, optional

    Returns
    -------
    BackwardResult
    """
    options = options or DPOptions()
    for name in options.nearest_controls:
        if name not in [c.name for c in problem.controls]:
            raise ValueError(f"{problem.name}: nearest_controls names unknown control {name!r}")
    method = resolve_boundary(problem, options.boundary)
    # forward="auto" rolls out the policy too where it pays (boundary lines)
    auto_policy = options.forward == "auto" and method == "line"
    space = StateSpace(problem)
    controls = ControlGrid(problem)
    stage_model = options.stage_model or reuse.default_stage_model(problem)
    n = int(problem.n_stages)
    start = time.perf_counter()
    maps: list[bnd.CostToGo | None] = [None] * (n + 1)
    maps[n] = terminal_cost_to_go(problem, space, method, options)
    if isinstance(maps[n], bnd.LineCostToGo):
        maps[n].compiled = options.compiled  # compiled=False: the landing rules in numpy
    keep = options.keep_policy or auto_policy
    total, cache, compiled = _stages(
        problem, options, space, controls, maps, stage_model, keep=keep, method=method
    )
    return BackwardResult(
        problem=problem,
        options=options,
        method=method,
        space=space,
        controls=controls,
        maps=maps,
        time_s=time.perf_counter() - start,
        evaluations=total.evaluations,
        bellman_points=total.bellman_points,
        reused_stages=cache.hits if cache is not None else 0,
        boundary_fallbacks=total.boundary_fallbacks,
        bridged_nodes=total.bridged_nodes,
        compiled_stages=compiled.stages if compiled is not None else 0,
        compiled_runs=compiled.runs if compiled is not None else 0,
        stage_model=stage_model,
    )


def _stages(problem, options, space, controls, maps, stage_model, *, keep, method):
    """Every stage, last to first, into ``maps``: ``(totals, cache, runs)``.

    Stages whose landings are stored go into compiled runs
    (:mod:`hevopt.dp.engine.runs`) where they apply, the others one by one.
    """
    n = int(problem.n_stages)
    # only models bound by reuse.default_stage_model carry a stage key: a stage_model
    # hook of the user's may bind anything per stage and is never reused
    cache = reuse.StageCache(options.reuse_max_bytes) if options.reuse_evaluations else None
    total = StageInfo()
    compiled = None
    if runs.runs_apply(
        space, controls, options, resolve_boundary(problem, options.boundary), cache
    ):
        compiled = runs.CompiledRuns(space, controls, options, problem.name, cache, keep)
    with Progress(n, f"DP backward ({problem.name})", enabled=options.progress) as bar:
        for k in range(n - 1, -1, -1):
            model_k = stage_model(k)
            if compiled is not None:
                if compiled.take(k, model_k, maps):
                    bar.update()
                    continue
                compiled.flush(maps)
            ctg, info = bellman_stage(
                space, controls, model_k, k, maps[k + 1], options, label=problem.name, cache=cache
            )
            if not keep and k > 0:
                # stage 0 keeps its policy: it is tiny next to the rest and handy to inspect
                ctg.policy = None
            maps[k] = ctg
            for name in ("evaluations", "bellman_points", "boundary_fallbacks", "bridged_nodes"):
                setattr(total, name, getattr(total, name) + getattr(info, name))
            bar.update()
        if compiled is not None:
            compiled.flush(maps)
            total.evaluations += compiled.info.evaluations
            total.bellman_points += compiled.info.bellman_points
    return total, cache, compiled
