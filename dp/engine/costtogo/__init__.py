# SPDX-License-Identifier: MIT
"""The cost-to-go of a stage as the landings of the stage before see it: the final-state methods.

A :class:`CostToGo` is the cost-to-go of one stage as seen by the landings of
the stage before: :meth:`CostToGo.landing` returns the cost of landing at given
(off-grid) states, ``+inf`` where the landing is infeasible. Three kinds, one per
``boundary`` option of :func:`hevopt.dp.engine.solve`:

``none`` (:class:`NaiveCostToGo`)
    Plain infinities with the strict interpolation rule of
    :func:`hevopt.dp.interp.multilinear`. Kept for teaching: on a coarse grid the
    feasible set near a terminal box can only grow by whole grid cells, which
    biases the optimum or leaves no feasible path at all.

``line`` (:class:`LineCostToGo`), one continuous state
    DPM's boundary-line method (Sundström, Ambühl and Guzzella 2010, "On
    implementation of dynamic programming for optimal control problems with
    final state constraints", Oil Gas Sci. Technol. 65(1)). At every stage and
    for every discrete slot the exact lowest and highest state from which the
    terminal box is reachable (the boundary lines) are stored with the
    cost-to-go and the optimal control on them. Landings outside the lines are
    infeasible; between a line and the first grid node inside it the cost-to-go
    is interpolated between the two (:func:`hevopt.dp.interp.boundary_line_1d`).
    The generic engine finds the lines by
    :func:`hevopt.dp.engine.lines.line_candidates` (where does the landing of each
    control cross the next stage's lines, from the model evaluated on the grid)
    and :func:`hevopt.dp.engine.illinois.illinois` (refine the crossing on the model
    itself); the line's cost-to-go is the Bellman minimum evaluated at the line
    point (see :func:`hevopt.dp.engine.lines.line_stage`). A tabled problem
    (:mod:`hevopt.dp.tabled`) gives the crossing in closed form instead. Details
    of the rule used here, the same for both:

    * the partner of a line point is the first grid node strictly inside the
      lines, with its own value;
    * **holes**: an infinite node strictly between the two lines is infeasible
      (the strict rule) unless hole bridging is on (``DPOptions.bridge_holes``;
      always on for a tabled problem), in which case :func:`bridge_holes` fills
      it by linear interpolation between the nearest finite points of the slot,
      line points included, and counts it. Bridging is justified when the exact
      feasible set of the stage is an interval (one continuous state, and path
      constraints that cut it only at its ends): a hole is then an artefact of
      the control grid (no gridded control lands inside a next-stage interval
      narrower than what one control step moves the state), and cutting the
      interval in two would collapse the feasible set on coarse grids. A
      bridged value is never taken on trust: every forward step evaluates its
      landing on the model;
    * landings up to ``boundary_tol`` grid steps (default 1e-6) outside a line
      count as on it (round-off of the root finding);
    * only crossings of the next stage's lines are located inside a cell; an
      edge of the feasible set caused by a model margin (e.g. a current limit
      that depends on the state) is resolved at grid resolution, as in DPM;
    * a terminal box narrower than what one control step moves the state is
      ill-posed with gridded controls (the feasible set is then a scatter of
      points): give the box at least that width.

``levelset`` (:class:`LevelSetCostToGo`), any number of continuous states
    The level-set method (Elbert, Ebbesen and Guzzella 2013, "Implementation of
    dynamic programming for n-dimensional optimal control problems with final
    state constraints", IEEE TCST 21(3)). A second value function ``I`` carries
    the smallest achievable terminal-set violation, signed (negative inside
    the box) and measured in grid steps, so that its linear interpolation
    locates the edge of the feasible set inside a grid cell. Exact rule used
    here:

    * ``I_N(x) = max_i max((lo_i - x_i) / h_i, (x_i - hi_i) / h_i)`` over the
      boxed states (``h_i`` the smallest grid step), ``J_N(x)`` = terminal cost
      at every node (no infinity for the box).
    * A landing ``y`` is feasible when ``I_{k+1}(y) <= tol`` (``tol`` in grid
      steps, default 1e-6), with ``I`` interpolated by the strict rule.
    * At a node, ``J_k`` is the minimum over the feasible controls; where no
      control is feasible, ``J_k`` and the policy are those of the control that
      minimises ``I_{k+1}`` (ties broken by cost), as in Elbert et al., so ``J``
      stays finite and smooth across the edge of the feasible set.
      ``I_k = min_u I_{k+1}(f(x, u))``.
    * Only path infeasibility (model margins, grid bounds) makes ``J`` and
      ``I`` infinite; there the strict rule applies, as in the naive method.
"""

from hevopt.dp.engine.costtogo.base import CostToGo, NaiveCostToGo
from hevopt.dp.engine.costtogo.levelset import (
    LevelSetCostToGo,
    TerminalLevelSet,
    box_on_grid,
    terminal_level_set,
)
from hevopt.dp.engine.costtogo.line import LineCostToGo, bridge_holes

__all__ = [
    "CostToGo",
    "LevelSetCostToGo",
    "LineCostToGo",
    "NaiveCostToGo",
    "TerminalLevelSet",
    "box_on_grid",
    "bridge_holes",
    "terminal_level_set",
]
