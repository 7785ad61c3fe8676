# SPDX-License-Identifier: MIT
"""Controls between the grid nodes in the value forward pass (``DPOptions.refine_controls``).

The backward pass minimises over the control grid only; the forward pass runs
at one state per stage, where a finer search costs little. After the value
forward pass has found the best grid control at the simulated state, this
searches the box spanned by that control's neighbouring grid nodes on a local
tensor grid of ``2 m + 1`` points per control, then again on the cell of the
best local point (two rounds), by the same rule as the grid minimum (stage
cost from the model plus the stored cost-to-go of the next stage at the
landing, landings outside the feasible set excluded). The best point replaces
the grid control only when its value is strictly lower, so the value of the
chosen control never rises; every candidate is evaluated on the model.

The value of a stage is not the value of the rollout: the value is the stored
cost-to-go's, interpolated, and with the level set the stored feasibility is an
interpolated level-set value, not a certificate. On DPM's two-state problem,
whose optimum rides the edge of the feasible set, the value rollout with
``m = 4`` found no control at stage 193 and the policy rollout's re-optimised
stages ended 0.008 outside the box (checking at each refined landing that some
grid control lands in the level set of the stage after did not prevent it);
on an analytic transfer whose optimal controls are grid nodes the refined
rollout was 1.6e-5 above the exact grid one. So
:func:`hevopt.dp.engine.rollout.forward` runs the grid controls' rollout too and
keeps the refined one only when it is successful and costs strictly less on the
model (``diagnostics["refine_controls_rollouts"]``): the refinement never makes
a rollout worse, nor a feasible one infeasible.

Why it pays: with gridded controls a trajectory cannot hold a state that no
gridded control keeps in place, nor land exactly where the stored cost-to-go
has its kinks (the nodes, the boundary lines); DPM reaches such controls by
interpolating its stored optimal-control maps at the simulated state
(``forward="policy"`` here). On DPM's fishery (``benchmarks/bench_dpm.py``)
the rollout with grid controls is 2.1e-4 above the optimum with continuous
controls.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.engine.evaluation import bellman_minimum, evaluate_stage
from hevopt.dp.engine.options import DPModelError
from hevopt.dp.engine.stage import landing_values
from hevopt.problem import IntegerControl

ROUNDS = 2
AUTO_POINTS = 8  # refine_controls="auto": 17 points per control and round
AUTO_MAX_CONTROLS = 2


def forward_evaluate(result, model_k, k: int, x, u_block):
    """The model at a forward step: stage ``k`` at states ``x`` and controls ``u_block``,
    with the solve's margin tolerance and kernel switch (every forward step's call)."""
    options = result.options
    return evaluate_stage(
        result.space,
        model_k,
        k,
        x,
        u_block,
        margin_tol=options.margin_tol,
        label=result.problem.name,
        compiled=options.compiled,
    )


def _fixed(result) -> list[bool]:
    """Per control: kept at its grid value (an integer control, or a nearest one)."""
    nearest = set(result.options.nearest_controls)
    return [isinstance(c, IntegerControl) or c.name in nearest for c in result.problem.controls]


def refine_points(result) -> int:
    """``DPOptions.refine_controls`` resolved for this problem (``"auto"``: see there)."""
    m = result.options.refine_controls
    if m != "auto":
        return int(m)
    if result.options.forward == "policy":
        # its controls lie between the nodes already; refining the stages it re-optimises
        # would cost a second policy rollout (the better is kept) and on DPM's HEV, whose
        # policy rollout re-optimises 29 stages, changed nothing
        return 0
    fixed = _fixed(result)
    free = len(fixed) - sum(fixed)
    # a discrete state is never interpolated: a control between the nodes can land on
    # none of its values (a state that holds the last control), which the model refuses
    line = result.method == "line" and not result.problem.discrete_states
    return AUTO_POINTS if line and 1 <= free <= AUTO_MAX_CONTROLS and not any(fixed) else 0


def _local_axes(grids, centre, half_widths, points):
    axes = []
    for g, c, w in zip(grids, centre, half_widths, strict=True):
        low, high = max(c - w, g[0]), min(c + w, g[-1])
        axes.append(np.linspace(low, high, points) if high > low else np.array([c]))
    return axes


def refine_controls(result, k: int, model_k, x, best_u: dict, best_q: float, m: int):
    """A better control than ``best_u`` between the grid nodes: ``(ev, index, u)`` or None.

    Parameters
    ----------
    result : BackwardResult
    k : int
        Stage.
    model_k : callable
        The stage's model ``f(x, u)``.
    x : dict of arrays of shape (1, 1)
        The simulated state.
    best_u : dict
        The best grid control (name -> value) and ``best_q`` its value.
    m : int
        Points per side of the local grids.
    """
    options, controls = result.options, result.controls
    cubic = options.interpolation == "cubic"
    grids = controls.grids
    centre = [best_u[name] for name in controls.names]
    widths = []
    for g, c, fixed in zip(grids, centre, _fixed(result), strict=True):
        if fixed:  # never between the nodes
            widths.append(0.0)
            continue
        i = int(np.argmin(np.abs(g - c)))
        lo, hi = g[max(i - 1, 0)], g[min(i + 1, g.size - 1)]
        widths.append(max(c - lo, hi - c))
    found = None
    for _ in range(ROUNDS):
        axes = _local_axes(grids, centre, widths, 2 * m + 1)
        mesh = np.meshgrid(*axes, indexing="ij")
        u_block = {name: v.ravel()[None, :] for name, v in zip(controls.names, mesh, strict=True)}
        try:
            ev = forward_evaluate(result, model_k, k, x, u_block)
        except DPModelError:
            break  # the model refuses a control between the nodes: the grid's stands
        landing = landing_values(result.maps[k + 1], ev.next_cont, ev.next_slot, cubic)
        best, q_best = bellman_minimum(ev, landing, options.compiled)
        j = int(best[0])
        if not q_best[0] < best_q:
            break
        best_q = float(q_best[0])
        centre = [float(u_block[name][0, j]) for name in controls.names]
        found = ev, (0, j), dict(zip(controls.names, centre, strict=True))
        widths = [(a[1] - a[0]) if a.size > 1 else 0.0 for a in axes]
    return found
