# SPDX-License-Identifier: MIT
"""Rounding relaxed mode multipliers of any problem to integer controls.

The multipliers ``omega`` (``(N, M)``, rows on the simplex; :mod:`.mi_relax`) come
from a hull or convexified NLP. Two roundings:

Sum-up rounding (:func:`sum_up_rounding`)
    Stage by stage, the mode whose accumulated multiplier most exceeds its
    accumulated choice (Sager, Reinelt and Bock 2009; the SOS1 form for several
    modes); ``max_k |sum_{i<=k} (omega_i - b_i)| dt <= (M - 1) dt`` per mode, so the
    integer trajectory tends to the relaxed one as ``dt -> 0``. Ignores the
    switching rules.
Combinatorial integral approximation (:func:`cia`)
    The MILP ``min theta`` with ``|dt sum_{i<=k} (omega_ij - b_ij)| <= theta`` for
    every stage and mode, ``sum_j b_kj = 1``, and the switching rules of each
    integer control as rows (:func:`switching_rows`: at most ``max_switches``
    switches, each new value held ``min_dwell_stages`` stages except in the last
    run), solved by HiGHS through ``casadi.conic`` (Sager, Jung and Kirches 2011;
    pycombina solves the same problem by its own branch and bound); for one binary
    control by the exact recursion of :mod:`.mi_cia_binary` instead (the same
    optimum, in a fraction of a second). A switch cost is not part of this CIA
    objective (a different unit); the replay adds it. The recursion also solves
    the *priced* CIA (``norm="sum"``: weighted accumulated deviations plus the
    switch costs), the HEV's rounding of its engine-on multiplier; stages may
    forbid modes (``admissible``).

The switching rows are written once and used by the CIA MILP and by the direct
MINLP (:mod:`.mi_bonmin`); what counts as a switch in an answer is
:mod:`hevopt.switching`'s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hevopt.ocp.relaxations.mi_cia_binary import binary_cia
from hevopt.ocp.relaxations.mi_relax import Modes
from hevopt.problem import Problem

EXACT_DP = "Optimal (exact recursion, one binary control)"
"""CIA status of :func:`hevopt.ocp.relaxations.mi_cia_binary.binary_cia`'s answers."""

CIA_TIME_LIMIT_S = 60.0
"""HiGHS's time limit per CIA MILP; the best schedule found by then is kept (and said)."""


@dataclass(frozen=True)
class Horizon:
    """What the rounding reads of a :class:`~hevopt.problem.Problem`, for a problem posed elsewhere.

    The HEV's NLP is built in :mod:`hevopt.ocp.hev` from an
    :class:`~hevopt.model.ems.EMSProblem`; its engine-on rounding passes this.
    """

    name: str
    dt_s: float
    n_stages: int


def sum_up_rounding(omega: np.ndarray, admissible: np.ndarray | None = None) -> np.ndarray:
    """The mode index per stage by sum-up rounding (SOS1 form; ties to the lower index).

    Parameters
    ----------
    omega : numpy.ndarray
        ``(N, M)`` multipliers, rows summing to 1 (equal stages, so ``dt`` cancels).
    admissible : numpy.ndarray of bool, optional
        ``(N, M)``: the modes each stage may take (default all); each stage takes the
        admissible mode whose accumulated multiplier most exceeds its choices.

    Returns
    -------
    numpy.ndarray
        ``(N,)`` int.
    """
    omega, allowed = _stagewise_inputs(omega, admissible, "sum_up_rounding")
    chosen = np.zeros(omega.shape[1])
    accumulated = np.zeros(omega.shape[1])
    index = np.zeros(omega.shape[0], dtype=int)
    for k, row in enumerate(omega):
        accumulated += row
        j = int(np.argmax(np.where(allowed[k], accumulated - chosen, -np.inf)))
        chosen[j] += 1.0
        index[k] = j
    return index


def nearest_rounding(omega: np.ndarray, admissible: np.ndarray | None = None) -> np.ndarray:
    """The mode index per stage of the largest multiplier (ties to the lower index).

    Rounding each stage on its own, the baseline the accumulated roundings improve
    on (no bound on the integrated deviation). For one binary control it is the
    threshold ``omega_upper > 1/2``: ``1 - s`` is exact for ``s >= 1/2``, so the
    comparison ``s > 1 - s`` is ``s > 1/2`` in floating point too.

    Parameters
    ----------
    omega : numpy.ndarray
        ``(N, M)`` multipliers.
    admissible : numpy.ndarray of bool, optional
        ``(N, M)``: the modes each stage may take (default all).

    Returns
    -------
    numpy.ndarray
        ``(N,)`` int.
    """
    omega, allowed = _stagewise_inputs(omega, admissible, "nearest_rounding")
    return np.argmax(np.where(allowed, omega, -np.inf), axis=1)


def _stagewise_inputs(omega, admissible, who: str) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, admissible)`` as arrays, after refusing malformed ones in one line."""
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 2 or not np.all(np.isfinite(omega)):
        raise ValueError(f"{who}: omega must be a finite (N, M) array")
    allowed = np.ones(omega.shape, bool) if admissible is None else np.asarray(admissible, bool)
    if allowed.shape != omega.shape or not np.all(np.any(allowed, axis=1)):
        raise ValueError(f"{who}: admissible must match omega and allow a mode per stage")
    return omega, allowed


def _indicator(B, modes: Modes, control_index: int, value: float):
    """``y_k = 1`` when the control has ``value`` at stage k: the sum of its modes' columns."""
    columns = np.flatnonzero(modes.values[:, control_index] == value)
    y = B[:, int(columns[0])]
    for j in columns[1:]:
        y = y + B[:, int(j)]
    return y


def switching_rows(B, modes: Modes, problem: Problem | Horizon):
    """Linear rows of every integer control's switch limit and dwell rule.

    Parameters
    ----------
    B : casadi.SX or casadi.MX
        ``(N, M)`` mode indicators (binary in an answer).
    modes : Modes
    problem : Problem

    Returns
    -------
    (S, g, lbg, ubg)
        New continuous variables ``S`` (one switch indicator per stage and ruled
        control, in [0, 1], 1 at every switch), and rows ``lbg <= g <= ubg``.
        Empty for controls with no limit and no dwell.
    """
    N = int(problem.n_stages)
    symbols, rows, low, high = [], [], [], []
    sym = type(B)
    for i, control in enumerate(modes.controls):
        dwell = control.min_dwell_stages(problem.dt_s)
        if control.max_switches is None and dwell <= 1:
            continue
        s = sym.sym(f"switch[{control.name}]", N)
        symbols.append(s)
        for value in control.values:
            y = _indicator(B, modes, i, float(value))
            before = (
                ca.vertcat(float(control.initial == value), y[: N - 1])
                if control.initial is not None
                else ca.vertcat(y[0], y[: N - 1])  # stage 0 is no switch without `initial`
            )
            rows.append(s - (y - before))  # s_k >= y_k - y_{k-1}: 1 where the value is new
            low.append(np.zeros(N))
            high.append(np.full(N, np.inf))
            for lag in range(1, dwell):  # after a switch at k, stages k+lag keep the value
                rows.append(y[lag:] - y[: N - lag] - s[: N - lag] + 1)
                low.append(np.zeros(N - lag))
                high.append(np.full(N - lag, np.inf))
        if control.max_switches is not None:
            rows.append(ca.sum1(s))
            low.append(np.zeros(1))
            high.append(np.array([float(control.max_switches)]))
    if not symbols:
        return sym(0, 1), sym(0, 1), np.zeros(0), np.zeros(0)
    return ca.vertcat(*symbols), ca.vertcat(*rows), np.concatenate(low), np.concatenate(high)


@dataclass(frozen=True)
class CIAResult:
    """A CIA schedule and how it was found.

    Attributes
    ----------
    index : numpy.ndarray
        ``(N,)`` mode index per stage.
    theta : float
        Its largest accumulated deviation ``max |dt sum (omega - b)|`` (s).
    status : str
        HiGHS's return status (``"Optimal"``, ``"Time limit reached"``, ...).
    optimal : bool
        Whether HiGHS proved it optimal.
    time_s : float
    """

    index: np.ndarray
    theta: float
    status: str
    optimal: bool
    time_s: float


def deviation(omega: np.ndarray, index: np.ndarray, dt_s: float) -> float:
    """``max_{k, j} |dt sum_{i<=k} (omega_ij - b_ij)|`` of a schedule (the CIA objective)."""
    omega = np.asarray(omega, dtype=float)
    b = np.zeros_like(omega)
    b[np.arange(omega.shape[0]), np.asarray(index, dtype=int)] = 1.0
    return float(np.max(np.abs(np.cumsum(omega - b, axis=0))) * dt_s)


def _cia_rows(omega: np.ndarray, problem: Problem | Horizon, modes: Modes):
    """``(A, lba, uba, n_switch)``: the CIA MILP's rows on ``x = (b, S, theta)``."""
    from scipy import sparse  # here: 0.15 s of start-up for every NLP that rounds no CIA

    omega = np.asarray(omega, dtype=float)
    N, M = omega.shape
    dt = float(problem.dt_s)
    # the rows are linear: assembled as one sparse matrix, not as a symbolic graph (whose
    # N^2 M terms of accumulated deviations take seconds to build at N = 240)
    b = ca.SX.sym("b", N * M)
    S, g_switch, lo_switch, hi_switch = switching_rows(ca.reshape(b, N, M), modes, problem)
    n_switch = S.numel()
    lower = sparse.tril(np.ones((N, N)), format="csr") * dt
    accumulated = sparse.block_diag([lower] * M, format="csr")  # dt sum_{i<=k} b_ij
    target = (lower @ omega).ravel(order="F")  # dt sum_{i<=k} omega_ij
    theta = sparse.csr_matrix(np.ones((N * M, 1)))
    pad = sparse.csr_matrix((N * M, n_switch))
    simplex = sparse.hstack(
        [sparse.hstack([sparse.eye(N)] * M), sparse.csr_matrix((N, n_switch + 1))]
    )
    blocks = [
        sparse.hstack([accumulated, pad, theta]),  # theta + B >= target
        sparse.hstack([-accumulated, pad, theta]),  # theta - B >= -target
        simplex,
    ]
    lba = [target, -target, np.ones(N)]
    uba = [np.full(N * M, np.inf), np.full(N * M, np.inf), np.ones(N)]
    if n_switch:
        x_switch = ca.vertcat(b, S)
        jac = ca.Function("rows", [x_switch], [ca.jacobian(g_switch, x_switch), g_switch])
        rows, offset = jac(np.zeros(N * M + n_switch))
        rows = sparse.csr_matrix(np.asarray(ca.DM(rows)))
        offset = np.asarray(offset, dtype=float).ravel()
        blocks.append(sparse.hstack([rows, sparse.csr_matrix((rows.shape[0], 1))]))
        lba.append(lo_switch - offset)
        uba.append(hi_switch - offset)
    A = sparse.vstack(blocks, format="csc")
    return A, np.concatenate(lba), np.concatenate(uba), n_switch


MULTIPLIER_TOLERANCE = 1e-6
"""How far outside [0, 1] a relaxed multiplier may lie (Ipopt relaxes its bounds by 1e-8)."""


def _checked(omega, problem, modes: Modes, admissible) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, admissible)`` as arrays, after refusing malformed ones in one line."""
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 2 or omega.shape[1] != modes.size or not np.all(np.isfinite(omega)):
        raise ValueError(f"{problem.name}: CIA needs finite (N, {modes.size}) multipliers")
    outside = (omega < -MULTIPLIER_TOLERANCE) | (omega > 1 + MULTIPLIER_TOLERANCE)
    if np.any(outside):
        k = int(np.flatnonzero(np.any(outside, axis=1))[0])
        raise ValueError(f"{problem.name}: CIA multipliers must lie in [0, 1] (stage {k})")
    allowed = np.ones(omega.shape, bool) if admissible is None else np.asarray(admissible, bool)
    if allowed.shape != omega.shape:
        raise ValueError(f"{problem.name}: CIA admissible modes must be {omega.shape}")
    return omega, allowed


def _binary(omega, problem, control, allowed, norm, stage_weight) -> CIAResult:
    """The CIA of one binary control by the exact recursion of :mod:`.mi_cia_binary`."""
    dt = float(problem.dt_s)
    start = time.perf_counter()
    try:
        index = binary_cia(
            omega[:, 1], control, dt, norm=norm, stage_weight=stage_weight, admissible=allowed
        )
    except ValueError as error:
        raise ValueError(f"{problem.name}: {error}") from None
    elapsed = time.perf_counter() - start
    return CIAResult(index, deviation(omega, index, dt), EXACT_DP, True, elapsed)


def cia(
    omega: np.ndarray,
    problem: Problem | Horizon,
    modes: Modes,
    time_limit_s: float = CIA_TIME_LIMIT_S,
    *,
    norm: str = "max",
    stage_weight: float = 1.0,
    admissible: np.ndarray | None = None,
) -> CIAResult:
    """The combinatorial integral approximation with the problem's switching rules.

    Parameters
    ----------
    omega : numpy.ndarray
        ``(N, M)`` relaxed multipliers.
    problem : Problem or Horizon
        Its ``dt_s`` and ``n_stages``; the rules are the integer controls' in ``modes``.
    modes : Modes
        Its controls' ``max_switches``, ``min_dwell_s`` and ``initial``.
    time_limit_s : float
        HiGHS's time limit.
    norm : {"max", "sum"}
        The objective: ``"max"``, ``max |dt sum (omega - b)|``; ``"sum"``, the priced
        CIA of :func:`.mi_cia_binary.binary_cia` (one binary control only).
    stage_weight : float
        Its weight of one stage of accumulated deviation.
    admissible : numpy.ndarray of bool, optional
        ``(N, M)``: the modes each stage may take (default all).

    Returns
    -------
    CIAResult

    Raises
    ------
    ValueError
        Multipliers outside [0, 1] or of the wrong shape; no schedule meeting the
        rules (e.g. a dwell longer than the horizon allows together with a given
        initial value, or no admissible mode) or none in time.
    """
    omega, allowed = _checked(omega, problem, modes, admissible)
    if len(modes.controls) == 1 and omega.shape[1] == 2:  # one binary control: the exact recursion
        return _binary(omega, problem, modes.controls[0], allowed, norm, stage_weight)
    if norm != "max":
        raise ValueError(
            f"{problem.name}: the priced CIA (norm {norm!r}) is for one binary control; "
            f"the CIA MILP minimises the largest deviation only"
        )
    return _milp(omega, problem, modes, allowed, time_limit_s)


def _milp(omega, problem, modes: Modes, allowed, time_limit_s: float) -> CIAResult:
    """The CIA MILP of several modes or controls, solved by HiGHS."""
    N, M = omega.shape
    dt = float(problem.dt_s)
    A, lba, uba, n_switch = _cia_rows(omega, problem, modes)
    n_x = N * M + n_switch + 1
    solver = ca.conic(
        "cia",
        "highs",
        {
            "a": ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()),
            "h": ca.Sparsity(n_x, n_x),
        },
        {
            "discrete": [True] * (N * M) + [False] * (n_switch + 1),
            "error_on_fail": False,
            "highs": {"time_limit": float(time_limit_s), "output_flag": False},
        },
    )
    g_cost = np.zeros(n_x)
    g_cost[-1] = 1.0
    start = time.perf_counter()
    guess = np.zeros((N, M))
    guess[np.arange(N), sum_up_rounding(omega)] = 1.0
    result = solver(
        g=g_cost,
        a=ca.DM(ca.Sparsity(A.shape[0], A.shape[1], A.indptr.tolist(), A.indices.tolist()), A.data),
        lba=lba,
        uba=uba,
        x0=np.concatenate([guess.ravel(order="F"), np.zeros(n_switch), [dt * M]]),
        lbx=np.concatenate([np.zeros(N * M + n_switch), [0.0]]),
        ubx=np.concatenate([allowed.ravel(order="F").astype(float), np.ones(n_switch), [np.inf]]),
    )
    elapsed = time.perf_counter() - start
    stats = solver.stats()
    status = str(stats.get("return_status", ""))
    values = np.asarray(result["x"], dtype=float).ravel()
    if not np.all(np.isfinite(values)) or status in ("Infeasible", "Primal infeasible"):
        raise ValueError(
            f"{problem.name}: the CIA MILP found no schedule meeting the switching rules "
            f"(HiGHS: {status or 'no status'})"
        )
    index = np.argmax(values[: N * M].reshape((N, M), order="F"), axis=1)
    return CIAResult(
        index=index,
        theta=deviation(omega, index, dt),
        status=status,
        optimal=bool(stats.get("success", False)) and status == "Optimal",
        time_s=elapsed,
    )
