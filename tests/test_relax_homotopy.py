# SPDX-License-Identifier: MIT
"""One homotopy loop (:func:`hevopt.ocp.relaxations.homotopy.run_homotopy`) for every relaxation.

The generic Scholtes homotopy (``solve_relaxed``), the HEV's complementarity
homotopy and the HEV's ``eps`` continuation are that loop, each with its own
data: the HEV keeps its ``t`` schedule (0.25, 0.05, 0.01, 1e-3), its first solve
with Ipopt's own barrier and its later ones warm-started with its continuation
options, and goes on after a finite failed solve; the generic one keeps its five
``t`` values, its restart from the sum-up rounding and stops at a failure. The
loop's rules are checked on a scripted solver (independent of Ipopt): what each
solve starts from, with which options, when it stops and when it restarts.
The identity of the HEV's runs with those before the merge is measured by
``hevopt relax --duration 300 --relaxations all`` (every column but times; the
integrator's check), here on the first 60 s of UDDS by the phase records.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt import cycles
from hevopt.model.ems import EMSProblem
from hevopt.ocp import hev
from hevopt.ocp.ipopt import IpoptOptions
from hevopt.ocp.relaxations import convexified, homotopy, mi_methods, solves
from hevopt.ocp.relaxations.convexified import DEFAULT_SCHOLTES_SCHEDULE
from hevopt.ocp.relaxations.homotopy import Homotopy, failed, not_finite, run_homotopy
from hevopt.ocp.relaxations.mi_relax import transcribe_relaxed
from hevopt.problems import lotka_fishing

COLD, WARM = IpoptOptions(tol=1e-6), IpoptOptions(tol=1e-7)


class _Outcome:
    """A scripted Ipopt outcome: ``x`` the solve's index, success as told."""

    def __init__(self, index, success=True, finite=True):
        self.x = np.array([float(index) if finite else np.nan])
        self.lam_x, self.lam_g = np.array([10.0 + index]), np.array([20.0 + index])
        self.success = success


def _script(homotopy_data, outcomes):
    steps, accepted = [], []

    def solve(step):
        steps.append(step)
        return outcomes[step.index]

    last = run_homotopy(homotopy_data, np.array([-1.0]), solve, lambda s, o: accepted.append(s))
    return steps, accepted, last


def test_each_later_solve_starts_warm_from_its_predecessor():
    data = Homotopy([0.25, 0.05, 0.01], COLD, WARM, stop=failed)
    steps, accepted, last = _script(data, [_Outcome(j) for j in range(3)])
    assert [s.value for s in steps] == [0.25, 0.05, 0.01] and len(accepted) == 3
    assert [s.options for s in steps] == [COLD, WARM, WARM]
    assert steps[0].x0[0] == -1.0 and steps[0].duals == {} and steps[0].start is None
    for j in (1, 2):
        assert steps[j].x0[0] == j - 1 and steps[j].duals["lam_x0"][0] == 10 + j - 1
        assert steps[j].duals["lam_g0"][0] == 20 + j - 1
    assert last is not None and last.x[0] == 2


def test_the_stop_rule_ends_the_walk_and_the_stopped_answer_is_not_accepted():
    outcomes = [_Outcome(0), _Outcome(1, success=False), _Outcome(2)]
    steps, accepted, last = _script(Homotopy([1, 2, 3], COLD, WARM, stop=failed), outcomes)
    assert len(steps) == 2 and len(accepted) == 1 and last is outcomes[1]
    # the HEV's rule goes on after a finite failed solve, stops at a non-finite one
    outcomes = [_Outcome(0, success=False), _Outcome(1, finite=False), _Outcome(2)]
    steps, accepted, last = _script(Homotopy([1, 2, 3], COLD, WARM, stop=not_finite), outcomes)
    assert len(steps) == 2 and len(accepted) == 1 and last is outcomes[1]


def test_a_restart_is_asked_once_and_its_solve_is_cold():
    asked = []

    def restart(outcome):
        asked.append(outcome.x[0])
        return np.array([99.0]), "sum-up rounding"

    data = Homotopy([1, 2, 3], COLD, WARM, stop=failed, restart=restart)
    steps, _, _ = _script(data, [_Outcome(j) for j in range(3)])
    assert asked == [0.0]
    assert steps[1].x0[0] == 99.0 and steps[1].duals == {} and steps[1].options == COLD
    assert steps[1].start == "sum-up rounding"
    assert steps[2].x0[0] == 1.0 and steps[2].options == WARM and steps[2].start is None
    # no restart point: the first answer, warm
    data = Homotopy([1, 2], COLD, WARM, stop=failed, restart=lambda outcome: None)
    steps, _, _ = _script(data, [_Outcome(0), _Outcome(1)])
    assert steps[1].x0[0] == 0.0 and steps[1].options == WARM and steps[1].duals


def test_an_empty_walk_solves_nothing():
    steps, accepted, last = _script(Homotopy([], COLD, WARM, stop=failed), [])
    assert steps == [] and accepted == [] and last is None


@pytest.fixture
def walks(monkeypatch):
    """Every homotopy each module runs: its data, and the steps the loop gave."""
    seen = []

    def spy(data, x0, solve, accept=None):
        steps = []

        def recording(step):
            steps.append(step)
            return solve(step)

        seen.append((data, steps))
        return run_homotopy(data, x0, recording, accept)

    for module in (convexified, solves, mi_methods):
        monkeypatch.setattr(module, "run_homotopy", spy)
    return seen


def test_the_hev_complementarity_homotopy_is_the_loop_with_its_own_data(walks):
    problem = EMSProblem(cycles.load("udds").head(60.0), alpha_g=0.5, beta_g_s2=0.2)
    answer = hev.solve(problem, relaxation="complementarity")
    assert answer.success, answer.message
    ((data, steps),) = walks
    assert data.values == list(DEFAULT_SCHOLTES_SCHEDULE) and data.restart is None
    assert data.stop is not_finite
    first, warm = steps[0].options, steps[1].options
    assert not first.warm_start_init_point and "mu_init" not in first.extra  # Ipopt's barrier
    assert warm.warm_start_init_point
    assert {k: warm.extra[k] for k in solves.CONTINUATION_IPOPT} == solves.CONTINUATION_IPOPT
    phases = answer.diagnostics["phases"]
    assert [p["eps"] for p in phases[:4]] == list(DEFAULT_SCHOLTES_SCHEDULE)
    assert phases[-1]["name"] == "polish" and len(phases) == 5


def test_the_hev_eps_continuation_is_the_loop_too(walks):
    problem = EMSProblem(cycles.load("udds").head(60.0))
    answer = hev.solve(problem, relaxation="smooth", eps_schedule=[4.0, 1.0])
    assert answer.success, answer.message
    ((data, steps),) = walks
    assert [s.value for s in steps] == [(4.0, 4.0 * solves.SPEED_RELAXATION_PER_NM), (1.0, 0.0)]
    assert data.stop is not_finite and data.restart is None


def test_the_generic_scholtes_homotopy_is_the_loop_with_its_restart(walks):
    relaxed = transcribe_relaxed(lotka_fishing(dt_s=0.5), "convexified", True)
    values, outcome, phases = mi_methods.solve_relaxed(relaxed)
    ((data, steps),) = walks
    assert data.values == list(mi_methods.SCHOLTES_SCHEDULE) and data.stop is failed
    assert data.restart is not None and steps[1].start == "sum-up rounding"
    assert steps[2].options.extra["warm_start_init_point"] == "yes"
    assert [p["t"] for p in phases] == list(mi_methods.SCHOLTES_SCHEDULE)
    assert outcome.success


def test_no_relaxation_module_keeps_its_own_homotopy_loop():
    """The loop over a schedule's values exists once: in :mod:`.homotopy`."""
    import inspect

    for module in (convexified, solves, mi_methods):
        source = inspect.getsource(module)
        assert 'lam_x0": outcome.lam_x' not in source, module.__name__
    assert 'lam_x0": outcome.lam_x' in inspect.getsource(homotopy)
