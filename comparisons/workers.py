# SPDX-License-Identifier: MIT
"""Worker processes that cannot outlive the process that started them.

A pool of spawned workers for independent cases (a sweep, a comparison of
several settings, the relaxation study). Workers leave Ctrl-C to the parent and
exit by themselves when the parent is gone (``kill -9``), so no orphan keeps
computing; :func:`terminate_pool` stops a pool now, on an interrupt or an error.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, wait

# glibc's mallopt parameters (malloc.h) and its largest mmap threshold on 64 bits
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 2**31 - 1


def keep_freed_memory() -> bool:
    """Let this process reuse the memory it frees instead of handing it back (glibc).

    A DP stage allocates and frees the same large arrays stage after stage; glibc
    returns each to the system and the next one is paged in again (UDDS on the
    default grid: 335 000 page faults, about 1 s of system time, where 157 000
    pages are the peak's own). Blocks up to 32 MB then come from the heap and
    freed memory stays for the next allocation: the peak is the same, only
    released at exit. Meant for hevopt's own processes (the command line, its
    workers); where ``mallopt`` is missing (not glibc) nothing changes.

    Returns
    -------
    bool
        Whether both settings were taken.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    # the trim threshold first: a fixed mmap threshold alone disables glibc's own
    # adaptation and keeps trimming the heap (worse than the default)
    if mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) != 1:
        return False
    return mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1


def worker_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned worker processes that cannot outlive this process."""
    context = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(
        max_workers=jobs, mp_context=context, initializer=worker_init, initargs=(os.getpid(),)
    )


def worker_init(parent_pid: int) -> None:
    """In each worker: leave Ctrl-C to the parent, and end when the parent is gone.

    The parent terminates its workers on an interrupt; if the parent is killed
    outright (``kill -9``) a worker notices within half a second that it has been
    re-parented and exits, so no orphan keeps computing.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    keep_freed_memory()

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="hevopt-parent-watch", daemon=True).start()


def terminate_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started, terminate (then kill) its workers."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=1.0)
        if process.is_alive():
            process.kill()
            # reaped here, so that no caller sees a killed worker among its children
            process.join(timeout=5.0)


class Workers:
    """A pool of worker processes made on first use and kept until :meth:`close`.

    For work that goes on after the solves that started the pool: ``compare`` takes
    one, solves, and its outputs are written with the same workers (a figure drawn
    in a worker while this process draws another). As a context manager it closes
    the pool on the way out, whatever happened.

    Parameters
    ----------
    prepare : callable, optional
        A module-level function without arguments that one worker runs behind the
        jobs queued when :meth:`prepare` is called (e.g. importing what a later job
        needs while the worker would be idle otherwise).
    prepare_here : callable, optional
        The same for this process: run once, the first time it would only wait
        for a worker (:meth:`idle`).
    """

    def __init__(
        self,
        prepare: Callable[[], None] | None = None,
        prepare_here: Callable[[], None] | None = None,
    ) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._prepare = prepare
        self._prepare_here = prepare_here

    def pool(self, jobs: int) -> ProcessPoolExecutor:
        """The pool, made with ``jobs`` processes on the first call."""
        if self._pool is None:
            self._pool = worker_pool(jobs)
        return self._pool

    @property
    def active(self) -> ProcessPoolExecutor | None:
        """The pool if one was made and not closed, else ``None``."""
        return self._pool

    def prepare(self) -> None:
        """Queue :attr:`prepare` behind the jobs submitted so far (no-op without a pool)."""
        if self._pool is not None and self._prepare is not None:
            self._pool.submit(self._prepare)

    def idle(self) -> None:
        """This process waits for a worker: run :attr:`prepare_here` now (the first time only)."""
        task, self._prepare_here = self._prepare_here, None
        if task is not None:
            task()

    def close(self) -> None:
        """Stop the pool now (:func:`terminate_pool`); a later :meth:`pool` makes a new one."""
        if self._pool is not None:
            pool, self._pool = self._pool, None
            terminate_pool(pool)

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Backlog:
    """Jobs that a worker takes one at a time once earlier jobs are done, unless claimed.

    ``after`` (futures) occupy the workers first; the jobs wait here,
    not in the pool's queue, so that this process can still :meth:`claim` those no
    worker has started when it becomes free itself. Whoever is free first takes the
    next job; each job runs exactly once, in this process or in the worker.

    Parameters
    ----------
    pool : ProcessPoolExecutor
    after : list of Future
        The jobs that come first (these jobs are submitted only when they are done).
    jobs : list of (callable, tuple)
        Module-level functions and their arguments (they are pickled to the worker).
    """

    def __init__(self, pool: ProcessPoolExecutor, after: list[Future], jobs: list) -> None:
        self._pool = pool
        self._after = list(after)
        self._jobs = list(jobs)
        self._futures: dict[int, Future] = {}
        self._next = 0  # the first job neither submitted nor claimed
        self._lock = threading.Lock()
        self._feeder = threading.Thread(target=self._feed, name="hevopt-backlog", daemon=True)
        self._feeder.start()

    def _feed(self) -> None:
        wait(self._after)
        while True:
            with self._lock:
                if self._next >= len(self._jobs):
                    return
                k = self._next
                self._next += 1
                function, args = self._jobs[k]
                try:
                    future = self._pool.submit(function, *args)
                except RuntimeError as error:  # the pool was shut down or broke: say so
                    future = Future()
                    future.set_exception(error)
                self._futures[k] = future
            wait([future])

    def claim(self) -> list[int]:
        """The indices of the jobs no worker has started: they are this process's now."""
        with self._lock:
            claimed = list(range(self._next, len(self._jobs)))
            self._next = len(self._jobs)
        return claimed

    def busy(self) -> bool:
        """Whether a worker is still on one of ``after`` or of the jobs."""
        with self._lock:
            running = [f for f in self._futures.values() if not f.done()]
        return bool(running) or not all(f.done() for f in self._after)

    def result(self, k: int):
        """The result of job ``k`` that a worker ran (it raises what the job raised)."""
        self._feeder.join()
        return self._futures[k].result()

    def wait_done(self) -> None:
        """Block until every job is done or claimed (what a worker ran has ended)."""
        self._feeder.join()
        with self._lock:
            futures = list(self._futures.values())
        wait(futures)


class Standby:
    """A job that a worker runs once it is free, unless this process withdraws it first.

    For work done ahead on a guess (:mod:`hevopt.ocp.hev.twins`): it must never
    delay the jobs the worker has, so it is submitted only when ``wait_free``
    returns (every earlier job done), from a thread of its own.

    Parameters
    ----------
    pool : ProcessPoolExecutor
    wait_free : callable
        Blocks until the worker has nothing else to do.
    function, *args
        A module-level function and its arguments (pickled to the worker).
    """

    def __init__(self, pool: ProcessPoolExecutor, wait_free: Callable[[], None], function, *args):
        self._pool = pool
        self._wait_free = wait_free
        self._job = (function, args)
        self._future: Future | None = None
        self.submitted_at: float | None = None  # time.monotonic() of the submission
        self._withdrawn = False
        self._lock = threading.Lock()
        threading.Thread(target=self._submit, name="hevopt-standby", daemon=True).start()

    def _submit(self) -> None:
        self._wait_free()
        with self._lock:
            if self._withdrawn:
                return
            function, args = self._job
            try:
                self._future = self._pool.submit(function, *args)
            except RuntimeError:  # the pool was shut down or broke: nothing is done ahead
                self._future = None
            else:
                self.submitted_at = time.monotonic()

    def withdraw(self) -> Future | None:
        """No submission from now on: the job's future if a worker has started it, else ``None``.

        A job still waiting in the pool's queue is cancelled (``None``).
        """
        with self._lock:
            self._withdrawn = True
            future = self._future
        if future is not None and future.cancel():
            return None
        return future


def standby_starter(pool: ProcessPoolExecutor, jobs: list[Future], backlog: Backlog | None = None):
    """``start(function, *args)``: a :class:`Standby` job behind ``jobs`` and ``backlog``.

    ``start`` returns the :class:`Standby`.
    """

    def wait_free() -> None:
        wait(jobs)
        if backlog is not None:
            backlog.wait_done()

    def start(function, *args) -> Standby:
        return Standby(pool, wait_free, function, *args)

    return start
