# SPDX-License-Identifier: MIT
"""Accuracy of the generic DP engine against analytic optima.

The problems are those of :mod:`hevopt.dp.problems.analytic`, each with an exact
discretisation and its optimum derived there: minimum-energy transfers ``x+ = x
+ u``, cost ``u^2``, into a terminal interval or box (``J* = 0.25 / N`` per
distance 0.5, Jensen), the transfer with a rate penalty on a discrete state, and
the minimum-effort double integrator with its bang-off-bang optimum. Every error
is the DP's own. The interpolation rules of :func:`hevopt.dp.engine.costtogo.cubic.catmull_rom`
are checked against polynomials they must reproduce.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hevopt.dp import interp
from hevopt.dp.engine import solve
from hevopt.dp.engine.costtogo.cubic import catmull_rom
from hevopt.dp.problems import analytic
from hevopt.problem import Problem, StageOutput


def _transfer(n_stages: int, n_x: int = 201, n_u: int = 21) -> tuple[Problem, float]:
    return analytic.scalar_transfer(n_stages, n_x, n_u)


def _two_state(n_stages: int, n_x: int, n_u: int) -> tuple[Problem, float]:
    return analytic.two_state_transfer(n_stages, n_x, n_u)


def test_catmull_rom_reproduces_quadratics_next_to_infeasible_nodes():
    grid = np.linspace(0.0, 1.0, 11)
    f = 3.0 * (grid - 0.37) ** 2 + 0.5
    table = f[None, :].copy()
    table[0, 5] = np.inf
    points = np.random.default_rng(1).uniform(0.0, 1.0, 400)
    linear = interp.multilinear(table, [grid], [points])
    cubic = catmull_rom(table, [grid], [points], linear=linear)
    exact = 3.0 * (points - 0.37) ** 2 + 0.5
    finite = np.isfinite(linear)
    # feasibility is the linear rule's: infinite exactly where a weighted corner is
    assert np.array_equal(np.isfinite(cubic), finite)
    assert finite.sum() > 200
    # cubic inside, quadratic next to the infinite node and at the grid ends: all exact
    # for a quadratic (1e-12: round-off of the weights)
    assert np.max(np.abs(cubic[finite] - exact[finite])) < 1e-12
    # the linear interpolant is not (its error is up to f'' h^2 / 8 = 3.75e-3)
    assert np.max(np.abs(linear[finite] - exact[finite])) > 1e-3


def test_catmull_rom_two_dimensional_quadratic():
    gx, gy = np.linspace(-1.0, 1.0, 9), np.linspace(0.0, 2.0, 7)
    mx, my = np.meshgrid(gx, gy, indexing="ij")

    def f(x, y):
        return x**2 + 0.7 * x * y - 2.0 * y**2 + y

    table = f(mx, my)[None]
    rng = np.random.default_rng(2)
    px, py = rng.uniform(-1.0, 1.0, 300), rng.uniform(0.0, 2.0, 300)
    cubic = catmull_rom(table, [gx, gy], [px, py])
    # tensor products of the 1-D rules reproduce x^a y^b with a, b <= 2 (round-off 1e-12)
    assert np.max(np.abs(cubic - f(px, py))) < 1e-12


@pytest.mark.parametrize("shape", [(2, 12), (2, 9, 7), (1, 3, 4)])
def test_stencil_codes_are_the_first_usable_choice_of_catmull_rom(shape):
    import itertools

    from hevopt.dp.engine.costtogo.cubic import _stencil_variant, stencil_codes

    rng = np.random.default_rng(sum(shape))
    usable = rng.uniform(size=shape) < 0.75
    codes = stencil_codes(usable)
    m = len(shape) - 1
    spans = [(first, len(w)) for first, w in (_stencil_variant(np.zeros(1), c) for c in range(3))]
    for node in itertools.product(*map(range, shape)):
        expected = 3**m  # no stencil of usable nodes inside the grid: the linear value
        for code, choice in enumerate(itertools.product(range(3), repeat=m)):
            boxes = [
                range(i + spans[c][0], i + spans[c][0] + spans[c][1])
                for i, c in zip(node[1:], choice, strict=True)
            ]
            sizes = zip(boxes, shape[1:], strict=True)
            inside = all(b.start >= 0 and b.stop <= n for b, n in sizes)
            if inside and all(usable[(node[0], *p)] for p in itertools.product(*boxes)):
                expected = code
                break
        assert codes[node] == expected, node


def test_scalar_transfer_meets_the_analytic_optimum_at_201_by_21():
    problem, optimum = _transfer(1000)
    sol = solve(problem, boundary="line", interpolation="cubic", progress=False)
    assert sol.success, sol.message
    # any control sequence but the constant one costs >= 2 du^2 = 8e-5 relative more, so
    # 5e-5 (the target) means the DP found the optimum itself
    assert abs(sol.cost - optimum) / optimum <= 5e-5
    assert 0.5 - 1e-9 <= sol.nodes["x"][-1] <= 0.6 + 1e-9
    # the cost-to-go at x0: 4.1e-2 high with linear interpolation, 4.3e-3 with the cubic
    assert 0.0 <= sol.metrics["cost_to_go_initial"] / optimum - 1.0 <= 1e-2


def test_cubic_cost_to_go_is_more_accurate_than_linear():
    problem, optimum = _transfer(200)
    errors = {}
    for rule in ("linear", "cubic"):
        sol = solve(problem, boundary="line", interpolation=rule, progress=False)
        assert sol.success, sol.message
        errors[rule] = abs(sol.metrics["cost_to_go_initial"] / optimum - 1.0)
    # measured 2.7e-2 (linear: the interpolation error of a convex cost-to-go adds up over
    # 200 stages that each move half a cell) and 3.9e-3 (cubic); bounds with margin
    assert errors["linear"] > 2e-2
    assert errors["cubic"] < 1e-2


@pytest.mark.parametrize("rule", ["linear", "cubic"])
def test_policy_forward_ends_inside_the_terminal_box(rule):
    problem, optimum = _two_state(40, 21, 11)
    sol = solve(problem, forward="policy", interpolation=rule, progress=False)
    assert sol.success, sol.message
    for name, (low, high) in problem.terminal_box.items():
        assert low - 1e-9 <= sol.nodes[name][-1] <= high + 1e-9
    # the interpolated control of the last stage misses the box on this grid: the guard
    # re-optimised that stage (without it the rollout ended outside); so are the stages
    # whose cell has a corner outside the level set (36 and 38 with the linear rule)
    assert sol.diagnostics["policy_fallback_stages"][-1] == 39
    # 21 x 21 nodes, 11 x 11 controls: coarse; measured 5.4e-2 and 6.4e-2 (3.5e-2 and
    # 3.2e-2 when the policy of the nearest misses was interpolated next to the edge, which
    # on DPM's two-state problem left the feasible set: tests/test_dp_dpm.py)
    assert abs(sol.cost - optimum) / optimum < 7e-2


@pytest.mark.slow
@pytest.mark.parametrize("forward", ["value", "policy"])
def test_two_state_transfer_both_forward_modes_end_in_the_box(forward):
    problem, optimum = _two_state(50, 51, 21)
    sol = solve(problem, forward=forward, interpolation="cubic", progress=False)
    assert sol.success, sol.message
    for name, (low, high) in problem.terminal_box.items():
        assert low - 1e-9 <= sol.nodes[name][-1] <= high + 1e-9
    # measured at N = 50: value 4.1e-3, policy 3.0e-3 (cubic); linear gives 1.2e-2 for the
    # value forward. 6e-3: the measured error with margin
    assert abs(sol.cost - optimum) / optimum < 6e-3


@pytest.mark.parametrize("rule", ["linear", "cubic"])
def test_threads_and_blocks_do_not_change_the_result(rule):
    problem, _ = _two_state(12, 21, 7)
    one = solve(problem, interpolation=rule, threads=1, progress=False, store_cost_to_go=True)
    many = solve(
        problem,
        interpolation=rule,
        threads=2,
        max_block_elements=500,
        progress=False,
        store_cost_to_go=True,
    )
    # blocks are independent: the same numbers bit for bit, whatever the split
    np.testing.assert_array_equal(one.diagnostics["cost_to_go"], many.diagnostics["cost_to_go"])
    assert one.cost == many.cost


def test_threads_keep_the_boundary_lines():
    # the scalar transfer with the previous control as a discrete state and a rate cost
    problem, _ = analytic.rate_transfer(40, 41, 11, weight=5.0, u_prev_initial=0.0)
    one = solve(problem, boundary="line", threads=1, progress=False, store_cost_to_go=True)
    many = solve(
        problem,
        boundary="line",
        threads=2,
        max_block_elements=1000,  # two slots of 41 nodes per block: six blocks per stage
        progress=False,
        store_cost_to_go=True,
    )
    assert one.success, one.message
    np.testing.assert_array_equal(one.diagnostics["cost_to_go"], many.diagnostics["cost_to_go"])
    assert one.diagnostics["boundary_lines"] == many.diagnostics["boundary_lines"]
    assert one.cost == many.cost


def test_line_iteration_options_are_used():
    # a curved transition x+ = x + u - c x^2: the linear estimate of step 1 is off inside
    # the cell, the refined line point is the root of x + u_max - c x^2 = 0.5
    c, n = 0.05, 20
    problem, _ = _transfer(n, 41, 11)
    u_max = float(problem.controls[0].grid[-1])

    def model(x, u, w, dt_s):
        return StageOutput({"x": x["x"] + u["u"] - c * x["x"] ** 2}, u["u"] ** 2)

    problem = dataclasses.replace(problem, model=model)
    exact = (1.0 - np.sqrt(1.0 - 4.0 * c * (0.5 - u_max))) / (2.0 * c)
    errors = {}
    for max_iter in (0, 60):
        sol = solve(problem, boundary="line", line_max_iter=max_iter, progress=False)
        assert sol.success, sol.message
        errors[max_iter] = abs(sol.diagnostics["boundary_lines"]["x_lower"][n - 1] - exact)
    assert errors[60] < 1e-9  # root finding to 1e-12 grid steps (1e-9: round-off of the root)
    assert errors[0] > 1e-6  # the chord of one cell of 0.025 on a curve of c = 0.05
    with pytest.raises(ValueError, match="line_max_iter"):
        solve(problem, line_max_iter=-1, progress=False)


def _transfer_levelset(n_stages: int = 200) -> tuple[Problem, float]:
    """The scalar transfer on 51 nodes, posed for the level-set method (u_max = 1 / N)."""
    problem, optimum = _transfer(n_stages, 51, 21)
    return problem, optimum


@pytest.mark.parametrize(
    ("forward", "tolerance"),
    # measured with refine_tail = 48: value 3.6e-3, policy 4.4e-3; the coarse rollouts are
    # 3.0e-2 and 2.9e-2 above the optimum. (With the terminal level set floored at -1 grid
    # step, as before issue 28, this 1-D case gave 2e-16 and 2.3e-3, but DPM's two-state
    # problem and the 2-D transfer lost 1.6e-2 and up to 2.3e-2 to it: one state is posed
    # with boundary lines by default, so the 2-D figures decide.)
    [("value", 4e-3), ("policy", 5e-3)],
)
def test_tail_refinement_recovers_the_optimum_of_the_level_set(forward, tolerance):
    problem, optimum = _transfer_levelset()
    common = dict(boundary="levelset", interpolation="cubic", forward=forward, progress=False)
    coarse = solve(problem, **common)
    refined = solve(problem, refine_tail=48, **common)
    assert coarse.success and refined.success, (coarse.message, refined.message)
    # without the refinement the last stages, each moving an eighth of a cell next to the
    # box, arrive late and rush: 1.7e-2 and more above the optimum (the old behaviour)
    assert (coarse.cost - optimum) / optimum > 1e-2
    assert -1e-12 <= (refined.cost - optimum) / optimum <= tolerance
    report = refined.diagnostics["refined_tail"]
    assert report["accepted"] and report["stages"] == 48
    # the refined tail is what the rollout costs from stage N - 48 on (replayed on the model)
    tail = float(np.sum(refined.stages["stage_cost"][-48:]))
    assert tail == pytest.approx(report["refined_tail_cost"], rel=1e-12)
    assert 0.5 - 1e-9 <= refined.nodes["x"][-1] <= 0.6 + 1e-9
    assert refined.diagnostics["model_evaluations"] > coarse.diagnostics["model_evaluations"]


def test_tail_refinement_keeps_a_better_coarse_tail():
    # with boundary lines the coarse rollout is already the optimum (exact to round-off):
    # the refined tail cannot beat it, so the rollout is the coarse one, unchanged
    problem, optimum = _transfer(200, 51, 21)
    coarse = solve(problem, boundary="line", interpolation="cubic", progress=False)
    refined = solve(problem, boundary="line", interpolation="cubic", refine_tail=16, progress=False)
    assert abs(coarse.cost - optimum) / optimum < 1e-12
    assert refined.cost == coarse.cost
    assert refined.diagnostics["refined_tail"]["accepted"] is False
    with pytest.raises(ValueError, match="refine_tail"):
        solve(problem, refine_tail=-1, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("forward", ["value", "policy"])
def test_two_state_box_at_51_by_51_meets_the_target(forward):
    # the benchmark problem: 51 x 51 states, 21 x 21 controls, 200 stages (a stage moves
    # an eighth of a cell); target 3e-3 for both forward modes, ending inside the box
    problem, optimum = _two_state(200, 51, 21)
    sol = solve(problem, forward=forward, interpolation="cubic", refine_tail=48, progress=False)
    assert sol.success, sol.message
    for name, (low, high) in problem.terminal_box.items():
        assert low - 1e-9 <= sol.nodes[name][-1] <= high + 1e-9
    # measured: value 2e-16 (the optimum), policy 2.1e-3; without the refinement 1.55e-2
    # and 1.8e-2 (refine_tail=32: 6.9e-4 and 3.4e-3)
    assert -1e-12 <= (sol.cost - optimum) / optimum <= 3e-3
    assert sol.diagnostics["refined_tail"]["accepted"]


def _compiled_cases():
    discrete, _ = analytic.rate_transfer(20, 26, 5, weight=5.0, u_prev_initial=0.0)
    return [
        (_two_state(12, 21, 7)[0], "levelset"),
        (_transfer(30, 51, 11)[0], "levelset"),
        (_transfer(30, 51, 11)[0], "none"),
        (discrete, "levelset"),
    ]


@pytest.mark.parametrize("rule", ["linear", "cubic"])
@pytest.mark.parametrize("case", range(4))
def test_compiled_kernel_and_numpy_path_agree(case, rule):
    pytest.importorskip("numba")  # a dependency; the numpy path is the fallback without it
    from hevopt.dp import kernels
    from hevopt.dp.engine._kernels import cached as cached_kernels

    if not kernels.AVAILABLE:
        pytest.skip("HEVOPT_DP_NUMBA=0: no compiled path to compare")
    problem, boundary = _compiled_cases()[case]
    before = cached_kernels.CALLS["cached_rows"]
    runs = {
        compiled: solve(
            problem,
            boundary=boundary,
            interpolation=rule,
            compiled=compiled,
            store_cost_to_go=True,
            progress=False,
        )
        for compiled in (False, True)
    }
    numpy_path, kernel = runs[False].diagnostics, runs[True].diagnostics
    a, b = numpy_path["cost_to_go"], kernel["cost_to_go"]
    # the kernel repeats the numpy rules operation for operation: same infeasible nodes,
    # values within 1e-12 relative (bit for bit in practice)
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    finite = np.isfinite(a)
    assert np.all(np.abs(a[finite] - b[finite]) <= 1e-12 * np.maximum(1.0, np.abs(a[finite])))
    for name, table in numpy_path["policy"].items():
        np.testing.assert_array_equal(table, kernel["policy"][name])
    if "level_set" in numpy_path:
        np.testing.assert_allclose(numpy_path["level_set"], kernel["level_set"], rtol=1e-12)
    assert runs[True].cost == pytest.approx(runs[False].cost, rel=1e-12)
    # the compiled run took its stages in the pass over reused landings, per stage or in
    # the compiled runs (time-invariant model: all but the first one or two stages), so the
    # comparison is not vacuous
    in_runs = runs[True].diagnostics["backward_loop"]["compiled_stages"]
    assert cached_kernels.CALLS["cached_rows"] + in_runs >= before + problem.n_stages - 2
    assert runs[True].diagnostics["reused_stages"] >= problem.n_stages - 2
    # and the per-block kernel (no reuse) gives the same numbers bit for bit
    block = solve(
        problem,
        boundary=boundary,
        interpolation=rule,
        reuse_evaluations=False,
        store_cost_to_go=True,
        progress=False,
    )
    assert np.array_equal(block.diagnostics["cost_to_go"], b)
    assert block.diagnostics["reused_stages"] == 0


def test_tail_refinement_with_a_discrete_state_reaches_the_optimum():
    # the transfer with a rate penalty 50 (u - u_prev)^2 and the previous control as a
    # discrete state starting at the optimal 0.5 / N: the constant control stays optimal,
    # J* = 0.25 / N; boundary lines per slot, 51 nodes, 100 stages of half a cell
    n = 100
    problem, optimum = analytic.rate_transfer(n, 51, 21, weight=50.0)
    common = dict(boundary="line", progress=False)
    coarse = solve(problem, **common)
    refined = solve(problem, refine_tail=32, **common)
    assert coarse.success and refined.success
    # measured 9.2e-2 without the refinement, 5e-16 with it (1e-9: round-off over 100 stages)
    assert (coarse.cost - optimum) / optimum > 5e-2
    assert abs(refined.cost - optimum) / optimum < 1e-9
    assert np.all(refined.stages["u"] == pytest.approx(0.5 / n, rel=1e-9))


BANG_CASES = [(20, 2, 21, 2), (40, 3, 41, 2), (30, 4, 11, 4)]  # stages, peak, controls, x nodes


@pytest.mark.parametrize("forward", ["value", "policy"])
@pytest.mark.parametrize("case", BANG_CASES)
def test_min_effort_double_integrator_is_bang_off_bang_and_exact(case, forward):
    # two states, a terminal box and a bang-off-bang optimum J* = 2 peak whose states are
    # grid nodes: the linear interpolant of the convex cost-to-go lies above it, so the DP
    # finds the optimum itself, to round-off (1e-12 relative over <= 40 stages)
    n_stages, peak, n_u, x_nodes = case
    problem, optimum = analytic.min_effort_double_integrator(n_stages, peak, n_u, x_nodes)
    sol = solve(problem, interpolation="linear", forward=forward, progress=False)
    assert sol.success, sol.message
    assert abs(sol.cost - optimum) <= 1e-12 * optimum
    u = sol.stages["u"]
    expected = np.zeros(n_stages)
    expected[:peak], expected[n_stages - peak :] = 1.0, -1.0
    np.testing.assert_array_equal(u, expected)
    # the model's own rollout ends in the terminal box
    x = v = 0.0
    for uk in u:
        x, v = x + v + 0.5 * uk, v + uk
    (x_low, x_high), (v_low, v_high) = problem.terminal_box["x"], problem.terminal_box["v"]
    assert x_low <= x <= x_high and v_low <= v <= v_high
    assert sol.nodes["x"][-1] == pytest.approx(x, abs=1e-12)


def test_min_effort_double_integrator_cubic_on_a_kinked_cost_to_go():
    # the cubic is for smooth costs-to-go: on the coarse control grid the optimal states
    # are nodes and it is exact too; on the fine one (controls of 0.05 landing between
    # velocity nodes) its overshoot at the kinks of this L1 cost-to-go costs 1.7e-2
    # (value forward) and 6.3e-3 (policy), measured: a figure to keep, not a goal
    problem, optimum = analytic.min_effort_double_integrator(20, 2, 21, 2)
    assert solve(problem, interpolation="cubic", progress=False).cost == pytest.approx(optimum)
    problem, optimum = analytic.min_effort_double_integrator(40, 3, 41, 2)
    for forward, bound in (("value", 3e-2), ("policy", 1.5e-2)):
        sol = solve(problem, interpolation="cubic", forward=forward, progress=False)
        assert sol.success, sol.message
        assert 0.0 <= (sol.cost - optimum) / optimum <= bound  # feasible: never below J*


def test_analytic_problems_refuse_bad_sizes_in_one_line():
    cases = [
        (analytic.scalar_transfer, (0,), "n_stages"),
        (analytic.two_state_transfer, (10, 1), "n_x"),
        (analytic.rate_transfer, (10, 21, 1.5), "n_u"),
        (analytic.rate_transfer, (10, 21, 7), "4 divides"),  # 0.5 / N not a control node
        (analytic.min_effort_double_integrator, (20, 2, 20), "n_u odd"),
        (analytic.min_effort_double_integrator, (20, 11), "2 peak <= n_stages"),
    ]
    for function, args, named in cases:
        with pytest.raises(ValueError, match=named):
            function(*args)
