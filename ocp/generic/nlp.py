# SPDX-License-Identifier: MIT
"""The NLP of a generic :class:`~hevopt.problem.Problem`: its data, extension and results.

:class:`Transcription` (built by :func:`hevopt.ocp.generic.transcribe`) holds the
NLP dict, bounds and :class:`~hevopt.ocp.layout.Layout` objects; a specialised NLP
grows it with :meth:`~Transcription.add_variables`,
:meth:`~Transcription.add_constraints` and :meth:`~Transcription.add_cost`. Solvers
come from :class:`~hevopt.ocp.nlp_blocks.SolverCache`, results are assembled by
:meth:`~Transcription.to_solution` in the common schema (status ``solved``,
``infeasible``, ``max_iterations`` or ``failed``; ``cost_parts`` ``stage`` and
``terminal``; Ipopt's words in ``message`` and ``metrics["ipopt_status"]``).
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
from hevopt.ocp.nlp_blocks import (
    SolverCache,
    block_values,
    bound_violation,
    phase_record,
    solver_args,
    status_word,
)
from hevopt.problem import Problem
from hevopt.solution import Solution

SYMBOLIC_TYPES = {"SX": ca.SX, "MX": ca.MX}


@dataclass(eq=False)
class Transcription:
    """The NLP of a :class:`~hevopt.problem.Problem`, with its bounds and layout.

    Attributes
    ----------
    problem : Problem
        What was transcribed.
    nlp : dict
        ``{"x": V, "p": P, "f": J, "g": G}`` for ``casadi.nlpsol``.
    variables : Layout
        Blocks of ``V``: one per state (shape ``(N+1,)``), one per control (``(N,)``).
    constraints : Layout
        Blocks of ``G``: ``"defect:<state>"`` (``(N,)``, equality
        ``x_{k+1} - f(x_k, u_k, w_k) = 0``) then ``"margin:<name>"`` (``(N,)`` or
        ``(m, N)`` for a vector margin, ``>= 0``).
    parameters : Layout
        Blocks of ``P``: one per exogenous series (``(N,)``), ``"k"`` last.
    lbx, ubx, lbg, ubg, p : numpy.ndarray
        Bounds and the parameter values of the problem's exogenous data.
    stage_function : casadi.Function or None
        ``stage(x, u, w) -> (x_next, cost, margins, outputs)`` for one stage (the
        function that was mapped); ``None`` when built stage by stage.
    stage_mode : str
        ``"map"`` or ``"unrolled"``: how the stages were built.
    symbolic : str
        ``"SX"`` or ``"MX"``: the type of ``V`` and ``P``.
    state_names, control_names, exogenous_names, margin_names, output_names : list of str
    skipped_outputs : list of str
        Model outputs that are not numeric expressions (not carried into solutions).
    build_time_s : float
        Wall time of :func:`transcribe`.

    Notes
    -----
    A specialised NLP can grow a transcription in place with
    :meth:`add_variables` (e.g. slacks), :meth:`add_constraints` and
    :meth:`add_cost` (e.g. a penalty on consecutive controls, which a stage model
    cannot express); bounds, layouts, guesses and the evaluation of solutions follow.
    """

    problem: Problem
    nlp: dict[str, Any]
    variables: Layout
    constraints: Layout
    parameters: Layout
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    p: np.ndarray
    stage_function: ca.Function | None
    stage_mode: str
    symbolic: str
    state_names: list[str]
    control_names: list[str]
    exogenous_names: list[str]
    margin_names: list[str]
    output_names: list[str]
    skipped_outputs: list[str]
    build_time_s: float
    _stage_cost: Any = field(repr=False)
    _terminal_cost: Any = field(repr=False)
    _outputs: Any = field(repr=False)
    _output_sizes: dict[str, int] = field(repr=False)
    _extra_costs: dict[str, Any] = field(default_factory=dict, repr=False)
    _extra_guess: dict[str, Any] = field(default_factory=dict, repr=False)
    _solvers: SolverCache | None = field(default=None, repr=False)
    _evaluator: ca.Function | None = field(default=None, repr=False)

    @property
    def n_stages(self) -> int:
        return int(self.problem.n_stages)

    # ------------------------------------------------------------ extension

    def _changed(self) -> None:
        self._solvers = None
        self._evaluator = None

    def add_variables(
        self,
        name: str,
        shape: int | tuple[int, ...],
        lower: Any = -np.inf,
        upper: Any = np.inf,
        guess: Any = 0.0,
    ) -> ca.SX | ca.MX:
        """Append a block of decision variables (slacks, auxiliary controls).

        Parameters
        ----------
        name : str
            Block name in :attr:`variables` (must be new).
        shape : int or tuple
            ``(n,)`` or ``(m, n)``; a block of shape ``(N,)`` is reported with the
            solution's stages, ``(N+1,)`` with its nodes.
        lower, upper, guess : array_like
            Bounds and default initial guess, broadcast to ``shape``.

        Returns
        -------
        casadi.SX or casadi.MX
            The new symbols, ``(n, 1)`` or ``(m, n)``, for use in constraints and costs.
        """
        dims = (int(shape),) if np.isscalar(shape) else tuple(int(n) for n in shape)
        low = block_values(lower, dims, f"{name} lower")
        high = block_values(upper, dims, f"{name} upper")
        start = block_values(guess, dims, f"{name} guess")
        if np.any(low > high):
            raise ValueError(f"variables {name!r}: lower bound above upper bound")
        sl = self.variables.add(name, dims)
        new = SYMBOLIC_TYPES[self.symbolic].sym(name, sl.stop - sl.start)
        self.nlp["x"] = ca.vertcat(self.nlp["x"], new)
        self.lbx = np.concatenate([self.lbx, low])
        self.ubx = np.concatenate([self.ubx, high])
        self._extra_guess[name] = start
        self._changed()
        return self.variables.split(self.nlp["x"])[name]

    def add_constraints(self, name: str, expression: Any, lower: Any = 0.0, upper: Any = np.inf):
        """Append constraints ``lower <= expression <= upper`` (block ``name``).

        ``expression`` is built from :attr:`nlp` symbols (``variables.split(nlp["x"])``,
        ``parameters.split(nlp["p"])``) or from :meth:`add_variables`; a column gives a
        block of shape ``(n,)``, a matrix ``(m, n)`` (column-major).
        """
        rows, cols = expression.shape
        dims = (rows,) if cols == 1 else (rows, cols)
        low = block_values(lower, dims, f"{name} lower")
        high = block_values(upper, dims, f"{name} upper")
        self.constraints.add(name, dims)
        self.nlp["g"] = ca.vertcat(self.nlp["g"], ca.vec(expression))
        self.lbg = np.concatenate([self.lbg, low])
        self.ubg = np.concatenate([self.ubg, high])
        self._changed()

    def add_cost(self, name: str, expression: Any) -> None:
        """Add a scalar term to the objective, reported as ``cost_parts[name]``."""
        if name in self._extra_costs or name in ("stage", "terminal"):
            raise ValueError(f"cost part {name!r} already exists")
        if expression.numel() != 1:
            raise ValueError(f"cost part {name!r} must be a scalar")
        self.nlp["f"] = self.nlp["f"] + expression
        self._extra_costs[name] = expression
        self._changed()

    # ------------------------------------------------------------ solver

    def solver(self, options: IpoptOptions | None = None, name: str = "nlp") -> ca.Function:
        """An Ipopt ``nlpsol`` for this NLP (cached per option set and name)."""
        if self._solvers is None or self._solvers.nlp is not self.nlp:
            self._solvers = SolverCache(self.nlp, name)
        return self._solvers.solver(options, name)

    def solver_args(self, x0: np.ndarray, **warm: np.ndarray) -> dict[str, Any]:
        """Inputs for the solver: ``x0``, bounds, parameters, plus ``lam_x0``/``lam_g0``."""
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.size != self.variables.size:
            raise ValueError(f"x0 has {x0.size} entries, the NLP has {self.variables.size}")
        return solver_args(x0, self.lbx, self.ubx, self.lbg, self.ubg, self.p, **warm)

    # ------------------------------------------------------------ initial guess

    def default_guess(self) -> dict[str, np.ndarray]:
        """Initial state held constant; each control at 0 if within its bounds, else mid-range."""
        values: dict[str, np.ndarray] = {}
        N = self.n_stages
        for name in self.state_names:
            values[name] = np.full(N + 1, float(self.problem.initial_state[name]))
        for control in self.problem.controls:
            lo, hi = float(control.grid[0]), float(control.grid[-1])
            values[control.name] = np.full(N, 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi))
        for name, guess in self._extra_guess.items():
            values[name] = guess.reshape(self.variables.shape(name), order="F")
        return values

    def initial_point(
        self, initial_guess: Solution | Mapping[str, Any] | None = None
    ) -> tuple[np.ndarray, str]:
        """Decision vector to start from, clipped into the bounds, and where it came from.

        Parameters
        ----------
        initial_guess : Solution, mapping or None
            A :class:`~hevopt.solution.Solution` (e.g. from DP) supplies the states
            from its ``nodes`` (N+1 values) and the controls from its ``stages`` (N
            values), matched by name (so do blocks from :meth:`add_variables` of
            shape (N+1,) or (N,)); names it lacks keep the default. A mapping
            gives arrays (or scalars) by state/control name; unknown names raise.
            ``None``: :meth:`default_guess`.

        Returns
        -------
        x0 : numpy.ndarray
        source : str
            ``"default"``, ``"solution:<solver>"`` or ``"dict"``.
        """
        values = self.default_guess()
        N = self.n_stages
        if initial_guess is None:
            source = "default"
        elif isinstance(initial_guess, Solution):
            source = f"solution:{initial_guess.solver}"
            found = []
            for name in self.variables:
                shape = self.variables.shape(name)
                table = initial_guess.nodes if shape == (N + 1,) else initial_guess.stages
                if shape in ((N + 1,), (N,)) and name in table:
                    series = np.asarray(table[name], dtype=float).ravel()
                    if series.size != shape[0]:
                        raise ValueError(
                            f"initial guess: {name!r} has {series.size} values, "
                            f"expected {shape[0]} (N = {N})"
                        )
                    values[name] = series
                    found.append(name)
            if not found:
                raise ValueError(
                    "initial guess: the solution has none of the states "
                    f"{self.state_names} in nodes nor controls {self.control_names} in stages"
                )
        elif isinstance(initial_guess, Mapping):
            source = "dict"
            unknown = [k for k in initial_guess if k not in self.variables]
            if unknown:
                raise ValueError(
                    f"initial guess names {unknown} are neither states {self.state_names} "
                    f"nor controls {self.control_names}"
                )
            values.update(initial_guess)
        else:
            raise TypeError(
                f"initial_guess must be a Solution, a mapping or None, got {type(initial_guess)}"
            )
        x0 = self.variables.pack(values)
        if not np.all(np.isfinite(x0)):
            bad = [n for n, v in self.variables.unpack(x0).items() if not np.all(np.isfinite(v))]
            raise ValueError(f"initial guess has non-finite values in {bad}")
        return np.clip(x0, self.lbx, self.ubx), source

    # ------------------------------------------------------------ evaluation

    def evaluate(self, x: np.ndarray, p: np.ndarray | None = None) -> dict[str, Any]:
        """Objective, constraints, stage costs and model outputs at a decision vector.

        Returns
        -------
        dict
            ``objective``, ``terminal_cost`` (floats), ``extra_costs`` (name -> float,
            from :meth:`add_cost`), ``g`` (vector), ``stage_cost`` (N,), ``outputs``
            (name -> (N,) or (m, N)).
        """
        p = self.p if p is None else p
        if self._evaluator is None:
            self._evaluator = ca.Function(
                "evaluate",
                [self.nlp["x"], self.nlp["p"]],
                [
                    self.nlp["f"],
                    self.nlp["g"],
                    self._stage_cost,
                    self._terminal_cost,
                    self._outputs,
                    ca.vertcat(*self._extra_costs.values(), SYMBOLIC_TYPES[self.symbolic](0, 1)),
                ],
            )
        f, g, stage_cost, terminal, outputs, extra = self._evaluator(x, p)
        rows = np.asarray(outputs, dtype=float).reshape(-1, self.n_stages)
        out, row = {}, 0
        for name, size in self._output_sizes.items():
            block = rows[row : row + size]
            out[name] = block[0].copy() if size == 1 else block.copy()
            row += size
        extra = np.asarray(extra, dtype=float).ravel()
        return {
            "objective": float(f),
            "terminal_cost": float(terminal),
            "extra_costs": {n: float(v) for n, v in zip(self._extra_costs, extra, strict=True)},
            "g": np.asarray(g, dtype=float).ravel(),
            "stage_cost": np.asarray(stage_cost, dtype=float).ravel(),
            "outputs": out,
        }

    def violations(self, x: np.ndarray, g: np.ndarray) -> dict[str, float]:
        """Largest violation of the dynamics and margins (absolute) and bounds (relative).

        ``max_margin_violation`` covers the model's margins and any constraint added
        with :meth:`add_constraints`. A bound violation is measured relative to
        ``max(1, |bound|)``, the scale on which Ipopt relaxes bounds
        (``bound_relax_factor``, 1e-8 by default).
        """
        g = np.asarray(g, dtype=float).ravel()
        x = np.asarray(x, dtype=float).ravel()
        defect = margin = 0.0
        excess_g = np.maximum(self.lbg - g, g - self.ubg)
        for name in self.constraints:
            block = excess_g[self.constraints.slice(name)]
            worst = float(np.max(block, initial=0.0))
            if name.startswith("defect:"):
                defect = max(defect, worst)
            else:
                margin = max(margin, worst)
        bound = bound_violation(x, self.lbx, self.ubx)
        if not np.all(np.isfinite(g)) or not np.all(np.isfinite(x)):
            defect = margin = bound = math.inf
        return {
            "max_defect": defect,
            "max_margin_violation": margin,
            "max_bound_violation": bound,
        }

    def _first_non_finite(self, values: Mapping[str, np.ndarray], evaluated) -> str:
        """Where the model first gave NaN or inf at the final iterate ("" if nowhere)."""

        def point(k: int) -> str:
            parts = [f"{n}={float(values[n][k]):.6g}" for n in self.state_names]
            parts += [f"{n}={float(values[n][k]):.6g}" for n in self.control_names]
            return ", ".join(parts)

        stage_cost = np.asarray(evaluated["stage_cost"], dtype=float).ravel()
        bad = np.flatnonzero(~np.isfinite(stage_cost))
        if bad.size:
            k = int(bad[0])
            return f"the model's stage cost is {float(stage_cost[k])!r} at stage {k} ({point(k)})"
        g = np.asarray(evaluated["g"], dtype=float).ravel()
        if g.size == self.constraints.size and not np.all(np.isfinite(g)):
            for name, block in self.constraints.unpack(g).items():
                block = np.asarray(block, dtype=float).ravel()
                bad = np.flatnonzero(~np.isfinite(block))
                if bad.size:
                    k = int(bad[0])
                    at = f" at stage {k} ({point(k)})" if block.size == self.n_stages else ""
                    what = name.replace("defect:", "next ", 1)
                    return f"the model's {what} is {float(block[k])!r}{at}"
        terminal = float(evaluated["terminal_cost"])
        if not math.isfinite(terminal):
            return f"the terminal cost is {terminal!r}"
        return ""

    def _series(self, values, evaluated, outcome: IpoptOutcome):
        """``(nodes, stages)`` of a Solution: states, controls, outputs, dynamics duals."""
        N = self.n_stages
        nodes = {n: values[n] for n in self.state_names}
        stages: dict[str, np.ndarray] = {n: values[n] for n in self.control_names}
        for name in self._extra_guess:  # blocks from add_variables
            if values[name].shape == (N,):
                stages.setdefault(name, values[name])
            elif values[name].shape == (N + 1,):
                nodes.setdefault(name, values[name])
        stages["stage_cost"] = evaluated["stage_cost"]
        for name, series in evaluated["outputs"].items():
            key = name if name not in stages else f"output:{name}"
            if series.ndim == 1:
                stages[key] = series
            else:
                for i, row in enumerate(series):
                    stages[f"{key}[{i}]"] = row
        lam_g = np.asarray(outcome.lam_g, dtype=float).ravel()
        if lam_g.size == self.constraints.size:
            duals = self.constraints.unpack(lam_g)
            for name in self.state_names:
                stages[f"lam_{name}"] = duals[f"defect:{name}"]
        return nodes, stages

    def to_solution(
        self,
        outcome: IpoptOutcome,
        *,
        options: IpoptOptions | None = None,
        feasibility_tol: float = 1e-6,
        timings_s: Mapping[str, float] | None = None,
        initial_guess_source: str = "",
    ) -> Solution:
        """A :class:`~hevopt.solution.Solution` from an Ipopt outcome of this NLP.

        ``success`` requires Ipopt's success *and* every constraint (dynamics, margins,
        bounds, hence the terminal box) met within ``feasibility_tol`` (see
        :meth:`violations` for how each is measured).
        ``stages`` holds the controls, ``stage_cost``, the model outputs and
        ``lam_<state>``, the multipliers of the dynamics (CasADi's sign convention:
        Lagrangian ``f + lam_g' g`` with ``g = x_{k+1} - f(x_k, u_k, w_k)``).
        """
        options = options or IpoptOptions()
        N = self.n_stages
        x = np.asarray(outcome.x, dtype=float).ravel()
        if x.size != self.variables.size:
            x = np.full(self.variables.size, np.nan)
        values = self.variables.unpack(x)
        evaluated = self.evaluate(x)
        viol = self.violations(x, evaluated["g"])
        worst = max(viol.values())
        feasible = worst <= feasibility_tol
        success = bool(outcome.success) and feasible
        message = f"Ipopt: {outcome.status} after {outcome.iterations} iterations"
        where = self._first_non_finite(values, evaluated)
        if where:
            message += f"; {where}"
        if outcome.success and not feasible:
            worst_name = max(viol, key=viol.get)
            message += (
                f", but {worst_name} = {worst:.3g} exceeds feasibility_tol = {feasibility_tol:g}"
            )
        nodes, stages = self._series(values, evaluated, outcome)
        return Solution(
            solver="nlp",
            success=success,
            status=status_word(outcome, feasible),
            message=message,
            # a failed solve's objective is no cost to report (Ipopt gives 0.0 when the
            # model is NaN at the start); the last iterate's value stays in metrics
            cost=float(outcome.objective) if success else math.nan,
            cost_parts={
                "stage": float(np.sum(evaluated["stage_cost"])),
                "terminal": evaluated["terminal_cost"],
                **evaluated["extra_costs"],
            },
            time_s=np.arange(N + 1) * float(self.problem.dt_s),
            nodes=nodes,
            stages=stages,
            metrics={**viol, "ipopt_status": outcome.status, "objective": float(outcome.objective)},
            timings_s={"build": self.build_time_s, **dict(timings_s or {})},
            iterations=int(outcome.iterations),
            settings={
                "ipopt": options.as_dict(),
                "transcription": {
                    "stage_mode": self.stage_mode,
                    "symbolic": self.symbolic,
                    "n_stages": N,
                    "n_variables": self.variables.size,
                    "n_constraints": self.constraints.size,
                },
                "feasibility_tol": float(feasibility_tol),
            },
            diagnostics={
                "problem": self.problem.name,
                "initial_guess": initial_guess_source,
                "ipopt_stats": dict(outcome.stats),
                "phases": [phase_record("nlp", outcome)],
                "skipped_outputs": list(self.skipped_outputs),
            },
        )
