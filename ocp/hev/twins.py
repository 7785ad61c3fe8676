# SPDX-License-Identifier: MIT
"""A transcription built ahead in a worker process and solved there: its twin.

A transcription of :func:`hevopt.ocp.hev.nlp.transcribe` is a function of the
problem, the relaxation, the engine schedule and the stage classes alone (the
start ratio enters through the classes only, :class:`~hevopt.ocp.hev.
symbolic_model.StageClasses`). A worker that built it from the same four
(:func:`prebuild`: the transcription, its derivatives, the Ipopt solver) holds a
twin of the one this process builds later: called with this process's arguments
it returns the same iterate, bit for bit (the same code and libraries on the same
numbers), so this process skips the derivatives and the solver set-up (1.2-1.5 s
of CPU on UDDS) and sends its Ipopt call there (:class:`RemoteSolver`).

The caller guesses the twin's schedule and start ratio before it knows them
(``compare`` takes the DP's, the polish's usual outcome) and announces it
(:func:`expect`); :func:`claim` hands it to a transcription whose key
(:func:`transcription_key`) is the same, and to no other. A guess that misses,
a worker that never started the twin or a broken pool costs nothing but the
worker's time: the transcription then builds and solves here as always.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hevopt.model.ems import EMSProblem
from hevopt.ocp.ipopt import IpoptOptions

__all__ = [
    "RemoteSolver",
    "RemoteTwin",
    "StartedJob",
    "Twin",
    "announce_fixed",
    "claim",
    "expect",
    "forget",
    "prebuild",
    "solve_prebuilt",
    "transcription_key",
]

_BUILT: dict[tuple, Any] = {}  # in a worker: the last twin built (one: they are large)
_EXPECTED: list[Twin] = []  # in the caller: twins announced and not yet claimed or forgotten
_LOCK = threading.Lock()


def transcription_key(relaxation: str, schedule, classes) -> tuple:
    """What a transcription is a function of (besides its problem), as bytes.

    ``schedule`` is the checked 0/1 schedule (``None`` without one) and ``classes``
    the :class:`~hevopt.ocp.hev.symbolic_model.StageClasses` it was built with.
    """
    arrays = (classes.at_rest, classes.traction, classes.decided, classes.engine_reachable)
    sched = None if schedule is None else np.asarray(schedule, dtype=float).tobytes()
    return (relaxation, sched, *(np.asarray(a, dtype=bool).tobytes() for a in arrays))


def _key_of(problem: EMSProblem, relaxation: str, schedule, start_ratio) -> tuple:
    from hevopt.ocp.hev.symbolic_model import StageClasses, engine_schedule_values

    if relaxation == "fixed":
        schedule = engine_schedule_values(problem, schedule, "transcribe")
    else:
        schedule = None
    return transcription_key(relaxation, schedule, StageClasses.of(problem, start_ratio, schedule))


# ---------------------------------------------------------------- in the worker


def prebuild(
    problem: EMSProblem,
    relaxation: str,
    schedule,
    start_ratio,
    options: tuple[IpoptOptions, ...] = (),
) -> tuple:
    """Build a transcription, its derivatives and its solvers for ``options``; keep it.

    Module-level: runs in a worker. Returns the transcription's key; the twin built
    before (if any) is dropped.
    """
    from hevopt.ocp.hev.nlp import transcribe

    tr = transcribe(problem, relaxation, schedule, start_ratio=start_ratio)
    tr.derivatives()
    for option_set in options:
        tr.solver(option_set)
    key = tr.key
    _BUILT.clear()
    _BUILT[key] = tr
    return key


def solve_prebuilt(key: tuple, options: IpoptOptions | None, args: dict[str, np.ndarray]):
    """One Ipopt call of the twin ``key``: ``(result, error, stats)`` (for :class:`RemoteSolver`).

    ``result`` holds the solver's outputs as arrays (``None`` when the call raised,
    ``error`` then its message) and ``stats`` the scalar entries of ``solver.stats()``.

    Raises
    ------
    LookupError
        When this worker holds no twin of that key.
    """
    tr = _BUILT.get(key)
    if tr is None:
        raise LookupError("no twin of this transcription in this worker")
    solver = tr.solvers.solver(options)
    result, error = None, None
    try:
        result = {k: np.asarray(v, dtype=float) for k, v in solver(**args).items()}
    except RuntimeError as exc:  # run_ipopt decides what it means, as for a local call
        error = str(exc)
    stats = solver.stats()  # without the per-iteration history (large, never read)
    return result, error, {k: v for k, v in stats.items() if k != "iterations"}


# ---------------------------------------------------------------- in the caller


@dataclass(eq=False)
class Twin:
    """A transcription a worker builds ahead (:func:`prebuild`), announced by :func:`expect`.

    Parameters
    ----------
    problem : EMSProblem
        The problem object the transcription will be built for (identity counts).
    relaxation : str
    schedule, start_ratio : array_like
        As the worker's :func:`prebuild` call gets them.
    job : Standby
        The worker's :func:`prebuild` (:class:`~hevopt.comparisons.workers.Standby`
        or alike): ``job.withdraw()`` returns its future (``None`` when it never
        started: then nothing is sent) and ``job.submitted_at`` when it started
        (``time.monotonic()``).
    submit : callable
        ``submit(function, *args) -> Future``: runs a job in the worker.
    idle : callable, optional
        Run here while this process waits for the worker's solve (work it would do
        later anyway, such as an import).
    """

    problem: EMSProblem
    relaxation: str
    schedule: Any
    start_ratio: Any
    job: Any
    submit: Callable[..., Future]
    idle: Callable[[], None] | None = None
    _key: tuple | None = field(default=None, repr=False)

    def key(self) -> tuple:
        if self._key is None:
            self._key = _key_of(self.problem, self.relaxation, self.schedule, self.start_ratio)
        return self._key


POLISHED_RELAXATIONS = ("smooth+polish", "fixed")
"""Relaxations of :func:`hevopt.ocp.hev.solve` that end on the fixed-schedule NLP."""


def announce_fixed(
    problem: EMSProblem,
    warm_start,
    relaxation: str,
    options: IpoptOptions | None,
    start: Callable[..., Any],
    submit: Callable[..., Future],
    idle: Callable[[], None] | None = None,
) -> Twin | None:
    """Announce the fixed-schedule NLP of a solve from ``warm_start``, on its schedule.

    The guess: the schedule and ratio of the warm start itself (those of the
    ``"fixed"`` relaxation; a polish after the smoothed NLP usually ends on the
    DP's own schedule and classes). ``start(function, *args)`` starts the worker's
    :func:`prebuild` and returns the :class:`Twin`'s ``job``; ``submit`` and
    ``idle`` as :class:`Twin`'s. ``None`` (nothing started) for a relaxation
    without that NLP or a warm start the solve would refuse.
    """
    from hevopt.model import rules
    from hevopt.ocp.hev.start import guess_from
    from hevopt.ocp.relaxations.solves import first_options, with_model_tolerances

    if relaxation not in POLISHED_RELAXATIONS:
        return None
    try:
        guess, _ = guess_from(problem, warm_start)
    except (TypeError, ValueError):  # the solve says so itself
        return None
    schedule = np.asarray(rules.engine_on(guess["engine_torque_Nm"]), dtype=float)
    ratio = guess["ratio"]
    # the polish's options (and the "fixed" relaxation's from a solution)
    polish = first_options(with_model_tolerances(options or IpoptOptions()), True, fixed=True)
    job = start(prebuild, problem, "fixed", schedule, ratio, (polish,))
    return expect(Twin(problem, "fixed", schedule, ratio, job, submit, idle))


@dataclass(eq=False)
class StartedJob:
    """A twin's ``job`` that the caller started itself: its future, started now."""

    future: Future
    submitted_at: float = field(default_factory=time.monotonic)

    def withdraw(self) -> Future | None:
        return self.future


def expect(twin: Twin) -> Twin:
    """Announce a twin; a later :func:`claim` of the same key in this process takes it."""
    with _LOCK:
        _EXPECTED.append(twin)
    return twin


def forget(twin: Twin) -> None:
    """Withdraw an announced twin (claimed or not); nothing is sent to the worker any more."""
    with _LOCK:
        if twin in _EXPECTED:
            _EXPECTED.remove(twin)
    twin.job.withdraw()


HEAD_START = 2.0
"""A twin still being built is waited for once it has run this many times the
transcription's own build here (past its transcription, the worker is ahead of
this process building the derivatives and the solver itself)."""


def claim(problem: EMSProblem, key: tuple, build_time_s: float = 0.0) -> RemoteTwin | None:
    """The announced twin of this transcription, if it is built or far enough along.

    The twin is then no one else's. One still being built for less than
    :data:`HEAD_START` times ``build_time_s`` (this process's build of the same
    transcription) is left to the worker and not used: building here is sooner.
    """
    with _LOCK:
        found = [t for t in _EXPECTED if t.problem is problem and t.relaxation == key[0]]
    for twin in found:
        try:
            if twin.key() != key:
                continue
        except ValueError:  # a guess the transcription would refuse: no twin of anything
            continue
        with _LOCK:
            _EXPECTED.remove(twin)
        future = twin.job.withdraw()
        if future is None:
            return None
        started = twin.job.submitted_at
        if not future.done() and (
            started is None or time.monotonic() - started < HEAD_START * build_time_s
        ):
            return None
        return RemoteTwin(future, twin.submit, key, twin.idle)
    return None


@dataclass(eq=False)
class RemoteTwin:
    """A claimed twin: the worker's :func:`prebuild` future and how to reach the worker."""

    built: Future
    submit: Callable[..., Future]
    key: tuple
    idle: Callable[[], None] | None = None

    def solve(self, options: IpoptOptions | None, args: dict[str, np.ndarray]):
        """``(result, error, stats)`` of one call in the worker (:func:`solve_prebuilt`).

        Queued behind the worker's :func:`prebuild` if that still runs; :attr:`idle`
        runs here meanwhile.
        """
        solved = self.submit(solve_prebuilt, self.key, options, args)
        if self.idle is not None:
            idle, self.idle = self.idle, None
            idle()
        if self.built.result() != self.key:  # the worker built another: never used
            raise LookupError("the worker's twin has another key")
        return solved.result()


class RemoteSolver:
    """An Ipopt ``nlpsol`` of a twin: called like one, it runs in the worker.

    What :func:`hevopt.ocp.ipopt.run_ipopt` uses of a solver: the call and
    ``stats()`` (``name_in``/``size1_in`` for a call that returned nothing). When
    the worker cannot answer (the pool broke or was shut down, it holds no such
    twin), ``local()`` builds the solver here and the call is made here.
    """

    def __init__(self, twin: RemoteTwin, options, local: Callable[[], Any], n_x: int):
        self._twin, self._options, self._local_factory = twin, options, local
        self._local = None
        self._stats: dict[str, Any] = {}
        self._n_x = n_x

    def __call__(self, **args):
        if self._local is None:
            try:
                result, error, self._stats = self._twin.solve(self._options, args)
            except Exception:  # noqa: BLE001 - the same call is made here instead
                self._local = self._local_factory()
            else:
                if error is not None:
                    raise RuntimeError(error)
                return result
        return self._local(**args)

    def stats(self) -> dict[str, Any]:
        return self._local.stats() if self._local is not None else dict(self._stats)

    def name_in(self) -> list[str]:
        return ["x0", "p", "lbx", "ubx", "lbg", "ubg", "lam_x0", "lam_g0"]

    def size1_in(self, name: str) -> int:
        if name != "x0":
            raise ValueError(f"RemoteSolver: size of {name!r} not known here")
        return self._n_x
