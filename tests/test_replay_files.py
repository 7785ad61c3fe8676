# SPDX-License-Identifier: MIT
"""``hevopt replay`` and ``Solution.load`` on awkward input (issue 25).

One terminal tolerance for the replay's verdict, its check and its exit code; a
file that describes the controls twice, differently, is refused; a binary file
and a corrupt time series get one line naming the file (and the cell), exit 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from hevopt import cycles
from hevopt.cli import main
from hevopt.comparisons.replay import ControlsFileError, read_controls_csv, replay_csv
from hevopt.model.ems import EMSProblem
from hevopt.model.evaluate import evaluate
from hevopt.solution import Solution

DURATION = 12
"""NEDC's first 12 s, all electric at ratio 1.5: SOC ends 7.0e-4 low (between 1e-4 and 1e-3)."""


def _electric(tmp_path):
    path = tmp_path / "electric.csv"
    path.write_text("split,ratio\n" + "1,1.5\n" * DURATION)
    return path


def _replay(*argv):
    return main(["replay", "--cycle", "nedc", "--duration", str(DURATION), "--no-progress", *argv])


def test_terminal_tolerance_is_the_verdicts_too(tmp_path, capsys):
    path = _electric(tmp_path)
    assert _replay("--terminal-tolerance", "1e-3", str(path)) == 0
    out = capsys.readouterr().out
    assert "replay: feasible" in out and "NOT feasible" not in out
    assert "[PASS] terminal_soc" in out and "exceeds" not in out
    assert _replay("--terminal-tolerance", "1e-5", str(path)) == 1
    out = capsys.readouterr().out
    assert "NOT feasible" in out and "exceeds 1e-05" in out and "[FAIL] terminal_soc" in out
    assert _replay(str(path)) == 1  # the problem's own 1e-4
    assert "[FAIL] terminal_soc" in capsys.readouterr().out


def test_two_terminal_tolerances_are_refused(tmp_path, capsys):
    path = _electric(tmp_path)
    code = _replay("--soc-tolerance", "2e-4", "--terminal-tolerance", "1e-3", str(path))
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--terminal-tolerance" in err and "--soc-tolerance" in err


@pytest.fixture()
def stages_file(tmp_path):
    """A replay's saved stages (split and torque columns) and its problem."""
    problem = EMSProblem(cycles.load("udds").head(60), alpha_g=0.5, beta_g_s2=0.2)
    n = problem.cycle.n_stages
    rng = np.random.default_rng(3)
    solution = evaluate(problem, rng.uniform(0.6, 2.0, n), split=rng.uniform(-0.5, 1.0, n))
    paths = solution.save(tmp_path / "answer")
    return problem, solution, paths["stages"]


def test_split_and_torque_columns_that_agree_are_replayed(stages_file):
    problem, solution, path = stages_file
    controls = read_controls_csv(path, problem.cycle.n_stages)
    assert {"split", "engine_torque_Nm", "em_torque_Nm", "ratio"} <= set(controls)
    again = replay_csv(problem, path)
    assert again.cost == pytest.approx(solution.cost, rel=1e-12)
    assert again.settings["controls_columns"] == ["engine_torque_Nm", "em_torque_Nm", "ratio"]


def test_split_and_torque_columns_that_disagree_are_refused(stages_file, capsys):
    problem, _, path = stages_file
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[21].split(",")  # data row 21, stage 20
    j = header.index("split")
    row[j] = repr(float(row[j]) + 0.05)
    lines[21] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ControlsFileError, match=r"disagree at stage 20 \(data row 21"):
        replay_csv(problem, path)
    assert _replay_udds60(path) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and path.name in err and "stage 20" in err


def _replay_udds60(path):
    return main(["replay", "--cycle", "udds", "--duration", "60", "--no-progress", str(path)])


def test_binary_controls_file_names_the_file(tmp_path, capsys):
    path = tmp_path / "garbage.csv"
    path.write_bytes(bytes(range(256)) * 4)
    assert _replay(str(path)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(path) in err
    assert "not a text CSV file" in err
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"split,ratio\n\x00\x00,1\n")
    with pytest.raises(ControlsFileError, match="nul.csv"):
        read_controls_csv(nul)


def test_corrupt_nodes_file_names_file_row_and_column(stages_file):
    _, solution, stages = stages_file
    nodes = stages.with_name("answer_nodes.csv")
    lines = nodes.read_text().splitlines()
    cells = lines[3].split(",")
    column = lines[0].split(",")[1]
    cells[1] = "abc"
    lines[3] = ",".join(cells)
    nodes.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError) as info:
        Solution.load(stages.with_name("answer.json"))
    text = str(info.value)
    assert str(nodes) in text and "line 4 (data row 3)" in text and repr(column) in text
    assert "'abc' is not a number" in text
    nodes.write_bytes(b"\xff\xfe\x80garbage")
    with pytest.raises(ValueError, match="answer_nodes.csv"):
        Solution.load(stages.with_name("answer.json"))
