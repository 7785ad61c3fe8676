# SPDX-License-Identifier: MIT
"""Engine-schedule improvement priced by the NLP's own SOC costate.

A fixed-schedule solve (:func:`hevopt.ocp.relaxations.solves.fixed_solve`) gives, in the
multipliers of its SOC dynamics rows, the marginal value of charge ``lambda`` (g of
fuel per unit SOC; nearly constant over a cycle because the battery's SOC
dependence is weak). With it each stage has, for either engine state, the
Hamiltonian ``H = fuel + lambda (s_k - s_k+1)`` minimised over the controls (the
model's stage on a split x ratio grid at the stage's SOC, every effective margin
holding): Pontryagin's minimum principle on the mode, with ``H_on`` and ``H_off``
per stage. The schedule then minimises ``sum_k H_k(b_k) + alpha * events`` exactly
by a two-state DP over the engine state (:func:`priced_schedule`); the ratio-rate
term is left to the polish, which re-optimises the continuous controls with the
new schedule fixed. A schedule is kept only if its polished, replayed J is lower,
so the loop can only improve the answer it starts from.

This is the equivalent-consumption idea with the event penalty priced in, and
with the equivalence factor taken from the NLP instead of tuned; no DP answer is
used (the DP here is over two engine states, not SOC).
"""

from __future__ import annotations

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.model.powertrain import stage

PRICING_SPLITS = 81
"""Split factors of the pricing grid on [-1, 1] (1 = electric, so the off mode is on it)."""

PRICING_RATIOS = 41
"""CVT ratios of the pricing grid on the CVT range."""


def soc_costate_g(transcription, outcome) -> float:
    """Marginal value of charge (g per unit SOC) from the SOC dynamics rows' multipliers.

    The rows are ``(s_k+1 - f_k) * scale = 0``; the optimal cost's sensitivity to
    their right-hand side is ``-lam``, so a unit of SOC is worth ``|lam| * scale``
    (the median over the stages, which are nearly equal).
    """
    rows = transcription.constraints.slice("defect:soc")
    lam = np.asarray(outcome.lam_g, dtype=float).ravel()[rows]
    problem = transcription.problem
    scale = 3600.0 * problem.vehicle.battery.capacity_Ah / problem.cycle.dt_s
    return float(abs(np.median(lam)) * scale)


class PricingGrid:
    """The model's stage on a split x ratio grid at every stage, at a given SOC trajectory.

    ``fuel_g`` (``inf`` where an effective margin fails), ``discharge`` (``s_k -
    s_k+1``) and ``on`` (the engine-on rule) per stage and grid point, ``(N, M)``.
    """

    def __init__(self, problem: EMSProblem, soc, chunk: int = 64):
        cycle, vehicle = problem.cycle, problem.vehicle
        dt = cycle.dt_s
        splits = np.linspace(-1.0, 1.0, PRICING_SPLITS)[None, :, None]
        ratios = np.linspace(vehicle.cvt.ratio_min, vehicle.cvt.ratio_max, PRICING_RATIOS)
        ratios = ratios[None, None, :]
        v = np.asarray(cycle.stage_mean_speed_mps, dtype=float)
        a = np.asarray(cycle.stage_acceleration_mps2, dtype=float)
        s = np.asarray(soc, dtype=float)[: cycle.n_stages]
        n, m = cycle.n_stages, PRICING_SPLITS * PRICING_RATIOS
        self.fuel_g, self.discharge = np.empty((n, m)), np.empty((n, m))
        self.on = np.empty((n, m), dtype=bool)
        col = (slice(None), None, None)
        for lo in range(0, n, chunk):
            k = slice(lo, min(lo + chunk, n))
            r = stage(vehicle, v[k][col], a[k][col], dt, s[k][col], splits, ratios)
            shape = (v[k].size, PRICING_SPLITS, PRICING_RATIOS)
            ok = np.ones(shape, dtype=bool)
            for value in r.effective_margins().values():
                ok &= np.broadcast_to(value, shape) >= 0
            fuel = np.broadcast_to(np.asarray(r.fuel_rate_gps) * dt, shape)
            drop = np.broadcast_to(s[k][col] - np.asarray(r.soc_next), shape)
            self.fuel_g[k] = np.where(ok, fuel, np.inf).reshape(shape[0], -1)
            self.discharge[k] = drop.reshape(shape[0], -1)
            self.on[k] = np.broadcast_to(np.asarray(r.engine_on) > 0.5, shape).reshape(shape[0], -1)

    def prices(self, costate_g: float):
        """Per stage and mode, the least ``H`` and the discharge at that point.

        Returns ``(h_on, h_off, d_on, d_off)``; ``h = inf`` (and ``d = 0``) where no
        grid point of the mode meets every effective margin.
        """
        h = self.fuel_g + costate_g * self.discharge
        out = []
        for mode in (self.on, ~self.on):
            hm = np.where(mode, h, np.inf)
            j = np.argmin(hm, axis=1)
            best = hm[np.arange(hm.shape[0]), j]
            d = np.where(np.isfinite(best), self.discharge[np.arange(hm.shape[0]), j], 0.0)
            out.append((best, d))
        (h_on, d_on), (h_off, d_off) = out
        return h_on, h_off, d_on, d_off


def balanced_schedules(grid: PricingGrid, costate_g, alpha_g, initial_on=0, allowed=None):
    """Schedules on either side of the costate at which the priced schedule's charge balances.

    The priced schedule's total discharge falls as the costate rises; a bisection in
    ``[costate / 4, 4 costate]`` brackets the balance (the Lagrangian dual's optimum
    for the SOC balance with the SOC trajectory frozen). Returns the schedules at
    both ends of the final bracket and the costate.
    """

    def at(lam):
        h_on, h_off, d_on, d_off = grid.prices(lam)
        schedule = priced_schedule(h_on, h_off, alpha_g, initial_on, allowed)
        return schedule, float(np.sum(np.where(schedule > 0, d_on, d_off)))

    lo, hi = costate_g / 4.0, costate_g * 4.0
    s_lo, d_lo = at(lo)
    s_hi, d_hi = at(hi)
    if d_lo <= 0 or d_hi >= 0:  # no sign change: the nearer end
        return [s_lo if abs(d_lo) < abs(d_hi) else s_hi], lo if abs(d_lo) < abs(d_hi) else hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        s_mid, d_mid = at(mid)
        if d_mid > 0:
            lo, s_lo = mid, s_mid
        else:
            hi, s_hi = mid, s_mid
        if hi - lo < 1e-6 * hi:
            break
    return [s_lo, s_hi], 0.5 * (lo + hi)


def priced_schedule(h_on, h_off, alpha_g: float, initial_on: int = 0, allowed=None):
    """The schedule minimising ``sum_k H_k(b_k) + alpha * events``: a two-state DP.

    The engine runs where only the on mode has a finite price; stages where
    neither has one keep it off; ``allowed``
    (default all) marks the stages where the engine may run.
    """
    h_on = np.asarray(h_on, dtype=float)
    if allowed is not None:
        h_on = np.where(np.asarray(allowed, bool), h_on, np.inf)
    # the engine must run where only it can; where neither mode is priced, off
    h_off = np.where(np.isfinite(h_off) | ~np.isfinite(h_on), h_off, np.inf)
    h_off = np.where(np.isfinite(h_off) | np.isfinite(h_on), h_off, 0.0)
    n = h_on.size
    value = np.array([0.0, np.inf]) if initial_on == 0 else np.array([np.inf, 0.0])
    came = np.zeros((n, 2), dtype=np.int8)
    for k in range(n):
        new = np.empty(2)
        for b, h in ((0, h_off[k]), (1, h_on[k])):
            stay, move = value[b], value[1 - b] + alpha_g
            came[k, b] = b if stay <= move else 1 - b
            new[b] = min(stay, move) + h
        value = new
    state = int(np.argmin(value))
    schedule = np.zeros(n)
    for k in range(n - 1, -1, -1):
        schedule[k] = state
        state = int(came[k, state])
    return schedule
