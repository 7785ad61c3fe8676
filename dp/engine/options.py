# SPDX-License-Identifier: MIT
"""Settings and error types of the generic DP engine (:mod:`hevopt.dp.engine`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from hevopt.model.validation import INF, NON_NEGATIVE, Range, check_number
from hevopt.problem import StageOutput

# the integer fields of DPOptions and their least allowed value
_COUNTS = {
    "max_block_elements": 1,
    "threads": 1,
    "kernel_threads": 0,  # 0: every core
    "reuse_max_bytes": 0,
    "refine_tail": 0,
    "line_max_iter": 0,
    "refine_controls": 0,  # or "auto"
}
_SWITCHES = ("store_cost_to_go", "progress", "compiled", "reuse_evaluations", "bridge_holes")

FORWARD_MODES = ("auto", "value", "policy")
BOUNDARY_METHODS = ("auto", "line", "levelset", "none")
INTERPOLATIONS = ("linear", "cubic")


class DPInfeasibleError(RuntimeError):
    """The problem has no feasible solution on the chosen grid (the message names the stage)."""


class DPModelError(ValueError):
    """The model returned something the DP cannot use (NaN, a non-node discrete state, ...)."""


@dataclass(frozen=True)
class DPOptions:
    """Settings of :func:`solve`.

    Parameters
    ----------
    forward : {"auto", "value", "policy"}
        Forward pass: re-optimise each stage from the stored cost-to-go
        (``"value"``) or interpolate the stored optimal-control map
        (``"policy"``). ``"auto"`` (default): with boundary lines both, keeping
        the better rollout (a successful one first, then the lower cost on the
        model; ``diagnostics["forward_rollouts"]`` gives both), otherwise
        ``"value"``. The policy rollout's controls lie between the grid nodes,
        as DPM's do: on DPM's fishery it is 1.3e-7 above the optimum with
        continuous controls where the value rollout is 2.1e-4 above; on DPM's
        HEV the value rollout is the better one (``benchmarks/bench_dpm.py``).
    interpolation : {"linear", "cubic"}
        How the cost-to-go is interpolated at the landings, in the backward
        pass, on the boundary lines and in ``forward="value"``: ``"linear"``
        (default; multilinear, DPM's rule) or ``"cubic"`` (Catmull-Rom where the
        stencil's nodes are feasible, quadratic next to an infeasible node,
        linear elsewhere: :func:`hevopt.dp.engine.costtogo.cubic.catmull_rom`). Feasibility is
        the linear rule's either way. The cubic removes most of the error that
        linear interpolation adds at every stage when a stage moves the state
        by a fraction of a cell (a 4 % high cost-to-go on the scalar benchmark
        of ``benchmarks/bench_dp_engine.py`` becomes 0.4 %).
    boundary : {"auto", "line", "levelset", "none"}
        Final-state-constraint method (see :mod:`hevopt.dp.engine.costtogo.levelset`).
    store_cost_to_go : bool
        Return the cost-to-go and policy maps in ``Solution.diagnostics``
        (``cost_to_go``: shape ``(N + 1, *state grid shape)`` in problem state
        order; ``policy``: control name -> ``(N, *state grid shape)``, ``nan``
        where infeasible; ``level_set`` for the level-set method).
    store_policy : bool or None
        Keep the policy maps during the solve (default: when ``forward="policy"``
        or ``store_cost_to_go``). The cost-to-go maps are always kept until the
        forward pass has used them.
    progress : bool
        Show a progress bar (:class:`hevopt.progress.Progress`).
    max_block_elements : int
        Largest number of (state, control) pairs evaluated in one block. The
        default keeps one float64 array of a block at 512 KB, so that a block's
        temporaries stay in the core's cache (8 MB blocks ran 2x slower).
    threads : int
        Worker threads over the blocks of a stage (numpy releases the GIL); the
        model must then be safe to call from several threads at once (a pure
        numpy function is). Two threads pay on an idle two-core machine only.
    compiled : bool
        Run the Bellman minimum of a block (interpolation of the next
        cost-to-go and level set on regular grids, masks, minimum over the
        controls) in the compiled kernel of :mod:`hevopt.dp.kernels` when numba
        is installed (default True); False runs the numpy path, which gives the
        same numbers (a test checks both to 1e-12) and is the fallback without
        numba. It also runs the pass over reused landings
        (:mod:`hevopt.dp.engine._kernels.cached`) and the candidate search of the
        boundary lines (:mod:`hevopt.dp.engine._kernels.lines`); the rest of a
        boundary-line stage runs in numpy.
    reuse_evaluations : bool
        Evaluate the model once per distinct stage input and reuse it for the
        other stages with the same input (default True; :mod:`hevopt.dp.engine.reuse`).
        This relies on the model being a pure function of ``(x, u, w, dt_s)``
        (the :class:`hevopt.problem.Problem` contract): stages whose exogenous
        values (all but ``w["k"]``) and ``dt_s`` are equal get the same next
        states, costs and masks. A stage whose model reads ``w["k"]`` is never
        reused; a model with hidden state (a counter, a global, randomness)
        must set False. Off with a ``stage_model`` hook. The results are the same
        bit for bit; ``diagnostics["model_evaluations"]`` counts the model points
        actually evaluated, ``diagnostics["bellman_points"]`` the (state,
        control) pairs of the Bellman minima.
    reuse_max_bytes : int
        Memory cap of the reused evaluations (default 512 MiB; about 28 bytes
        per (state, control) pair and stage input for the compiled path with
        two continuous states); above it a stage is evaluated anew.
    kernel_threads : int
        Threads of the compiled passes over a stage's landings (the pass over
        reused landings and the grid pass of a boundary-line stage; default 0:
        every core). Only the compiled kernel runs in them, never the model, so
        no thread safety is asked of the model (unlike ``threads``). The grid
        pass of a line stage below :data:`~hevopt.dp.engine._kernels.line_pass.THREADED_MIN_POINTS`
        pairs runs in the calling thread (a second thread measured no faster there).
        The compiled runs of stages over reused landings (:mod:`hevopt.dp.engine.runs`)
        are single-threaded: with more than one thread, stages of at least
        :data:`~hevopt.dp.engine.runs.THREADED_MIN_PAIRS` pairs stay per stage.
    boundary_tol : float
        Landing tolerance on the boundary lines, in grid steps.
    line_max_iter : int
        Boundary lines: iteration cap of the root finding that places each line
        point on the model (Illinois, superlinear: a few iterations reach the
        tolerances below; a fixed count of bisections gains one bit each).
    line_root_tol : float
        Boundary lines: the root finding stops when its bracket is shorter than
        this, in grid steps (or the landing misses the line by less than 1e-3
        of ``boundary_tol``).
    bridge_holes : bool
        Boundary-line method: fill infinite nodes strictly between the lines by
        interpolation (see :func:`hevopt.dp.engine.costtogo.bridge_holes` for the rule
        and when it is justified); counted in ``diagnostics["bridged_nodes"]``.
        Default False: such a node stays infeasible.
    refine_tail : int
        Tail refinement of the forward pass (:mod:`hevopt.dp.engine.refine`; default
        0, off): re-solve the last ``refine_tail`` stages from the state the
        forward pass reached, on local grids with the same node counts spanning
        what those stages can reach, recursively (the local solve refines its
        last half again); the refined tail is kept only when it is feasible,
        ends in the terminal box and costs less on the model. About ``2 *
        refine_tail`` stages of extra work. It pays when the last stages move
        the state by a fraction of a cell next to a terminal set (on the
        two-state benchmark of ``benchmarks/bench_dp_engine.py``, 51 x 51
        states and 200 stages, 32 stages take the rollout from 1.6e-2 above the
        optimum to below 1e-3).
    refine_controls : int or "auto"
        ``forward="value"`` (and the stages the policy rollout re-optimises):
        search controls between the grid nodes around the best grid control at
        the simulated state, on local grids of ``2 m + 1`` points per control
        (two rounds; :mod:`hevopt.dp.engine.forward_refine`); 0 keeps the grid
        controls. A local control replaces the grid's only when its value (stage
        cost plus stored cost-to-go) is lower, and the grid controls' rollout
        runs too: the refined rollout is kept only when it is successful and
        costs strictly less on the model (``diagnostics["refine_controls_rollouts"]``).
        ``"auto"`` (default): ``m = 8`` in the value rollout with boundary lines,
        no discrete state and at most two controls, all continuous ones (no
        :class:`~hevopt.problem.IntegerControl`, none in ``nearest_controls``),
        otherwise 0, and 0 in the policy rollout, whose controls lie between the
        nodes already (:func:`hevopt.dp.engine.forward_refine.refine_points`). On
        DPM's HEV it takes the value rollout from 2.2e-3 to 1.05e-3 above the
        grid-converged optimum, DPM's own being 1.6e-3; with the level set, on
        DPM's two-state problem, every refined rollout failed
        (``benchmarks/bench_dpm.py``). It costs a refined and a grid value
        rollout for one.
    level_set_tol : float
        Feasibility tolerance on the interpolated level-set value, in grid steps.
    terminal_tol : float, mapping of name -> float, or None
        Tolerance of the final-state check that decides ``success`` (absolute,
        state units; default 1e-3 grid steps of each state).
    margin_tol : float
        A margin counts as satisfied when ``>= -margin_tol``.
    nearest_controls : tuple of str
        Controls taken from the nearest node (not interpolated) by ``forward="policy"``.
    stage_model : callable or None
        ``stage_model(k) -> f(x, u)``; default binds ``problem.model`` to
        ``problem.stage_inputs(k)`` and ``problem.dt_s``.
    cost_parts : tuple of str
        Model outputs summed along the trajectory into ``Solution.cost_parts``.
    """

    forward: str = "auto"
    interpolation: str = "linear"
    boundary: str = "auto"
    store_cost_to_go: bool = False
    store_policy: bool | None = None
    progress: bool = True
    max_block_elements: int = 65_536
    threads: int = 1
    compiled: bool = True
    reuse_evaluations: bool = True
    reuse_max_bytes: int = 512 * 2**20
    kernel_threads: int = 0
    boundary_tol: float = 1e-6
    line_max_iter: int = 60
    line_root_tol: float = 1e-12
    bridge_holes: bool = False
    refine_tail: int = 0
    refine_controls: int | str = "auto"
    level_set_tol: float = 1e-6
    terminal_tol: float | Mapping[str, float] | None = None
    margin_tol: float = 0.0
    nearest_controls: tuple[str, ...] = ()
    stage_model: Callable[[int], Callable[[dict, dict], StageOutput]] | None = None
    cost_parts: tuple[str, ...] = ()

    def __post_init__(self):
        if self.forward not in FORWARD_MODES:
            raise ValueError(f"forward must be one of {FORWARD_MODES}, got {self.forward!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"interpolation must be one of {INTERPOLATIONS}, got {self.interpolation!r}"
            )
        if self.boundary not in BOUNDARY_METHODS:
            raise ValueError(f"boundary must be one of {BOUNDARY_METHODS}, got {self.boundary!r}")
        # counts and switches refused at the door with one line naming the field
        # (int(nan) or a truthy string would otherwise pass or fail obscurely)
        for name, low in _COUNTS.items():
            if name == "refine_controls" and isinstance(self.refine_controls, str):
                if self.refine_controls != "auto":
                    raise ValueError(
                        f"DPOptions.refine_controls = {self.refine_controls!r}: "
                        'must be an integer >= 0 or "auto"'
                    )
                continue
            check_number(f"DPOptions.{name}", getattr(self, name), Range(low, INF, integer=True))
        check_number("DPOptions.line_root_tol", self.line_root_tol, NON_NEGATIVE)
        for name in _SWITCHES:
            value = getattr(self, name)
            if type(value).__name__ not in ("bool", "bool_"):  # numpy's bool too
                raise ValueError(f"DPOptions.{name} = {value!r}: must be True or False")
        object.__setattr__(self, "nearest_controls", tuple(self.nearest_controls))
        object.__setattr__(self, "cost_parts", tuple(self.cost_parts))

    @property
    def keep_policy(self) -> bool:
        if self.store_policy is not None:
            return bool(self.store_policy)
        return self.forward == "policy" or self.store_cost_to_go
