# SPDX-License-Identifier: MIT
"""The trade-off sweep: resumable, table independent of interruptions, local and Dask runs.

Cases are exact DPs on a 150 s head of UDDS on the coarse grid (well under a second
each). "Not recomputed" is asserted three ways: the keys a call reports as computed,
the case files' modification times, and a counting runner.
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

HEAD_S = 150.0
CONFIG = sw.SweepConfig(grid="coarse", duration_s=HEAD_S)
CASES = sw.make_cases(["udds"], [0.0, 1.0], [0.0, 0.5])
REPO = Path(__file__).resolve().parents[1]


def _outputs(out: Path) -> tuple[bytes, bytes]:
    return (out / "tradeoff.csv").read_bytes(), (out / "tradeoff.json").read_bytes()


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*.json")}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep_full")
    result = sw.run_sweep(CASES, CONFIG, out, figure=False)
    assert result.complete and not result.failed
    assert result.computed == [c.key for c in CASES]
    return out


def test_make_cases_adds_reference_and_removes_duplicates():
    keys = [c.key for c in CASES]
    assert keys == ["udds_a0.0_b0.0", "udds_a0.0_b0.5", "udds_a1.0_b0.0", "udds_a1.0_b0.5"]
    cases = sw.make_cases(["UDDS", "nedc"], [1.0], [2.0])
    assert [c.key for c in cases] == [
        "udds_a0.0_b0.0",
        "udds_a1.0_b2.0",
        "nedc_a0.0_b0.0",
        "nedc_a1.0_b2.0",
    ]
    assert sw.cycle_slug("FTP72") == "udds"
    assert sw.cycle_slug("/some/where/my cycle.csv").startswith("my-cycle-")


def test_table_content(uninterrupted):
    data = json.loads((uninterrupted / "tradeoff.json").read_text())
    assert data["complete"] and data["columns"] == list(sw.TABLE_COLUMNS)
    rows = data["rows"]
    reference = rows[0]
    assert reference["formulation"] == "basic" and reference["fuel_increase_pct"] == 0.0
    assert all(r["formulation"] == "exact" for r in rows[1:])
    assert all(r["success"] and r["checks_passed"] for r in rows)
    weighted = rows[-1]
    assert weighted["fuel_increase_pct"] >= 0.0  # the fuel-only optimum uses least fuel
    assert weighted["engine_events"] <= reference["engine_events"]
    # no wall times in the table (they differ run to run; they stay in the case files)
    assert not any("time" in c for c in sw.TABLE_COLUMNS)
    case = json.loads((uninterrupted / "cases" / f"{CASES[1].key}.json").read_text())
    assert case["dp"]["solve_time_s"] > 0


def test_resume_after_a_case_limit(tmp_path, uninterrupted):
    out = tmp_path / "sweep"
    first = sw.run_sweep(CASES, CONFIG, out, max_cases=2, figure=False)
    assert first.computed == [c.key for c in CASES[:2]] and not first.complete
    assert first.missing == [c.key for c in CASES[2:]]
    assert not json.loads((out / "tradeoff.json").read_text())["complete"]
    before = _mtimes(out)
    time.sleep(0.01)
    second = sw.run_sweep(CASES, CONFIG, out, figure=False)
    assert second.reused == [c.key for c in CASES[:2]]
    assert second.computed == [c.key for c in CASES[2:]]
    after = _mtimes(out)
    assert all(after[name] == mtime for name, mtime in before.items())
    assert _outputs(out) == _outputs(uninterrupted)
    # a third run computes nothing
    calls = []

    def counting(case, config):
        calls.append(case.key)
        return sw.run_case(case, config)

    third = sw.run_sweep(CASES, CONFIG, out, figure=False, runner=counting)
    assert calls == [] and third.computed == [] and _outputs(out) == _outputs(uninterrupted)


def test_a_failing_case_does_not_end_the_sweep_and_is_retried(tmp_path, uninterrupted):
    out = tmp_path / "sweep"
    calls = []

    def flaky(case, config):
        calls.append(case.key)
        if case.key == CASES[2].key:
            raise RuntimeError("worker lost")
        return sw.run_case(case, config)

    first = sw.run_sweep(CASES, CONFIG, out, figure=False, runner=flaky)
    assert first.failed == {CASES[2].key: "RuntimeError: worker lost"}
    assert first.missing == [CASES[2].key] and len(first.computed) == 3
    assert not (out / "cases" / f"{CASES[2].key}.json").exists()
    second = sw.run_sweep(CASES, CONFIG, out, figure=False)
    assert second.computed == [CASES[2].key]
    assert _outputs(out) == _outputs(uninterrupted)


def test_killed_sweep_process_resumes(tmp_path, uninterrupted):
    """SIGKILL the real command after its first case file, then rerun it."""
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "hevopt.cli", "sweep", "--cycles", "udds", "--alpha", "0,1"]
    cmd += ["--beta", "0,0.5", "--grid", "coarse", "--duration", str(HEAD_S), "--out", str(out)]
    cmd += ["--no-progress", "--no-figure"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while not list((out / "cases").glob("*.json")):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"sweep ended or hung before its first case: {proc.stderr.read()}")
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    done = _mtimes(out)
    assert 1 <= len(done) < len(CASES)  # killed half way, not after the end
    result = sw.run_sweep(CASES, CONFIG, out, figure=False)
    assert set(result.reused) == {name.removesuffix(".json") for name in done}
    assert set(result.computed) == {c.key for c in CASES} - set(result.reused)
    assert all(_mtimes(out)[name] == mtime for name, mtime in done.items())
    assert _outputs(out) == _outputs(uninterrupted)


def test_resume_with_other_settings_is_refused(tmp_path):
    out = tmp_path / "sweep"
    sw.run_sweep(CASES[:1], CONFIG, out, figure=False)
    with pytest.raises(ValueError, match="other settings .*duration_s"):
        sw.run_sweep(CASES[:1], sw.SweepConfig(grid="coarse", duration_s=100.0), out)


def test_local_processes_give_the_same_table(tmp_path, uninterrupted):
    out = tmp_path / "sweep"
    result = sw.run_sweep(CASES, CONFIG, out, jobs=2, figure=False)
    assert sorted(result.computed) == sorted(c.key for c in CASES)
    assert _outputs(out) == _outputs(uninterrupted)


def test_sweep_cli(tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", "--cycles", "udds", "--alpha", "0,1", "--beta", "0,0.5", "--grid", "coarse"]
    args += ["--duration", str(HEAD_S), "--out", str(out), "--no-progress"]
    assert main(args + ["--max-cases", "1"]) == 1  # unfinished: exit 1, says how to resume
    assert main(args) == 0
    assert (out / "tradeoff.png").stat().st_size > 10_000
    lines = (out / "tradeoff.csv").read_text().splitlines()
    assert lines[0].split(",") == list(sw.TABLE_COLUMNS) and len(lines) == 1 + len(CASES)


def test_missing_dask_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails
    with pytest.raises(ImportError, match=r"pip install 'hevopt\[dask\]'"):
        sw.dask_client("tcp://127.0.0.1:1")
    args = ["sweep", "--cycles", "udds", "--alpha", "1", "--beta", "0", "--grid", "coarse"]
    args += ["--duration", str(HEAD_S), "--out", str(tmp_path), "--scheduler", "tcp://x:1"]
    assert main(args + ["--no-progress"]) == 2
    assert "needs dask.distributed" in capsys.readouterr().err


@pytest.mark.parametrize("processes", [False, True])
def test_dask_local_cluster_gives_the_same_table(tmp_path, uninterrupted, processes):
    distributed = pytest.importorskip(
        "distributed",
        reason="dask.distributed is not installed (optional extra 'dask'); CI installs it",
    )
    with distributed.LocalCluster(
        n_workers=2 if processes else 1,
        threads_per_worker=1,
        processes=processes,
        protocol="tcp",  # loopback TCP also in-process (the default there is inproc://)
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        out = tmp_path / "sweep"
        result = sw.run_sweep(CASES, CONFIG, out, scheduler=cluster.scheduler_address)
    assert sorted(result.computed) == sorted(c.key for c in CASES) and not result.failed
    assert _outputs(out) == _outputs(uninterrupted)
    assert (out / "tradeoff.png").is_file()
