# SPDX-License-Identifier: MIT
"""Runs of backward stages in one compiled loop (:mod:`hevopt.dp.engine.runs`).

A run must not change a single number: every test solves with the runs and
without them (``runs.ENABLED``, the per-stage path) and compares every stage's
cost-to-go, level set and policy map and the rollout bit for bit
(``np.array_equal``, signs of zeros included). The problems are the engine's
analytic ones, DPM's two-state problem, and problems built to break a run:
stage inputs that change from stage to stage (several stored entries in one
run), a memory cap that cuts the runs, a model that reads the stage index, a
NaN at one stage input, several discrete slots and three continuous states.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt.dp import kernels
from hevopt.dp.engine import runs, solve
from hevopt.dp.engine.options import DPModelError, DPOptions
from hevopt.dp.engine.recursion import backward
from hevopt.dp.problems import analytic, dpm_examples
from hevopt.problem import ContinuousState, Control, DiscreteState, Problem, StageOutput

pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(
    not kernels.AVAILABLE, reason="HEVOPT_DP_NUMBA=0: the engine runs its numpy path"
)


def _same_array(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
        return False
    return a.dtype.kind != "f" or np.array_equal(np.signbit(a), np.signbit(b))


def _both(problem, monkeypatch, **options):
    """``{enabled: (backward result, solution)}`` with and without the runs."""
    opts = DPOptions(progress=False, **options)
    out = {}
    for enabled in (False, True):
        monkeypatch.setattr(runs, "ENABLED", enabled)
        out[enabled] = (backward(problem, opts), solve(problem, opts))
    return out


def _assert_same(out):
    (b0, s0), (b1, s1) = out[False], out[True]
    assert b0.compiled_stages == 0
    for m0, m1 in zip(b0.maps, b1.maps, strict=True):
        assert type(m0) is type(m1)
        assert _same_array(m0.values, m1.values)
        assert _same_array(getattr(m0, "level", None), getattr(m1, "level", None))
        assert _same_array(m0.policy, m1.policy)
    assert _same_array(s0.cost, s1.cost) and s0.success == s1.success
    for name in s0.nodes:
        assert _same_array(s0.nodes[name], s1.nodes[name])
    for name in s0.stages:
        assert _same_array(s0.stages[name], s1.stages[name])
    # the maps of a run hold no per-stage caches of the cubic's nodes: fewer bytes
    own = ("backward_loop", "stored_maps_bytes")
    assert s1.diagnostics["stored_maps_bytes"] <= s0.diagnostics["stored_maps_bytes"]
    d0 = {k: v for k, v in s0.diagnostics.items() if k not in own}
    d1 = {k: v for k, v in s1.diagnostics.items() if k not in own}
    assert repr(d0) == repr(d1)  # evaluations, reused stages and Bellman points included
    return b1


def _transfer(n_stages=30, n_x=41, n_u=11, exogenous=None, reads_k=False, slots=False):
    """``x+ = x + s u`` (``s`` an exogenous scale), cost ``s u^2``; optionally a slot."""
    u_max = 1.0 / n_stages

    def model(x, u, w, dt_s):
        scale = 1.0 + w.get("a", 0.0)
        if reads_k:
            scale = scale + 0.01 * w["k"]
        out = {"x": x["x"] + scale * u["u"]}
        cost = scale * u["u"] ** 2 + 0.0 * np.sqrt(scale)  # NaN where a < -1
        if slots:  # the slot flips when the control is positive, at a price
            flip = u["u"] > 0.0
            out["d"] = np.where(flip, 1.0 - x["d"], x["d"]) + 0.0 * x["x"]
            cost = cost + 0.1 * u_max**2 * flip
        return StageOutput(out, cost)

    states = [ContinuousState("x", np.linspace(-0.2, 0.8, n_x))]
    if slots:
        states.append(DiscreteState("d", np.array([0.0, 1.0])))
    return Problem(
        model=model,
        states=states,
        controls=[Control("u", np.linspace(-u_max, u_max, n_u))],
        n_stages=n_stages,
        initial_state={"x": 0.0, **({"d": 0.0} if slots else {})},
        exogenous=exogenous or {},
        terminal_box={"x": (0.5, 0.6)},
        name="transfer",
    )


def _plane(n_stages=12):
    """Two continuous states and a discrete one that flips with the sign of ``v``."""

    def model(x, u, w, dt_s):
        flip = u["v"] > 0.0
        nxt = {
            "x": x["x"] + u["u"],
            "y": 0.95 * x["y"] + u["v"],
            "d": np.where(flip, 1.0 - x["d"], x["d"]) + 0.0 * x["x"],
        }
        return StageOutput(nxt, u["u"] ** 2 + (u["v"] - 0.02) ** 2 + 0.001 * x["d"])

    grid = np.linspace(-0.3, 0.6, 13)
    step = np.linspace(-0.1, 0.1, 5)
    return Problem(
        model=model,
        states=[
            ContinuousState("x", grid),
            ContinuousState("y", grid),
            DiscreteState("d", np.array([0.0, 1.0])),
        ],
        controls=[Control("u", step), Control("v", step)],
        n_stages=n_stages,
        initial_state={"x": 0.0, "y": 0.0, "d": 0.0},
        terminal_box={"x": (0.3, 0.4), "y": (0.1, 0.2)},
        name="plane with a slot",
    )


@pytest.mark.parametrize("rule", ["linear", "cubic"])
@pytest.mark.parametrize("boundary", ["levelset", "none"])
def test_a_time_invariant_problem_is_one_run_with_the_per_stage_numbers(
    boundary, rule, monkeypatch
):
    from hevopt.dp.engine._kernels import runs as run_kernels

    problem, _ = analytic.scalar_transfer(n_stages=200)
    before = run_kernels.CALLS["run_stages"]
    options = {"boundary": boundary, "kernel_threads": 1, "interpolation": rule}
    b = _assert_same(_both(problem, monkeypatch, **options))
    # the level set's last stage reads the exact terminal set (no compiled pass there)
    assert b.compiled_stages == (199 if boundary == "levelset" else 200)
    assert b.compiled_runs == 1
    assert run_kernels.CALLS["run_stages"] >= before + 2
    sol = solve(problem, progress=False, **options)
    assert sol.diagnostics["backward_loop"] == {
        "compiled_runs": 1,
        "compiled_stages": b.compiled_stages,
        "per_stage": 200 - b.compiled_stages,
    }


@pytest.mark.parametrize("rule", ["linear", "cubic"])
@pytest.mark.parametrize("forward", ["value", "policy"])
def test_the_analytic_problems_and_dpm_two_state(forward, rule, monkeypatch):
    cases = [
        analytic.two_state_transfer(n_stages=20, n_x=21, n_u=9)[0],
        analytic.min_effort_double_integrator()[0],
        dpm_examples.two_state(n_stages=20),
    ]
    for problem in cases:
        options = {"forward": forward, "kernel_threads": 1, "interpolation": rule}
        b = _assert_same(_both(problem, monkeypatch, **options))
        assert b.compiled_stages == problem.n_stages - 1


@pytest.mark.parametrize("rule", ["linear", "cubic"])
def test_stage_inputs_that_change_share_one_run(rule, monkeypatch):
    rng = np.random.default_rng(7)
    a = rng.choice([0.0, 0.25, 0.5, -0.25], size=40)  # four entries, in no order
    problem = _transfer(n_stages=40, exogenous={"a": a})
    options = {"boundary": "levelset", "store_policy": True, "interpolation": rule}
    b = _assert_same(_both(problem, monkeypatch, **options))
    assert b.compiled_runs == 1 and b.compiled_stages == 39


def test_a_memory_cap_cuts_the_runs(monkeypatch):
    from hevopt.dp.engine.reuse import LocatedStage

    a = np.tile([0.0, 0.25, 0.5], 10)
    problem = _transfer(n_stages=30, exogenous={"a": a})
    entry = LocatedStage.nbytes_for(41, 11, 1)
    out = _both(problem, monkeypatch, boundary="none", reuse_max_bytes=int(2.5 * entry))
    b = _assert_same(out)
    assert b.compiled_runs > 1 and b.compiled_stages == 30
    # below one entry nothing is stored: every stage per stage
    b = _assert_same(_both(problem, monkeypatch, boundary="none", reuse_max_bytes=entry - 1))
    assert b.compiled_stages == 0


@pytest.mark.parametrize("boundary", ["levelset", "none"])
def test_a_model_that_reads_the_stage_index_leaves_the_runs(boundary, monkeypatch):
    b = _assert_same(_both(_transfer(reads_k=True), monkeypatch, boundary=boundary))
    # the first stage located learns that the model read w["k"]: at most that one stage
    assert b.compiled_stages <= 1


@pytest.mark.parametrize("rule", ["linear", "cubic"])
def test_discrete_slots_and_three_continuous_states(rule, monkeypatch):
    problem = _transfer(slots=True)
    b = _assert_same(_both(problem, monkeypatch, boundary="levelset", interpolation=rule))
    assert b.compiled_stages == 29
    problem = analytic.rate_transfer(n_stages=20, n_x=21, n_u=5)[0]
    b = _assert_same(_both(problem, monkeypatch, boundary="none", interpolation=rule))
    assert b.compiled_stages == 20
    b = _assert_same(_both(_plane(), monkeypatch, interpolation=rule, forward="policy"))
    assert b.compiled_stages == 11
    if rule == "cubic":
        return  # the cubic kernel covers one and two continuous states

    def model(x, u, w, dt_s):
        nxt = {"x": x["x"] + u["u"], "y": x["y"] - u["u"], "z": 0.9 * x["z"] + u["u"]}
        return StageOutput(nxt, u["u"] ** 2 + 0.0 * x["y"])

    grid = np.linspace(-1.0, 1.0, 9)
    problem = Problem(
        model=model,
        states=[ContinuousState(n, grid) for n in ("x", "y", "z")],
        controls=[Control("u", np.linspace(-0.2, 0.2, 5))],
        n_stages=12,
        initial_state={"x": 0.0, "y": 0.0, "z": 0.0},
        terminal_box={"x": (0.5, 1.0), "y": (-1.0, -0.5), "z": (-1.0, 1.0)},
        name="three states",
    )
    b = _assert_same(_both(problem, monkeypatch, forward="policy"))
    assert b.compiled_stages == 11


def test_a_nan_at_a_later_stage_input_is_reported_as_per_stage(monkeypatch):
    a = np.zeros(30)
    a[4] = -5.0  # stage 4's model gives NaN costs at feasible pairs
    problem = _transfer(exogenous={"a": a})
    messages = []
    for enabled in (False, True):
        monkeypatch.setattr(runs, "ENABLED", enabled)
        with pytest.raises(DPModelError) as error:
            solve(problem, boundary="none", progress=False)
        messages.append(str(error.value))
    assert messages[0] == messages[1] and "stage 4" in messages[0]


def test_where_the_runs_do_not_apply(monkeypatch):
    problem = _transfer()
    # boundary lines, the numpy path, no reuse: every stage per stage
    for options in (
        {"boundary": "line"},
        {"boundary": "none", "compiled": False},
        {"boundary": "none", "reuse_evaluations": False},
    ):
        b = _assert_same(_both(problem, monkeypatch, **options))
        assert b.compiled_stages == 0, options
    # large stages with threads keep the threaded per-stage pass
    monkeypatch.setattr(runs, "THREADED_MIN_PAIRS", 41 * 11)
    b = _assert_same(_both(problem, monkeypatch, boundary="none", kernel_threads=2))
    assert b.compiled_stages == 0
    b = _assert_same(_both(problem, monkeypatch, boundary="none", kernel_threads=1))
    assert b.compiled_stages == 30


def test_the_boundary_line_problems_report_the_per_stage_path():
    sol = solve(dpm_examples.fishery(n_stages=21), progress=False)
    assert sol.diagnostics["backward_loop"] == {
        "compiled_runs": 0,
        "compiled_stages": 0,
        "per_stage": 21,
    }


@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("n_slots", [1, 3])
@pytest.mark.parametrize("level_set", [False, True])
def test_the_compiled_forward_landing_is_the_landing_rule(m, n_slots, level_set):
    from types import SimpleNamespace

    from hevopt.dp.engine import stage
    from hevopt.dp.engine.costtogo import LevelSetCostToGo, NaiveCostToGo

    rng = np.random.default_rng(11 + m + 10 * n_slots)
    grids = [np.linspace(-1.0, 1.0, n) for n in (7, 5, 4)[:m]]
    table = rng.uniform(0.0, 2.0, (n_slots, *(g.size for g in grids)))
    # infeasible nodes (a fifth), and a level set that cuts through the feasible ones
    values = np.where(rng.uniform(size=table.shape) < 0.2, np.inf, table)
    level = np.where(np.isfinite(values), table - 1.25, np.inf)
    if level_set:
        ctg = LevelSetCostToGo(values, level, grids, 0.0)
    else:
        ctg = NaiveCostToGo(values, grids)
    rows, n_u = 9, 13
    # landings anywhere in the grid, on nodes and a round-off away from them
    points = []
    for g in grids:
        p = rng.uniform(g[0], g[-1], (rows, n_u))
        on = rng.uniform(size=p.shape) < 0.3
        p[on] = rng.choice(g, on.sum()) + rng.choice([0.0, 1e-12, -1e-12], on.sum())
        points.append(np.clip(p, g[0], g[-1]))
    slot = rng.integers(0, n_slots, (rows, n_u))
    feasible = rng.uniform(size=(rows, n_u)) < 0.8
    ev = SimpleNamespace(next_cont=points, next_slot=slot, feasible=feasible, shape=(rows, n_u))
    from hevopt.dp.engine._kernels import cached

    before = cached.CALLS["landing_rows"]
    fast = stage.forward_landing(ctg, ev, False, True)
    assert cached.CALLS["landing_rows"] == before + 1
    rule = ctg.landing(points, slot)
    assert np.all(np.isinf(fast[~feasible]))
    assert _same_array(fast[feasible], rule[feasible])
    # numpy path and the cubic: the rule itself
    assert _same_array(stage.forward_landing(ctg, ev, False, False), rule)
    assert np.isfinite(rule[feasible]).any() and np.isinf(rule[feasible]).any()
