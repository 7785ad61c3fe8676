# SPDX-License-Identifier: MIT
"""Reliability holes, third round: each test failed before its fix.

1. An engine running at an input torque on the braking side by a hair
   (``T_in = -5e-9`` N m, within the replay's 1e-6 margin tolerance) was replayed
   feasible, although no split factor describes it; the NLP wrote such answers.
2. ``compare --quick --duration 60`` said dp_nlp_gap FAIL: the coarse DP's SOC-grid
   error (0.95 g, a third of one SOC step's worth) is 5.4 % of J on 60 s.
3. The DP recorded ``split_candidates: True`` where it ran none (inertia, policy).
   Its ``dp_grid_convergence`` said PASS (1.4 %) from a coarser grid that was
   cheaper than the compared one, while the NLP was 5.2 % below the DP.
4. Two readers of the umask; compare's file count left out the solutions' CSVs;
   the memory check ignored free swap.
5. The memory check ignored the container's cgroup limit (v1 and v2).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_lower_bound_proof import _island  # the island map: an NLP that hit the hole

from hevopt import cycles, system_memory
from hevopt.comparisons.replay import ControlsFileError, replay, replay_csv
from hevopt.model import admissible, rules
from hevopt.model.components import default_vehicle
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.model.powertrain import SPLIT_ZERO_TORQUE_NM, input_shaft_demand, torques_split

# ---------------------------------------------------------------- 1. the sign of T_in


@pytest.fixture(scope="module")
def island_nlp():
    """The NLP from all-electric driving on the island map (UDDS 100 s).

    Before the NLP kept its sign rows on ``T_in`` by the model's margin, this answer
    ran the engine at 24 N m at ``T_in = -9e-10`` and at 25 N m at ``T_in = -5e-9`` N m.
    """
    from hevopt.ocp.hev import solve

    vehicle = _island(default_vehicle())
    problem = EMSProblem(cycles.load("udds").head(100), vehicle=vehicle, soc_tolerance=0.01)
    n = problem.cycle.n_stages
    electric = evaluate(problem, np.full(n, vehicle.cvt.ratio_max), split=np.ones(n))
    start = {
        "soc": electric.nodes["soc"],
        "engine_torque_Nm": electric.stages["engine_torque_Nm"],
        "em_torque_Nm": electric.stages["em_torque_Nm"],
        "ratio": electric.stages["ratio"],
    }
    return problem, solve(problem, relaxation="smooth+polish", warm_start=start)


def test_nlp_runs_its_engine_only_where_a_split_describes_it(island_nlp):
    """Every engine-on stage of the NLP's answer is in traction with the margin to spare.

    The split column then gives the engine torques back (``torques_split`` has a
    factor for a running engine only where ``T_in > 0``), and the answer replayed
    from its split is feasible with the same J.
    """
    problem, answer = island_nlp
    assert answer.success, answer.message
    s = answer.stages
    on = s["engine_on"] > 0
    t_in = np.asarray(s["input_torque_Nm"])
    assert on.any()
    assert np.min(t_in[on]) > SPLIT_ZERO_TORQUE_NM, np.min(t_in[on])  # a split describes it
    # Ipopt ends within 1e-7 N m of its row (constr_viol_tol): at least 0.8e-6 N m
    assert np.min(t_in[on]) >= 0.8 * admissible.SOLVER_CLASS_MARGIN_NM, np.min(t_in[on])
    assert "kept with |T_in| >= 1e-06 N m" in answer.settings["braking_rule"]
    by_split = evaluate(problem, s["ratio"], split=s["split"])
    assert by_split.success, by_split.message
    assert np.array_equal(by_split.stages["engine_on"], s["engine_on"])
    assert by_split.cost == pytest.approx(answer.cost, rel=1e-12)


def _ratio_at_a_hair_below_zero(problem, k, ratio):
    """A ratio near ``ratio`` at which stage ``k``'s ``T_in`` is in ``[-1e-8, 0)`` N m."""
    cycle = problem.cycle
    v, a = cycle.stage_mean_speed_mps[k], cycle.stage_acceleration_mps2[k]

    def t_in(r):
        return float(input_shaft_demand(problem.vehicle, v, a, r).input_torque_Nm)

    if -1e-8 <= t_in(ratio) < 0:
        return ratio  # the NLP's own answer (before its sign rows kept a margin)
    for step in (1e-4, -1e-4, 1e-3, -1e-3, 1e-2, -1e-2):
        other = ratio * (1.0 + step)
        if t_in(other) < 0 <= t_in(ratio):
            break
    else:
        pytest.skip(f"stage {k}: T_in keeps its sign near the ratio {ratio}")
    good, bad = ratio, other  # T_in >= 0 at good, < 0 at bad: bisect onto the sign change
    for _ in range(200):
        if -1e-8 <= t_in(bad) < 0:
            return bad
        middle = 0.5 * (good + bad)
        good, bad = (middle, bad) if t_in(middle) >= 0 else (good, middle)
    pytest.fail(f"stage {k}: no ratio with T_in in [-1e-8, 0)")


@pytest.fixture(scope="module")
def hair_answer(island_nlp):
    """The NLP's answer with one engine-on stage moved to ``T_in`` in ``[-1e-8, 0)``.

    The stage where the engine runs at the least input torque (the NLP's row binds
    there): its ratio is moved by about 1e-9 relative, its torques kept (``T_m =
    T_in - T_e``, no friction brake): the very answer the NLP wrote before.
    """
    problem, answer = island_nlp
    s = answer.stages
    t_in = np.where(s["engine_on"] > 0, s["input_torque_Nm"], np.inf)
    k = int(np.argmin(t_in))
    ratio = np.array(s["ratio"], dtype=float)
    ratio[k] = _ratio_at_a_hair_below_zero(problem, k, ratio[k])
    engine = np.array(s["engine_torque_Nm"], dtype=float)
    demand = input_shaft_demand(
        problem.vehicle,
        problem.cycle.stage_mean_speed_mps[k],
        problem.cycle.stage_acceleration_mps2[k],
        ratio[k],
    )
    em = np.array(s["em_torque_Nm"], dtype=float)
    em[k] = float(demand.input_torque_Nm) - engine[k]
    return problem, k, ratio, engine, em


def test_replay_refuses_an_engine_running_a_hair_into_braking(hair_answer):
    """Before: replayed feasible (``T_in = -5e-9`` is within the 1e-6 tolerance)."""
    problem, k, ratio, engine, em = hair_answer
    result = evaluate(problem, ratio, engine_torque_Nm=engine, em_torque_Nm=em)
    t_in = float(result.stages["input_torque_Nm"][k])
    assert -1e-8 <= t_in < 0 and engine[k] > 1.0  # the attack: a running engine, a hair
    violations = result.diagnostics["violations"]
    assert set(violations) == {"engine_on_while_braking"}, violations
    record = violations["engine_on_while_braking"]
    assert record["stages"] == 1 and record["first_stage"] == k
    assert record["first"].startswith(f"stage {k}: engine on while braking (T_in = -")
    assert not result.success and not result.metrics["feasible"]


def test_a_hair_outside_the_class_is_refused_whatever_the_tolerance(hair_answer):
    """The rule is exact: no tolerance a caller passes lets the stage through."""
    problem, k, ratio, engine, em = hair_answer
    from hevopt.model.evaluate import trajectory_demand
    from hevopt.model.powertrain import powertrain_stage

    demand = trajectory_demand(problem, ratio)
    result = powertrain_stage(problem.vehicle, demand, engine, em, problem.soc_initial, 1.0)
    for tolerance in (0.0, 1e-6, 1e-3, 1.0):
        assert not bool(np.asarray(result.feasible(tolerance))[k]), tolerance
        assert result.violations(tolerance)["engine_on_while_braking"][k] > 0, tolerance
    # other margins keep their tolerance: only the state verdicts are exact
    assert admissible.margin_tolerance("friction_brake", 1e-6) == 1e-6


def test_controls_file_of_such_a_stage_names_the_stage_and_the_rule(hair_answer, tmp_path):
    """Split and torque columns of the stage cannot agree; the refusal says why."""
    problem, k, ratio, engine, em = hair_answer
    from hevopt.model.evaluate import trajectory_demand

    split = torques_split(trajectory_demand(problem, ratio), engine, em)
    path = tmp_path / "hair.csv"
    rows = ["split,engine_torque_Nm,em_torque_Nm,ratio"] + [
        ",".join(repr(float(x)) for x in row) for row in zip(split, engine, em, ratio, strict=True)
    ]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ControlsFileError) as error:
        replay_csv(problem, path)
    text = str(error.value)
    assert f"disagree at stage {k}" in text and "engine on while braking" in text, text
    assert "\n" not in text
    assert rules.engine_on(engine[k]) == 1.0


# ---------------------------------------------------------------- 2. the gap of a short preview


@pytest.fixture(scope="module")
def preview():
    """``compare --quick --duration 60`` without the bound and the grid study (UDDS)."""
    from hevopt.comparisons import compare as cmp

    problem = EMSProblem(cycles.load("udds").head(60.0), alpha_g=0.5, beta_g_s2=0.2)
    grid = cmp.GRIDS["coarse"]
    result = cmp.compare(problem, grid=grid, bound=False, coarser_check=False, jobs=1)
    return problem, grid, result


def test_short_preview_gap_is_judged_with_the_dp_grid_allowance(preview):
    """Before: dp_nlp_gap FAIL (the coarse DP 5.2 % above the NLP, tolerance 5 %).

    The gap is the coarse grid's error, not a DP fault: the DP on a SOC grid ten
    times finer is within 0.5 % of the NLP. One SOC step of the coarse grid
    (0.005) is worth 3 g of fuel, 17 % of J on 60 s.
    """
    from hevopt.comparisons import checks as ck
    from hevopt.dp.hev import HEVGrid
    from hevopt.dp.hev import solve as dp_solve
    from hevopt.model.evaluate import soc_fuel_equivalent_g

    problem, grid, result = preview
    assert result.dp.success and result.nlp.success
    gap = next(c for c in result.checks if c.name == "dp_nlp_gap")
    assert gap.passed, gap.note
    assert abs(gap.value) > ck.COARSE_GAP_TOLERANCE_REL  # the case of the report
    allowance = soc_fuel_equivalent_g(problem, grid.soc_step)
    expected = (ck.COARSE_GAP_TOLERANCE_REL * result.dp.cost + allowance) / result.dp.cost
    assert gap.tolerance == pytest.approx(expected, rel=1e-12)
    assert "one DP SOC step, 0.005, as fuel) = " in gap.note and "\n" not in gap.note
    # the independent evidence: a finer SOC grid brings the DP to the NLP
    fine = dp_solve(problem, "exact", HEVGrid(soc_step=0.0005, n_split=41, n_ratio=41))
    assert fine.success, fine.message
    assert abs(fine.cost - result.nlp.cost) <= 0.005 * result.nlp.cost, (fine.cost, result.nlp)
    # and the coarse DP's excess is within the allowance it is granted
    assert result.dp.cost - fine.cost <= allowance


def test_a_much_dearer_dp_still_fails_the_gap(preview):
    """The allowance is the edge: a DP a gram beyond it FAILs, one within passes."""
    from hevopt.comparisons import checks as ck
    from hevopt.model.evaluate import soc_fuel_equivalent_g
    from hevopt.solution import Solution

    problem, grid, result = preview
    nlp = result.nlp
    allowance = soc_fuel_equivalent_g(problem, grid.soc_step)
    rel = ck.COARSE_GAP_TOLERANCE_REL

    def verdict(dp_cost):
        dp = Solution(solver="dp", success=True, status="solved", cost=dp_cost)
        return ck.cost_gap(dp, nlp, rel, allowance, "one DP SOC step")

    # J_dp - J_nlp = rel J_dp + allowance at the edge: J_dp = (J_nlp + allowance) / (1 - rel)
    edge = (nlp.cost + allowance) / (1.0 - rel)
    assert verdict(edge - 1e-6).passed
    assert not verdict(edge + 1e-6).passed
    assert not verdict(1.5 * nlp.cost).passed  # 50 % dearer: a wrong DP is still caught
    # an NLP far above a DP fails too (the check is two-sided)
    below = (nlp.cost - allowance) / (1.0 + rel)
    assert not verdict(below - 1.0).passed


def test_short_preview_grid_check_fails_with_its_reason_and_its_remedy(preview):
    """Before: dp_grid_convergence PASS (1.4 %) from a coarser grid that is cheaper.

    Measured on the real solves: the coarsened DP is below the compared one (no
    Richardson estimate can stand on that), and the NLP's feasible answer 5 % below
    the compared DP proves its grid error over 3 %. The remedy the note names, the
    default grid, brings the DP within 3 % of the NLP.
    """
    from hevopt.comparisons import checks as ck
    from hevopt.comparisons import compare as cmp

    problem, grid, result = preview
    coarser = cmp.solve_level(problem, "exact", cmp.coarsened(grid), 2.0)
    assert coarser.success and coarser.cost < result.dp.cost  # the wrong way
    compared = ck.GridLevel(1.0, {}, float(result.dp.cost), True, 0.0)
    study = ck.grid_study([coarser, compared], others={"nlp": float(result.nlp.cost)})
    check = ck.grid_convergence(study)
    assert not check.passed and check.note.startswith("proved:"), check.note
    assert check.value > ck.GRID_TOLERANCE_REL and "--grid default" in check.note
    default = replay(problem, cmp.dp_hev.solve(problem, "exact", cmp.GRIDS["default"]))
    assert default.success, default.message
    assert default.cost - result.nlp.cost <= ck.GRID_TOLERANCE_REL * default.cost


# ---------------------------------------------------------------- 3. what the DP ran


def test_dp_settings_say_whether_split_candidates_ran():
    """Before: ``split_candidates: True`` recorded with inertia on and forward="policy"."""
    import dataclasses

    from hevopt.dp.hev import HEVGrid
    from hevopt.dp.hev import solve as dp_solve

    grid = HEVGrid(soc_step=0.01, n_split=5, n_ratio=5)
    assert grid.split_candidates
    cycle = cycles.load("udds").head(40.0)
    plain = EMSProblem(cycle, alpha_g=0.5, beta_g_s2=0.2, soc_tolerance=5e-3)
    inertia = dataclasses.replace(plain.vehicle, inertia="on")
    spinning = EMSProblem(cycle, vehicle=inertia, alpha_g=0.5, beta_g_s2=0.2, soc_tolerance=5e-3)
    cases = [
        (plain, "value", True),
        (plain, "policy", False),
        (spinning, "value", False),
    ]
    for problem, forward, ran in cases:
        solution = dp_solve(problem, "exact", grid, forward=forward, progress=False)
        assert solution.settings["grid"]["split_candidates"] is ran, (forward, ran)
        # what ran: with candidates the chosen splits include some off the tensor grid
        on_grid = np.isin(np.round(solution.stages["split"], 12), np.round(grid.splits(), 12))
        if not ran and forward == "value":
            assert on_grid[solution.stages["input_torque_Nm"] != 0].all()


def test_compare_records_the_grid_the_dp_ran(tmp_path):
    """``compare``'s settings and grid levels carry the DP's own record of its grid."""
    import dataclasses

    from hevopt.comparisons import compare as cmp
    from hevopt.dp.hev import HEVGrid

    cycle = cycles.load("udds").head(40.0)
    vehicle = dataclasses.replace(default_vehicle(), inertia="on")
    problem = EMSProblem(cycle, vehicle=vehicle, alpha_g=0.5, beta_g_s2=0.2, soc_tolerance=5e-3)
    grid = HEVGrid(soc_step=0.01, n_split=5, n_ratio=5)
    result = cmp.compare(problem, grid=grid, nlp=False, bound=False, coarser_check=False, jobs=1)
    assert result.dp.success, result.dp.message
    assert result.settings["grid"]["split_candidates"] is False
    assert all(
        level["grid"]["split_candidates"] is False for level in result.settings["grid_levels"]
    )


# ---------------------------------------------------------------- 4. outputs and memory


def test_the_package_reads_the_umask_in_one_function(tmp_path, monkeypatch):
    """Before: hevopt.outputs.normal_modes read it itself (a second reader)."""
    import os

    from hevopt import jsonio, outputs

    monkeypatch.setattr(jsonio, "current_umask", lambda: 0o027)
    (tmp_path / "d").mkdir(mode=0o700)
    (tmp_path / "d" / "f.txt").write_text("x")
    outputs.normal_modes(tmp_path)
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o750
    assert (tmp_path / "d" / "f.txt").stat().st_mode & 0o777 == 0o640
    assert jsonio.write_text(tmp_path / "g.txt", "y").stat().st_mode & 0o777 == 0o640
    monkeypatch.undo()
    previous = os.umask(0o037)
    try:
        assert jsonio.current_umask() == 0o037
        assert os.umask(0o037) == 0o037  # read, not changed
    finally:
        os.umask(previous)


def test_compare_counts_every_file_it_wrote(tmp_path, capsys):
    """Before: "(10 files in OUT)" with 14 files there (the solutions' CSVs uncounted)."""
    import re

    from hevopt.cli import main
    from hevopt.outputs import MANIFEST

    out = tmp_path / "out"
    args = ["compare", "--quick", "--duration", "40", "--no-nlp", "--no-bound", "--jobs", "1"]
    assert main([*args, "--no-progress", "--out", str(out)]) in (0, 1)
    line = next(s for s in capsys.readouterr().out.splitlines() if " files in " in s)
    said = int(re.search(r"\((\d+) files in ", line).group(1))
    on_disk = [p for p in out.rglob("*") if p.is_file() and p.name != MANIFEST]
    assert said == len(on_disk), (line, sorted(p.name for p in on_disk))
    assert {"dp.json", "dp_nodes.csv", "dp_stages.csv", "summary.json"} <= {p.name for p in on_disk}


def test_free_swap_counts_as_available_memory(monkeypatch):
    """Before: only MemAvailable, so a solve that fits in RAM plus swap was refused."""
    import io

    ram = "MemTotal: 4194304 kB\nMemAvailable: 1048576 kB\nSwapTotal: 4194304 kB\n"
    text = ram + "SwapFree: 3145728 kB\n"

    def fake_open(path, *args, **kwargs):
        assert str(path) == "/proc/meminfo"
        return io.StringIO(text)

    monkeypatch.setattr(system_memory, "cgroup_memory_room_bytes", lambda: (None, None))
    monkeypatch.setattr(system_memory, "open", fake_open, raising=False)
    assert system_memory.available_memory_bytes() == 4 * 2**30  # 1 GiB RAM + 3 GiB swap
    monkeypatch.setattr(system_memory, "open", lambda *a, **k: io.StringIO(ram), raising=False)
    assert system_memory.available_memory_bytes() == 2**30  # no SwapFree line: RAM only


# ---------------------------------------------------------------- 5. the container's memory


def _cgroup(monkeypatch, tmp_path, files: dict[str, str], v2: bool):
    """Fake cgroup files under ``tmp_path`` (absent ones missing) and a 16 GiB + 4 GiB host."""

    def paths(table, where=tmp_path):
        return {k: tuple(str(where / p.rsplit("/", 1)[1]) for p in v) for k, v in table.items()}

    for name, text in files.items():
        (tmp_path / name).write_text(text + "\n")
    monkeypatch.setattr(system_memory, "_host_available_bytes", lambda: (16 * 2**30, 4 * 2**30))
    v1_files = paths(system_memory.CGROUP_V1_FILES)
    # with v1, v2's files stand elsewhere, absent
    v2_files = paths(system_memory.CGROUP_V2_FILES, tmp_path if v2 else tmp_path / "absent")
    monkeypatch.setattr(system_memory, "CGROUP_V2_FILES", v2_files)
    monkeypatch.setattr(system_memory, "CGROUP_V1_FILES", v1_files)
    return system_memory.available_memory_bytes()


GIB = 2**30


def test_a_cgroup_v1_limit_caps_the_available_memory(monkeypatch, tmp_path):
    """Before: the host's 20 GiB, while the container may take only 2 GiB more."""
    files = {"memory.limit_in_bytes": str(3 * GIB), "memory.usage_in_bytes": str(GIB)}
    assert _cgroup(monkeypatch, tmp_path, files, v2=False) == 2 * GIB + 4 * GIB  # + host swap
    # with memsw (RAM and swap together) limited to 3.5 GiB of room: 0.5 GiB of swap
    files |= {
        "memory.memsw.limit_in_bytes": str(4 * GIB),
        "memory.memsw.usage_in_bytes": str(GIB // 2),
    }
    assert _cgroup(monkeypatch, tmp_path, files, v2=False) == 2 * GIB + GIB + GIB // 2
    # usage above the limit (reclaim pending): no room, never a negative figure
    files = {"memory.limit_in_bytes": str(GIB), "memory.usage_in_bytes": str(2 * GIB)}
    files |= {"memory.memsw.limit_in_bytes": str(GIB), "memory.memsw.usage_in_bytes": str(2 * GIB)}
    assert _cgroup(monkeypatch, tmp_path, files, v2=False) == 0


def test_a_cgroup_v2_limit_caps_the_available_memory(monkeypatch, tmp_path):
    files = {"memory.max": str(5 * GIB), "memory.current": str(2 * GIB)}
    assert _cgroup(monkeypatch, tmp_path, files, v2=True) == 3 * GIB + 4 * GIB
    files |= {"memory.swap.max": str(GIB), "memory.swap.current": "0"}
    assert _cgroup(monkeypatch, tmp_path, files, v2=True) == 3 * GIB + GIB


def test_the_cgroups_inactive_page_cache_counts_as_room(monkeypatch, tmp_path):
    """Its usage counts the page cache; the inactive part is reclaimed before the limit."""
    files = {"memory.max": str(5 * GIB), "memory.current": str(4 * GIB)}
    files |= {"memory.swap.max": "0", "memory.swap.current": "0"}
    files["memory.stat"] = f"anon {GIB}\ninactive_file {2 * GIB}\nactive_file {GIB}"
    assert _cgroup(monkeypatch, tmp_path, files, v2=True) == GIB + 2 * GIB
    files = {"memory.limit_in_bytes": str(3 * GIB), "memory.usage_in_bytes": str(3 * GIB)}
    files["memory.stat"] = f"inactive_file {GIB // 2}\ntotal_inactive_file {GIB}"
    assert _cgroup(monkeypatch, tmp_path, files, v2=False) == GIB + 4 * GIB  # the total


@pytest.mark.parametrize(
    ("files", "v2"),
    [
        ({"memory.max": "max", "memory.current": str(GIB)}, True),
        ({"memory.max": "max", "memory.current": "1", "memory.swap.max": "max"}, True),
        # what this machine's v1 says for "no limit": 2**63 - 1 rounded to a page
        ({"memory.limit_in_bytes": "9223372036854771712", "memory.usage_in_bytes": "7"}, False),
        ({"memory.limit_in_bytes": str(2**62), "memory.usage_in_bytes": "7"}, False),
        ({}, False),  # no memory controller at all
        ({"memory.limit_in_bytes": "garbage", "memory.usage_in_bytes": "7"}, False),
    ],
)
def test_an_unlimited_or_unreadable_cgroup_leaves_the_host_figure(monkeypatch, tmp_path, files, v2):
    assert _cgroup(monkeypatch, tmp_path, files, v2) == 16 * GIB + 4 * GIB


def test_the_memory_check_refuses_what_the_cgroup_cannot_hold(monkeypatch, tmp_path):
    """The refusal names the figure within the cgroup's limit, before any solve."""
    from hevopt.comparisons.compare import GRIDS
    from hevopt.dp.hev import grid as hev_grid

    problem = EMSProblem(cycles.load("udds").head(60.0))
    needed = hev_grid.memory_needed_bytes(problem, GRIDS["default"])
    room = needed // 2
    files = {"memory.max": str(room + 100), "memory.current": "100", "memory.swap.max": "0"}
    files["memory.swap.current"] = "0"
    assert _cgroup(monkeypatch, tmp_path, files, v2=True) == room
    with pytest.raises(ValueError, match="within the memory cgroup's limit"):
        hev_grid.check_memory(problem, GRIDS["default"])
