# SPDX-License-Identifier: MIT
"""The compiled per-stage loops of the engine change no number.

Three kernels of :mod:`hevopt.dp.engine._kernels` replace numpy passes on the
small arrays of every stage: the Illinois refinement of the boundary lines
(:mod:`~hevopt.dp.engine._kernels.illinois`), the checks of a block's model
outputs (:mod:`~hevopt.dp.engine._kernels.checks`) and the policy map at one
state (:mod:`~hevopt.dp.engine._kernels.policy`). Each repeats the numpy rule's
operations, so the comparison is ``np.array_equal`` / ``==`` with no tolerance:
each kernel on adversarial inputs (NaN residuals, equal residuals, landings on
and beyond the grid ends, signed zeros, holes, line partners, nearest
controls), and whole solves with the kernels switched off (their ``ENABLED``
flags) against switched on, on DPM's fishery (built for this work), DPM's HEV
and the two-state level-set problem (not): every map (cost-to-go, policy,
lines), the trajectory and the cost. Call counters show the kernels ran, so
the comparisons cannot pass vacuously.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt.dp import kernels
from hevopt.dp.engine import solve
from hevopt.dp.engine._kernels import checks as check_kernels
from hevopt.dp.engine._kernels import illinois as illinois_kernels
from hevopt.dp.engine._kernels import line_pass
from hevopt.dp.engine._kernels import policy as policy_kernels
from hevopt.dp.engine.costtogo import LineCostToGo
from hevopt.dp.engine.evaluation import evaluate_stage
from hevopt.dp.engine.grids import StateSpace
from hevopt.dp.engine.illinois import illinois
from hevopt.dp.engine.options import DPModelError, DPOptions
from hevopt.dp.engine.recursion import backward
from hevopt.dp.problems import dpm_examples, dpm_hev
from hevopt.problem import ContinuousState, Control, Problem, StageOutput

pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(
    not kernels.AVAILABLE, reason="HEVOPT_DP_NUMBA=0: the engine runs its numpy path"
)
MODULES = (illinois_kernels, check_kernels, policy_kernels, line_pass)


def _counted(monkeypatch, module, name, counts):
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        counts[name] = counts.get(name, 0) + 1
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_illinois_equals_the_numpy_iteration(seed):
    rng = np.random.default_rng(seed)
    n = 200
    a = rng.uniform(-2.0, 0.0, n)
    b = rng.uniform(0.0, 2.0, n)
    shift = rng.uniform(-1.5, 1.5, n)
    power = rng.choice([1.0, 3.0, 5.0], n)
    # adversarial entries: a NaN region, equal end residuals, a root on an end, a
    # bracket without a sign change, a zero-width bracket
    a[:5], b[:5] = 0.0, 0.0
    shift[5:10] = a[5:10]
    a[10:15] = b[10:15] = 1.0

    def f(x):
        with np.errstate(invalid="ignore"):
            r = np.sign(x - shift) * np.abs(x - shift) ** power
        r[(x > 1.2) & (np.arange(n) % 7 == 0)] = np.nan
        return r

    def masked(x, active):
        r = np.full(n, np.nan)
        r[active] = f(x)[active]
        return r

    fa, fb = f(a), f(b)
    fa[15:20] = fb[15:20] = 0.25  # equal residuals: the midpoint rule
    for use_mask in (False, True):
        residual = masked if use_mask else f
        settings = {"xtol": 1e-9, "ftol": 1e-12, "max_iter": 25, "masked": use_mask}
        numpy_root, numpy_calls = illinois(residual, a, b, fa, fb, **settings)
        root, calls = illinois(residual, a, b, fa, fb, compiled=True, **settings)
        assert calls == numpy_calls
        np.testing.assert_array_equal(root, numpy_root)


def _space(lo=0.0, hi=1.0, n=11):
    problem = Problem(
        model=lambda x, u, w, dt_s: None,
        states=[ContinuousState("x", np.linspace(lo, hi, n))],
        controls=[Control("u", np.linspace(-1.0, 1.0, 5))],
        n_stages=1,
        initial_state={"x": lo},
    )
    return StateSpace(problem)


@pytest.mark.parametrize("shape", [(7,), (4, 9), (1, 9), (6, 1)])
def test_compiled_checks_equal_the_numpy_checks(shape):
    space = _space(-0.0, 1.0)
    rng = np.random.default_rng(len(shape))
    x = {"x": rng.uniform(-0.2, 1.2, shape)}
    u = {"u": rng.uniform(-1.0, 1.0, shape)}
    step = 0.1

    def model(x, u):
        nxt = x["x"] + 0.3 * u["u"]
        flat = nxt.reshape(-1)
        # on and just beyond the grid ends (within and outside the slack), signed zero
        flat[:6] = [-0.0, 0.0, 1.0, 1.0 + 0.5e-9 * step, -2e-9 * step, 1.0 + 2e-9 * step][
            : flat.size
        ]
        cost = np.where(u["u"] > 0.8, np.inf, u["u"] ** 2)
        return StageOutput({"x": nxt}, cost, margins={"m": 0.9 - np.abs(u["u"])})

    for tol in (0.0, 0.05):
        a = evaluate_stage(space, model, 3, x, u, margin_tol=tol)
        b = evaluate_stage(space, model, 3, x, u, margin_tol=tol, compiled=True)
        assert a.shape == b.shape
        for name in ("cost", "feasible", "next_slot"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
        for va, vb in zip(a.next_cont + a.next_raw, b.next_cont + b.next_raw, strict=True):
            np.testing.assert_array_equal(vb, va)
            np.testing.assert_array_equal(np.signbit(vb), np.signbit(va))


@pytest.mark.parametrize("what", ["next", "cost"])
def test_compiled_checks_name_the_nan_as_numpy_does(what):
    space = _space()
    x = {"x": np.linspace(0.0, 1.0, 6)[:, None]}
    u = {"u": np.linspace(-1.0, 1.0, 5)[None, :]}

    def model(x, u):
        nxt = x["x"] + 0.0 * u["u"]
        cost = u["u"] ** 2 + 0.0 * x["x"]
        target = nxt if what == "next" else cost
        target[2, 3] = np.nan
        return StageOutput({"x": nxt}, cost)

    messages = []
    for compiled in (False, True):
        with pytest.raises(DPModelError) as error:
            evaluate_stage(space, model, 5, x, u, label="nan", compiled=compiled)
        messages.append(str(error.value))
    assert messages[0] == messages[1]
    assert "stage 5" in messages[0] and "x=0.4" in messages[0] and "u=0.5" in messages[0]


def _line_map(rng, n=21, slots=2):
    grid = np.linspace(0.0, 2.0, n)
    values = rng.uniform(0.0, 1.0, (slots, n))
    policy = rng.integers(0, 7, (slots, n)).astype(np.int32)
    values[:, :3] = np.inf  # below the lower line
    values[0, 10] = np.inf  # a hole
    policy[1, 12] = -1
    lower = np.array([0.31, 0.5])
    upper = np.array([1.77, 2.0])  # the second on the grid end
    return LineCostToGo(
        values,
        grid,
        lower,
        upper,
        rng.uniform(0, 1, slots),
        rng.uniform(0, 1, slots),
        1e-3,
        policy,
        policy_lower=np.array([2, -1], dtype=np.int32),
        policy_upper=np.array([5, 6], dtype=np.int32),
    )


@pytest.mark.parametrize("nearest", [frozenset(), frozenset({"b"})])
def test_compiled_policy_map_equals_the_numpy_rule(monkeypatch, nearest):
    rng = np.random.default_rng(3)
    ctg = _line_map(rng)
    controls = {"a": np.linspace(-1.0, 1.0, 7), "b": np.array([0.0, 1, 2, 3, 4, 5, 6])}
    counts = {}
    _counted(monkeypatch, policy_kernels, "line_control", counts)
    points = np.concatenate([np.linspace(-0.1, 2.1, 301), [0.31, 1.77, 1.0, 0.95, 1.05, 1.2]])
    for slot in (0, 1):
        for y in points:
            got = ctg.control([np.array(y)], np.array(slot), controls, nearest)
            monkeypatch.setattr(policy_kernels, "ENABLED", False)
            want = ctg.control([np.array(y)], np.array(slot), controls, nearest)
            monkeypatch.setattr(policy_kernels, "ENABLED", True)
            for name in controls:
                np.testing.assert_array_equal(got[name], want[name])
    assert counts["line_control"] == 2 * points.size


def _two_state_small():
    return dpm_examples.two_state(n_x=21, n_u=9)


CASES = {
    "fishery": lambda: dpm_examples.fishery(),
    "hev": lambda: dpm_hev.hev(),
    "two-state": _two_state_small,
}


def _maps(problem, options):
    result = backward(problem, options)
    fields = ("values", "policy", "lower", "upper", "value_lower", "value_upper", "level")
    fields += ("policy_lower", "policy_upper")
    return [{f: getattr(m, f, None) for f in fields} for m in result.maps]


@pytest.mark.parametrize("case", sorted(CASES))
def test_solves_equal_the_numpy_per_stage_path(monkeypatch, case):
    problem = CASES[case]()
    counts = {}
    for name in ("landings", "one_state", "row_minimum"):
        _counted(monkeypatch, check_kernels, name, counts)
    _counted(monkeypatch, illinois_kernels, "update", counts)
    _counted(monkeypatch, policy_kernels, "line_control", counts)
    _counted(monkeypatch, line_pass, "general_fix", counts)
    options = DPOptions(progress=False, store_cost_to_go=True)
    runs = []
    for enabled in (True, False):
        for module in MODULES:
            monkeypatch.setattr(module, "ENABLED", enabled)
        maps = _maps(problem, options)
        # "auto" is the better of these two rollouts: equal rollouts, equal choice
        sols = {mode: solve(problem, options, forward=mode) for mode in ("value", "policy")}
        runs.append((maps, sols))
    (maps, sols), (numpy_maps, numpy_sols) = runs
    for got, want in zip(maps, numpy_maps, strict=True):
        for field, value in want.items():
            if value is None:
                assert got[field] is None
            else:
                np.testing.assert_array_equal(got[field], value, err_msg=field)
    for mode, sol in sols.items():
        want = numpy_sols[mode]
        assert (repr(sol.cost), sol.success) == (repr(want.cost), want.success), mode
        assert sol.success, mode
        for name, values in want.nodes.items():
            np.testing.assert_array_equal(sol.nodes[name], values)
        for name, values in want.stages.items():
            np.testing.assert_array_equal(sol.stages[name], values)
    assert counts.get("landings", 0) + counts.get("one_state", 0) > 0
    if case != "two-state":  # boundary lines: the refinement and the policy map ran compiled
        assert counts.get("update", 0) > 0 and counts.get("line_control", 0) > 0
        assert counts.get("row_minimum", 0) > 0 and counts.get("general_fix", 0) > 0


def test_compiled_bellman_minimum_equals_numpy():
    from hevopt.dp.engine.evaluation import StageEval, bellman_minimum

    rng = np.random.default_rng(7)
    shape = (40, 9)
    cost = rng.choice([0.5, 1.0, 2.0, np.inf], shape)
    landing = rng.choice([0.0, 1.5, -0.5, np.inf, np.nan], shape)
    feasible = rng.random(shape) < 0.7
    cost[0], landing[0], feasible[0] = 1.0, 1.0, True  # ties: the first one
    feasible[1] = False  # none feasible: control 0 at +inf
    cost[2, 4], feasible[2, 4] = np.nan, True  # a NaN sum comes first, as in np.argmin
    for row_cost in (cost, cost[:1]):  # a full and a broadcast stage cost
        ev = StageEval([], [], np.zeros(shape, dtype=np.intp), row_cost, feasible, None, shape)
        numpy_best, numpy_q = bellman_minimum(ev, landing)
        best, q = bellman_minimum(ev, landing, compiled=True)
        np.testing.assert_array_equal(best, numpy_best)
        np.testing.assert_array_equal(q, numpy_q)
