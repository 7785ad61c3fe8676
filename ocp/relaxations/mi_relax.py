# SPDX-License-Identifier: MIT
"""Relaxations of the integer controls of any :class:`~hevopt.problem.Problem`.

The generic NLP (:mod:`hevopt.ocp.generic`) refuses an
:class:`~hevopt.problem.IntegerControl`: a value between two admissible ones means
nothing until a relaxation says what it means. The two meanings here:

Hull (:func:`hull_problem`)
    Each integer control becomes a continuous control on the hull of its values,
    ``[min, max]``; the model is evaluated at fractional values. Only where the
    model allows that (an affine-in-``w`` model such as the fishing problem): a
    model that fails or returns a non-finite result at a fractional value is
    refused (:func:`check_relaxable`).
Outer convexification (:func:`convexified_problem`)
    The *modes* are the combinations of the integer controls' values (their
    tensor product, C order, the last control fastest). The model is evaluated in
    every mode and its next states, stage cost and margins are combined with
    multipliers ``omega_j in [0, 1]``, ``sum_j omega_j = 1`` (the simplex rows are
    added to the transcription by :func:`transcribe_relaxed`). In a vertex of the
    simplex this is the model itself, so the relaxation is exact there; the
    combined margin ``sum_j omega_j c_j >= 0`` is the outer convexification of the
    constraints (the vanishing-constraint form ``omega_j c_j >= 0`` is degenerate
    for Ipopt and is not used).

Partial (inner) convexification (:func:`declared_problem`)
    For a model whose binary control ``v`` switches a part of it on and off (the
    HEV's engine) but which is written in that part's own inputs, a
    :class:`PartialConvexification` declares the inputs ``v`` multiplies (the
    engine torque: the physics sees ``v u``) and the margins that bind only at
    ``v = 1`` (gated: ``v c >= 0``, void at ``v = 0``); :func:`stage_in_control`
    writes the stage as a function of ``v`` from them. Its hull relaxation, ``v``
    continuous in ``[0, 1]``, is the partial outer convexification (Sager): the
    dynamics and the plain margins at the applied inputs ``omega u``, the cost of
    the on mode weighted (the model's cost affine in ``v``), the on-mode margins
    in the vanishing-constraint form ``omega c >= 0``. One rule for any problem;
    the HEV's convexified NLP (:mod:`hevopt.ocp.hev.convexified`) evaluates it on
    its own stage function.

Scholtes rows ``omega_j (1 - omega_j) <= t`` (``scholtes_t``) push the
multipliers to the vertices along a homotopy ``t -> 0``; ``t`` is a decision
variable fixed by its bounds, so one solver serves every ``t``.

Mode multipliers are the common currency of rounding (:mod:`.mi_rounding`):
:func:`mode_multipliers` turns a hull answer into them (interpolation weights
between the two neighbouring values of one control, the product over controls).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hevopt.ocp.generic import Transcription, transcribe
from hevopt.problem import Control, IntegerControl, Problem, StageOutput

SCHOLTES_T = "scholtes_t"
"""Variable block of the Scholtes homotopy parameter (fixed by its bounds)."""

SIMPLEX_ROWS = "simplex"
"""Constraint block ``sum_j omega_j = 1`` of the convexified transcription."""


@dataclass(frozen=True)
class Modes:
    """The combinations of a problem's integer-control values.

    Attributes
    ----------
    controls : tuple of IntegerControl
    values : numpy.ndarray
        ``(M, n_integer)``: the value of each integer control in each mode.
    names : tuple of str
        The multiplier controls' names, ``"omega[fishing=1]"``.
    """

    controls: tuple[IntegerControl, ...]
    values: np.ndarray
    names: tuple[str, ...]

    @classmethod
    def of(cls, problem: Problem) -> Modes:
        """The modes of a problem's integer controls."""
        return cls.of_controls(problem.integer_controls)

    @classmethod
    def of_controls(cls, integer_controls) -> Modes:
        """The modes of integer controls given on their own (e.g. the HEV's engine)."""
        controls = tuple(integer_controls)
        combos = np.array(list(itertools.product(*[c.values for c in controls])), dtype=float)
        names = tuple(
            "omega[" + ",".join(f"{c.name}={v:g}" for c, v in zip(controls, row, strict=True)) + "]"
            for row in combos
        )
        return cls(controls, combos, names)

    @property
    def size(self) -> int:
        return int(self.values.shape[0])

    def control_values(self, mode_index: np.ndarray) -> dict[str, np.ndarray]:
        """Each integer control's trajectory from a mode index per stage."""
        index = np.asarray(mode_index, dtype=int)
        return {c.name: self.values[index, i].copy() for i, c in enumerate(self.controls)}

    def index_of(self, controls: dict[str, Any]) -> np.ndarray:
        """The mode index per stage of integer-control trajectories (values on the grid)."""
        columns = np.column_stack([np.asarray(controls[c.name], float) for c in self.controls])
        distance = np.abs(columns[:, None, :] - self.values[None, :, :]).max(axis=2)
        return np.argmin(distance, axis=1)


@dataclass(frozen=True)
class PartialConvexification:
    """What a model declares of its binary control for the partial convexification.

    Attributes
    ----------
    control : str
        The binary control (values 0 and 1), e.g. the HEV's engine on/off.
    scaled : tuple of str
        The inputs the control multiplies: the stage's physics (next states, plain
        margins, outputs) sees ``v u``, the input applied (the HEV: the engine
        torque; the input itself is the on mode's).
    gated : tuple of str
        The margins that bind only at ``v = 1``, taken at the mode's own inputs and
        gated ``v c >= 0`` (the HEV: its engine-on margins).

    The model's cost is taken at the mode's own inputs with the control at its
    value, and must be affine in it (the HEV: the fuel ``v mdot(T_e)``); the rest
    of the model must not depend on the control's value. The stage of
    :func:`stage_in_control` is then the model itself at ``v`` in ``{0, 1}``.
    """

    control: str
    scaled: tuple[str, ...] = ()
    gated: tuple[str, ...] = ()


def stage_in_control(evaluate, inputs, value, declaration: PartialConvexification) -> StageOutput:
    """The stage as a function of the declared binary control (module docstring).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(inputs, value) -> StageOutput``: the model at the given inputs
        with the control at ``value`` (numbers or CasADi expressions, per stage or
        for many stages at once).
    inputs : dict
        The mode's own inputs by name (those of ``declaration.scaled`` among them).
    value : number or expression
        The control's value: 0 or 1, or its relaxed multiplier ``omega`` in ``[0, 1]``.
    declaration : PartialConvexification

    Returns
    -------
    StageOutput
        Next states, outputs and plain margins at the applied inputs ``value * u``;
        the cost at the mode's own inputs; the gated margins ``c * value``.
    """
    at_applied = evaluate(applied_inputs(inputs, value, declaration), value)
    in_mode = evaluate(dict(inputs), value)
    gated = set(declaration.gated)
    margins = {k: v for k, v in at_applied.margins.items() if k not in gated}
    margins.update({k: in_mode.margins[k] * value for k in declaration.gated})
    return StageOutput(
        next_state=at_applied.next_state,
        cost=in_mode.cost,
        margins=margins,
        outputs=at_applied.outputs,
    )


def applied_inputs(inputs, value, declaration: PartialConvexification) -> dict[str, Any]:
    """The inputs the stage's physics sees: each scaled one times the control's value.

    ``inputs`` may hold only some of the inputs (those not given are not scaled).
    """
    applied = dict(inputs)
    for name in declaration.scaled:
        if name in applied:
            applied[name] = value * inputs[name]
    return applied


def declared_problem(problem: Problem, declaration: PartialConvexification) -> Problem:
    """The problem with its model written in the declared binary control.

    At the control's values 0 and 1 the new model is the declared model (the
    scaled inputs void and the gated margins void with the control at 0), so the
    DP solves it as the original problem; its hull relaxation
    (:func:`transcribe_relaxed`, ``"hull"``) is the partial convexification.

    Raises
    ------
    ValueError
        A control that is not binary ``(0, 1)``, or a scaled input that is not a
        continuous control of the problem.
    """
    by_name = {c.name: c for c in problem.controls}
    control = by_name.get(declaration.control)
    if not isinstance(control, IntegerControl) or control.values.tolist() != [0.0, 1.0]:
        raise ValueError(
            f"{problem.name}: partial convexification: {declaration.control!r} must be a "
            f"binary integer control with values (0, 1)"
        )
    wrong = [n for n in declaration.scaled if isinstance(by_name.get(n, control), IntegerControl)]
    if wrong:
        raise ValueError(
            f"{problem.name}: partial convexification: scaled inputs {wrong} are not "
            f"continuous controls"
        )
    inner, name = problem.model, declaration.control

    def model(x, u, w, dt_s):
        def evaluate(inputs, value):
            return inner(x, {**inputs, name: value}, w, dt_s)

        own = {k: v for k, v in u.items() if k != name}
        return stage_in_control(evaluate, own, u[name], declaration)

    return replace(problem, model=model, name=f"{problem.name} (declared {name})")


def check_relaxable(problem: Problem, relaxation: str) -> None:
    """Refuse, in one line, a relaxation the problem cannot take.

    Parameters
    ----------
    problem : Problem
    relaxation : {"hull", "convexified", "scholtes"}

    Raises
    ------
    ValueError
        No integer controls; discrete states (no NLP); the hull of a model that
        fails or is not finite at a fractional value (tried at the initial state,
        stage 0, every other control mid-range).
    """
    if relaxation not in ("hull", "convexified", "scholtes"):
        raise ValueError(f"relaxation must be hull, convexified or scholtes, got {relaxation!r}")
    if not problem.integer_controls:
        raise ValueError(f"{problem.name}: no integer controls to relax ({relaxation})")
    if problem.discrete_states:
        names = [s.name for s in problem.discrete_states]
        raise ValueError(f"{problem.name}: discrete states {names}: the NLP cannot relax them")
    if relaxation != "hull":
        return
    x = {name: float(value) for name, value in problem.initial_state.items()}
    u = {c.name: 0.5 * float(c.grid[0] + c.grid[-1]) for c in problem.controls}
    where = ", ".join(f"{c.name}={u[c.name]:g}" for c in problem.integer_controls)
    try:
        with np.errstate(all="ignore"):
            out = problem.model(x, u, problem.stage_inputs(0), problem.dt_s)
        numbers = [*out.next_state.values(), out.cost, *out.margins.values()]
        finite = all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in numbers)
    except Exception as error:  # noqa: BLE001 - any failure means: not relaxable
        raise ValueError(
            f"{problem.name}: the hull relaxation needs a model that takes fractional values; "
            f"at {where} it raised {type(error).__name__}: {error}; use convexified"
        ) from None
    if not finite:
        raise ValueError(
            f"{problem.name}: the hull relaxation needs a model that takes fractional values; "
            f"at {where} it is not finite; use convexified"
        )


def hull_problem(problem: Problem) -> Problem:
    """The problem with every integer control continuous on ``[min, max]`` of its values."""
    controls = [
        Control(c.name, np.array([c.grid[0], c.grid[-1]])) if isinstance(c, IntegerControl) else c
        for c in problem.controls
    ]
    return replace(problem, controls=controls, name=f"{problem.name} (hull)")


def convexified_problem(problem: Problem) -> tuple[Problem, Modes]:
    """The outer-convexified problem: one multiplier control per mode (module docstring).

    Returns
    -------
    (Problem, Modes)
        The problem's controls are its continuous controls, then the multipliers
        (``Modes.names``, each on ``[0, 1]``); model outputs are dropped.
    """
    modes = Modes.of(problem)
    continuous = [c for c in problem.controls if not isinstance(c, IntegerControl)]
    multipliers = [Control(name, np.array([0.0, 1.0])) for name in modes.names]
    inner = problem.model

    def model(x, u, w, dt_s):
        base = {c.name: u[c.name] for c in continuous}
        combined: dict[str, Any] = {}
        for j, name in enumerate(modes.names):
            mode = dict(base)
            for i, control in enumerate(modes.controls):
                mode[control.name] = float(modes.values[j, i])
            out = inner(x, mode, w, dt_s)
            weight = u[name]
            parts = {f"x:{k}": v for k, v in out.next_state.items()}
            parts["cost"] = out.cost
            parts.update({f"m:{k}": v for k, v in out.margins.items()})
            for key, value in parts.items():
                combined[key] = combined.get(key, 0.0) + weight * value
        return StageOutput(
            next_state={k[2:]: v for k, v in combined.items() if k.startswith("x:")},
            cost=combined["cost"],
            margins={k[2:]: v for k, v in combined.items() if k.startswith("m:")},
        )

    relaxed = replace(
        problem,
        model=model,
        controls=[*continuous, *multipliers],
        name=f"{problem.name} (convexified)",
    )
    return relaxed, modes


@dataclass(eq=False)
class Relaxed:
    """A relaxed transcription and how to read mode multipliers from its answers.

    Attributes
    ----------
    kind : {"hull", "convexified"}
    problem : Problem
        The original problem.
    transcription : Transcription
        Of the hull or convexified problem (with simplex and Scholtes rows).
    modes : Modes
    scholtes : bool
        Whether the Scholtes rows (and the fixed ``t`` variable) are present.
    """

    kind: str
    problem: Problem
    transcription: Transcription
    modes: Modes
    scholtes: bool

    def set_scholtes_t(self, t: float) -> None:
        """Fix the homotopy parameter for the next solve (bounds only: no rebuild)."""
        block = self.transcription.variables.slice(SCHOLTES_T)
        self.transcription.lbx[block] = t
        self.transcription.ubx[block] = t

    def multipliers(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """``(N, M)`` mode multipliers of an answer (unpacked variables)."""
        if self.kind == "convexified":
            return np.column_stack([np.asarray(values[n], float) for n in self.modes.names])
        return mode_multipliers(self.modes, values)


def scholtes_excess(multiplier, t):
    """``omega (1 - omega) - t``: the Scholtes row of one multiplier holds where it is ``<= 0``.

    One expression for every Scholtes homotopy, this module's and the HEV's
    (:mod:`hevopt.ocp.hev.convexified`); ``multiplier`` and ``t`` are CasADi
    expressions or numbers.
    """
    return multiplier * (1 - multiplier) - t


def fractional_stages(omega: np.ndarray) -> int:
    """Stages where no mode multiplier of ``(N, M)`` multipliers is within 0.01 of 1."""
    return int(np.sum(np.max(np.asarray(omega, dtype=float), axis=1) < 0.99))


def mode_multipliers(modes: Modes, controls: dict[str, Any]) -> np.ndarray:
    """``(N, M)`` multipliers of fractional integer-control values (hull answers).

    A value between two neighbouring admissible values ``a < b`` gives weights
    ``(b - v) / (b - a)`` and ``(v - a) / (b - a)`` to them; a mode's multiplier
    is the product of its controls' weights, so every row sums to 1 and its mean
    value is the answer's.
    """
    weights = []
    for control in modes.controls:
        v = np.clip(np.asarray(controls[control.name], float), control.grid[0], control.grid[-1])
        grid = control.grid
        upper = np.clip(np.searchsorted(grid, v, side="right"), 1, grid.size - 1)
        a, b = grid[upper - 1], grid[upper]
        share = (v - a) / (b - a)
        w = np.zeros((v.size, grid.size))
        rows = np.arange(v.size)
        w[rows, upper - 1] += 1.0 - share
        w[rows, upper] += share
        weights.append(w)
    omega = np.ones((weights[0].shape[0], 1))
    for w in weights:  # C order: the last control varies fastest, as in Modes.of
        omega = (omega[:, :, None] * w[:, None, :]).reshape(omega.shape[0], -1)
    return omega


def transcribe_relaxed(problem: Problem, kind: str, scholtes: bool = False, **options) -> Relaxed:
    """The NLP of a relaxation, checked first (:func:`check_relaxable`).

    Parameters
    ----------
    problem : Problem
    kind : {"hull", "convexified"}
    scholtes : bool
        Add ``omega (1 - omega) <= t`` rows (convexified: every multiplier; hull:
        binary controls only, on ``(v - a) / (b - a)``).
    **options
        Passed to :func:`hevopt.ocp.generic.transcribe` (``symbolic``, ...).
    """
    if kind not in ("hull", "convexified"):
        raise ValueError(f"relaxation kind must be hull or convexified, got {kind!r}")
    check_relaxable(problem, "scholtes" if scholtes and kind == "convexified" else kind)
    if scholtes and kind == "hull":
        wide = [c.name for c in problem.integer_controls if c.grid.size != 2]
        if wide:
            raise ValueError(
                f"{problem.name}: the Scholtes rows of the hull relaxation are for binary "
                f"controls; {wide} have more than two values (use convexified)"
            )
    modes = Modes.of(problem)
    if kind == "hull":
        tr = transcribe(hull_problem(problem), **options)
        scaled = [
            (tr.variables.split(tr.nlp["x"])[c.name] - c.grid[0]) / (c.grid[-1] - c.grid[0])
            for c in problem.integer_controls
        ]
    else:
        relaxed, modes = convexified_problem(problem)
        tr = transcribe(relaxed, **options)
        blocks = tr.variables.split(tr.nlp["x"])
        omegas = [blocks[n] for n in modes.names]
        total = omegas[0]
        for omega in omegas[1:]:
            total = total + omega
        tr.add_constraints(SIMPLEX_ROWS, total, 1.0, 1.0)
        scaled = omegas
    if scholtes:
        t = tr.add_variables(SCHOLTES_T, 1, 0.0, 0.0, 0.0)
        for i, s in enumerate(scaled):
            tr.add_constraints(f"scholtes[{i}]", scholtes_excess(s, t), -math.inf, 0.0)
    return Relaxed(kind, problem, tr, modes, scholtes)
