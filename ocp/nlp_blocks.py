# SPDX-License-Identifier: MIT
"""Building blocks of a direct transcription, shared by every NLP in :mod:`hevopt.ocp`.

The generic transcription (:mod:`hevopt.ocp.generic`) and the HEV NLP
(:mod:`hevopt.ocp.hev.nlp`) are assembled from the same parts:

* :class:`FreeVariables`: a full variable layout whose entries with equal bounds
  are constants, so only the free entries reach Ipopt;
* :class:`Rows`: named constraint blocks, one row per stage, whose rows that depend
  on no decision variable are checked once and dropped;
* :func:`affine_bound`: which margins are simple bounds on one variable (so they
  become variable bounds instead of rows);
* :class:`SolverCache`: Ipopt solvers of one NLP, cached per option set (optionally
  with the derivatives built once and shared by every solver);
* :func:`solver_args`, :func:`clipped_start`, :func:`bound_violation`,
  :func:`status_word` and :func:`phase_record`: the argument building, starting
  point, feasibility figure, result status and per-solve record of every NLP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from hevopt.ocp.ipopt import IpoptOptions, IpoptOutcome
from hevopt.ocp.layout import Layout
from hevopt.solution import status_from_ipopt

CONSTANT_ROW_TOL = 1e-9
"""A constraint row that depends on no variable holds if within this of its bounds."""


def block_values(value: Any, dims: tuple[int, ...], what: str) -> np.ndarray:
    """A value broadcast to a block's shape, flattened column-major."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), dims).ravel(order="F")
    except ValueError:
        raise ValueError(f"{what}: shape {np.shape(value)} does not fit {dims}") from None


# ---------------------------------------------------------------- variables


@dataclass(eq=False)
class FreeVariables:
    """A full variable layout of which only the entries with distinct bounds are free.

    Parameters
    ----------
    layout : Layout
        The full vector's blocks.
    lower, upper : numpy.ndarray
        Full bounds; where they are equal the entry is the constant ``lower``.

    Attributes
    ----------
    free : numpy.ndarray of int
        Entries of the full vector that are NLP decision variables.
    fixed_values : numpy.ndarray
        The full vector's constant entries (zeros at the free ones).
    x : casadi.SX
        The NLP's decision vector (the free entries).
    blocks : dict
        Named blocks of the full vector as SX expressions (constants folded in).
    """

    layout: Layout
    lower: np.ndarray
    upper: np.ndarray
    free: np.ndarray = field(init=False)
    fixed_values: np.ndarray = field(init=False)
    x: ca.SX = field(init=False, repr=False)
    blocks: dict[str, ca.SX] = field(init=False, repr=False)

    def __post_init__(self):
        fixed = self.lower == self.upper
        self.free = np.flatnonzero(~fixed)
        self.fixed_values = np.where(fixed, self.lower, 0.0)
        self.x = ca.SX.sym("x", self.free.size)
        select = ca.DM(
            ca.Sparsity.triplet(
                self.lower.size, self.free.size, self.free.tolist(), list(range(self.free.size))
            ),
            1.0,
        )
        self.blocks = self.layout.split(ca.mtimes(select, self.x) + ca.DM(self.fixed_values))

    @property
    def lbx(self) -> np.ndarray:
        return self.lower[self.free]

    @property
    def ubx(self) -> np.ndarray:
        return self.upper[self.free]

    def full(self, x: np.ndarray) -> np.ndarray:
        """Full vector from the NLP's free variables."""
        out = self.fixed_values.copy()
        out[self.free] = np.asarray(x, dtype=float).ravel()
        return out

    def unpack(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Named blocks of an NLP solution vector."""
        return self.layout.unpack(self.full(x))

    def start(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """NLP start vector from named full blocks: constants kept, clipped into the bounds."""
        full = self.layout.pack(values, base=self.fixed_values)
        return clipped_start(full[self.free], self.lbx, self.ubx)


def clipped_start(x0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> np.ndarray:
    """A starting point moved into the variable bounds (Ipopt would move it anyway)."""
    return np.clip(np.asarray(x0, dtype=float).ravel(), lbx, ubx)


def affine_bound(margin: ca.SX, variables: Mapping[str, ca.SX], data: ca.SX, others=None):
    """Is ``margin >= 0`` a simple bound on one decision variable?

    It is when the margin depends on exactly one of ``variables`` (and on none of
    ``others``), affinely, with a slope that depends only on ``data`` (the stage's
    exogenous values): ``margin = c(w) v + o(w)``.

    Returns
    -------
    tuple or None
        ``(name, function)`` with ``function(w) -> (c, o)``, or ``None`` for a margin
        that must be an inequality row.
    """
    depends = [n for n, s in variables.items() if ca.depends_on(margin, s)]
    if len(depends) != 1 or (others is not None and ca.depends_on(margin, others)):
        return None
    name = depends[0]
    symbol = variables[name]
    slope = ca.jacobian(margin, symbol)
    if ca.depends_on(slope, ca.vertcat(*variables.values())):
        return None
    offset = ca.substitute(margin, symbol, ca.SX(0.0))
    return name, ca.Function(f"affine_in_{name}", [data], [slope, offset])


# ---------------------------------------------------------------- rows


@dataclass
class Rows:
    """Named constraint blocks ``lower <= row <= upper``, one row per stage.

    Rows that depend on no decision variable are evaluated when :meth:`build` runs:
    a row outside its bounds raises (naming the stage), one inside is dropped, so
    no degenerate row reaches Ipopt.

    Parameters
    ----------
    describe_stage : callable
        ``k -> str``, how an error message names stage ``k``.
    """

    describe_stage: Any = str
    _blocks: list[tuple[str, list, np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=list
    )

    def add(self, name: str, row: ca.SX, stages, lower, upper, positions=None) -> None:
        """Rows of block ``name``: columns ``positions`` (default ``stages``) of ``row``."""
        stages = np.asarray(stages, dtype=np.intp)
        columns = ca.horzsplit(row)
        picked = stages if positions is None else np.asarray(positions, dtype=np.intp)
        self._blocks.append(
            (
                name,
                [columns[int(j)] for j in picked],
                stages,
                np.broadcast_to(np.asarray(lower, dtype=float), stages.shape),
                np.broadcast_to(np.asarray(upper, dtype=float), stages.shape),
            )
        )

    def build(self) -> tuple[Layout, dict[str, np.ndarray], ca.SX, np.ndarray, np.ndarray, dict]:
        """``(layout, row_stages, g, lbg, ubg, dropped)`` of the rows that depend on a variable."""
        layout = Layout("constraints")
        row_stages: dict[str, np.ndarray] = {}
        dropped: dict[str, int] = {}
        parts, lbg, ubg = [], [], []
        for name, elements, stages, low, high in self._blocks:
            keep = np.array([not e.is_constant() for e in elements], dtype=bool)
            for j in np.flatnonzero(~keep):
                value = float(ca.evalf(elements[j]))
                if not low[j] - CONSTANT_ROW_TOL <= value <= high[j] + CONSTANT_ROW_TOL:
                    raise ValueError(
                        f"{self.describe_stage(int(stages[j]))}: constraint {name} = "
                        f"{value:.6g} is outside [{low[j]:g}, {high[j]:g}] whatever the controls"
                    )
            dropped[name] = int((~keep).sum())
            if not keep.any():
                continue
            layout.add(name, int(keep.sum()))
            row_stages[name] = stages[keep]
            parts.append(ca.vertcat(*[e for e, kept in zip(elements, keep, strict=True) if kept]))
            lbg.append(low[keep])
            ubg.append(high[keep])
        g = ca.vertcat(*parts) if parts else ca.SX(0, 1)
        empty = np.zeros(0)
        return (
            layout,
            row_stages,
            g,
            np.concatenate(lbg) if lbg else empty,
            np.concatenate(ubg) if ubg else empty,
            dropped,
        )


# ---------------------------------------------------------------- solvers


@dataclass(eq=False)
class SolverCache:
    """Ipopt solvers of one NLP, cached per option set.

    Parameters
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` for ``casadi.nlpsol``.
    name : str
        CasADi function name prefix.
    shared_derivatives : bool
        Build ``grad_f``, ``jac_g`` and ``hess_lag`` once (:meth:`derivatives`) and
        give every solver those plus an MX call of the SX problem function, so that
        a second solver of the same NLP (another option set along a continuation)
        takes milliseconds instead of rebuilding its own derivatives. For SX
        problems; ``False`` hands ``nlp`` to ``nlpsol`` as it is.
    """

    nlp: dict[str, Any]
    name: str = "nlp"
    shared_derivatives: bool = False
    _solvers: dict[str, ca.Function] = field(default_factory=dict, repr=False)
    _derivatives: dict[str, ca.Function] = field(default_factory=dict, repr=False)
    _mx_nlp: dict[str, ca.MX] | None = field(default=None, repr=False)

    def derivatives(self) -> dict[str, ca.Function]:
        """``grad_f``, ``jac_g`` and ``hess_lag`` for ``nlpsol``, built once."""
        if not self._derivatives:
            x, p, f, g = (self.nlp[k] for k in "xpfg")
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", g.numel())
            hessian = ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g, g), x)[0])
            self._derivatives = {
                "grad_f": ca.Function(f"{self.name}_grad_f", [x, p], [f, ca.gradient(f, x)]),
                "jac_g": ca.Function(f"{self.name}_jac_g", [x, p], [g, ca.jacobian(g, x)]),
                "hess_lag": ca.Function(f"{self.name}_hess_lag", [x, p, lam_f, lam_g], [hessian]),
            }
        return self._derivatives

    def _mx_problem(self) -> dict[str, ca.MX]:
        if self._mx_nlp is None:
            x, p = self.nlp["x"], self.nlp["p"]
            function = ca.Function(
                f"{self.name}_nlp", [x, p], [self.nlp["f"], self.nlp["g"]], ["x", "p"], ["f", "g"]
            )
            xm = ca.MX.sym("x", x.numel())
            pm = ca.MX.sym("p", p.numel())
            f, g = function(xm, pm)
            self._mx_nlp = {"x": xm, "p": pm, "f": f, "g": g}
        return self._mx_nlp

    def solver(self, options: IpoptOptions | None = None, name: str | None = None) -> ca.Function:
        """An Ipopt ``nlpsol`` for ``options`` (built on first use, then reused)."""
        opts = (options or IpoptOptions()).to_casadi()
        label = name or self.name
        key = label + repr(sorted(opts.items(), key=lambda item: item[0]))
        if key not in self._solvers:
            if self.shared_derivatives:
                problem = self._mx_problem()
                opts = {**opts, **self.derivatives(), "calc_lam_p": False}
            else:
                problem = self.nlp
            self._solvers[key] = ca.nlpsol(label, "ipopt", problem, opts)
        return self._solvers[key]

    def clear(self) -> None:
        """Forget every solver (after the NLP changed)."""
        self._solvers.clear()
        self._derivatives.clear()
        self._mx_nlp = None


def solver_args(x0, lbx, ubx, lbg, ubg, p, **warm: np.ndarray) -> dict[str, Any]:
    """Inputs of an ``nlpsol`` call: start, bounds, parameters, ``lam_x0``/``lam_g0``."""
    unknown = set(warm) - {"lam_x0", "lam_g0"}
    if unknown:
        raise ValueError(f"unknown warm-start inputs {sorted(unknown)}")
    return {
        "x0": np.asarray(x0, dtype=float).ravel(),
        "lbx": lbx,
        "ubx": ubx,
        "lbg": lbg,
        "ubg": ubg,
        "p": p,
        **warm,
    }


# ---------------------------------------------------------------- results


def bound_violation(x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> float:
    """Largest bound violation, relative to ``max(1, |bound|)``.

    That is the scale on which Ipopt relaxes bounds (``bound_relax_factor``, 1e-8
    by default), so a solution Ipopt accepts is within it.
    """
    x = np.asarray(x, dtype=float).ravel()
    worst = 0.0
    for limit, sign in ((lbx, 1.0), (ubx, -1.0)):
        finite = np.isfinite(limit)
        excess = sign * (limit[finite] - x[finite]) / np.maximum(1.0, np.abs(limit[finite]))
        worst = max(worst, float(np.max(excess, initial=0.0)))
    return worst if np.all(np.isfinite(x)) else math.inf


def status_word(outcome: IpoptOutcome, feasible: bool) -> str:
    """The result schema's status: ``solved``, ``infeasible``, ``max_iterations`` or ``failed``.

    Ipopt's return status mapped by :func:`hevopt.solution.status_from_ipopt`; a
    converged solve whose answer is not feasible (the caller's check: bounds,
    margins, the replay) is ``infeasible``. Ipopt's own words stay in the message.
    """
    status = status_from_ipopt(outcome.status)
    if status == "solved" and not (outcome.success and feasible):
        return "infeasible"
    return status


def phase_record(name: str, outcome: IpoptOutcome, **extra: Any) -> dict[str, Any]:
    """One Ipopt solve as a record of ``diagnostics["phases"]``."""
    return {
        "name": name,
        **extra,
        "objective": float(outcome.objective),
        "status": outcome.status,
        "success": bool(outcome.success),
        "iterations": int(outcome.iterations),
        "time_s": float(outcome.wall_time_s),
    }
