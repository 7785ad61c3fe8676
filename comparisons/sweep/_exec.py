# SPDX-License-Identifier: MIT
"""Where sweep cases run: local worker processes or a Dask distributed cluster.

``finished(case, record, error)`` is called in the parent for every case, so case
files are always written by the process that runs the sweep (Dask workers need
no shared file system). A case that fails does not end the sweep.
"""

from __future__ import annotations

import uuid
from concurrent.futures import as_completed

from hevopt.comparisons.workers import terminate_pool, worker_pool


def run_cases(pending, config, runner, finished, *, jobs: int = 1, scheduler=None) -> None:
    """Run ``runner(case, config)`` for every pending case; report each to ``finished``.

    On the Dask cluster at ``scheduler`` when given, else in ``jobs`` local worker
    processes when ``jobs > 1``, else one after the other in this process.
    """
    if not pending:
        return
    if scheduler is not None:
        run_dask(pending, config, scheduler, runner, finished)
    elif jobs > 1:
        run_processes(pending, config, jobs, runner, finished)
    else:
        for case in pending:
            try:
                record = runner(case, config)
            except Exception as error:  # noqa: BLE001 - one case must not end the sweep
                finished(case, None, error)
            else:
                finished(case, record, None)


def run_processes(pending, config, jobs, runner, finished) -> None:
    pool = worker_pool(jobs)
    try:
        futures = {pool.submit(runner, case, config): case for case in pending}
        for future in as_completed(futures):
            error = future.exception()
            finished(futures[future], None if error else future.result(), error)
    except BaseException:
        terminate_pool(pool)  # Ctrl-C or an error here: no worker may keep running
        raise
    pool.shutdown(wait=True)


def dask_client(address: str):
    """Connect to a Dask distributed scheduler (imports Dask here, and only here)."""
    try:
        from dask.distributed import Client
    except ImportError as error:
        raise ImportError(
            "--scheduler needs dask.distributed, which is not installed: "
            "pip install 'hevopt[dask]' (or 'dask[distributed]')"
        ) from error
    return Client(address)


def run_dask(pending, config, address, runner, finished) -> None:
    client = dask_client(address)
    try:
        from dask.distributed import as_completed as dask_as_completed

        token = uuid.uuid4().hex[:8]  # fresh task keys: never a result cached by the cluster
        futures = {
            client.submit(runner, case, config, key=f"hevopt-sweep-{case.key}-{token}"): case
            for case in pending
        }
        for future in dask_as_completed(list(futures)):
            case = futures[future]
            try:
                record = future.result()
            except Exception as error:  # noqa: BLE001 - one case must not end the sweep
                finished(case, None, error)
            else:
                finished(case, record, None)
    finally:
        client.close()
