# SPDX-License-Identifier: MIT
# %% [markdown]
# # Lesson 5: the HEV as an NLP: relaxation, continuation, warm start, polish
#
# The same :class:`~hevopt.model.ems.EMSProblem` as lesson 4, now solved by direct
# transcription and Ipopt (:mod:`hevopt.ocp.hev`). The decision variables are
# continuous (SOC, engine torque, EM torque, CVT ratio per stage); the engine's
# on/off decision is not. The NLP handles it in one of three ways
# (``relaxation=``):
#
# * ``"fixed"``: take an engine schedule (e.g. the DP's) as given and optimise
#   the continuous controls; the NLP objective is then exactly the model's J;
# * ``"smooth"``: replace the indicator ``[T_e > 0]`` by ``tanh(T_e / eps)`` and
#   solve a sequence of ``eps`` (continuation: 4, 1, 0.25 N m), each solve
#   warm-started from the last, then round the indicator;
# * ``"smooth+polish"``: ``"smooth"``, then ``"fixed"`` with the rounded schedule.
#
# Every answer is replayed through the exact numpy model, as the DP's are.
# Asserted: the fixed-schedule objective equals the replayed J; the continuation
# ends with a binary indicator; polish gives an exactly feasible answer; the
# exact-DP warm start needs fewer Ipopt iterations than a heuristic cold start or
# a basic-DP start and ends lower (the NLP is local); the NLP beats the DP on its
# grid, and the DP closes in on the NLP as its grid is refined.

# %%
import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hevopt import cycles
from hevopt.comparisons import checks
from hevopt.dp import hev as dp_hev
from hevopt.dp.hev import HEVGrid
from hevopt.model.ems import DEFAULT_ALPHA_G, DEFAULT_BETA_G_S2, EMSProblem
from hevopt.ocp import hev as nlp_hev

OUT = Path(os.environ.get("HEVOPT_EXAMPLES_OUT") or tempfile.mkdtemp(prefix="hevopt-05-"))
OUT.mkdir(parents=True, exist_ok=True)

cycle = cycles.load("udds").head(300)
problem = EMSProblem(cycle, alpha_g=DEFAULT_ALPHA_G, beta_g_s2=DEFAULT_BETA_G_S2)
grid = HEVGrid(soc_step=0.004, n_split=21, n_ratio=21)
dp = dp_hev.solve(problem, "exact", grid, progress=False)
assert dp.success, dp.message
print(f"exact DP: J = {dp.cost:.3f} g, {dp.metrics['engine_events']} events")


def summary(label, sol):
    m = sol.metrics
    print(
        f"{label:28s} {sol.status:22s} J = {sol.cost:8.3f} g  NLP objective "
        f"{m['objective_nlp']:8.3f}  events {m['engine_events']:3d}  "
        f"iterations {m['iterations']:4d}"
    )


# %% [markdown]
# ## The relaxed indicator
#
# ``tanh(T_e / eps)`` is smooth, 0 at zero torque and exponentially close to 1 a
# few ``eps`` above it, so a running engine's fuel is not discounted. As ``eps``
# shrinks it tends to the step.

# %%
torque = np.linspace(0.0, 20.0, 401)
fig = Figure(figsize=(5, 3.5), layout="constrained")
ax = fig.subplots()
for eps in nlp_hev.DEFAULT_EPS_SCHEDULE_NM:
    ax.plot(torque, np.tanh(torque / eps), label=f"eps = {eps:g} N m")
ax.set(xlabel="engine torque [N m]", ylabel="engine-on indicator", title="tanh(T_e / eps)")
ax.legend()
fig.savefig(OUT / "05_indicator.png", dpi=100)
assert np.tanh(5.0 * 0.25 / 0.25) > 0.9999  # five eps above zero: on, for all purposes

# %% [markdown]
# ## 1. Fixed schedule: polish the DP's continuous controls
#
# With the DP's engine schedule fixed, the problem left to Ipopt is smooth, and
# its objective *is* J (fuel, a constant number of events, the ratio-rate term).
# The NLP is not bound to the grids: it improves on the DP by the DP's grid error.

# %%
fixed = nlp_hev.solve(problem, relaxation="fixed", warm_start=dp)
summary("fixed (DP schedule)", fixed)
assert fixed.success, fixed.message
assert abs(fixed.metrics["objective_nlp"] - fixed.cost) < 1e-6 * fixed.cost
assert np.array_equal(fixed.stages["engine_on"], dp.stages["engine_on"])
assert fixed.cost <= dp.cost

# %% [markdown]
# ## 2. Smoothed indicator with continuation
#
# ``diagnostics["phases"]`` records every Ipopt solve of the continuation: its
# ``eps``, iterations, NLP objective, and the cost of its rounded answer in the
# replay. The first solve starts from the DP; each later one from the one before,
# primal and dual, so it takes few iterations.

# %%
smooth = nlp_hev.solve(problem, relaxation="smooth", warm_start=dp)
summary("smooth (from DP)", smooth)
for record in smooth.diagnostics["phases"]:
    print(
        f"    eps = {record['eps']:5.2f} N m: {record['iterations']:3d} iterations, "
        f"objective {record['objective']:.4f}, rounded and replayed {record['replay_cost']:.4f}"
    )
eps_done = [r["eps"] for r in smooth.diagnostics["phases"]]
assert eps_done == list(nlp_hev.DEFAULT_EPS_SCHEDULE_NM)
assert all(r["success"] for r in smooth.diagnostics["phases"])
# continuation: the later, warm-started solves are cheaper than the first, on average
first, *later = smooth.diagnostics["phases"]
assert np.mean([r["iterations"] for r in later]) < first["iterations"]
# at the last eps the indicator is (numerically) binary, so rounding changes little
sigma = smooth.stages["engine_indicator"]
assert np.mean((sigma > 0.01) & (sigma < 0.99)) < 0.02
assert abs(smooth.cost - smooth.metrics["objective_nlp"]) < 1e-3 * smooth.cost

# %% [markdown]
# ## Rounding is not the end: the replay checks everything
#
# The smoothed NLP relaxes the engine-speed limits slightly (by ``delta``, shrinking
# with ``eps``) so that they stay well-posed at zero torque. After rounding, the
# replay may find such a limit missed by a hair: the answer is then not a feasible
# one, however good its cost. :mod:`hevopt.comparisons.checks` says so in words.

# %%
print("   ", checks.feasible(smooth, "smooth").note)
for name, v in checks.replay_violations(smooth).items():
    assert v["max_violation"] < 1e-2, (name, v)  # a hair, not a different answer

# %% [markdown]
# ## 3. Smooth + polish
#
# Round, fix the schedule, solve the fixed NLP from the rounded point: the polish
# restores exact feasibility (and the NLP objective is J again).

# %%
polished = nlp_hev.solve(problem, relaxation="smooth+polish", warm_start=dp)
summary("smooth+polish (from DP)", polished)
print("   ", checks.feasible(polished, "polished").note)
assert polished.success, polished.message
assert checks.feasible(polished).passed and checks.terminal_soc(polished).passed
assert [r["name"] for r in polished.diagnostics["phases"]][-1] == "polish"
assert abs(polished.metrics["objective_nlp"] - polished.cost) < 1e-6 * polished.cost
assert polished.cost <= dp.cost

# %% [markdown]
# ## Warm start versus cold start
#
# From the exact DP, the continuation kept the DP's schedule (it is a local
# optimum of the relaxed problem too), so ``"fixed"`` alone got the same answer
# in a third of the iterations. The NLP is local, and where it starts matters:
#
# * from the heuristic start (a rule: engine on above 8 kW, ratio aiming at
#   1800 rpm) it needs more iterations and settles in a worse local optimum;
# * from the chattering basic-DP schedule the continuation *does* move the
#   schedule (it removes events: the indicator is continuous), but not far enough.
#
# The combinatorial part, when to run the engine, is what the DP is good at.

# %%
cold = nlp_hev.solve(problem, relaxation="smooth+polish", warm_start="heuristic")
summary("smooth+polish (heuristic)", cold)
basic = dp_hev.solve(problem, "basic", grid, progress=False)
from_basic = nlp_hev.solve(problem, relaxation="smooth+polish", warm_start=basic)
summary("smooth+polish (basic DP)", from_basic)
assert cold.settings["warm_start"] == "heuristic"
assert polished.settings["warm_start"] == "solution:dp"
assert fixed.metrics["iterations"] < polished.metrics["iterations"]
# THE LESSON: the exact-DP warm start is faster and better than the others
for other in (cold, from_basic):
    assert other.success, other.message
    assert polished.metrics["iterations"] < other.metrics["iterations"]
    assert polished.cost < other.cost
# the relaxed indicator lets the NLP change the schedule it started from
assert from_basic.metrics["engine_events"] < basic.metrics["engine_events"]

# %% [markdown]
# ## Compared with the DP
#
# The NLP (from the DP) is below the DP on its grid. The DP's excess is grid error:
# refine the DP grid (SOC step and controls halved) and it moves towards the NLP.

# %%
gap = checks.cost_gap(dp, polished, checks.COARSE_GAP_TOLERANCE_REL)  # coarse DP grid
print("   ", gap.note)
assert gap.passed and checks.lower_of(dp, polished) == "nlp"
fine = dp_hev.solve(problem, "exact", grid.refined(2), progress=False)
print(f"    exact DP on the refined grid: J = {fine.cost:.3f} g")
assert fine.success
assert polished.cost < fine.cost < dp.cost

# %% [markdown]
# ## Figure

# %%
t = cycle.time_s
fig = Figure(figsize=(10, 8), layout="constrained")
ax_soc, ax_e, ax_i = fig.subplots(3, 1, sharex=True)
for label, sol, style in (
    ("exact DP", dp, "b-"),
    ("NLP smooth+polish (from DP)", polished, "r--"),
    ("NLP smooth+polish (cold)", cold, "g:"),
):
    ax_soc.plot(t, sol.nodes["soc"], style, label=f"{label}: J = {sol.cost:.1f} g")
    ax_i.step(t[:-1], sol.stages["ratio"], style[0], where="post", linewidth=0.9, label=label)
ax_e.step(t[:-1], dp.stages["engine_on"], "b-", where="post")
ax_e.plot(t[:-1], smooth.stages["engine_indicator"] + 1.2, "r-")
ax_e.step(t[:-1], cold.stages["engine_on"] + 2.4, "g-", where="post")
ax_e.set_yticks([0.5, 1.7, 2.9], ["exact DP", "NLP indicator\n(eps 0.25)", "cold-start NLP"])
ax_soc.set_ylabel("SOC")
ax_soc.legend(fontsize="small")
ax_e.set_ylabel("engine on")
ax_i.set(ylabel="CVT ratio", xlabel="time [s]")
for ax in (ax_soc, ax_e, ax_i):
    ax.grid(True, alpha=0.3)
fig.suptitle(f"{cycle.name}: DP and NLP (alpha = {DEFAULT_ALPHA_G}, beta = {DEFAULT_BETA_G_S2})")
fig.savefig(OUT / "05_dp_vs_nlp.png", dpi=100)
print(f"figures written to {OUT}")
