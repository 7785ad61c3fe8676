# SPDX-License-Identifier: MIT
"""The relaxation methods of the HEV NLP as objects: one table of names, composition.

Independent checks: a method object and its name give the same answer to the last
bit (the same solves in the same order); every name the command lines accept is in
the one table; the table's derived facts (which relaxations model the inertia,
which walk the eps continuation) are the ones documented before the table existed.
The cycle is 20 s of UDDS: a few Ipopt solves of some tens of variables.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt import cycles
from hevopt.model.ems import EMSProblem
from hevopt.ocp import hev
from hevopt.ocp.relaxations import (
    METHODS,
    Convexified,
    Costate,
    Fixed,
    Polished,
    Smoothed,
    method_named,
)


@pytest.fixture(scope="module")
def problem() -> EMSProblem:
    return EMSProblem(cycles.load("udds").head(20.0))


def test_the_table_is_the_public_list_of_names():
    assert hev.RELAXATIONS == tuple(METHODS)
    assert set(METHODS) == {
        "smooth",
        "fixed",
        "smooth+polish",
        "poc",
        "complementarity",
        "poc+costate",
        "smooth+costate",
    }
    # the names before the table: inertia only in the smoothed and fixed families
    assert set(hev.INERTIA_RELAXATIONS) == {"smooth", "fixed", "smooth+polish"}
    smooth = {name for name, method in METHODS.items() if method.smooth}
    assert smooth == {"smooth", "smooth+polish", "smooth+costate"}


def test_methods_are_compositions_not_strings():
    assert METHODS["poc+costate"] == Costate(Polished(Convexified()))
    assert METHODS["complementarity"] == Polished(Convexified(scholtes=True))
    assert METHODS["smooth+costate"] == Costate(Polished(Smoothed()))
    assert METHODS["fixed"] == Fixed()
    assert method_named(Polished(Smoothed())) == ("smooth+polish", Polished(Smoothed()))
    with pytest.raises(ValueError, match="relaxation must be one of"):
        method_named("poc+polish")


@pytest.mark.parametrize("name", ["smooth+polish", "poc+costate", "complementarity"])
def test_an_object_solves_exactly_as_its_name(problem, name):
    by_name = hev.solve(problem, relaxation=name)
    by_object = hev.solve(problem, relaxation=METHODS[name])
    assert by_object.settings["relaxation"] == name
    assert by_object.cost == by_name.cost  # same solves in the same order: bit-identical
    assert by_object.iterations == by_name.iterations
    for key in ("engine_torque_Nm", "em_torque_Nm", "ratio"):
        np.testing.assert_array_equal(by_object.stages[key], by_name.stages[key])
    names = [p["name"] for p in by_object.diagnostics["phases"]]
    assert names == [p["name"] for p in by_name.diagnostics["phases"]]


def test_a_composition_outside_the_table_runs_under_its_repr(problem):
    """``Costate(Polished(Convexified(scholtes=True)))`` is no CLI name, and still a method."""
    method = Costate(Polished(Convexified(scholtes=True)), rounds=1)
    answer = hev.solve(problem, relaxation=method, scholtes_schedule=[0.05, 1e-3])
    assert answer.settings["relaxation"] == repr(method)
    assert answer.settings["costate_rounds"] == 1
    assert answer.settings["scholtes_schedule"] == [0.05, 1e-3]
    names = [p["name"] for p in answer.diagnostics["phases"]]
    assert names[:3] == ["complementarity", "complementarity", "polish"]
    assert set(names[3:]) <= {"costate"}
    assert np.isfinite(answer.cost)


def test_bad_schedules_are_refused_by_the_method_that_walks_them(problem):
    with pytest.raises(ValueError, match="eps_schedule"):
        hev.solve(problem, relaxation=Polished(Smoothed()), eps_schedule=[1.0, 0.0])
    with pytest.raises(ValueError, match="speed_relaxation"):
        hev.solve(problem, relaxation="smooth", speed_relaxation=[0.1])
    with pytest.raises(ValueError, match="scholtes_schedule"):
        hev.solve(problem, relaxation="complementarity", scholtes_schedule=[])
    # a schedule a method does not walk is not checked: "fixed" ignores eps
    assert np.isfinite(hev.solve(problem, relaxation="fixed", eps_schedule=[]).cost)
