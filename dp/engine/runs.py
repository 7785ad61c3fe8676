# SPDX-License-Identifier: MIT
"""Runs of backward stages over reused evaluations, each in one compiled loop.

With ``DPOptions.reuse_evaluations`` a plain (``boundary="none"``) or level-set
stage whose evaluation is stored is one compiled pass over its located landings
(:mod:`hevopt.dp.engine.reuse`); what is left per stage is Python: the stage's
set-up, the pass's threads, the map of the stage and its kernel tables (about
100 us a stage, five times the arithmetic of a 201 x 21 grid). The backward
recursion (:func:`hevopt.dp.engine.recursion.backward`) therefore collects
consecutive stages whose landings are stored (or that it locates now, at the
stage where the per-stage path would) into a *run* and computes the run in one
call of :func:`hevopt.dp.engine._kernels.runs.run_stages`: the stage loop is
compiled too, and the maps are made from its output afterwards. A time-invariant
problem is one run below its last stage (whose terminal map the compiled pass
does not read); a driving cycle whose stage inputs all fit
``DPOptions.reuse_max_bytes`` is one run as well.

A run applies with the compiled kernels, one or more continuous states on
regular grids (one or two with the cubic, whose stencil codes the loop makes
per stage as :func:`hevopt.dp.engine.stage.kernel_tables` does) and a stage key
the cache accepts; it is
single-threaded, so where the per-stage path's threads pay (``kernel_threads``
above one and at least :data:`THREADED_MIN_PAIRS` pairs a stage) the stages
stay per stage. Elsewhere, and for the boundary lines (whose line refinement
calls the model at off-grid states every stage), the per-stage path runs.
The numbers are the per-stage path's bit for bit (``tests/test_dp_engine_runs.py``);
``diagnostics["backward_loop"]`` says how many stages ran in how many runs.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine import costtogo as bnd
from hevopt.dp.engine import reuse
from hevopt.dp.engine._kernels import runs as run_kernels
from hevopt.dp.engine.costtogo import cubic
from hevopt.dp.engine.evaluation import StageInfo
from hevopt.dp.engine.stage import ctg_size_ok, kernel_tables, stage_landings

# (first node, node count) of each stencil choice of the cubic (cubic.stencil_codes)
_SPANS = np.array(cubic._STENCIL_SPANS, dtype=np.int64)
_NONE_USABLE = np.zeros(1, dtype=bool)  # the tables' placeholders of the linear rule
_NO_CODES = np.zeros(1, dtype=np.int8)
ENABLED = True  # tests switch it off to compare with the per-stage path
# pairs per stage from which the per-stage path's threaded pass beats one thread
# without the Python per stage (two-state 51 x 51 x 441: 1.1e6 pairs, 5 ms a stage)
THREADED_MIN_PAIRS = 2**17


def runs_apply(space, controls, options, method: str, cache) -> bool:
    """Whether the backward recursion collects stages into compiled runs."""
    if not (ENABLED and cache is not None and options.compiled and kernels.AVAILABLE):
        return False
    if method not in ("none", "levelset"):
        return False
    threaded = reuse.kernel_threads(options.kernel_threads) > 1
    large = space.n_nodes * controls.size >= THREADED_MIN_PAIRS
    return bool(space.grids) and not (threaded and large)


class CompiledRuns:
    """The pending run of the backward recursion and what the runs did.

    Parameters
    ----------
    space, controls, options, label
        As in :func:`hevopt.dp.engine.stage.bellman_stage`.
    cache : StageCache
        The stored evaluations (:mod:`hevopt.dp.engine.reuse`).
    keep_policy : bool
        Keep every stage's policy map (else only stage 0's).

    Attributes
    ----------
    info : StageInfo
        Model points evaluated and Bellman points of the stages taken.
    stages, runs : int
        Stages computed in runs, and runs.
    """

    def __init__(self, space, controls, options, label, cache, keep_policy: bool):
        self.space, self.controls, self.options, self.label = space, controls, options, label
        self.cache, self.keep_policy = cache, keep_policy
        self.info = StageInfo()
        self.stages = self.runs = 0
        self.nbytes = reuse.LocatedStage.nbytes_for(space.n_nodes, controls.size, len(space.grids))
        self._clear()

    def _clear(self) -> None:
        self.pending: list[int] = []  # stage indices, last first
        self.entry_of: list[int] = []  # entry of each pending stage
        self.entries: list[reuse.LocatedStage] = []
        self.next_ctg = None  # the map after the run's last stage
        self.tables = None

    def take(self, k: int, model_k, maps: list) -> bool:
        """Add stage ``k`` to the run when its landings are (or can now be) stored.

        ``maps[k + 1]`` must be known when no run is pending. The stage's model
        is evaluated here when its key is new, as the per-stage path would
        evaluate it at this stage. False: stage ``k`` takes the per-stage path
        (call :meth:`flush` first).
        """
        key = getattr(model_k, "key", None)
        if not (self.cache.usable(key) and self.cache.fits(self.nbytes)):
            return False
        if not self.pending:
            tables = kernel_tables(maps[k + 1], self.options.interpolation == "cubic")
            if tables is None or not ctg_size_ok(tables):
                return False
            self.next_ctg, self.tables = maps[k + 1], tables
        located = stage_landings(
            self.space,
            self.controls,
            model_k,
            k,
            self.options,
            label=self.label,
            cache=self.cache,
            tables=self.tables,
            info=self.info,
        )
        index = next((i for i, e in enumerate(self.entries) if e is located), None)
        if index is None:
            self.entries.append(located)
            index = len(self.entries) - 1
        self.pending.append(k)
        self.entry_of.append(index)
        self.info.bellman_points += self.space.n_nodes * self.controls.size
        if len(self.entries) * self.nbytes > self.cache.max_bytes:
            # the run holds its entries even where the cache dropped them: stay near the cap
            self.flush(maps)
        return True

    def flush(self, maps: list) -> int:
        """Compute the pending run into ``maps``; returns the number of its stages."""
        if not self.pending:
            return 0
        from numba.typed import List

        space, n = self.space, self.space.n_nodes
        tables, level_set = self.tables, isinstance(self.next_ctg, bnd.LevelSetCostToGo)
        flat, frac, cost = List(), List(), List()
        for e in self.entries:
            flat.append(e.flat)
            frac.append(e.frac)
            cost.append(e.cost)
        s_count = len(self.pending)
        rows = np.full(s_count, -1, dtype=np.int64)
        if self.keep_policy:
            rows[:] = np.arange(s_count)
        elif self.pending[-1] == 0:
            rows[-1] = 0  # stage 0 keeps its policy (recursion.backward)
        out = run_kernels.RunOutput(
            np.empty((s_count, n)),
            np.empty((s_count if level_set else 1, n)),
            np.empty((max(int(rows.max()) + 1, 1), n), dtype=np.int32),
            rows,
            np.zeros(n, dtype=np.int64),
        )
        run_kernels.run_stages(
            run_kernels.RunLandings(flat, frac, cost, np.array(self.entry_of, dtype=np.int64)),
            run_kernels.RunTables(
                tables.values,
                tables.level,
                tables.usable,
                tables.codes,
                tables.sizes,
                tables.strides,
                float(tables.tol),
                int(tables.mode),
                bool(tables.cubic),
                _SPANS,
            ),
            out,
        )
        shape, tol = space.table_shape, getattr(self.next_ctg, "tol", 0.0)
        for s, k in enumerate(self.pending):
            values = out.values[s].reshape(shape)
            policy = out.policy[rows[s]].reshape(shape) if rows[s] >= 0 else None
            if level_set:
                level = out.level[s].reshape(shape)
                maps[k] = bnd.LevelSetCostToGo(values, level, space.grids, tol, policy)
            else:
                maps[k] = bnd.NaiveCostToGo(values, space.grids, policy)
            # the linear kernel tables of the map, as stage.kernel_tables would make them
            # (the forward steps read them): its rows and the run's grids
            flat_level = out.level[s] if level_set else out.values[s]
            maps[k].__dict__["_kernel_linear"] = tables._replace(
                values=out.values[s],
                level=flat_level,
                usable=_NONE_USABLE,
                cubic=False,
                codes=_NO_CODES,
            )
        self.stages += s_count
        self.runs += 1
        self._clear()
        return s_count
