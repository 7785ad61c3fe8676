# SPDX-License-Identifier: MIT
"""Where ``compare``'s solves run: each grid-study DP exactly once, the same numbers anywhere.

:class:`~hevopt.comparisons.workers.Backlog` holds the grid-study DPs that wait for
the bound's worker; this process claims those no worker has started once it is
free itself. The tests try to make a job run twice or not at all (claim while the
worker is busy, claim after it has taken one), and check that ``compare`` gives
the same figures to the last digit with one process and with two, the NLP
included (every file but the PNGs compared: CSVs byte for byte, JSONs but for
their wall times). That
:func:`~hevopt.comparisons.workers.keep_freed_memory` spares the page faults of
an array freed and allocated again (counted by the kernel, in a fresh process).
Last, the NLP built ahead by a worker (:mod:`hevopt.ocp.hev.twins`): used for
the same NLP only (one stage's schedule changed: never called), solved as here
when the worker cannot answer or has only just started building it, and the
:class:`~hevopt.comparisons.workers.Standby` job that carries it never submitted
once withdrawn, cancelled while queued.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict

import numpy as np
import pytest

from hevopt import cycles
from hevopt.comparisons import compare as cmp
from hevopt.comparisons.workers import Backlog, Standby, Workers, terminate_pool, worker_pool
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev as nlp_hev
from hevopt.ocp.hev import twins
from hevopt.ocp.hev.start import heuristic_start

JOBS = [(os.getpid, ())] * 3  # stdlib functions: a spawned worker unpickles them as they are


def test_backlog_claimed_while_the_worker_is_busy_runs_nothing_remote():
    pool = worker_pool(1)
    try:
        first = pool.submit(time.sleep, 2.0)
        backlog = Backlog(pool, [first], JOBS)
        assert backlog.busy()
        assert backlog.claim() == [0, 1, 2]  # the worker has not finished its first job
        assert backlog.claim() == []  # a job is claimed once
        first.result()
        time.sleep(0.2)
        assert not backlog.busy()  # nothing was submitted after the first job
    finally:
        terminate_pool(pool)


def test_backlog_job_taken_by_the_worker_is_not_claimed():
    pool = worker_pool(1)
    try:
        first = pool.submit(os.getpid)
        backlog = Backlog(pool, [first], [(time.sleep, (1.5,)), *JOBS[:2]])
        first.result()
        deadline = time.monotonic() + 60.0
        while not backlog.busy() and time.monotonic() < deadline:  # the worker takes job 0
            time.sleep(0.01)
        claimed = backlog.claim()
        assert claimed == [1, 2], claimed  # job 0 is the worker's: it is not run here too
        assert backlog.result(0) is None  # time.sleep's
        assert not backlog.busy()
    finally:
        terminate_pool(pool)


def test_compare_same_figures_in_one_process_and_in_two():
    problem = EMSProblem(
        cycles.load("udds").head(100.0), alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2
    )
    grid = cmp.GRIDS["coarse"]
    alone = cmp.compare(problem, grid=grid, refine=True, nlp=False, jobs=1)
    shared = cmp.compare(problem, grid=grid, refine=True, nlp=False, jobs=2)

    def figures(result):
        levels = [asdict(lv) for lv in result.grid_study.levels]
        for level in levels:
            level.pop("solve_time_s")
        checks = [(c.name, c.value, c.passed, c.note) for c in result.checks]
        return levels, float(result.dp.cost), result.lower_bound_g, checks

    assert [lv["spacing"] for lv in figures(alone)[0]] == [2.0, 1.0, 0.5]
    assert figures(shared) == figures(alone)


# the wall times of the solves and phases: all that may differ between two runs
TIME_KEYS = {"timings_s", "solve_time_s", "build_time_s", "time_s"}


def _without_times(value):
    """A JSON value with every timing entry removed (the rest must match to the digit)."""
    if isinstance(value, dict):
        return {k: _without_times(v) for k, v in value.items() if k not in TIME_KEYS}
    if isinstance(value, list):
        return [_without_times(v) for v in value]
    return value


def test_compare_with_nlp_same_files_in_one_process_and_in_two(tmp_path):
    # the default schedule (bound and coarser DP in a worker beside DP + NLP here)
    # against everything in one process: every number written must be the same
    problem = EMSProblem(
        cycles.load("udds").head(100.0), alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2
    )
    written = {}
    for jobs in (1, 2):
        result = cmp.compare(problem, grid=cmp.GRIDS["coarse"], jobs=jobs)
        assert result.nlp is not None and result.bound is not None
        written[jobs] = result.write(tmp_path / f"jobs{jobs}", figures=False)
    assert written[1].keys() == written[2].keys()
    for role, path in written[1].items():
        other = written[2][role]
        if path.suffix == ".csv":
            assert path.read_bytes() == other.read_bytes(), role
        else:
            one, two = (json.loads(p.read_text()) for p in (path, other))
            assert _without_times(one) == _without_times(two), role
    assert {"summary", "dp", "nlp", "timeseries"} <= written[1].keys()


FAULTS_SCRIPT = """
import resource, sys
import numpy as np
from hevopt.comparisons.workers import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(40):  # a DP stage's pattern: the same arrays (6, 10, 14 MB) made and freed
    arrays = [np.ones(n * 1024 * 1024 // 8) for n in (6, 10, 14)]
    del arrays
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""
STAGE_PAGES = 30 * 1024 * 1024 // resource.getpagesize()  # one pass's arrays


def _faults(mode: str) -> tuple[str, int]:
    out = subprocess.run(
        [sys.executable, "-c", FAULTS_SCRIPT, mode], capture_output=True, text=True, check=True
    )
    kept, faults = out.stdout.split()
    return kept, int(faults)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_keep_freed_memory_pages_reused_arrays_in_once():
    kept, faults = _faults("keep")
    _, default_faults = _faults("default")
    assert kept == "True"
    # glibc's default hands the freed top of the heap back and pages it in again
    assert default_faults > 5 * STAGE_PAGES, default_faults
    assert faults < STAGE_PAGES, faults  # paged in once (at most), then reused


# ---------------------------------------------------------------- work done ahead


def _done(function, *args) -> Future:
    """A future already done: the job run here (a worker stand-in)."""
    future: Future = Future()
    future.set_result(function(*args))
    return future


@pytest.fixture(scope="module")
def short_problem() -> EMSProblem:
    cycle = cycles.load("udds").head(60.0)
    return EMSProblem(cycle, alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2)


def _fixed(problem, guess):
    return nlp_hev.solve(problem, relaxation="fixed", warm_start=guess)


def _same_answer(one, two) -> None:
    assert float(one.cost) == float(two.cost)
    assert one.iterations == two.iterations
    for key in ("engine_torque_Nm", "em_torque_Nm", "ratio"):
        assert np.array_equal(one.stages[key], two.stages[key]), key


def _with_twin(problem, announced, guess, fail_solve=False):
    """The fixed NLP from ``guess``, a twin of ``announced``'s built by a stand-in worker.

    Returns the solution and the names of the jobs the worker was sent (``idle``
    when this process ran its idle task while the worker solved).
    """
    sent: list[str] = []

    def submit(function, *args):
        sent.append(function.__name__)
        if fail_solve and function is twins.solve_prebuilt:
            raise RuntimeError("cannot schedule new futures after shutdown")
        return _done(function, *args)

    def start(function, *args):
        return twins.StartedJob(submit(function, *args))

    def idle():
        sent.append("idle")

    twin = twins.announce_fixed(problem, announced, "fixed", None, start, submit, idle)
    try:
        return _fixed(problem, guess), sent
    finally:
        twins.forget(twin)


@pytest.fixture(scope="module")
def fixed_alone(short_problem):
    guess = heuristic_start(short_problem)
    return guess, _fixed(short_problem, guess)


def test_twin_of_the_same_nlp_solves_it_as_this_process(short_problem, fixed_alone):
    guess, alone = fixed_alone
    remote, sent = _with_twin(short_problem, guess, guess)
    # built ahead, solved there, once; this process idle meanwhile, once
    assert sent == ["prebuild", "solve_prebuilt", "idle"]
    _same_answer(remote, alone)


def test_twin_of_another_schedule_is_never_used(short_problem, fixed_alone):
    guess, alone = fixed_alone
    torque = np.array(guess["engine_torque_Nm"])
    running = np.flatnonzero(torque > 0)
    assert running.size
    torque[running[0]] = 0.0  # one stage less with the engine on: another NLP
    here, sent = _with_twin(short_problem, {**guess, "engine_torque_Nm": torque}, guess)
    assert sent == ["prebuild"]  # built on the guess, never called
    _same_answer(here, alone)


def test_twin_whose_worker_cannot_answer_is_solved_here(short_problem, fixed_alone):
    guess, alone = fixed_alone
    here, sent = _with_twin(short_problem, guess, guess, fail_solve=True)
    assert sent == ["prebuild", "solve_prebuilt"]  # tried there, refused, solved here
    _same_answer(here, alone)


def test_twin_just_started_in_the_worker_is_left_to_it(short_problem, fixed_alone):
    # still being built for less than HEAD_START builds here: building here is sooner
    guess, alone = fixed_alone
    sent: list[str] = []
    building: Future = Future()  # never done: the worker's build still runs

    def start(function, *args):
        sent.append(function.__name__)
        return twins.StartedJob(building)

    def submit(function, *args):
        sent.append(function.__name__)
        return _done(function, *args)

    twin = twins.announce_fixed(short_problem, guess, "fixed", None, start, submit)
    try:
        here = _fixed(short_problem, guess)
    finally:
        twins.forget(twin)
    assert sent == ["prebuild"]  # nothing sent to a twin not built yet
    _same_answer(here, alone)


def test_workers_idle_task_runs_once_and_without_a_pool():
    ran: list[int] = []
    workers = Workers(prepare_here=lambda: ran.append(1))
    workers.idle()
    workers.idle()
    assert ran == [1] and workers.active is None


def test_standby_waits_for_the_worker_and_is_withdrawn_once():
    free = threading.Event()
    with ThreadPoolExecutor(1) as pool:
        # withdrawn before the worker is free: never submitted
        standby = Standby(pool, free.wait, os.getpid)
        assert standby.withdraw() is None
        free.set()
        time.sleep(0.05)
        assert standby.withdraw() is None
        # free at once: submitted; withdrawn after it started, its future is kept
        standby = Standby(pool, lambda: None, time.sleep, 0.3)
        deadline = time.monotonic() + 10.0
        while standby._future is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)
        future = standby.withdraw()
        assert future is not None and future.result() is None
        # queued behind a busy worker: cancelled, nothing runs
        busy = pool.submit(time.sleep, 0.3)
        ran: list[int] = []
        standby = Standby(pool, lambda: None, ran.append, 1)
        while standby._future is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert standby.withdraw() is None
        busy.result()
    assert ran == []
