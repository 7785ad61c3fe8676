# SPDX-License-Identifier: MIT
"""Reuse of stage evaluations across stages with the same exogenous inputs.

By the :class:`hevopt.problem.Problem` contract the model is a pure function of
``(x, u, w, dt_s)``. On the state and control grids, two stages whose exogenous
values ``w`` (all but the stage index ``w["k"]``) and ``dt_s`` are equal give
the same next states, stage costs and masks; only the next stage's cost-to-go
differs. With ``DPOptions.reuse_evaluations`` (default on) the backward pass
therefore evaluates the model once per distinct stage input and keeps, per
input, either

* the located landings (:func:`hevopt.dp.engine._kernels.cached.locate_rows`: first
  corner of each landing's cell, fractions, stage cost), when the compiled
  plain or level-set minimum applies: every later stage is one compiled pass
  over them (:func:`hevopt.dp.engine._kernels.cached.cached_rows`), in
  ``DPOptions.kernel_threads`` threads, and consecutive such stages run in one
  compiled loop (:mod:`hevopt.dp.engine.runs`); or
* the checked model outputs of each block (:class:`hevopt.dp.engine.evaluation.StageEval`),
  for the numpy path and the boundary lines. A boundary-line stage's grid
  minimum over them is one compiled pass per block (:mod:`hevopt.dp.engine.line_reuse`);
  its line refinement still calls the model at off-grid states every stage
  (both lines in one call per Illinois step, :func:`hevopt.dp.engine.lines.line_stage`).

A stage whose model reads ``w["k"]`` (detected by :class:`WatchedInputs`) is
never reused: it depends on the stage index itself. Reuse is off with a
``stage_model`` hook (the hook may bind anything per stage) and for entries
above ``DPOptions.reuse_max_bytes`` (least recently used entries are dropped to
stay below it). Results are the same as without reuse, bit for bit
(``tests/test_dp_engine_reuse.py``).
"""

from __future__ import annotations

import itertools
import os
from collections import OrderedDict
from collections.abc import Hashable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from hevopt.problem import Problem

_POOLS: dict[int, ThreadPoolExecutor] = {}


class WatchedInputs(dict):
    """The exogenous inputs of a stage, noting whether the model read the stage index.

    Whole-dict access (iteration, ``items``, ``values``, copies) counts as reading it.
    """

    read_k = False

    def __getitem__(self, key):
        if key == "k":
            self.read_k = True
        return super().__getitem__(key)

    def get(self, key, default=None):
        if key == "k":
            self.read_k = True
        return super().get(key, default)

    def _whole(self):
        self.read_k = True

    def __iter__(self):
        self._whole()
        return super().__iter__()

    def keys(self):
        self._whole()
        return super().keys()

    def values(self):
        self._whole()
        return super().values()

    def items(self):
        self._whole()
        return super().items()

    def copy(self):
        self._whole()
        return dict(super().items())


def stage_key(problem: Problem, w: dict) -> Hashable:
    """What makes two stages' model evaluations equal: ``w`` without ``k``, and ``dt_s``."""
    inputs = tuple(sorted((name, value) for name, value in dict.items(w) if name != "k"))
    return (inputs, float(problem.dt_s))


def default_stage_model(problem: Problem):
    """``stage_model(k)``: ``problem.model`` bound to stage ``k``'s inputs and ``dt_s``.

    The bound model carries ``w`` (a :class:`WatchedInputs`) and its
    :func:`stage_key` as attributes ``inputs`` and ``key``.
    """

    def stage_model(k: int):
        w = WatchedInputs(problem.stage_inputs(k))

        def model_k(x, u):
            return problem.model(x, u, w, problem.dt_s)

        model_k.inputs = w
        model_k.key = stage_key(problem, w)
        return model_k

    return stage_model


class StageCache:
    """Entries per stage key, least recently used dropped above ``max_bytes``.

    A key whose model read the stage index is marked and never stored.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.entries: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self.bytes = 0
        self.refused: set[Hashable] = set()
        self.hits = 0

    def get(self, kind: str, key: Hashable):
        if key is None or (kind, key) not in self.entries:
            return None
        self.entries.move_to_end((kind, key))
        self.hits += 1
        return self.entries[(kind, key)][0]

    def fits(self, nbytes: int) -> bool:
        return nbytes <= self.max_bytes

    def put(self, kind: str, key: Hashable, entry: Any, nbytes: int, model_k=None) -> None:
        """Store ``entry`` unless the model read ``w["k"]`` or it is above the cap."""
        inputs = getattr(model_k, "inputs", None)
        if inputs is not None and inputs.read_k:
            self.refused.add(key)
        if not self.usable(key) or not self.fits(nbytes):
            return
        while self.entries and self.bytes + nbytes > self.max_bytes:
            _, (_, old) = self.entries.popitem(last=False)
            self.bytes -= old
        self.entries[(kind, key)] = (entry, nbytes)
        self.bytes += nbytes

    def usable(self, key: Hashable) -> bool:
        return key is not None and key not in self.refused


_CORES = max(os.cpu_count() or 1, 1)  # asked once: os.cpu_count costs 10 us a call


def kernel_threads(requested: int) -> int:
    """Threads of the compiled passes: ``requested``, or every core for 0."""
    return int(requested) if int(requested) > 0 else _CORES


PIECES_PER_THREAD = 8  # row pieces per thread, taken in turn: the work per row is uneven


def run_chunks(function, n_rows: int, threads: int) -> int:
    """``function(first, last)`` over row pieces shared by ``threads`` threads (GIL released).

    The rows are cut into :data:`PIECES_PER_THREAD` pieces per thread and each
    thread takes the next piece not yet taken until none is left: the work of a
    row depends on how many of its landings are feasible, which is uneven along
    the rows (a feasible region), so fixed halves left one thread waiting for
    the other (a worker also starts later than the caller). Rows are
    independent, so the split changes no number. The calling thread works too
    (one hand-off fewer: waking a worker costs tens of microseconds). Returns the
    number of threads used (one when there are fewer than two rows per thread).
    """
    if threads <= 1 or n_rows < 2 * threads:
        function(0, n_rows)
        return 1
    workers = threads - 1
    if workers not in _POOLS:
        _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="hevopt-dp-kernel")
    pieces = PIECES_PER_THREAD if n_rows >= 2 * threads * PIECES_PER_THREAD else 1
    edges = np.linspace(0, n_rows, threads * pieces + 1).astype(int).tolist()
    spans = list(zip(edges[:-1], edges[1:], strict=True))
    taken = itertools.count()  # next() is atomic under the GIL: each piece goes to one thread

    def run() -> None:
        index = next(taken)
        while index < len(spans):
            function(*spans[index])
            index = next(taken)

    futures = [_POOLS[workers].submit(run) for _ in range(workers)]
    try:
        run()
    finally:
        for future in futures:
            future.result()
    return threads


class LocatedStage:
    """One stage's landings located on the grids, for every node and control.

    Attributes
    ----------
    flat : numpy.ndarray of int32
        ``(n_nodes, n_controls)``: first corner of each landing's cell in the
        table, -1 where the pair is infeasible.
    frac : numpy.ndarray
        ``(m, n_nodes, n_controls)``: position in the cell along each axis.
    cost : numpy.ndarray
        ``(n_nodes, n_controls)``: stage cost.
    evaluations : int
        Model points evaluated to build it.
    """

    def __init__(self, n_nodes: int, n_controls: int, m: int):
        self.flat = np.empty((n_nodes, n_controls), dtype=np.int32)
        self.frac = np.empty((m, n_nodes, n_controls))
        self.cost = np.empty((n_nodes, n_controls))
        self.evaluations = 0

    @staticmethod
    def nbytes_for(n_nodes: int, n_controls: int, m: int) -> int:
        return n_nodes * n_controls * (4 + 8 * m + 8)


def locate_stage(space, blocks, evaluate, tables) -> LocatedStage:
    """Evaluate the model on every block and locate its landings.

    Parameters
    ----------
    space : StateSpace
    blocks : sequence of slice
        Row blocks covering the nodes.
    evaluate : callable
        ``evaluate(rows) -> StageEval`` on one block.
    tables : tuple
        :func:`hevopt.dp.engine.stage._kernel_tables` of a map on the state grids.
    """
    from hevopt.dp.engine._kernels import cached as cached_kernels

    located = None
    for rows in blocks:
        ev = evaluate(rows)
        if located is None:
            located = LocatedStage(space.n_nodes, ev.shape[1], len(space.grids))
        shape = ev.shape
        nxt = np.stack([np.broadcast_to(v, shape) for v in ev.next_cont])
        slot = np.broadcast_to(np.asarray(ev.next_slot, dtype=np.int64), shape)
        cached_kernels.locate_rows(
            nxt,
            slot,
            np.broadcast_to(ev.feasible, shape),
            tables,
            located.flat[rows],
            located.frac[:, rows],
        )
        located.cost[rows] = ev.cost
        located.evaluations += int(np.prod(shape))
    return located


def located_minimum(located: LocatedStage, tables, threads: int):
    """``(argmin, minimum, level minimum)`` of every node over stored landings."""
    from hevopt.dp.engine._kernels import cached as cached_kernels

    n = located.flat.shape[0]
    best = np.zeros(n, dtype=np.int64)
    best_q = np.full(n, np.inf)
    lmin = np.full(n, np.inf)

    def chunk(first: int, last: int):
        landing = (located.flat, located.frac, located.cost)
        cached_kernels.cached_rows(landing, tables, first, last, (best, best_q, lmin))

    run_chunks(chunk, n, threads)
    return best, best_q, lmin
