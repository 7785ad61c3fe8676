# SPDX-License-Identifier: MIT
"""Worker processes that cannot outlive the process that started them.

A pool of spawned workers for independent cases (a sweep, a comparison of
several settings, the relaxation study). Workers leave Ctrl-C to the parent and
exit by themselves when the parent is gone (``kill -9``), so no orphan keeps
computing; :func:`terminate_pool` stops a pool now, on an interrupt or an error.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor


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
