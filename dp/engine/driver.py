# SPDX-License-Identifier: MIT
"""The generic deterministic dynamic-programming engine.

``solve(problem)`` runs a backward Bellman recursion over the stages of a
:class:`hevopt.problem.Problem` and a forward pass from its initial state, and
returns a :class:`hevopt.solution.Solution` (``solver="dp"``).

Grids
-----
* Continuous states on their grids (the grid ends are the state bounds); the
  cost-to-go is interpolated multilinearly in them (1-D and N-D).
* Discrete states: the model must return one of their values as next state; the
  engine maps it to its index (never interpolated) and raises
  :class:`DPModelError` when it is not a node.
* Controls: the full tensor grid of all control grids, flattened in C order
  (the last control varies fastest); ``control_points`` gives that order.

Internally a value table has the layout ``table[slot, i_1, ..., i_m]``: one
flattened axis for the discrete states ("slot", C order over the discrete
states in problem order) and one axis per continuous state.

One stage is evaluated fully vectorised: the model receives the states as
arrays of shape ``(rows, 1)`` and the controls as arrays of shape
``(1, n_controls)`` and broadcasts them; ``rows`` is chosen so that one block
holds at most ``max_block_elements`` (state, control) pairs (float64 arrays of
512 KB at the default, so that a block's temporaries stay in cache; blocks can
run in ``threads`` worker threads). Python loops run over stages and blocks
only (and over the ``2**m`` interpolation corners, located once per block for
the cost-to-go and its level set together).

Interpolation
-------------
Between feasible nodes the cost-to-go is interpolated by
``DPOptions.interpolation``: ``"linear"`` (default; multilinear, DPM's rule) or
``"cubic"`` (Catmull-Rom, quadratic next to an infeasible node,
:func:`hevopt.dp.engine.costtogo.cubic.catmull_rom`; in numpy about 2x the time of a 1-D stage
and 4x that of a 2-D one, in the compiled kernel of :mod:`hevopt.dp.kernels`
about 1.3x). Linear interpolation of a convex cost-to-go is high
by up to ``J'' h^2 / 8`` at every landing between nodes, and when a stage moves
the state by a fraction of a cell that error adds up over the stages; its kinks
at the nodes also pull the minimisation over the controls onto landings at
nodes, so that the value forward pass mixes neighbouring controls. The cubic
reproduces quadratics exactly and has neither effect. Feasibility is decided by
the linear rule either way (below). Model calls run under
``numpy.errstate(all="ignore")``: a DP evaluates the model on the whole grid,
including nonsense corners that the margins exclude.

Infeasible is infeasible
------------------------
A (state, control) pair is infeasible when a margin is negative, the model's
``infeasible`` mask is set, the cost is ``+inf``, or a continuous next state
leaves its grid; its Bellman value is ``+inf``, never a finite big-M. How a
landing next to an infeasible node is treated is the ``boundary`` method; see
:mod:`hevopt.dp.engine.costtogo.levelset` (``"line"``: DPM's boundary lines, one continuous
state; ``"levelset"``: Elbert et al.'s level set, any number; ``"none"``: plain
infinities, the naive method; ``"auto"``: line for one continuous state with a
terminal box, level set for several, none without a box).

Landings within 1e-9 of a cell from a node count as on the node
(:data:`hevopt.dp.interp.SNAP`), so that round-off never gives weight to an
infeasible neighbour; next states within 1e-9 grid steps outside the grid are
clamped onto its ends.

NaN is a model error: a NaN margin, or a NaN next state or cost of a pair that
is not otherwise infeasible, raises :class:`DPModelError` naming the stage, the
state and the control of one such point. NaNs at pairs that the margins or the
``infeasible`` mask already exclude are ignored.

Forward pass
------------
``forward="value"`` (default) re-optimises every stage at the actual off-grid
state from the stored cost-to-go of the next stage, with the same landing rule as
the backward pass. ``forward="policy"`` interpolates the stored optimal-control
map instead (the "signal map"; controls listed in ``nearest_controls`` and all
discrete states are taken from the nearest node); where the interpolated
control is infeasible or lands outside the feasible set of the next stage
(between two nodes whose own controls are fine, e.g. as the terminal set
closes), and with the level set wherever the state's cell has a corner outside
the level set (the policy map holds the nearest miss's control there), that
stage is re-optimised as ``forward="value"`` does, and the stage is listed in
``diagnostics["policy_fallback_stages"]``. ``forward="auto"`` (default) runs the
value rollout and, with boundary lines, the policy rollout too, and keeps the
better (:class:`~hevopt.dp.engine.options.DPOptions`). ``cost`` is the rollout cost
(stage costs plus terminal cost along the forward trajectory, evaluated by the
model); ``metrics["cost_to_go_initial"]`` is the cost-to-go interpolated at the
initial state; the two agree within the grid's interpolation error.

Tail refinement and compiled kernel
-----------------------------------
``DPOptions.refine_tail`` re-solves the last stages of the rollout on local
grids spanning what they can reach (:mod:`hevopt.dp.engine.refine`): where the last
stages move the state by a fraction of a cell next to the terminal set, the
coarse grid cannot follow the cost-to-go, and the level-set method's cost at
infeasible nodes (the nearest miss) is below every feasible cost; the refined
tail is kept only when it is feasible and cheaper on the model. The Bellman
minimum of a block (interpolation on regular grids, masks, minimum over the
controls) runs in the numba kernel of :mod:`hevopt.dp.kernels` when numba is
installed (``DPOptions.compiled``; the numpy path gives the same numbers and
stays the fallback); on boundary-line stages the interior landings and the
candidate search of the lines (:mod:`hevopt.dp.engine._kernels.lines`) are compiled,
and so are the small per-stage passes around the model calls, which cost more
in numpy's call overhead than in arithmetic: the Illinois refinement of the
lines (:mod:`hevopt.dp.engine._kernels.illinois`), the checks of a block's model
outputs and the Bellman minimum of the line points and rollout steps
(:mod:`hevopt.dp.engine._kernels.checks`), the policy map at one state
(:mod:`hevopt.dp.engine._kernels.policy`); each repeats the numpy rule's
operations, so the numbers are the same bit for bit
(``tests/test_dp_engine_stages.py``). The model itself stays a Python call per
stage and step.

Reuse of stage evaluations
--------------------------
By the :class:`hevopt.problem.Problem` contract the model is a pure function
of ``(x, u, w, dt_s)``. Stages with equal exogenous values (all but
``w["k"]``) and ``dt_s`` (every stage of a time-invariant problem, the idle
stretches of a driving cycle) therefore share one evaluation of the grid
(``DPOptions.reuse_evaluations``, default on; :mod:`hevopt.dp.engine.reuse`): for the
plain and level-set methods the landings are located once and every later stage
is one compiled pass over them (:mod:`hevopt.dp.engine._kernels.cached`, in
``DPOptions.kernel_threads`` threads, every core by default; the model is never
called from them); for the boundary lines and the numpy path the checked model
outputs are kept. Consecutive plain or level-set stages over stored landings
run in one compiled loop per run (:mod:`hevopt.dp.engine.runs`: a time-invariant
problem's whole recursion below its last stage in one call;
``diagnostics["backward_loop"]`` counts the stages that ran there); the
boundary lines stay per stage (their refinement calls the model at off-grid
states every stage). A stage whose model reads ``w["k"]`` is never reused, nor
are the stages of a ``stage_model`` hook; ``DPOptions.reuse_max_bytes`` caps the
memory. The numbers are the same as without reuse, bit for bit.
``diagnostics["model_evaluations"]`` counts the model points actually
evaluated (grid and line refinement), ``diagnostics["bellman_points"]`` the
(state, control) pairs over which a Bellman minimum was taken (nodes x
controls x stages, tail refinement included, line refinement not), and
``diagnostics["reused_stages"]`` the stages that reused an evaluation.

Hooks for specialised formulations
----------------------------------
* ``stage_model``: ``stage_model(k)`` returns ``f(x, u) -> StageOutput`` for stage
  ``k``, with everything exogenous bound, so that heavy per-stage precomputation
  happens once per stage, outside the block loop. ``f`` receives the controls
  either as the flattened control grid (arrays of shape ``(1, n_controls)``;
  backward pass, boundary lines, ``forward="value"``) or as single off-grid
  values (arrays of shape ``(1, 1)``; ``forward="policy"``) and the boundary-line
  refinement passes 1-D arrays of equal length for states and controls.
* :func:`bellman_stage` runs one backward stage on a :class:`StateSpace` and
  :class:`ControlGrid`; :func:`evaluate_stage` evaluates and checks the model on
  any block; the interpolation helpers are in :mod:`hevopt.dp.interp` and the
  cost-to-go representations in :mod:`hevopt.dp.engine.costtogo.levelset`.
* Tabled problems (:mod:`hevopt.dp.tabled`): one continuous state on a regular
  grid whose stage data is precomputed per stage and control; the engine
  features they use (boundary lines with hole bridging, the separable penalty
  pass of :mod:`hevopt.dp.tabled.penalty`, exact Pareto pruning of
  :mod:`hevopt.dp.tabled.pareto`) are plain functions other problems can use too. The
  HEV formulations (:mod:`hevopt.dp.hev`) are built on them.

Modules: :mod:`~hevopt.dp.engine.options` (settings, errors), :mod:`~hevopt.dp.engine.grids`,
:mod:`~hevopt.dp.engine.evaluation` (model on a block), :mod:`~hevopt.dp.engine.recursion`,
:mod:`~hevopt.dp.engine.lines` (boundary-line search), :mod:`~hevopt.dp.engine.terminal`,
:mod:`~hevopt.dp.engine.rollout`, :mod:`~hevopt.dp.engine.refine` (tail refinement),
:mod:`~hevopt.dp.kernels` (compiled block minimum), :mod:`~hevopt.dp.engine.reuse` and
the engine's private kernels (reused evaluations, compiled line candidates),
:mod:`~hevopt.dp.engine.result` (summaries and settings); the cost-to-go types are
in :mod:`~hevopt.dp.engine.costtogo`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hevopt.dp.engine import integer
from hevopt.dp.engine.options import (
    DPOptions,
)
from hevopt.dp.engine.recursion import backward
from hevopt.dp.engine.rollout import forward
from hevopt.problem import Problem
from hevopt.problem_checks import check_dp_options, check_problem
from hevopt.solution import Solution


def solve(problem: Problem, options: DPOptions | None = None, **overrides: Any) -> Solution:
    """Solve a problem by deterministic dynamic programming.

    Parameters
    ----------
    problem : Problem
        The optimal control problem (see :mod:`hevopt.problem`).
    options : DPOptions, optional
        Settings; keyword arguments override single fields, e.g.
        ``solve(problem, forward="policy", boundary="line", progress=False)``.
    **overrides
        Any field of :class:`DPOptions`.

    Returns
    -------
    Solution
        ``solver="dp"``; ``success`` when the forward pass is feasible and ends in
        the terminal box within ``terminal_tol``; status ``"solved"``,
        ``"infeasible"`` (the message names a stage; a rollout that ends outside
        the terminal box or, policy forward only, violates a constraint is
        infeasible too, its message starting ``terminal_violation:`` or
        ``path_violation:``). ``cost_parts``: ``stage`` and ``terminal``.

    Raises
    ------
    DPModelError
        The model returned NaN where it matters, or a non-node discrete state.
    ValueError
        Invalid options, or an initial state outside the grid.
    """
    options = options or DPOptions()
    if overrides:
        names = {f.name for f in dataclasses.fields(DPOptions)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TypeError(f"solve() got unknown option(s) {unknown}; see DPOptions")
        options = dataclasses.replace(options, **overrides)
    # refuse a malformed problem at the door (non-finite or negative dt_s, grids, ...)
    check_problem(problem)
    check_dp_options(options)
    # switching rules of integer controls become discrete states (dp/engine/integer.py)
    augmented = integer.augment(problem)
    if augmented is None:
        return forward(backward(problem, options))
    if options.stage_model is not None:
        raise ValueError(
            f"{problem.name}: a stage_model hook cannot be combined with the switching "
            "rules of integer controls (the hook would bypass them)"
        )
    return augmented.restore(forward(backward(augmented.problem, options)))


__all__ = ["solve"]
