# SPDX-License-Identifier: MIT
"""The one "fix the integers and re-solve" step (:mod:`hevopt.ocp.relaxations.mi_fixed`).

Independent checks: without continuous controls the step builds no NLP (a hook
that fails when asked to transcribe is never asked); the HEV's polish and the
generic pipelines' fixed-integer NLP both go through that step, each with its
own hook, and the HEV's answer keeps the schedule it was given and replays
feasible through the exact model (a check the NLP does not make itself).
The HEV cycles are the first 60 s of UDDS.
"""

from __future__ import annotations

import numpy as np

from hevopt import cycles
from hevopt.model.ems import EMSProblem
from hevopt.ocp import hev
from hevopt.ocp.relaxations import mi_fixed, mi_methods, solves
from hevopt.ocp.relaxations.mi_fixed import NOTHING_TO_SOLVE, fix_and_resolve
from hevopt.problems import lotka_fishing


class _Refusing:
    """A hook without continuous controls whose NLP must never be built."""

    def continuous_controls(self):
        return []

    def transcribe_fixed(self, integers, start):
        raise AssertionError("no continuous control: nothing to transcribe")

    def solve_fixed(self, transcription, integers, start):
        raise AssertionError("no continuous control: nothing to solve")


def test_without_continuous_controls_the_rounded_controls_are_the_answer():
    result = fix_and_resolve(_Refusing(), {"w": [0, 1, 1]})
    assert result.success and result.iterations == 0 and result.message == NOTHING_TO_SOLVE
    assert result.controls["w"].dtype == float
    np.testing.assert_array_equal(result.controls["w"], [0.0, 1.0, 1.0])


def _spy(monkeypatch, module):
    calls = []
    real = mi_fixed.fix_and_resolve

    def spy(hook, integers, start=None):
        calls.append((type(hook).__name__, sorted(integers)))
        return real(hook, integers, start)

    monkeypatch.setattr(module, "fix_and_resolve", spy)
    return calls


def test_the_hev_polish_is_the_generic_step_with_the_hev_hook(monkeypatch):
    problem = EMSProblem(cycles.load("udds").head(60.0), alpha_g=0.5, beta_g_s2=0.2)
    calls = _spy(monkeypatch, solves)
    answer = hev.solve(problem, relaxation="poc")
    assert calls == [("HEVFixedNLP", ["engine_on"])]
    polish = answer.diagnostics["phases"][-1]
    assert polish["name"] == "polish" and polish["replay_success"]
    assert answer.success, answer.message
    # the schedule is data of the fixed NLP: off stages carry no engine torque
    off = np.asarray(answer.stages["engine_on"]) < 0.5
    assert np.all(np.asarray(answer.stages["engine_torque_Nm"])[off] == 0.0)


def test_the_generic_pipeline_takes_the_same_step_with_the_problem_hook(monkeypatch):
    calls = _spy(monkeypatch, mi_methods)
    _, rounded = mi_methods.PIPELINES["hull+sur"].run(lotka_fishing(dt_s=0.5))
    assert calls == [("ProblemFixedNLP", ["w"])]
    assert rounded.extra["fixed_nlp_iterations"] == 0  # fishing: no continuous control
