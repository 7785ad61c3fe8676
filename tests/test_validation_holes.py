# SPDX-License-Identifier: MIT
"""Issue 25: errors found at once, worded for the user who made them.

Every case is one line on stderr naming the option, file or key, and exit 2
(or a correct verdict), before any solve.
"""

from __future__ import annotations

import time

import pytest

from hevopt.cli import main


def _refused(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err and "internal error" not in err, err
    return err


# ------------------------------------------------------------------ output paths at once


@pytest.mark.parametrize("command", ["dp", "nlp"])
def test_json_in_an_unwritable_place_is_refused_before_the_solve(capsys, command):
    start = time.perf_counter()
    err = _refused(capsys, [command, "--duration", "30", "--no-progress", "--json", "/proc/x.json"])
    assert "--json /proc/x.json" in err and "lock" not in err
    assert time.perf_counter() - start < 5.0  # no solve ran (the DP alone takes longer)


def test_replay_json_in_an_unwritable_place_is_refused(capsys, tmp_path):
    controls = tmp_path / "c.csv"
    controls.write_text("split,ratio\n0,1\n")
    err = _refused(capsys, ["replay", str(controls), "--json", "/proc/x.json"])
    assert "--json /proc/x.json" in err


@pytest.mark.parametrize("command", ["compare", "relax", "sweep", "reproduce"])
def test_out_in_an_unwritable_place_names_out(capsys, command):
    err = _refused(capsys, [command, "--out", "/proc/hevopt-out"])
    assert err.startswith(f"hevopt {command}: error: --out /proc/hevopt-out")
    assert ".lock" not in err


# ------------------------------------------------------------------ worded for the CLI


def test_reproduce_refuses_an_unknown_cycle_before_solving(capsys, tmp_path):
    start = time.perf_counter()
    err = _refused(capsys, ["reproduce", "--quick", "--cycles", "udds,xx", "--out", str(tmp_path)])
    assert "unknown cycle 'xx'" in err
    assert time.perf_counter() - start < 5.0  # udds (about 8 s) was not solved first
    assert not any(tmp_path.iterdir())


def test_cycles_dt_that_does_not_divide_names_the_cli_option(capsys):
    err = _refused(capsys, ["cycles", "--dt-s", "0.7", "udds"])
    assert "--dt-s 0.7" in err and "--truncate" in err
    assert "end=" not in err and "head" not in err
    assert main(["cycles", "--dt-s", "0.7", "--truncate", "udds"]) == 0
    assert "1368" in capsys.readouterr().out


@pytest.mark.parametrize("value", ["-1e-4", "-1E-4", "0", "-inf"])
def test_soc_tolerance_not_positive_is_refused_by_range(capsys, value):
    err = _refused(capsys, ["dp", "--soc-tolerance", value])
    assert "--soc-tolerance" in err and "(0, 0.5]" in err
    assert "expected one argument" not in err


def test_a_negative_number_list_is_a_value(capsys, tmp_path):
    err = _refused(capsys, ["sweep", "--alpha", "-1,2", "--out", str(tmp_path / "s")])
    assert "--alpha = -1.0" in err


def test_relaxations_all_with_others_says_all_stands_alone(capsys, tmp_path):
    err = _refused(capsys, ["relax", "--relaxations", "all", "smooth", "--out", str(tmp_path)])
    assert "'all' stands alone" in err and "unknown 'all'" not in err


def test_vehicle_check_of_a_directory_says_directory(capsys, tmp_path):
    err = _refused(capsys, ["vehicle", "check", str(tmp_path)])
    assert "is a directory" in err and "not found" not in err


# ------------------------------------------------------------------ cycle files


def test_a_huge_speed_gives_no_overflow_warning(capsys, tmp_path):
    import warnings

    path = tmp_path / "huge.csv"
    path.write_text("time_s,speed_mps\n0,0\n1,1e308\n2,0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow RuntimeWarning would be raised
        err = _refused(capsys, ["cycles", str(path)])
    assert "line 3 (data row 2)" in err and "above 1000 km/h" in err


def test_a_cycle_with_a_grade_is_refused_naming_the_line(capsys, tmp_path):
    path = tmp_path / "hill.csv"
    path.write_text("time_s,speed_kmh,grade\n0,0,0\n1,10,0\n2,20,0.02\n3,0,0\n")
    err = _refused(capsys, ["cycles", str(path)])
    assert "line 4 (data row 3)" in err and "'grade'" in err and "flat-road" in err
    flat = tmp_path / "flat.csv"
    flat.write_text("time_s,speed_kmh,cycGrade\n0,0,0\n1,10,0.0\n2,0,0\n")
    assert main(["cycles", str(flat)]) == 0  # an all-zero grade says what the model does


# ------------------------------------------------------------------ DP grids refused at once


def test_a_rate_limit_below_the_ratio_spacing_says_so(capsys):
    argv = ["dp", "--n-ratio", "21", "--soc-step", "0.005", "--n-split", "21"]
    argv += ["--duration", "300", "--no-progress", "--ratio-rate-limit"]
    err = _refused(capsys, [*argv, "0.099"])
    assert "forbids every ratio change on this grid" in err
    assert "22 ratios or more (--n-ratio)" in err and "nan" not in err
    # the grid it names does allow the limit (a solve, not a refusal)
    assert main([*argv, "0.099", "--n-ratio", "22"]) == 0
    assert "success" in capsys.readouterr().out


def test_a_grid_too_large_for_memory_is_refused_with_the_estimate(capsys):
    start = time.perf_counter()
    err = _refused(capsys, ["dp", "--n-split", "100001", "--n-ratio", "100001"])
    assert "needs at least" in err and "GiB" in err and "available" in err
    assert time.perf_counter() - start < 5.0
    assert "MemoryError" not in err


def test_the_memory_estimate_is_a_lower_bound_of_a_real_solve(monkeypatch):
    """Refusing on the estimate is never wrong: a real solve allocates more (tracemalloc)."""
    import tracemalloc

    from hevopt import cycles
    from hevopt.dp import hev_grid
    from hevopt.dp.hev import HEVGrid, solve
    from hevopt.model.ems import EMSProblem

    problem = EMSProblem(cycles.load("udds").head(120))
    grid = HEVGrid(soc_step=0.004, n_split=15, n_ratio=13)
    estimate = hev_grid.memory_needed_bytes(problem, grid, "exact")
    tracemalloc.start()
    try:
        assert solve(problem, "exact", grid=grid, threads=1).success
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert estimate <= peak, (estimate, peak)
    # and the refusal uses it: with that much memory less one byte, the solve is refused
    monkeypatch.setattr(hev_grid, "available_memory_bytes", lambda: estimate - 1)
    with pytest.raises(ValueError, match="needs at least"):
        solve(problem, "exact", grid=grid, threads=1)
