# SPDX-License-Identifier: MIT
"""The stages of a generic :class:`~hevopt.problem.Problem` as CasADi expressions.

The model is evaluated once on scalar ``SX`` symbols of one stage's states,
controls and exogenous values into ``stage(x, u, w) -> (x_next, cost, margins,
outputs)`` and mapped over the N stages (:func:`mapped_stages`), or, for a model
that branches on its exogenous inputs in Python, evaluated stage by stage with the
numeric inputs the DP passes (:func:`unrolled_stages`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from hevopt.problem import Problem, StageOutput


def _as_sx(value: Any, what: str) -> ca.SX:
    """A model result as an SX column (constants allowed)."""
    if isinstance(value, ca.SX):
        return ca.vec(value)
    if isinstance(value, ca.DM):
        return ca.vec(ca.SX(value))
    if isinstance(value, ca.MX):
        raise TypeError(f"{what}: the model returned an MX expression for SX inputs")
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{what}: not a numeric or CasADi expression ({type(value)})") from None
    return ca.SX(array.reshape(-1, 1))


@dataclass
class StageParts:
    """One stage's model results as SX columns, with names and sizes.

    Attributes
    ----------
    next_state, cost, margins, outputs : casadi.SX
        Columns of the next states, the stage cost, every margin (stacked) and every
        numeric output (stacked).
    margin_sizes, output_sizes : dict
        Name -> number of rows, in stacking order.
    skipped : list of str
        Outputs that are not numeric expressions.
    """

    next_state: ca.SX
    cost: ca.SX
    margins: ca.SX
    margin_sizes: dict[str, int]
    outputs: ca.SX
    output_sizes: dict[str, int]
    skipped: list[str]


def stage_parts(problem: Problem, out: Any, state_names: list[str], where: str) -> StageParts:
    """Check a model's :class:`~hevopt.problem.StageOutput` and stack it into SX columns.

    Raises
    ------
    TypeError, ValueError
        For a result that is not a StageOutput, next states that are not the
        problem's states, or non-scalar next states or costs (``where`` names the stage).
    """
    if not isinstance(out, StageOutput):
        raise TypeError(f"{problem.name}: the model must return a StageOutput, got {type(out)}")
    names = set(out.next_state)
    if names != set(state_names):
        raise ValueError(
            f"{problem.name}: next_state has {sorted(names)}, the states are {state_names}"
        )
    next_state = []
    for name in state_names:
        column = _as_sx(out.next_state[name], f"{where}: next_state[{name!r}]")
        if column.numel() != 1:
            raise ValueError(f"{where}: next_state[{name!r}] must be a scalar per stage")
        next_state.append(column)
    cost = _as_sx(out.cost, f"{where}: cost")
    if cost.numel() != 1:
        raise ValueError(f"{where}: the stage cost must be a scalar, got {cost.numel()} values")
    margins, margin_sizes = [], {}
    for name, value in out.margins.items():
        column = _as_sx(value, f"{where}: margin {name!r}")
        margins.append(column)
        margin_sizes[str(name)] = column.numel()
    outputs, output_sizes, skipped = [], {}, []
    for name, value in out.outputs.items():
        try:
            column = _as_sx(value, f"{where}: output {name!r}")
        except TypeError:
            skipped.append(str(name))
            continue
        outputs.append(column)
        output_sizes[str(name)] = column.numel()
    return StageParts(
        next_state=ca.vertcat(*next_state),
        cost=cost,
        margins=ca.vertcat(*margins) if margins else ca.SX(0, 1),
        margin_sizes=margin_sizes,
        outputs=ca.vertcat(*outputs) if outputs else ca.SX(0, 1),
        output_sizes=output_sizes,
        skipped=skipped,
    )


def _stage_symbols(problem: Problem):
    xs = ca.SX.sym("x", len(problem.states))
    us = ca.SX.sym("u", len(problem.controls))
    x = {s.name: xs[j] for j, s in enumerate(problem.states)}
    u = {c.name: us[j] for j, c in enumerate(problem.controls)}
    return xs, us, x, u


def mapped_stages(problem: Problem, exo_names: list[str], X, U, W, parallelization: str):
    """Evaluate the model once with symbolic ``w`` and map the stage function over N stages.

    Returns
    -------
    tuple
        ``(stage, parts, x_next, cost, margins, outputs)``: the one-stage function,
        its :class:`StageParts`, and the mapped results (one column per stage).
    """
    state_names = [s.name for s in problem.states]
    xs, us, x, u = _stage_symbols(problem)
    ws = ca.SX.sym("w", len(exo_names))
    w = {name: ws[j] for j, name in enumerate(exo_names)}
    parts = stage_parts(
        problem, problem.model(x, u, w, problem.dt_s), state_names, f"{problem.name}: stage model"
    )
    stage = ca.Function(
        "stage",
        [xs, us, ws],
        [parts.next_state, parts.cost, parts.margins, parts.outputs],
        ["x", "u", "w"],
        ["x_next", "cost", "margins", "outputs"],
    )
    x_next, cost, margins, outputs = stage.map(problem.n_stages, parallelization)(
        X[:, : problem.n_stages], U, W
    )
    return stage, parts, x_next, cost, margins, outputs


def unrolled_stages(problem: Problem, X, U):
    """Evaluate the model stage by stage with the numeric inputs the DP passes.

    Returns
    -------
    tuple
        As :func:`mapped_stages`, with ``stage = None``; every stage must return the
        same margin and output names and sizes.
    """
    state_names = [s.name for s in problem.states]
    columns: list[list[Any]] = [[], [], [], []]
    first = None
    for k in range(problem.n_stages):
        xs, us, x, u = _stage_symbols(problem)
        where = f"{problem.name}: stage {k}"
        parts = stage_parts(
            problem, problem.model(x, u, problem.stage_inputs(k), problem.dt_s), state_names, where
        )
        if first is None:
            first = parts
        elif parts.margin_sizes != first.margin_sizes or parts.output_sizes != first.output_sizes:
            raise ValueError(
                f"{where}: the model returns margins {parts.margin_sizes} and outputs "
                f"{parts.output_sizes}, stage 0 returned {first.margin_sizes} and "
                f"{first.output_sizes}; every stage must return the same names and sizes"
            )
        fk = ca.Function(
            f"stage_{k}", [xs, us], [parts.next_state, parts.cost, parts.margins, parts.outputs]
        )
        for column, value in zip(columns, fk(X[:, k], U[:, k]), strict=True):
            column.append(value)
    x_next, cost, margins, outputs = (ca.horzcat(*c) for c in columns)
    return None, first, x_next, cost, margins, outputs
