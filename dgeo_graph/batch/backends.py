"""Where the projects run: this process, a local process pool, or a Dask cluster.

Each backend is a generator of ``(index, TaskResult)`` in the order the runs finish; closing
it early (Ctrl-C, SIGTERM in the client) cancels the runs not yet finished and stops the
workers it started. All of them call :func:`dgeo_graph.batch.worker.run_task`, the same
code on the same inputs, so the files are the same bytes on each (tested).

- ``serial`` (1 worker): in this process, no pickling; the per-project overhead of the
  runner is measured on it.
- ``pool`` (N workers): :class:`concurrent.futures.ProcessPoolExecutor` on a fork server
  that imported the engine once (fork of a clean process: no threads of GTSAM or of the
  caller are copied), workers ignoring Ctrl-C (the client stops them).
- ``dask``: ``dask.distributed`` (the optional extra ``dask``); the workers need
  dgeo-graph installed and the projects' input files at the same paths.
"""

from __future__ import annotations

import multiprocessing
import secrets

from dgeo_graph.batch.worker import PRELOAD, TaskResult, init_pool_worker, one_line, run_task
from dgeo_graph.errors import InputError

__all__ = ["serial", "pool", "dask", "CONNECT_TIMEOUT_S"]

#: how long to wait for a Dask scheduler before saying it is unreachable
CONNECT_TIMEOUT_S = 5.0


def serial(tasks):
    for index, task in tasks:
        yield index, run_task(task)


def pool(tasks, workers: int):
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    executor = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_pool_worker)
    finished = False
    try:
        pending = {executor.submit(run_task, task): index for index, task in tasks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                index = pending.pop(future)
                yield index, _result_of(future)
        finished = True
    finally:
        if not finished:  # interrupted: no new runs, and the running ones stopped
            for future in pending:
                future.cancel()
            for process in list(getattr(executor, "_processes", {}).values()):
                process.terminate()
        executor.shutdown(wait=True, cancel_futures=True)


def _result_of(future) -> TaskResult:
    """A future's TaskResult; a worker that died (or raised past run_task) is a failure."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - BrokenProcessPool, KilledWorker, pickling errors
        return TaskResult("failed", 0.0, error=f"the worker failed: {one_line(exc)}")


def connect(address: str, timeout: float | None = None):
    """A ``dask.distributed.Client`` of the scheduler at ``address``; one-line InputError
    when dask is not installed or the scheduler does not answer within ``timeout``."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError("scheduler: dask.distributed is not installed (pip install 'dgeo-graph[dask]')", key="scheduler") from None
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        if len(reason) > 160:
            reason = reason[:157] + "..."
        raise InputError(f"scheduler {address}: unreachable within {timeout:g} s ({reason})", key="scheduler") from None
    except ValueError as exc:  # a malformed address
        raise InputError(f"scheduler {address}: {' '.join(str(exc).split())}", key="scheduler") from None


def dask(tasks, address: str):
    from dask.distributed import as_completed

    client = connect(address)
    token, futures = secrets.token_hex(6), {}
    try:
        for index, task in tasks:
            futures[client.submit(run_task, task, pure=False, key=f"dgeo-batch-{token}-{index}")] = index
        for future in as_completed(list(futures)):
            yield futures[future], _result_of(future)
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        client.close()
