# SPDX-License-Identifier: MIT
"""The benchmark scripts refuse bad arguments at once: one line, exit 2, no traceback.

A benchmark runs for minutes; a mistake in its arguments must not surface as a
traceback after the first solves, nor as a plausible run of something else
(``--duration 0`` once meant the whole cycle). Each case runs the script as a
user does, in its own process.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

CASES = [
    ("bench_dp.py", ["--repeat", "0"], "--repeat = 0"),
    ("bench_dp.py", ["--formulations", "basic,fast"], "unknown formulation 'fast'"),
    ("bench_dp.py", ["--baseline-duration", "-1"], "--baseline-duration = -1.0"),
    ("bench_dp_engine.py", ["--threads", "0"], "DPOptions.threads = 0"),
    ("bench_dp_engine.py", ["--json", "/no/such/folder/x.json"], "--json"),
    ("bench_dpm.py", ["--repeat", "0"], "--repeat = 0"),
    ("bench_dpm.py", ["--cases", "fishery,cod"], "unknown case 'cod'"),
    ("bench_dpm.py", ["--forward", "value,guess"], "unknown mode 'guess'"),
    ("bench_dpm.py", ["--hev-reference", "301x1"], "--hev-reference"),
    ("bench_dpm.py", ["--refine-controls", "-1"], "--refine-controls"),
    ("bench_problems.py", ["--repeat", "0"], "--repeat = 0"),
    ("bench_problems.py", ["--problems", "lotka,cod"], "unknown problem 'lotka'"),
    ("bench_problems.py", ["--grids", "1"], "--grids"),
    ("bench_bound.py", ["--cycles", "udds", "nope"], "unknown cycle 'nope'"),
    ("bench_bound.py", ["--reference", "no_such_file.json"], "--reference no_such_file.json"),
    ("bench_compare.py", ["--repeat", "0"], "--repeat = 0"),
    ("profile_compare.py", ["--cycle", "nope"], "unknown cycle 'nope'"),
    ("bench_inertia.py", ["--repeat", "0"], "--repeat = 0"),
    ("bench_inertia.py", ["--head", "nan"], "--head = nan"),
    ("bench_inertia.py", ["--head", "0.5"], "--head 0.5"),
    ("bench_inertia.py", ["--cycle", "nope"], "unknown cycle 'nope'"),
    ("bench_jerk.py", ["--jerk-limit", "-1"], "--jerk-limit = -1.0"),
    ("bench_jerk.py", ["--n-split", "1"], "--n-split = 1"),
    ("bench_nlp.py", ["--cold-repeat", "0"], "--cold-repeat = 0"),
    ("bench_nlp.py", ["--duration", "0"], "--duration = 0.0"),
    ("bench_relax.py", ["--duration", "nan"], "--duration = nan"),
    ("bench_measured.py", ["--cycles", "udds,nope"], "unknown cycle 'nope'"),
    ("bench_measured.py", ["--vehicle", "no_such.toml"], "--vehicle: no_such.toml"),
    ("bench_short_heads.py", ["--grids", "coarse,nope"], "--grids"),
    ("bench_short_heads.py", ["--cycles", "udds,nope"], "unknown cycle 'nope'"),
    ("tradeoff.py", ["--alpha", "0.5,x"], "expected comma-separated numbers"),
    ("tradeoff.py", ["--beta", "1e9"], "--beta = 1000000000.0"),
]


@pytest.mark.parametrize(("script", "argv", "named"), CASES)
def test_bad_argument_is_refused_in_one_line(script, argv, named, tmp_path):
    out = _run(script, argv, tmp_path)
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{script}: error: ") and named in last, last
    assert out.stdout == ""  # nothing ran before the refusal


def _run(script, argv, cwd):
    return subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *argv],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


def test_a_dp_cache_that_is_no_solution_is_refused(tmp_path):
    (tmp_path / "cache.json").write_text("[1, 2]")
    out = _run("bench_nlp.py", ["--duration", "60", "--dp-cache", "cache.json"], tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "bench_nlp.py: error: --dp-cache: cache.json: not a solution file "
        "(a JSON list, not an object)"
    )


def test_a_dp_cache_of_another_problem_is_refused(tmp_path):
    """A cache saved for 30 s of UDDS must not warm-start the NLP on 60 s."""
    from hevopt import cycles
    from hevopt.dp.hev import HEVGrid, solve
    from hevopt.model.ems import EMSProblem

    problem = EMSProblem(cycles.load("udds").head(30.0))
    solve(problem, "exact", HEVGrid(soc_step=0.01, n_split=5, n_ratio=5), progress=False).save(
        tmp_path / "cache"
    )
    out = _run("bench_nlp.py", ["--duration", "60", "--dp-cache", "cache.json"], tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert "--dp-cache cache.json: a DP solution of another problem than 'udds[:60s]'" in last
