# SPDX-License-Identifier: MIT
"""The Scholtes homotopy of the generic pipelines reaches the relaxed optimum on fishing.

Independent reference: mintOC's relaxed optimum of Lotka-Volterra fishing,
1.34408 (:data:`hevopt.problems.BENCHMARKS`), and the DP's answer on the same
0.05 s stages (1.34530, benchmarks/bench_mi.py). Followed from the fractional
relaxed answer, the homotopy ended at a vertex with 6 switches and 1.43658
(+6.9 %); started from the relaxed answer's sum-up rounding it stays within
0.05 % of the relaxed optimum. Allowed: 0.1 % (the rounding's own distance to
the relaxed optimum on these stages is 0.048 %), and at most the DP's cost plus
its 0.5 % grid allowance of ``hevopt problem compare``.
"""

from __future__ import annotations

import numpy as np

from hevopt.ocp.relaxations.mi_methods import PIPELINES
from hevopt.problems import BENCHMARKS, lotka_fishing

DP_COST = 1.3453005568742686
"""The DP's replayed answer on the same stages (201 x 201 grid, bench_mi.py)."""


def test_scholtes_on_fishing_reaches_the_relaxed_optimum():
    relaxed, rounded = PIPELINES["scholtes+sur"].run(lotka_fishing(dt_s=0.05))
    published = BENCHMARKS["lotka_fishing"].relaxed
    assert relaxed.success and rounded.success, rounded.message
    assert abs(relaxed.objective / published - 1) <= 1e-3
    assert abs(rounded.objective / published - 1) <= 1e-3
    assert rounded.objective <= DP_COST * 1.005
    phases = relaxed.extra["phases"]
    assert phases[0]["t"] == 0.25 and "start" not in phases[0]  # the relaxation itself
    assert phases[1]["start"] == "sum-up rounding"
    # the answer is binary: the homotopy's last t leaves no fractional stage
    assert relaxed.extra["fractional_stages"] == 0
    assert np.isfinite(rounded.replay.cost) and rounded.replay.feasible
