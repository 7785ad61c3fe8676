# SPDX-License-Identifier: MIT
"""``compare``'s workers kept for its outputs: figures drawn in a worker are the same files.

:class:`~hevopt.comparisons.workers.Workers` keeps the pool ``compare`` solved in,
and :meth:`~hevopt.comparisons.comparison.Comparison.write` draws some figures
there while this process draws the others. The tests compare every file written
that way, byte for byte (PNGs included), with the files written by this process
alone; try to lose figures by killing the worker before the outputs are written;
check that a ``compare`` without workers of the caller's leaves no process behind;
that the DP beside a busy worker (one backward thread, its stage tables in a
thread of their own) finds the optimum of the DP without that thread, bit for
bit; that the NLP a worker built ahead (its twin) and solved with this
process's arguments gives the iterate this process finds alone, bit for bit; and
that ``hevopt``'s main, called with arguments (tests, embedding), leaves the
garbage collector as it found it (only the process's own command line freezes it
on the way out).
"""

from __future__ import annotations

import gc
import multiprocessing
import signal
import sys

import numpy as np
import pytest

from hevopt import cycles
from hevopt.cli import main
from hevopt.comparisons import compare as cmp
from hevopt.comparisons.comparison import WORKER_FIGURES, warm_up_figures
from hevopt.comparisons.figures import FIGURES, comparison_figures
from hevopt.comparisons.workers import Workers
from hevopt.dp import hev as dp_hev
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev as nlp_hev
from hevopt.ocp.hev import twins
from hevopt.ocp.hev.start import heuristic_start


@pytest.fixture(scope="module")
def problem() -> EMSProblem:
    cycle = cycles.load("udds").head(100.0)
    return EMSProblem(cycle, alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2)


@pytest.fixture(scope="module")
def kept(problem):
    """A comparison solved in workers that are still running, and those workers."""
    workers = Workers(warm_up_figures)
    result = cmp.compare(problem, grid=cmp.GRIDS["coarse"], jobs=2, workers=workers)
    yield result, workers
    workers.close()


def _same_files(one: dict, two: dict) -> None:
    assert list(one) == list(two)  # the same roles, in the same order
    for role, path in one.items():
        assert path.name == two[role].name, role
        assert path.read_bytes() == two[role].read_bytes(), role


def test_figures_drawn_in_parts_are_those_drawn_at_once(kept, tmp_path):
    result, _ = kept
    solutions = result.solutions()
    whole = comparison_figures(solutions, tmp_path / "whole")
    assert list(whole) == list(FIGURES)
    parts = comparison_figures(solutions, tmp_path / "parts", names=["jerk", "soc"])
    assert list(parts) == ["soc", "jerk"]  # always in the order of FIGURES
    parts.update(comparison_figures(solutions, tmp_path / "parts", names=["engine", "fuel"]))
    parts.update(comparison_figures(solutions, tmp_path / "parts", names=["ratio", "split"]))
    _same_files({k: parts[k] for k in FIGURES}, whole)
    with pytest.raises(ValueError, match="unknown figure.*'speed'"):
        comparison_figures(solutions, tmp_path / "bad", names=["soc", "speed"])


def test_write_with_workers_writes_the_files_written_alone(kept, tmp_path):
    result, workers = kept
    assert workers.active is not None  # compare left the caller's pool running
    shared = result.write(tmp_path / "shared", workers=workers)
    alone = result.write(tmp_path / "alone")
    assert {f"figure:{name}" for name in FIGURES} <= shared.keys()
    assert set(WORKER_FIGURES) < set(FIGURES)  # some drawn there, some here
    _same_files(shared, alone)


def test_nlp_solved_in_the_workers_twin_is_the_nlp_solved_here(kept, problem):
    # the polish's NLP built in the worker (its twin) and solved there with this
    # process's arguments: the same iterate as here, bit for bit
    _, workers = kept
    pool = workers.active
    guess = heuristic_start(problem)
    here = nlp_hev.solve(problem, relaxation="fixed", warm_start=guess)
    sent = []

    def submit(function, *args):
        sent.append(function.__name__)
        return pool.submit(function, *args)

    def start(function, *args):
        future = submit(function, *args)
        future.result()  # built before it is needed: the twin is used for sure
        return twins.StartedJob(future)

    twin = twins.announce_fixed(problem, guess, "fixed", None, start, submit)
    try:
        there = nlp_hev.solve(problem, relaxation="fixed", warm_start=guess)
    finally:
        twins.forget(twin)
    assert sent == ["prebuild", "solve_prebuilt"]
    assert float(there.cost) == float(here.cost) and there.iterations == here.iterations
    for key in ("engine_torque_Nm", "em_torque_Nm", "ratio", "fuel_rate_gps"):
        assert np.array_equal(there.stages[key], here.stages[key]), key
    assert np.array_equal(there.nodes["soc_nlp"], here.nodes["soc_nlp"])


def test_write_after_the_worker_died_draws_every_figure_here(problem, tmp_path):
    with Workers(warm_up_figures) as workers:
        result = cmp.compare(problem, grid=cmp.GRIDS["coarse"], jobs=2, workers=workers)
        for process in multiprocessing.active_children():
            process.kill()
            process.join(5.0)
        written = result.write(tmp_path / "dead", workers=workers)
    alone = result.write(tmp_path / "alone")
    _same_files(written, alone)
    assert workers.active is None


def test_compare_without_the_callers_workers_leaves_no_process(problem):
    result = cmp.compare(problem, grid=cmp.GRIDS["coarse"], nlp=False, jobs=2)
    assert result.bound is not None
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("formulation", ["basic", "exact"])
def test_dp_with_its_tables_in_a_thread_is_the_dp_without(formulation, monkeypatch):
    # 300 s on the coarse grid: the tables come in several blocks, the backward pass
    # waits for the thread's blocks from the last stage on
    from hevopt.dp.hev import grid as hev_grid

    started = []
    pipeline = hev_grid._Pipeline
    monkeypatch.setattr(hev_grid, "_Pipeline", lambda *a: started.append(len(a[1])) or pipeline(*a))
    problem = EMSProblem(
        cycles.load("udds").head(300.0), alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2
    )
    runs = {
        tables: dp_hev.solve(
            problem,
            formulation,
            cmp.GRIDS["coarse"],
            progress=False,
            store_cost_to_go=True,
            threads=1,
            tables_thread=tables,
        )
        for tables in (False, True)
    }
    one, two = runs[False], runs[True]
    assert len(started) == 1 and started[0] > 3, started  # one thread, for several blocks
    assert one.success and two.success
    assert two.cost == one.cost
    a, b = one.diagnostics["cost_to_go"], two.diagnostics["cost_to_go"]
    assert np.array_equal(a, b, equal_nan=True)
    for key in one.stages:
        assert np.array_equal(one.stages[key], two.stages[key], equal_nan=True), key
    for key in one.nodes:
        assert np.array_equal(one.nodes[key], two.nodes[key], equal_nan=True), key


def test_main_with_arguments_leaves_the_collector_unfrozen(monkeypatch):
    frozen = gc.get_freeze_count()
    assert main(["cycles", "--json"]) == 0
    assert gc.get_freeze_count() == frozen
    monkeypatch.setattr(sys, "argv", ["hevopt", "cycles", "--json"])
    interrupt = signal.getsignal(signal.SIGINT)  # main() takes Ctrl-C over: given back
    try:
        assert main() == 0  # the process's own command line: frozen on the way out
        assert gc.get_freeze_count() > frozen
    finally:
        gc.unfreeze()
        signal.signal(signal.SIGINT, interrupt)


END_SCRIPT = """
import atexit, sys
from hevopt.cli import main  # as the installed script: hevopt's main is __main__'s
atexit.register(print, "teardown ran")
sys.argv = ["hevopt", "cycles", "--json"]
sys.exit(main())
"""


def test_the_script_ends_the_process_itself_once_its_output_is_flushed():
    import json
    import subprocess

    out = subprocess.run([sys.executable, "-c", END_SCRIPT], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "teardown ran" not in out.stdout  # os._exit: no interpreter teardown
    assert {c["name"] for c in json.loads(out.stdout)} >= {"udds", "hwfet"}  # all flushed
    assert out.stderr == ""  # no leaked-semaphore warning either
