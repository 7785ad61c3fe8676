# SPDX-License-Identifier: MIT
"""Tests of hevopt.cycles: bundled figures, stage convention, resampling, CSV errors, CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from hevopt import cycles
from hevopt.cli import main
from hevopt.cycles import Cycle, CycleError
from hevopt.cycles.nedc import ECE15_BREAKPOINTS_KMH, EUDC_BREAKPOINTS_KMH, nedc_arrays

# Published figures (docs/formulation.md section 1): duration exact, distance within 0.5 %,
# maximum within 0.1 km/h.
PUBLISHED = {
    "udds": (1369, 11.99, 91.25),
    "hwfet": (765, 16.51, 96.4),
    "nedc": (1180, 11.03, 120.0),
    "wltc": (1800, 23.27, 131.3),
}


# ---- bundled cycles ------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_published_figures(name):
    duration_s, distance_km, max_kmh = PUBLISHED[name]
    cycle = cycles.load(name)
    assert cycle.duration_s == duration_s
    assert cycle.n_stages == duration_s
    assert cycle.dt_s == 1.0
    assert cycle.time_s[0] == 0.0
    assert cycle.distance_km == pytest.approx(distance_km, rel=5e-3)
    assert abs(cycle.max_speed_kmh - max_kmh) <= 0.1
    assert cycle.mean_speed_kmh == pytest.approx(cycle.distance_km / duration_s * 3600)


def test_available_and_aliases():
    assert cycles.available() == ["udds", "hwfet", "nedc", "wltc"]
    for alias, name in [
        ("FTP72", "udds"),
        ("wltc3b", "wltc"),
        ("WLTC_3B", "wltc"),
        ("Udds", "udds"),
    ]:
        cycle = cycles.load(alias)
        assert cycle.name == name
        assert np.array_equal(cycle.speed_mps, cycles.load(name).speed_mps)


def test_unknown_name_lists_available():
    with pytest.raises(CycleError, match="udds, hwfet, nedc, wltc"):
        cycles.load("artemis")


def test_stops_and_figures_of_bundled():
    # A stop is a moving -> standstill transition (the initial idle is not one).
    assert [cycles.load(n).n_stops for n in cycles.available()] == [17, 1, 13, 8]


def test_bundled_data_are_read_only():
    cycle = cycles.load("udds")
    with pytest.raises(ValueError):
        cycle.speed_mps[0] = 1.0


def test_nedc_structure():
    def area_m(breakpoints):  # exact for a piecewise-linear trace
        t_s, v_kmh = np.array(breakpoints, dtype=float).T
        return float(np.sum(np.diff(t_s) * (v_kmh[1:] + v_kmh[:-1]) / 2) / 3.6)

    ece_m, eudc_m = area_m(ECE15_BREAKPOINTS_KMH), area_m(EUDC_BREAKPOINTS_KMH)
    assert ece_m == pytest.approx(1013, abs=2.5)  # regulation: 1.013 km per ECE-15
    assert eudc_m == pytest.approx(6955, abs=1)  # regulation: 6.955 km
    nedc = cycles.load("nedc")
    assert nedc.distance_km == pytest.approx((4 * ece_m + eudc_m) / 1000)
    v_kmh = nedc.speed_kmh
    # ECE-15 repeated four times, EUDC reaches 120 km/h at t = 780 + 336 s.
    for k in range(1, 4):
        np.testing.assert_allclose(v_kmh[195 * k : 195 * (k + 1)], v_kmh[:195], atol=1e-12)
    assert v_kmh[780 + 336] == pytest.approx(120.0)
    # Regulation points: 15 km/h at 15 s, 32 km/h at 178 s (gear change of op. 22).
    assert v_kmh[15] == pytest.approx(15.0)
    assert v_kmh[178] == pytest.approx(32.0)
    time_s, speed_mps = nedc_arrays(0.5)
    assert time_s[-1] == 1180.0 and np.array_equal(speed_mps[::2], nedc.speed_mps)


# ---- stage convention and derived cycles ---------------------------------------------


def test_stage_convention():
    cycle = cycles.from_arrays([0.0, 2.0, 4.0, 6.0], [0.0, 4.0, 4.0, 0.0], name="tri")
    assert cycle.n_stages == 3 and cycle.dt_s == 2.0
    np.testing.assert_allclose(cycle.stage_mean_speed_mps, [2.0, 4.0, 2.0])
    np.testing.assert_allclose(cycle.stage_acceleration_mps2, [2.0, 0.0, -2.0])
    assert cycle.distance_km == pytest.approx(0.016)
    assert cycle.max_speed_kmh == pytest.approx(14.4)
    assert cycle.mean_speed_kmh == pytest.approx(16.0 / 6.0 * 3.6)
    assert cycle.n_stops == 1


@pytest.mark.parametrize("name", ["udds", "wltc"])
def test_stage_quantities_reproduce_distance_and_speed(name):
    cycle = cycles.load(name)
    v_k, a_k = cycle.stage_mean_speed_mps, cycle.stage_acceleration_mps2
    assert v_k.shape == a_k.shape == (cycle.n_stages,)
    assert np.sum(v_k * cycle.dt_s) / 1000 == pytest.approx(cycle.distance_km)
    np.testing.assert_allclose(
        cycle.speed_mps[0] + np.cumsum(a_k * cycle.dt_s), cycle.speed_mps[1:], atol=1e-9
    )


def test_stops_definition():
    def stops(v):
        return cycles.from_arrays(np.arange(len(v), dtype=float), v).n_stops

    assert stops([0, 0, 0]) == 0
    assert stops([0, 1, 2, 1]) == 0  # never at rest after moving
    assert stops([0, 1, 0, 0, 1, 0]) == 2  # one-sample and final standstill both count
    assert stops([1, 0, 1]) == 1  # starting in motion
    assert stops([0, 1, 0.005, 1]) == 1  # below STANDSTILL_SPEED_MPS


def test_resample_round_trip():
    udds = cycles.load("udds")
    fine = udds.resample(0.25)
    assert fine.n_stages == 4 * udds.n_stages and fine.time_s[-1] == udds.time_s[-1]
    assert fine.distance_km == pytest.approx(udds.distance_km, rel=1e-12)
    back = fine.resample(1.0)
    np.testing.assert_allclose(back.time_s, udds.time_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.speed_mps, udds.speed_mps, rtol=0, atol=1e-12)
    assert cycles.load("udds", dt_s=0.25).n_samples == fine.n_samples
    coarse = udds.head(1000).resample(2.0)
    np.testing.assert_array_equal(coarse.speed_mps, udds.speed_mps[:1001:2])


def test_resample_end_handling():
    hwfet = cycles.load("hwfet")  # 765 s
    with pytest.raises(CycleError, match="does not divide"):
        hwfet.resample(2.0)
    cut = hwfet.resample(2.0, end="truncate")
    assert cut.duration_s == 764.0 and cut.dt_s == 2.0
    with pytest.raises(CycleError, match="positive"):
        hwfet.resample(0.0)


def test_resample_keeps_nonzero_start():
    cycle = cycles.from_arrays([10.0, 11.0, 12.0], [0.0, 1.0, 0.0])
    fine = cycle.resample(0.5)
    np.testing.assert_allclose(fine.time_s, [10.0, 10.5, 11.0, 11.5, 12.0])
    np.testing.assert_allclose(fine.speed_mps, [0.0, 0.5, 1.0, 0.5, 0.0])


def test_head():
    wltc = cycles.load("wltc")
    short = wltc.head(120)
    assert short.duration_s == 120.0 and short.n_samples == 121
    np.testing.assert_array_equal(short.speed_mps, wltc.speed_mps[:121])
    assert wltc.head(120.5).duration_s == 120.0
    assert wltc.head(1e6).duration_s == wltc.duration_s
    with pytest.raises(CycleError, match="need duration_s"):
        wltc.head(0.5)


def test_summary_is_json_ready():
    summary = cycles.load("nedc").summary()
    assert set(summary) == {
        "name",
        "duration_s",
        "distance_km",
        "max_speed_kmh",
        "mean_speed_kmh",
        "n_stops",
        "dt_s",
        "n_samples",
        "source",
    }
    assert json.loads(json.dumps(summary)) == summary
    assert summary["n_samples"] == 1181 and "R83" in summary["source"]


def test_from_arrays_validation():
    with pytest.raises(CycleError, match=r"sample 2 \(0-based\): negative speed"):
        cycles.from_arrays([0, 1, 2], [0, 1, -1])
    with pytest.raises(CycleError, match="at least 2 samples"):
        cycles.from_arrays([0], [0])
    with pytest.raises(CycleError, match="non-uniform"):
        cycles.from_arrays([0, 1, 3], [0, 1, 0])
    resampled = cycles.from_arrays([0, 1, 3], [0, 1, 0], dt_s=1.0)
    np.testing.assert_allclose(resampled.speed_mps, [0, 1, 0.5, 0])
    with pytest.raises(CycleError, match="samples but speed has"):
        cycles.from_arrays([0, 1, 2], [0, 1])
    with pytest.raises(CycleError, match="strictly increasing"):
        Cycle("direct", np.array([0.0, 1.0, 1.0]), np.zeros(3))


# ---- user CSV files -------------------------------------------------------------------


def write(tmp_path, text, name="trace.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "header, factor",
    [
        ("time_s,speed_mps", 1.0),
        ("t_s,speed_m/s", 1.0),
        ("Time, Speed_kmh", 1 / 3.6),
        ("time,speed_km/h,extra", 1 / 3.6),
    ],
)
def test_user_csv_headers(tmp_path, header, factor):
    extra = ",9" if header.endswith("extra") else ""
    rows = "".join(f"{t},{v}{extra}\n" for t, v in [(0, 0), (1, 3.6), (2, 7.2), (3, 0)])
    path = write(tmp_path, f"# my trace\n{header}\n{rows}")
    cycle = cycles.load(path)
    assert cycle.name == "trace" and cycle.source.endswith("trace.csv")
    np.testing.assert_allclose(cycle.speed_mps, np.array([0, 3.6, 7.2, 0]) * factor)
    assert cycles.load(str(path)).n_samples == 4


def test_user_csv_bom_crlf_and_resampling(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufefftime_s,speed_mps\r\n0,0\r\n0.5,1\r\n2,1\r\n\r\n".encode())
    with pytest.raises(CycleError, match=r"bom\.csv: line 4 \(data row 3\): step .*non-uniform"):
        cycles.load(path)
    cycle = cycles.load(path, dt_s=0.5)
    np.testing.assert_allclose(cycle.time_s, [0, 0.5, 1, 1.5, 2])
    np.testing.assert_allclose(cycle.speed_mps, [0, 1, 1, 1, 1])


BAD_FILES = [
    # (content, regex the message must match after the file name)
    ("", r"line 1: empty file"),
    ("\n# only a comment\n\n", r"line 1: empty file"),
    ("time_s,speed\n0,0\n1,1\n", r"line 1 \(header\): no speed column \(a speed column must state"),
    ("speed_mps\n0\n1\n", r"line 1 \(header\): no time column"),
    ("time_s,speed_mps,speed_kmh\n0,0,0\n", r"line 1 \(header\): more than one speed column"),
    (
        "time_s,speed_mps\n0,0\n1,fast\n",
        r"line 3 \(data row 2\): column 'speed_mps': 'fast' is not",
    ),
    ("time_s,speed_mps\n0,0\n1\n", r"line 3 \(data row 2\): expected 2 fields"),
    ("time_s,speed_mps\n0,0\n# c\n1,nan\n", r"line 4 \(data row 2\): speed is nan"),
    ("time_s,speed_mps\n0,0\n1,1\ninf,1\n", r"line 4 \(data row 3\): time is inf"),
    ("time_s,speed_kmh\n0,0\n1,-3\n", r"line 3 \(data row 2\): negative speed -3.0 km/h"),
    # a unit mistake or a corrupt value: 1e300 km/h reached the solvers' margins before
    ("time_s,speed_kmh\n0,0\n1,1e300\n", r"line 3 \(data row 2\): speed 1e\+300 km/h is above"),
    ("time_s,speed_mps\n0,0\n1,300\n", r"line 3 \(data row 2\): speed 300 m/s is above 1000"),
    ("time_s,speed_mps\n0,0\n1,1\n1,2\n", r"line 4 \(data row 3\): time 1.0 s does not follow"),
    ("time_s,speed_mps\n0,0\n2,1\n1,2\n", r"line 4 \(data row 3\).*strictly increasing"),
    ("time_s,speed_mps\n0,0\n1,1\n2,1\n4,0\n", r"line 5 \(data row 4\): step 2.0 s .*non-uniform"),
    ("time_s,speed_mps\n0,0\n", r"line 2: a cycle needs at least 2 data rows, found 1"),
    ("time_s,speed_mps\n", r"line 1 \(header only\): a cycle needs at least 2 data rows"),
]


@pytest.mark.parametrize("content, message", BAD_FILES)
def test_bad_csv_names_file_and_line(tmp_path, content, message):
    path = write(tmp_path, content, name="bad.csv")
    with pytest.raises(CycleError, match=re.escape(str(path)) + ": " + message):
        cycles.load(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.csv"
    with pytest.raises(CycleError, match=re.escape(str(path)) + ": file not found"):
        cycles.load(path)
    with pytest.raises(CycleError, match="file not found"):
        cycles.load(str(path))
    assert issubclass(CycleError, ValueError)


# ---- command line ---------------------------------------------------------------------


def test_cli_table(capsys):
    assert main(["cycles"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["name", "duration", "s"]
    for name, (duration_s, _, _) in PUBLISHED.items():
        (row,) = [line for line in lines if line.startswith(name + " ")]
        assert row.split()[1] == str(duration_s)
    assert "11.990" in out and "131.30" in out and "R83" in out


def test_cli_json(capsys):
    assert main(["cycles", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [row["name"] for row in rows] == cycles.available()
    assert rows[0]["duration_s"] == 1369 and rows[0]["n_stops"] == 17


def test_cli_user_file(tmp_path, capsys):
    path = write(tmp_path, "time_s,speed_kmh\n0,0\n1,36\n2,36\n3,0\n")
    assert main(["cycles", str(path), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["name"] == "trace" and row["max_speed_kmh"] == pytest.approx(36.0)
    assert row["distance_km"] == pytest.approx(0.02)
    assert main(["cycles", str(path), "--dt-s", "0.5"]) == 0
    assert "trace" in capsys.readouterr().out


def test_cli_error_exit_code(tmp_path, capsys):
    path = write(tmp_path, "time_s,speed_mps\n0,0\n1,-1\n")
    assert main(["cycles", str(path)]) == 2
    err = capsys.readouterr().err
    assert "line 3 (data row 2)" in err and str(path) in err
