"""Where the projects run: this process, a local process pool, or a Dask cluster.

Each backend is a generator of ``(index, TaskResult)`` in the order the runs finish; closing
it early (Ctrl-C, SIGTERM in the client) cancels the runs not yet finished and stops the
workers it started. All of them call :func:`dgeo_graph.batch.worker.run_task`, the same
code on the same inputs, so the files are the same bytes on each (tested).

- ``serial`` (1 worker): in this process, no pickling; the per-project overhead of the
  runner is measured on it.
Pool and Dask workers get the projects in small groups (:func:`chunks`): a project of a
few milliseconds costs less than the round trip to a worker otherwise. A group is reported
when it is done, and an interruption loses the groups being run (not yet written: they are
run again next time).

- ``pool`` (N workers): :class:`concurrent.futures.ProcessPoolExecutor` on a fork server
  that imported the engine once (fork of a clean process: no threads of GTSAM or of the
  caller are copied), workers ignoring Ctrl-C (the client stops them).
- ``dask``: ``dask.distributed`` (the optional extra ``dask``); the workers need
  dgeo-graph installed and the projects' input files at the same paths.
"""

from __future__ import annotations

import collections
import secrets

from dgeo_graph.batch.worker import PRELOAD, TaskResult, init_pool_worker, one_line, run_task, run_tasks
from dgeo_graph.errors import InputError

__all__ = ["serial", "pool", "dask", "CONNECT_TIMEOUT_S"]

#: how long to wait for a Dask scheduler before saying it is unreachable
CONNECT_TIMEOUT_S = 5.0
#: projects are sent to pool and Dask workers in groups: about this many groups per
#: worker (load balance), at most MAX_CHUNK projects in one (progress, loss on Ctrl-C)
CHUNKS_PER_WORKER = 8
MAX_CHUNK = 16


def serial(tasks):
    for index, task in tasks:
        yield index, run_task(task)


def chunks(tasks, workers: int) -> list:
    """``tasks`` in consecutive groups, about :data:`CHUNKS_PER_WORKER` per worker and at
    most :data:`MAX_CHUNK` projects each (one group is one round trip to a worker)."""
    size = max(1, min(MAX_CHUNK, len(tasks) // (workers * CHUNKS_PER_WORKER)))
    return [tasks[k : k + size] for k in range(0, len(tasks), size)]


def _groups(tasks, workers: int, submit, first_done):
    """Run ``tasks`` in groups on workers (``submit(tasks) -> future``; ``first_done(futures,
    block) -> finished futures``, none when not blocking and none is done), keeping about
    two groups per worker in flight. Until the first group comes back (the workers are
    still starting: a fresh interpreter's imports take about a second) this process runs
    groups itself, from the end of the queue and then those sent but not yet back (their
    late results are dropped: the same bytes), so a batch of small projects does not wait
    for the workers' start. Yields (index, TaskResult) as groups finish."""
    queue = collections.deque(chunks(tasks, workers))
    pending, started = {}, False
    while queue or pending:
        while queue and len(pending) < (2 if started else 1) * workers:
            group = queue.popleft()
            pending[submit([t for _, t in group])] = group
        done = first_done(list(pending), block=started)
        if not done and not started:
            group = queue.pop() if queue else pending.pop(next(iter(pending)))
            for index, task in group:
                yield index, run_task(task)
            continue
        for future in done:
            started = True
            group = pending.pop(future)
            yield from zip([i for i, _ in group], _results_of(future, len(group)))


def pool(tasks, workers: int):
    import multiprocessing
    import queue
    import threading
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    executor = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_pool_worker)
    # the first submit waits until the fork server has imported the engine: a thread of its
    # own submits (and in the end stops the pool), so that this one runs projects meanwhile
    # (see _groups)
    jobs, stopping = queue.SimpleQueue(), threading.Event()

    def copy(done, proxy):
        if done.exception() is not None:
            proxy.set_exception(done.exception())
        else:
            proxy.set_result(done.result())

    def submitter():
        while (job := jobs.get()) is not None:
            group, proxy = job
            if stopping.is_set():
                continue
            try:
                executor.submit(run_tasks, group).add_done_callback(lambda done, proxy=proxy: copy(done, proxy))
            except Exception as exc:  # noqa: BLE001 - the pool is shut down or broken
                proxy.set_exception(exc)
        for process in list(getattr(executor, "_processes", {}).values()):
            process.terminate()  # idle, running or still starting: stopped, not waited for
        executor.shutdown(wait=True, cancel_futures=True)

    thread = threading.Thread(target=submitter, name="dgeo-batch-submit", daemon=True)
    thread.start()

    def submit(group):
        proxy = Future()
        proxy.set_running_or_notify_cancel()
        jobs.put((group, proxy))
        return proxy

    def first_done(pending, block):
        return wait(pending, timeout=None if block else 0, return_when=FIRST_COMPLETED)[0]

    try:
        yield from _groups(tasks, workers, submit, first_done)
    finally:
        stopping.set()
        jobs.put(None)
        # waited for even when this process ran every project: a worker still starting when
        # its parent exits prints a traceback (its semaphores are gone)
        thread.join()


def _results_of(future, n: int) -> list:
    """A future's TaskResults; a worker that died (or raised past run_task) fails them all."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - BrokenProcessPool, KilledWorker, pickling errors
        return [TaskResult("failed", 0.0, error=f"the worker failed: {one_line(exc)}")] * n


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
    from dask.distributed import wait

    client = connect(address)
    token, futures = secrets.token_hex(6), []

    def submit(group):
        futures.append(client.submit(run_tasks, group, pure=False, key=f"dgeo-batch-{token}-{len(futures)}"))
        return futures[-1]

    def first_done(pending, block):
        if block:
            return wait(pending, return_when="FIRST_COMPLETED").done
        return {f for f in pending if f.done()}

    try:
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values())
        yield from _groups(tasks, max(1, threads), submit, first_done)
    finally:
        running = [f for f in futures if not f.done()]
        if running:
            client.cancel(running)
        client.close()
