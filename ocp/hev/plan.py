# SPDX-License-Identifier: MIT
"""What an HEV transcription decides before it builds a symbol: stages, classes, slacks.

Per stage: its class (traction or braking, :class:`~hevopt.ocp.hev.symbolic_model.
StageClasses`), whether the engine torque is a decision (``engine_free``) and
whether the event size ``|sigma_k - sigma_k-1|`` is an NLP slack ``t_k`` with the
rows ``t_k >= +-(sigma_k - sigma_k-1)``: it is where the indicator can change (the
engine free at the stage or at the one before) and the event weight ``alpha`` is
positive; elsewhere the jump is a constant.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.ocp.hev.bounds import GUESS_KEYS
from hevopt.ocp.hev.symbolic_model import StageClasses, StageModel, stage_model
from hevopt.ocp.layout import Layout


class StagePlan(NamedTuple):
    """What an HEV transcription decides before any symbol: stages, classes, slacks.

    Built once per transcription by :func:`stage_plan`; the fields are those of
    :class:`HEVTranscription` of the same names (``use_slacks``: whether the event
    sizes are slacks).
    """

    problem: EMSProblem
    relaxation: str
    schedule: np.ndarray | None
    model: StageModel
    classes: StageClasses
    engine_free: np.ndarray
    slack_stages: np.ndarray
    use_slacks: bool


def stage_plan(problem, relaxation, classes, engine_free, schedule=None) -> StagePlan:
    """The plan of one transcription: the event slacks where the indicator can change.

    The indicator of a stage can change where the engine is free at the stage or the
    one before; with the schedule fixed, or without an event weight, no slack is needed.
    """
    changeable = engine_free | np.concatenate([[False], engine_free[:-1]])
    use_slacks = relaxation != "fixed" and problem.alpha_g > 0 and bool(changeable.any())
    slack_stages = np.flatnonzero(changeable) if use_slacks else np.zeros(0, dtype=np.intp)
    model = stage_model(problem)
    return StagePlan(
        problem, relaxation, schedule, model, classes, engine_free, slack_stages, use_slacks
    )


def variable_layout(plan: StagePlan, *extra_blocks: str) -> Layout:
    """Layout of the decision vector: SOC nodes, torques and ratio, extras, event slacks."""
    n = plan.problem.cycle.n_stages
    layout = Layout("variables")
    layout.add("soc", n + 1)
    for key in (*GUESS_KEYS[1:], *extra_blocks):
        layout.add(key, n)
    if plan.use_slacks:
        layout.add("event_slack", plan.slack_stages.size)
    return layout
