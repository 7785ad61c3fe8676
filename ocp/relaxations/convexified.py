# SPDX-License-Identifier: MIT
"""The solves of the outer-convexified relaxations, their CIA rounding and the costate step.

Convexified
    The convexified NLP (multiplier ``sigma_k`` in [0, 1]) solved once, or with the
    Scholtes rows ``sigma (1 - sigma) <= t`` along a homotopy ``t -> 0``
    (:data:`DEFAULT_SCHOLTES_SCHEDULE`), each solve warm-started primal and dual
    from the previous one; the last multiplier is rounded by the combinatorial
    integral approximation with the event weight ``alpha`` as switching cost and
    :data:`CIA_DEVIATION_WEIGHT_G` per stage of accumulated deviation, the engine
    forced on where no engine-off point meets every margin.

The first convexified solve always uses Ipopt's own initial barrier, even from a
DP or NLP answer (which the other relaxations start with ``mu_init = 1e-4``): such
an answer puts the multiplier on its bounds, where a small barrier pins it.

Costate
    After a polish, :func:`costate_improved` prices each stage's engine decision by
    the polish's SOC costate ``lambda`` (fuel plus ``lambda`` times the SOC change,
    the Pontryagin view of the same problem), tries the schedules on both sides of
    the charge-balancing costate, polishes each and keeps the best replayed J,
    while J falls.

Every solve leaves a record in ``Solution.diagnostics["phases"]`` as the other
relaxations do (``eps`` holds the Scholtes ``t``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hevopt.model.margins import engine_running_torque_min_Nm
from hevopt.ocp.hev.convexified import MULTIPLIER_KEY, applied_torques, transcribe_convexified
from hevopt.ocp.hev.symbolic_model import StageClasses
from hevopt.ocp.relaxations.costate import PricingGrid, balanced_schedules, soc_costate_g
from hevopt.ocp.relaxations.homotopy import Homotopy, Step, not_finite, run_homotopy
from hevopt.ocp.relaxations.mi_methods import CIA, Rounding
from hevopt.ocp.relaxations.mi_relax import fractional_stages
from hevopt.ocp.relaxations.rounding import engine_multipliers, engine_schedule
from hevopt.ocp.relaxations.solves import (
    Run,
    continuation_options,
    continuation_step,
    first_options,
    fixed_solve,
    note_replay,
    replay,
    rounded,
)

DEFAULT_SCHOLTES_SCHEDULE: tuple[float, ...] = (0.25, 0.05, 0.01, 1e-3)
"""Scholtes ``t`` of the complementarity homotopy, in order (``0.25``: rows inactive).

Measured on the whole of UDDS at the default weights, cold start: this schedule
gives 369.33 g after the polish (exact DP 369.56 g) in 4798 iterations (the first
solve stops at Ipopt's 3000); starting at ``t = 0.05`` gives 374.86 g in 582.
"""

CIA_DEVIATION_WEIGHT_G = 0.01
"""CIA weight of one stage of accumulated multiplier deviation (g); events cost ``alpha``.

Chosen by measurement, not derived: the relaxed multiplier is fractional on many
stages (629 of 1369 on UDDS), and tracking it closely costs events. Polished J on
the first 200 s of UDDS (default weights) for ``alpha / w`` = 0.5, 2, 50, 100:
77.78, 70.05, 67.10, 78.14 g (infeasible); on the whole of UDDS for 30, 100, 200:
381.7, 378.4, 377.2 g (exact DP 369.6 g). Rounding alone stays 2-3 % above the DP;
the costate re-scheduling (:func:`costate_improved`) closes the rest.
"""


ENGINE_ROUNDING = CIA(norm="sum", stage_weight=CIA_DEVIATION_WEIGHT_G)
"""The rounding of the engine-on multiplier: the generic CIA, priced (events cost ``alpha``)."""


def rounded_schedule(run: Run, tr, values, rounding: Rounding = ENGINE_ROUNDING):
    """The schedule of a convexified answer by ``rounding`` (the event weight its switch cost).

    The engine must run where no engine-off point of the pricing grid
    (:class:`hevopt.ocp.relaxations.costate.PricingGrid`, at the answer's SOC) meets every margin.
    """
    problem = run.problem
    grid = PricingGrid(problem, values["soc"])  # where only the engine can supply
    required = tr.engine_free & ~np.any(np.isfinite(grid.fuel_g) & ~grid.on, axis=1)
    return engine_schedule(
        problem,
        values[MULTIPLIER_KEY],
        tr.engine_free,
        required,
        rounding=rounding,
    )


def convexified(
    run: Run, guess, relaxation: str, t_values, bar, rounding: Rounding = ENGINE_ROUNDING
) -> dict[str, Any]:
    """Solve the convexified NLP (along the Scholtes ``t`` values), round by ``rounding``."""
    tr = run.timed(
        "build", transcribe_convexified, run.problem, relaxation, start_ratio=guess["ratio"]
    )
    run.timed("derivatives", tr.derivatives)
    run.settings["transcriptions"][relaxation] = tr.describe()
    final: dict[str, Any] = {"transcription": tr, "values": None, "torques": None}

    def solve(step: Step):
        solver = run.timed("setup", tr.solver, step.options)
        args = tr.solver_args(step.x0, step.value, **step.duals)
        phase = (relaxation, step.value, None)
        return continuation_step(run, solver, args, phase, bar, final)

    def accept(step: Step, outcome) -> None:
        record = run.phases[-1]
        values = tr.unpack(outcome.x)
        schedule = rounded_schedule(run, tr, values, rounding)
        answer = applied_torques(
            values, schedule, engine_running_torque_min_Nm(run.problem.vehicle)
        )
        note_replay(record, replay(run.problem, answer, relaxation))
        sigma = np.asarray(values[MULTIPLIER_KEY], dtype=float)
        final.update(values=values, sigma=sigma, rounded=answer, torques=answer, eps=step.value)
        record["multiplier_fractional"] = fractional_stages(engine_multipliers(sigma))

    # never primed: a solution's schedule starts the multiplier on its bounds
    # (0 or 1), and the small initial barrier of a primed solve keeps it there
    # (UDDS, default weights, from the exact DP: 2039 iterations primed, 506 not,
    # same events and J within 0.2 %); the relaxed problem barely depends on the
    # start anyway, so Ipopt's own barrier is the better choice. The later
    # solves start from the previous answer, primal and dual (no restart).
    homotopy = Homotopy(
        values=list(t_values) if relaxation == "complementarity" else [None],
        first_options=first_options(run.options, False),
        warm_options=continuation_options(run.options),
        stop=not_finite,
    )
    run_homotopy(homotopy, tr.initial_point(guess), solve, accept)
    return final


COSTATE_ROUNDS = 4
"""Most costate-priced schedule changes tried after the polish."""


def costate_improved(run: Run, final: dict[str, Any], bar, rounds: int = COSTATE_ROUNDS):
    """Re-schedule by the polish's SOC costate and polish again while J decreases.

    See :mod:`hevopt.ocp.relaxations.costate`: per round, the grid at the best answer's SOC,
    the charge-balancing costate near the polish's own, the schedules on both sides
    of it, each polished (phase ``"costate"``); the best replayed feasible answer
    is kept, and the loop stops when a round does not improve it.
    """
    problem = run.problem
    best, best_cost = final, _replayed_cost(run.phases[-1])
    tried: list[np.ndarray] = []
    for _ in range(rounds):
        if best.get("values") is None:
            break
        values, tr = best["values"], best["transcription"]
        tried.append(np.asarray(tr.schedule))
        lam = soc_costate_g(tr, best["outcome"])
        grid = PricingGrid(problem, values["soc"])
        allowed = StageClasses.of(problem, values["ratio"]).engine_reachable
        schedules, balanced = balanced_schedules(
            grid, lam, problem.alpha_g, int(problem.engine_on_initial), allowed
        )
        improved = False
        for schedule in schedules:
            if any(np.array_equal(schedule, t) for t in tried):
                continue
            tried.append(schedule)
            try:
                start = rounded(values, schedule, engine_running_torque_min_Nm(run.problem.vehicle))
                candidate = fixed_solve(run, start, schedule, True, "costate")
            except ValueError:  # a schedule the fixed NLP refuses
                continue
            bar.update()
            run.phases[-1].update(costate_g_per_soc=lam, balanced_costate_g_per_soc=balanced)
            cost = _replayed_cost(run.phases[-1])
            if cost < best_cost:
                best, best_cost, improved = candidate, cost, True
        if not improved:
            break
    return best


def _replayed_cost(record: dict[str, Any]) -> float:
    return float(record["replay_cost"]) if record.get("replay_success") else np.inf
