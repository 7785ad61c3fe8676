# SPDX-License-Identifier: MIT
"""Outputs that cannot mix, caches keyed by content, and clean interrupts.

* a sweep rerun after an edit of the vehicle file, of a map it names or of a CSV
  cycle recomputes (and an unchanged rerun reuses);
* two compares started together into one directory: one refuses (the other's
  lock) or they serialise; the directory's files always come from one run;
* a compare without the NLP into an old directory leaves no ``nlp.json``;
* Ctrl-C ends a solve quickly with one line and exit 130; ``kill -9`` of a sweep
  with workers leaves no worker running.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hevopt.cli import main
from hevopt.comparisons import sweep as sw
from hevopt.outputs import MANIFEST

HEVOPT = [sys.executable, "-m", "hevopt.cli"]


def _write_car(path: Path) -> Path:
    assert main(["vehicle", "write", str(path), "--force"]) == 0
    return path


# ------------------------------------------------------------------ sweep keyed by content


def test_sweep_recomputes_after_editing_the_vehicle(tmp_path, capsys):
    car = _write_car(tmp_path / "car.toml")
    out = tmp_path / "sweep"
    argv = [
        "sweep",
        "--out",
        str(out),
        "--vehicle",
        str(car),
        "--alpha",
        "0",
        "--beta",
        "0",
        "--grid",
        "coarse",
        "--duration",
        "60",
        "--no-figure",
        "--no-progress",
    ]
    assert main(argv) == 0
    first = json.loads((out / "tradeoff.json").read_text())["rows"][0]["fuel_g"]
    assert main(argv) == 0
    assert "0 case(s) solved, 1 reused" in capsys.readouterr().out
    car.write_text(car.read_text().replace("mass_kg = 1500.0", "mass_kg = 2200.0"))
    assert main(argv) == 0
    assert "1 case(s) solved, 0 reused" in capsys.readouterr().out
    heavier = json.loads((out / "tradeoff.json").read_text())["rows"][0]["fuel_g"]
    # 47 % more mass: more fuel (inertia and rolling terms scale with mass)
    assert heavier > first * 1.05


def test_sweep_recomputes_after_editing_a_map_or_a_csv_cycle(tmp_path):
    from hevopt import cycles

    car = _write_car(tmp_path / "car.toml")
    udds = cycles.load("udds").head(80)
    cycle = tmp_path / "trace.csv"
    rows = "".join(
        f"{float(t)!r},{float(v) * 3.6!r}\n"
        for t, v in zip(udds.time_s, udds.speed_mps, strict=True)
    )
    cycle.write_text("time_s,speed_kmh\n" + rows)
    text = car.read_text()
    ocv = tmp_path / "ocv.csv"
    ocv.write_text(
        "soc,ocv_V\n"
        + "".join(f"{s / 10},{3.40 + 0.55 * s / 10 + 0.15 * (s / 10) ** 2}\n" for s in range(11))
    )
    car.write_text(text + '\n[battery.ocv_table]\nkind = "table"\nfile = "ocv.csv"\n')
    config = sw.SweepConfig(grid="coarse", vehicle=str(car))
    cases = sw.make_cases([str(cycle)], [], [])
    out = tmp_path / "sweep"
    assert sw.run_sweep(cases, config, out, figure=False).computed == [cases[0].key]
    assert sw.run_sweep(cases, config, out, figure=False).reused == [cases[0].key]
    ocv.write_text(ocv.read_text().replace("3.4", "3.45"))  # the map's content changed
    assert sw.run_sweep(cases, config, out, figure=False).computed == [cases[0].key]
    cycle.write_text("time_s,speed_kmh\n" + rows.replace(",0.0\n", ",0.5\n", 3))
    assert sw.run_sweep(cases, config, out, figure=False).computed == [cases[0].key]
    assert sw.run_sweep(cases, config, out, figure=False).reused == [cases[0].key]


def test_sweep_ignores_a_poisoned_case_file(tmp_path):
    config = sw.SweepConfig(grid="coarse", duration_s=60.0)
    cases = sw.make_cases(["udds"], [], [])
    out = tmp_path / "sweep"
    (out / "cases").mkdir(parents=True)
    sw.case_path(out, cases[0]).write_text('{"dp": null, "case": "x"}\n')
    result = sw.run_sweep(cases, config, out, figure=False)
    assert result.computed == [cases[0].key] and result.complete
    mode = sw.case_path(out, cases[0]).stat().st_mode & 0o777
    assert mode == 0o666 & ~_umask()  # not the 0600 of a bare temporary file


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ------------------------------------------------------------------ outputs that cannot mix


def _compare(out: Path, alpha: str, *extra: str) -> subprocess.Popen:
    argv = [
        *HEVOPT,
        "compare",
        "--quick",
        "--duration",
        "30",
        "--out",
        str(out),
        "--alpha",
        alpha,
        "--no-figures",
        "--no-progress",
        *extra,
    ]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _one_run(out: Path) -> float:
    """The alpha of the run whose files fill ``out`` (asserting they all agree)."""
    summary = json.loads((out / "summary.json").read_text())
    alpha = summary["problem"]["alpha_g"]
    names = {p.name for p in out.iterdir()}
    for label in summary["solvers"]:
        record = json.loads((out / f"{label}.json").read_text())
        assert record["settings"]["problem"]["alpha_g"] == alpha, label
    listed = set(summary["files"].values()) | {"summary.json"}
    assert listed <= names
    stale = {n for n in names if n.endswith(".json")} - listed - {MANIFEST}
    assert not stale, stale
    return alpha


@pytest.mark.slow
def test_concurrent_compares_into_one_directory(tmp_path):
    """Three tries of two compares with different alpha started together."""
    for attempt in range(3):
        out = tmp_path / f"shared{attempt}"
        runs = [_compare(out, "0.3"), _compare(out, "0.9")]
        results = [(p.wait(timeout=600), *p.communicate()) for p in runs]
        codes = [r[0] for r in results]
        assert any(c in (0, 1) for c in codes), results
        for code, _, err in results:
            assert "Traceback" not in err
            if code == 2:
                assert "another hevopt command is writing" in err
        assert _one_run(out) in (0.3, 0.9)
        leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(f".shared{attempt}.")]
        assert all(name.endswith(".lock") for name in leftovers), leftovers


@pytest.mark.slow
def test_compare_without_nlp_leaves_no_stale_files(tmp_path):
    out = tmp_path / "cmp"
    assert _compare(out, "0.5").wait(timeout=600) in (0, 1)
    assert (out / "nlp.json").exists()
    assert _compare(out, "0.5", "--no-nlp").wait(timeout=600) in (0, 1)
    assert not (out / "nlp.json").exists()
    assert _one_run(out) == 0.5
    for path in out.iterdir():
        assert path.stat().st_mode & 0o777 == 0o666 & ~_umask(), path


# ------------------------------------------------------------------ interrupts


def _start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [*HEVOPT, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a shell's background job ignores SIGINT; the test wants a terminal's Ctrl-C
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.mark.parametrize(
    "argv",
    # each must outlast the 8 s wait: the DP on the default grid now takes 5-9 s in all, so
    # it runs on a 2.5 times finer SOC grid (12-19 s measured); the NLP takes about 18 s
    [
        ["dp", "--no-progress", "--soc-step", "0.0004"],
        ["nlp", "--no-progress", "--warm-start", "heuristic"],
    ],
    ids=["dp", "nlp"],
)
def test_ctrl_c_stops_within_seconds(argv):
    process = _start(argv)
    time.sleep(8.0)  # imports and the start of the solve
    assert process.poll() is None
    start = time.perf_counter()
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    elapsed = time.perf_counter() - start
    assert process.returncode == 130
    assert err.strip().splitlines()[-1] == f"hevopt {argv[0]}: interrupted"
    assert "Traceback" not in err
    # measured 0.03-0.2 s; 3 s allows for a machine shared with other jobs
    assert elapsed < 3.0


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry))
    return found


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


@pytest.mark.slow
def test_kill_9_of_a_sweep_leaves_no_worker(tmp_path):
    process = _start(
        [
            "sweep",
            "--out",
            str(tmp_path / "s"),
            "--jobs",
            "2",
            "--alpha",
            "0,1",
            "--beta",
            "0",
            "--grid",
            "coarse",
            "--no-figure",
            "--no-progress",
        ]
    )
    deadline = time.time() + 120
    while time.time() < deadline and len(_children(process.pid)) < 3:
        time.sleep(0.2)
    workers = _children(process.pid)
    assert len(workers) >= 2
    time.sleep(3.0)
    process.kill()
    process.wait()
    deadline = time.time() + 15  # the workers poll their parent every 0.5 s
    while time.time() < deadline and any(_running(pid) for pid in workers):
        time.sleep(0.2)
    assert not [pid for pid in workers if _running(pid)]
