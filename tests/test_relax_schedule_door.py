# SPDX-License-Identifier: MIT
"""Every entry that takes a schedule refuses a bad one at the door, in one line.

The entries: :func:`hevopt.ocp.hev.solve` (``schedule``, ``eps_schedule``,
``speed_relaxation``, ``scholtes_schedule``), :func:`hevopt.ocp.hev.transcribe`
and :meth:`hevopt.ocp.hev.StageClasses.of` (an engine schedule),
:func:`hevopt.ocp.relaxations.mi_methods.solve_relaxed` (a Scholtes ``t``
schedule) and ``hevopt nlp --eps`` on the command line (``hevopt relax`` takes no
schedule). Before, a wrong-length engine schedule for ``"fixed"`` met numpy
("operands could not be broadcast ...") and a string "could not convert string
to float", because the stage classes read the schedule before it was checked.
Each message must name the argument, and for an engine schedule the expected
length (20 stages here) or the stage and the allowed values; no solve may run.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt import cycles
from hevopt.cli import main
from hevopt.model.ems import EMSProblem
from hevopt.ocp import hev
from hevopt.ocp.hev.convexified import transcribe_convexified
from hevopt.ocp.relaxations import mi_methods
from hevopt.ocp.relaxations.mi_relax import transcribe_relaxed
from hevopt.problems import lotka_fishing

N = 20


@pytest.fixture(scope="module")
def problem():
    return EMSProblem(cycles.load("udds").head(float(N)))


@pytest.fixture
def no_solve(monkeypatch):
    """Any Ipopt solve fails the test: the refusal comes before."""

    def refuse(*args, **kwargs):
        raise AssertionError("a solve ran before the bad input was refused")

    monkeypatch.setattr("hevopt.ocp.relaxations.solves.run_ipopt", refuse)
    monkeypatch.setattr("hevopt.ocp.relaxations.mi_methods.run_ipopt", refuse)


def _one_line(error) -> str:
    text = str(error.value)
    assert "\n" not in text and "broadcast" not in text and "convert" not in text
    return text


BAD_ENGINE_SCHEDULES = {
    "too short": ([0, 2], f"{N} values 0 (engine off) or 1 (on), one per stage, got 2 values"),
    "one too many": ([0] * (N + 1), f"got {N + 1} values"),
    "a string": ("abc", "got a string"),
    "not numbers": ([0] * (N - 1) + ["on"], "not a number"),
    "a single number": (1, "got one value"),
    "a matrix": (np.zeros((2, N)), f"got {2 * N} values"),
    "a fraction": ([0] * 7 + [0.5] + [0] * (N - 8), "0.5 at stage 7 (t = 7 s); allowed values 0"),
    "nan": (
        [np.nan] * N,
        f"nan at stage 0 (t = 0 s); allowed values 0 (engine off) and 1 (on) ({N} such",
    ),
    "a two": ([0] * (N - 1) + [2], f"2 at stage {N - 1}"),
}


@pytest.mark.parametrize("case", BAD_ENGINE_SCHEDULES)
def test_solve_fixed_refuses_a_bad_engine_schedule(problem, no_solve, case):
    schedule, expected = BAD_ENGINE_SCHEDULES[case]
    with pytest.raises(ValueError) as error:
        hev.solve(problem, relaxation="fixed", schedule=schedule)
    text = _one_line(error)
    assert text.startswith("NLP fixed: the engine schedule") and expected in text, text


@pytest.mark.parametrize("case", ["too short", "a string", "a matrix", "a fraction"])
def test_transcribe_and_stage_classes_refuse_it_too(problem, case):
    schedule, expected = BAD_ENGINE_SCHEDULES[case]
    with pytest.raises(ValueError) as error:
        hev.transcribe(problem, "fixed", schedule, start_ratio=np.full(N, 1.0))
    assert _one_line(error).startswith("transcribe: the engine schedule") and expected in str(
        error.value
    )
    with pytest.raises(ValueError) as error:
        hev.StageClasses.of(problem, None, schedule)
    assert expected in _one_line(error)


def test_transcribe_fixed_without_a_schedule_says_what_it_needs(problem):
    with pytest.raises(ValueError, match=f"schedule is missing; expected {N} values 0"):
        hev.transcribe(problem, "fixed", None, start_ratio=np.full(N, 1.0))


def test_a_well_formed_schedule_of_any_numeric_type_is_taken(problem):
    """Booleans, integers and a column of floats are one 0/1 value per stage."""
    ratio = np.full(N, 1.0)
    reference = hev.transcribe(problem, "fixed", np.zeros(N), start_ratio=ratio)
    for schedule in ([False] * N, [0] * N, np.zeros((N, 1))):
        tr = hev.transcribe(problem, "fixed", schedule, start_ratio=ratio)
        np.testing.assert_array_equal(tr.schedule, reference.schedule)


@pytest.mark.parametrize("relaxation", ["smooth", "poc", "complementarity"])
def test_an_engine_schedule_is_refused_where_it_would_be_ignored(problem, no_solve, relaxation):
    with pytest.raises(ValueError) as error:
        hev.solve(problem, relaxation=relaxation, schedule=np.zeros(N))
    assert "taken by the relaxation 'fixed' only" in _one_line(error)


BAD_SEQUENCES = [
    ("smooth", "eps_schedule", "ab", "eps_schedule must be a sequence of finite numbers, got 'ab'"),
    ("smooth", "eps_schedule", 4.0, "eps_schedule must be a sequence of finite numbers, got 4.0"),
    ("smooth", "eps_schedule", [4.0, np.inf], "eps_schedule: value 1 is inf"),
    (
        "smooth",
        "eps_schedule",
        [4.0, 0.0],
        "eps_schedule: value 1 is 0.0; allowed: finite numbers > 0",
    ),
    ("smooth", "speed_relaxation", "a", "speed_relaxation must be a sequence of finite numbers"),
    ("smooth", "speed_relaxation", [0.0], "one value >= 0 per eps: 3 values, got 1"),
    ("smooth", "speed_relaxation", [0.0, -1.0, 0.0], "speed_relaxation: value 1 is -1.0"),
    ("complementarity", "scholtes_schedule", "x", "scholtes_schedule must be a sequence"),
    ("complementarity", "scholtes_schedule", [0.25, np.nan], "scholtes_schedule: value 1 is nan"),
    ("complementarity", "scholtes_schedule", [np.inf], "scholtes_schedule: value 0 is inf"),
    ("complementarity", "scholtes_schedule", [0.25, -1e-3], "allowed: finite numbers >= 0"),
    ("complementarity", "scholtes_schedule", [], "non-empty sequence"),
]


@pytest.mark.parametrize(("relaxation", "argument", "value", "expected"), BAD_SEQUENCES)
def test_solve_refuses_a_bad_homotopy_sequence(
    problem, no_solve, relaxation, argument, value, expected
):
    with pytest.raises(ValueError) as error:
        hev.solve(problem, relaxation=relaxation, **{argument: value})
    assert expected in _one_line(error), str(error.value)


@pytest.mark.parametrize("schedule", ["x", [0.25, np.nan], [], [0.25, -1.0]])
def test_the_generic_scholtes_homotopy_refuses_a_bad_t_schedule(no_solve, schedule):
    relaxed = transcribe_relaxed(lotka_fishing(dt_s=0.5), "convexified", True)
    with pytest.raises(ValueError) as error:
        mi_methods.solve_relaxed(relaxed, schedule=schedule)
    assert _one_line(error).startswith("solve_relaxed: schedule")


@pytest.mark.parametrize("eps", [["0"], ["nan"], ["abc"], ["4", "-1"], ["inf"]])
def test_the_command_line_refuses_a_bad_eps_in_one_line(capsys, eps):
    code = main(
        ["nlp", "--duration", str(N), "--no-progress", "--warm-start", "heuristic", "--eps", *eps]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("hevopt nlp: error:") and "--eps" in err
    assert "\n" not in err and "Traceback" not in err


BAD_START_RATIOS = {
    "too short": (np.full(N - 1, 1.0), f"must be {N} ratios, one per stage, got shape"),
    "a matrix": (np.full((N, 2), 1.0), "got shape (20, 2)"),
    "a string": ("1.0", "got a string"),
    "not numbers": (["a"] * N, "not a number"),
    "nan": (np.r_[np.full(N - 1, 1.0), np.nan], f"nan at stage {N - 1}"),
    "zero": (np.r_[0.0, np.full(N - 1, 1.0)], "0 at stage 0"),
}


@pytest.mark.parametrize("case", sorted(BAD_START_RATIOS))
def test_a_bad_start_ratio_is_refused_in_one_line(problem, case, no_solve):
    # before, a wrong length met numpy's broadcasting and a NaN went into the stage classes
    start_ratio, expected = BAD_START_RATIOS[case]
    for build in (hev.transcribe, transcribe_convexified):
        with pytest.raises(ValueError) as error:
            build(problem, "smooth" if build is hev.transcribe else "poc", start_ratio=start_ratio)
        assert "start ratio" in _one_line(error) and expected in str(error.value)
