# SPDX-License-Identifier: MIT
"""One backward Bellman stage of the generic engine: ``J_k`` from ``J_{k+1}``.

``J_k(x) = min_u [ cost_k(x, u) + J_{k+1}(f_k(x, u)) ]`` at every grid node, on
blocks of nodes: the landing cost from the next stage's cost-to-go, the minimum
over the control grid compiled or in numpy, and for the boundary-line method
the lines of stage ``k``.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine import costtogo as bnd
from hevopt.dp.engine import line_reuse, reuse
from hevopt.dp.engine._kernels import cached as cached_kernels
from hevopt.dp.engine.costtogo.cubic import stencil_codes
from hevopt.dp.engine.evaluation import StageEval, StageInfo, evaluate_stage
from hevopt.dp.engine.grids import ControlGrid, StateSpace, grid_steps
from hevopt.dp.engine.lines import block_line_candidates, line_stage
from hevopt.dp.engine.options import DPOptions
from hevopt.dp.interp import table_strides
from hevopt.problem import StageOutput


def bellman_stage(
    space: StateSpace,
    controls: ControlGrid,
    model_k: Callable[[dict, dict], StageOutput],
    k: int,
    next_ctg: bnd.CostToGo,
    options: DPOptions | None = None,
    *,
    label: str = "problem",
    cache: reuse.StageCache | None = None,
) -> tuple[bnd.CostToGo, StageInfo]:
    """One backward Bellman stage: the cost-to-go of stage ``k`` from that of ``k + 1``.

    ``J_k(x) = min_u [ cost_k(x, u) + J_{k+1}(f_k(x, u)) ]`` at every node, the
    landing ``J_{k+1}`` evaluated by ``next_ctg.landing`` (so the boundary method
    is the type of ``next_ctg``: the result has the same type). For the boundary
    line method, the lines of stage ``k`` are computed too.

    Parameters
    ----------
    space : StateSpace
    controls : ControlGrid
    model_k : callable
        ``model_k(x, u) -> StageOutput`` for stage ``k``.
    k : int
        Stage index.
    next_ctg : CostToGo
        Cost-to-go of stage ``k + 1``.
    options : DPOptions, optional
        Block size and tolerances.
    label : str
        Problem name for messages.
    cache : StageCache, optional
        Stored evaluations of earlier stages (:mod:`hevopt.dp.engine.reuse`); used
        and filled when ``model_k`` carries a stage key (``model_k.key``).

    Returns
    -------
    cost_to_go : CostToGo
        Stage ``k``, with its policy map (flat control indices, -1 where infeasible).
    info : StageInfo
    """
    stage = _BellmanStage(space, controls, model_k, k, next_ctg, options or DPOptions(), label)
    return stage.run(cache)


def stage_landings(space, controls, model_k, k, options, *, label, cache, tables, info):
    """The stored landings of a plain or level-set stage: from the cache, or located now.

    What :func:`bellman_stage` reads on its compiled path over reused evaluations
    (:mod:`hevopt.dp.engine.runs` reads them for its runs): the same blocks evaluated
    the same way, at the same stage (model points counted in ``info.evaluations``).
    Returned even where the cache refuses to keep them (a model that read ``w["k"]``).
    """
    stage = _BellmanStage(space, controls, model_k, k, None, options, label)
    stage.info = info
    nbytes = reuse.LocatedStage.nbytes_for(space.n_nodes, controls.size, len(space.grids))
    return stage.located(cache, model_k.key, tables, nbytes)


class _BellmanStage:
    """One Bellman stage, its path chosen once from the next cost-to-go and the options.

    The paths: stored landings (reuse with the compiled kernels), the compiled
    block minimum, the boundary-line pass, the level-set and the plain minimum
    in numpy; each block of nodes takes the same one.
    """

    def __init__(self, space, controls, model_k, k, next_ctg, options, label):
        self.space, self.controls, self.model_k, self.k = space, controls, model_k, k
        self.next_ctg, self.options, self.label = next_ctg, options, label
        self.info = StageInfo()
        n_u = controls.size
        self.info.bellman_points = space.n_nodes * n_u
        rows_per_block = max(1, int(options.max_block_elements) // n_u)
        self.is_line = is_line = isinstance(next_ctg, bnd.LineCostToGo)
        self.is_level = isinstance(next_ctg, bnd.LevelSetCostToGo)
        if is_line:
            # whole slots per block: the line search runs along the state axis
            rows_per_block = max(1, rows_per_block // space.n_cont) * space.n_cont
        self.rows_per_block = rows_per_block
        self.u_row = controls.row()
        self.line_tol = options.boundary_tol * space.steps[0] if is_line else 0.0
        self.cubic = options.interpolation == "cubic"
        self.compiled = options.compiled and kernels.AVAILABLE and not is_line
        # the compiled line candidates need two nodes (the numpy rule returns none for one)
        self.compiled_lines = (
            options.compiled and kernels.AVAILABLE and is_line and space.n_cont >= 2
        )
        self.starts = range(0, space.n_nodes, rows_per_block)

    def evaluate(self, rows: slice):
        space = self.space
        x = {n: v[:, None] for n, v in space.node_values(np.arange(rows.start, rows.stop)).items()}
        return evaluate_stage(
            space,
            self.model_k,
            self.k,
            x,
            self.u_row,
            margin_tol=self.options.margin_tol,
            label=self.label,
            compiled=self.options.compiled,
        )

    def located(self, cache: reuse.StageCache, key, tables, nbytes: int) -> reuse.LocatedStage:
        """The stage key's located landings: from the cache, or located now and stored.

        Located from the model's outputs stored by a terminal-map stage when there
        are some, else from a fresh evaluation of every block.
        """
        located = cache.get("located", key)
        if located is None:
            rows = self.rows_per_block
            blocks = [slice(s, min(s + rows, self.space.n_nodes)) for s in self.starts]
            stored = cache.get("blocks", key)  # the model's outputs from a terminal-map stage
            evaluate = self.evaluate if stored is None else (lambda rows: stored[rows.start])
            located = reuse.locate_stage(self.space, blocks, evaluate, tables)
            if stored is None:
                self.info.evaluations += located.evaluations
            cache.put("located", key, located, nbytes, self.model_k)
        return located

    def run(self, cache: reuse.StageCache | None) -> tuple[bnd.CostToGo, StageInfo]:
        space, n_u = self.space, self.controls.size
        key = getattr(self.model_k, "key", None) if cache is not None else None
        reusing = cache is not None and cache.usable(key)
        if reusing and self.compiled:
            tables = _kernel_tables(self.next_ctg, self.cubic)
            nbytes = reuse.LocatedStage.nbytes_for(space.n_nodes, n_u, len(space.grids))
            if tables is not None and cache.fits(nbytes) and ctg_size_ok(tables):
                located = self.located(cache, key, tables, nbytes)
                return _located_stage(
                    space, self.next_ctg, located, tables, self.options, self.info
                )
        self.values = np.full(space.n_nodes, np.inf)
        self.policy = np.full(space.n_nodes, -1, dtype=np.int32)
        self.level = np.full(space.n_nodes, np.inf) if self.is_level else None
        self.stored = cache.get("blocks", key) if reusing else None
        self.fresh: dict[int, StageEval] = {}
        # line stages: the grid minimum in one compiled pass (hevopt.dp.engine.line_reuse), on
        # the stored evaluation or on a fresh one
        compiled_tables = self.options.compiled
        self.line_tables = (
            line_reuse.line_tables(self.next_ctg, self.cubic) if compiled_tables else None
        )
        # threads of those compiled passes: within a block, unless the blocks run in threads
        block_threads = self.options.threads > 1 and len(self.starts) > 1
        self.threads = 1 if block_threads else reuse.kernel_threads(self.options.kernel_threads)
        pool = _pool(self.options.threads) if len(self.starts) > 1 else None
        # map keeps the block order: the line candidates are concatenated in node order
        starts = self.starts
        done = (
            list(pool.map(self.block, starts))
            if pool is not None
            else [self.block(s) for s in starts]
        )
        self.info.evaluations += sum(n for n, _ in done)
        if reusing and self.stored is None:
            # the model's outputs of every block: about (2 m + 3) arrays of rows x controls
            nbytes = space.n_nodes * n_u * 8 * (2 * len(space.grids) + 3)
            cache.put("blocks", key, self.fresh, nbytes, self.model_k)
        return self.finish(done)

    def block(self, start: int):
        # one block of nodes; blocks write disjoint rows, so they may run in threads
        space, next_ctg, cubic = self.space, self.next_ctg, self.cubic
        rows = slice(start, min(start + self.rows_per_block, space.n_nodes))
        if self.stored is not None:
            ev = self.stored[start]
        else:
            ev = self.fresh[start] = self.evaluate(rows)
        q = None
        fast = compiled_minimum(ev, next_ctg, cubic) if self.compiled else None
        found = None
        if self.line_tables is not None:
            # with the compiled line search, step 1 from the same pass (codes per landing)
            search = (space.grids[0], self.line_tol) if self.compiled_lines else None
            best, best_q, q, found = line_reuse.line_minimum(
                ev, next_ctg, self.line_tables, self.threads, search
            )
        elif fast is not None:
            best, best_q, lmin = fast
            if self.is_level:
                self.level[rows] = lmin
        elif self.is_level:
            best, best_q, self.level[rows] = _level_set_minimum(ev, next_ctg, cubic)
        else:
            best, best_q, q = _plain_minimum(ev, next_ctg, cubic)
        self.values[rows] = best_q
        self.policy[rows] = np.where(np.isfinite(best_q), best, -1)
        if self.is_line and found is None:
            found = block_line_candidates(
                space, ev, q, next_ctg, self.line_tol, self.compiled_lines
            )
        return (0 if self.stored is not None else int(np.prod(ev.shape))), found or {}

    def finish(self, done) -> tuple[bnd.CostToGo, StageInfo]:
        space, info = self.space, self.info
        values = self.values.reshape(space.table_shape)
        policy = self.policy.reshape(space.table_shape)
        if self.is_level:
            level = self.level.reshape(space.table_shape)
            return bnd.LevelSetCostToGo(values, level, space.grids, self.next_ctg.tol, policy), info
        if not self.is_line:
            return bnd.NaiveCostToGo(values, space.grids, policy), info
        if len(done) == 1:
            found = done[0][1]  # one block (a small grid): its candidates as they are
        else:
            # the blocks' candidates in node order (pool.map keeps the block order)
            found = {key: np.concatenate([f[key] for _, f in done], axis=0) for key in done[0][1]}
        return line_stage(
            space,
            self.controls,
            self.model_k,
            self.k,
            self.next_ctg,
            values=values,
            policy=policy,
            found=found,
            options=self.options,
            info=info,
            label=self.label,
        )


def _located_stage(space, next_ctg, located, tables, options, info):
    """A plain or level-set stage over stored landings (evaluated once per stage key)."""
    threads = reuse.kernel_threads(options.kernel_threads)
    best, best_q, lmin = reuse.located_minimum(located, tables, threads)
    values = best_q.reshape(space.table_shape)
    policy = np.where(np.isfinite(best_q), best, -1).astype(np.int32).reshape(space.table_shape)
    if isinstance(next_ctg, bnd.LevelSetCostToGo):
        level = lmin.reshape(space.table_shape)
        return bnd.LevelSetCostToGo(values, level, space.grids, next_ctg.tol, policy), info
    return bnd.NaiveCostToGo(values, space.grids, policy), info


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(threads: int) -> ThreadPoolExecutor | None:
    """A shared pool of ``threads`` workers (None for one): numpy releases the GIL."""
    if threads <= 1:
        return None
    if threads not in _POOLS:
        _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="hevopt-dp")
    return _POOLS[threads]


def landing_values(next_ctg: bnd.CostToGo, points, slot, cubic: bool) -> np.ndarray:
    """The cost-to-go at landings by the engine's rule (``DPOptions.interpolation``)."""
    if cubic:
        return next_ctg.smooth_landing(points, slot)
    return next_ctg.landing(points, slot)


def forward_landing(next_ctg: bnd.CostToGo, ev, cubic: bool, compiled: bool) -> np.ndarray:
    """:func:`landing_values` at a block's landings, in one compiled call where it applies.

    The linear rule on a plain or level-set map on regular grids
    (:func:`hevopt.dp.engine._kernels.cached.landing_rows`, the numbers of the
    numpy rule at every feasible pair; ``+inf`` at the infeasible ones, which no
    Bellman sum reads); otherwise :func:`landing_values`.
    """
    if compiled and not cubic and kernels.AVAILABLE and len(ev.shape) == 2:
        tables = _kernel_tables(next_ctg, False)
        if tables is not None and ctg_size_ok(tables):
            shape = ev.shape
            nxt = np.stack([np.broadcast_to(v, shape) for v in ev.next_cont])
            slot = np.broadcast_to(np.asarray(ev.next_slot, dtype=np.int64), shape)
            out = np.empty(shape)
            feasible = np.broadcast_to(ev.feasible, shape)
            cached_kernels.landing_rows(nxt, slot, feasible, tables, out)
            return out
    return landing_values(next_ctg, ev.next_cont, ev.next_slot, cubic)


def _kernel_tables(ctg: bnd.CostToGo, cubic: bool):
    """The arrays the compiled Bellman minima read, once per map (None: no kernel).

    A :class:`hevopt.dp.kernels.BlockTables`; its stencil codes are read by
    :func:`hevopt.dp.engine._kernels.cached.cached_rows` only.
    """
    key = "_kernel_cubic" if cubic else "_kernel_linear"
    if key in ctg.__dict__:
        return ctg.__dict__[key]
    tables = None
    kind = type(ctg)
    if (kind is bnd.NaiveCostToGo or kind is bnd.LevelSetCostToGo) and ctg.grids:
        grids = ctg.grids
        regular = all(g.size >= 2 and grid_steps(g)[1] for g in grids)
        if regular and not (cubic and len(grids) > 2):  # the cubic kernel: 1-D and 2-D
            values = np.ascontiguousarray(ctg.values, dtype=float).ravel()
            is_level = kind is bnd.LevelSetCostToGo
            level = np.ascontiguousarray(ctg.level, dtype=float).ravel() if is_level else values
            smooth = cubic and all(g.size >= 3 for g in grids)
            usable = np.zeros(1, dtype=bool)
            codes = np.zeros(1, dtype=np.int8)
            if smooth:
                usable = np.isfinite(ctg.values) & ctg.usable_nodes()
                codes = stencil_codes(usable.reshape(ctg.values.shape)).ravel()
                usable = usable.ravel()
            steps = [(g[-1] - g[0]) / (g.size - 1) for g in grids]
            tables = kernels.BlockTables(
                values,
                level,
                usable,
                np.array([float(g[0]) for g in grids]),
                np.array([1.0 / h for h in steps]),
                np.array([g.size for g in grids], dtype=np.int64),
                np.array(table_strides(ctg.values.shape), dtype=np.int64),
                float(getattr(ctg, "tol", 0.0)),
                1 if is_level else 0,
                smooth,
                codes,  # read by the pass over stored landings only (cached_kernels)
            )
    ctg.__dict__[key] = tables
    return tables


def kernel_tables(ctg: bnd.CostToGo, cubic: bool = False):
    """The :class:`hevopt.dp.kernels.BlockTables` of a map (None: no compiled pass applies).

    Made once per map and rule and kept on it (every block of a stage asks).
    """
    return _kernel_tables(ctg, cubic)


def compiled_minimum(ev, next_ctg: bnd.CostToGo, cubic: bool = False):
    """The plain or level-set Bellman minimum of a block by the compiled kernel.

    Returns ``(argmin, minimum, level minimum)`` (the last is meaningless for a
    plain cost-to-go), or None when the kernel does not apply (numba missing,
    a boundary-line or terminal map, irregular grids).
    """
    if not kernels.AVAILABLE:
        return None
    tables = _kernel_tables(next_ctg, cubic)
    if tables is None:
        return None
    shape = ev.shape
    nxt = np.stack([np.broadcast_to(v, shape) for v in ev.next_cont])
    slot = np.broadcast_to(np.asarray(ev.next_slot, dtype=np.int64), shape)
    if ctg_size_ok(tables):
        # locate, then the pass of the reused landings: the numbers of kernels.bellman_rows
        # (tested bit for bit) at several times its speed (the number of axes is a constant)
        rows = shape[0]
        flat = np.empty(shape, dtype=np.int32)
        frac = np.empty((nxt.shape[0], *shape))
        feasible = np.broadcast_to(ev.feasible, shape)
        cached_kernels.locate_rows(nxt, slot, feasible, tables, flat, frac)
        best = np.zeros(rows, dtype=np.int64)
        best_q, lmin = np.full(rows, np.inf), np.full(rows, np.inf)
        cost = np.ascontiguousarray(np.broadcast_to(ev.cost, shape))
        cached_kernels.cached_rows((flat, frac, cost), tables, 0, rows, (best, best_q, lmin))
        return best, best_q, lmin
    return kernels.bellman_rows(nxt, slot, ev.cost, ev.feasible, tables)


def ctg_size_ok(tables) -> bool:
    """Whether a table's flat indices fit the int32 landings of the cached kernels."""
    return tables.values.size < 2**31


def _plain_minimum(ev, next_ctg, cubic=False):
    """Bellman minimum of a block: ``(argmin, minimum, q)`` with ``q`` the full costs."""
    landing = landing_values(next_ctg, ev.next_cont, ev.next_slot, cubic)
    ok = ev.feasible & np.isfinite(landing)
    q = np.where(ok, ev.cost + np.where(ok, landing, 0.0), np.inf)
    best = np.argmin(q, axis=1)
    return best, q[np.arange(q.shape[0]), best], q


def _level_set_minimum(ev, next_ctg, cubic=False):
    """Level-set Bellman minimum of a block: ``(argmin, minimum, level)``.

    Where no control reaches the terminal set, the control closest to it is
    followed (ties broken by cost), as in Elbert et al.
    """
    r = np.arange(ev.shape[0])
    lv, raw = next_ctg.level_and_cost(ev.next_cont, ev.next_slot, cubic)
    ok = ev.feasible & np.isfinite(raw) & np.isfinite(lv)
    q_raw = np.where(ok, ev.cost + np.where(ok, raw, 0.0), np.inf)
    lv = np.where(ok, lv, np.inf)
    q = np.where(lv <= next_ctg.tol, q_raw, np.inf)
    best = np.argmin(q, axis=1)
    best_q = q[r, best]
    lmin = lv.min(axis=1)
    tie = lv <= lmin[:, None] + 1e-9
    fallback = np.argmin(np.where(tie, q_raw, np.inf), axis=1)
    use_fb = ~np.isfinite(best_q)
    best = np.where(use_fb, fallback, best)
    best_q = np.where(use_fb, q_raw[r, fallback], best_q)
    return best, best_q, lmin
