"""Where the projects run: this process, a local process pool, or a Dask cluster.

Each backend takes an iterable of ``(index, Task)`` (the runner prepares each project when
it is taken: the workers start on the first ones while the rest are read and hashed) and
is a generator of ``(index, TaskResult)`` in the order the runs finish; closing it early
(Ctrl-C, SIGTERM in the client) cancels the runs not yet finished and stops the workers it
started. All of them call :func:`dgeo_graph.batch.worker.run_task`, the same
code on the same inputs, so the files are the same bytes on each (tested).

- ``serial`` (1 worker): in this process, no pickling; the per-project overhead of the
  runner is measured on it.
- ``pool`` (N workers): :class:`concurrent.futures.ProcessPoolExecutor` whose workers are
  forks of this process where that is safe (:func:`start_method`: they start warm, in
  milliseconds), else of a fork server that imported the engine once; workers ignore
  Ctrl-C (the client stops them).
- ``dask``: ``dask.distributed`` (the optional extra ``dask``); the workers need
  dgeo-graph installed and the projects' input files at the same paths; started with
  ``--preload dgeo_graph.batch.worker`` they import the engine when they start rather than
  with their first project.

Pool and Dask workers get the projects in groups (:func:`group_size`: about a quarter of a
second of work each, by the projects' measured times): a project of a few milliseconds
costs less than the round trip to a worker otherwise, and a long project goes alone. A
group's results come back together and are then written and reported one project at a
time; an interruption loses the groups being run (not yet written: they are run again
next time).
"""

from __future__ import annotations

import contextlib
import itertools
import secrets

from dgeo_graph.batch.worker import PRELOAD, STOP_SIGNALS, TaskResult, init_pool_worker, one_line, run_task, run_tasks, warm
from dgeo_graph.errors import InputError

__all__ = ["serial", "pool", "dask", "CONNECT_TIMEOUT_S"]

#: how long to wait for a Dask scheduler before saying it is unreachable
CONNECT_TIMEOUT_S = 5.0
#: projects are sent to pool and Dask workers in groups of about GROUP_S seconds of work
#: (by the projects' measured times: small projects together, a long one alone, so that it
#: is reported and, on Ctrl-C, lost on its own), at most MAX_CHUNK projects and about
#: CHUNKS_PER_WORKER groups per worker (load balance at the end)
GROUP_S = 0.25
CHUNKS_PER_WORKER = 8
MAX_CHUNK = 16


def serial(tasks):
    for index, task in tasks:
        yield index, run_task(task)


def group_size(seconds: list, n: int, workers: int) -> int:
    """How many projects the next group takes: 1 until a project's time is known, then
    :data:`GROUP_S` over the mean seconds of those finished, within 1 and the caps above."""
    cap = max(1, min(MAX_CHUNK, n // (workers * CHUNKS_PER_WORKER)))
    if not seconds:
        return 1
    mean = max(sum(seconds) / len(seconds), 1e-6)
    return max(1, min(cap, int(GROUP_S / mean)))


def _groups(tasks, n: int, workers: int, submit, first_done, started: bool = False):
    """Run ``tasks`` (an iterable of at most ``n``, taken as groups are formed) in groups of
    :func:`group_size` on workers (``submit(tasks) -> future``; ``first_done(futures, block)
    -> finished futures``, none when not blocking and none is done), keeping about two
    groups per worker in flight. Until the first group comes back (the workers are still
    starting: a fresh interpreter's imports take about a second) this process runs groups
    itself, the next ones and then those sent but not yet back (their late results are
    dropped: the same bytes), so a batch of small projects does not wait for the workers'
    start; ``started``: the workers are up (forked), this process only writes. Yields
    (index, TaskResult) as groups finish."""
    tasks, pending, seconds = iter(tasks), {}, []

    def next_group() -> list:
        return list(itertools.islice(tasks, group_size(seconds, n, workers)))

    while True:
        while len(pending) < (2 if started else 1) * workers and (group := next_group()):
            pending[submit([t for _, t in group])] = group
        if not pending:
            return
        done = first_done(list(pending), block=started)
        if not done and not started:
            group = next_group() or pending.pop(next(iter(pending)))
            for index, task in group:
                result = run_task(task)
                seconds.append(result.seconds)
                yield index, result
            continue
        for future in done:
            started = True
            group = pending.pop(future)
            results = _results_of(future, len(group))
            seconds.extend(r.seconds for r in results)
            yield from zip([i for i, _ in group], results)


#: the pool's start method: None chooses (:func:`start_method`); "fork" or "forkserver" forces one
START_METHOD = None


def start_method() -> str:
    """``fork`` where it is safe, else ``forkserver``.

    A fork copies this process, which has imported the engine already: the workers start in
    milliseconds instead of the second a fresh interpreter takes for numpy, scipy, pyproj and
    gtsam (on a 2-core machine that second is half of a batch of 200 small projects). It is
    safe on Linux when this is the main thread and no other Python thread runs (a thread
    holding a lock at the fork would leave it locked in the child); the libraries' own
    threads are fork-safe: OpenBLAS and Arrow stop and restart their pools around a fork,
    PROJ >= 8.2 reopens its database in a forked child, and this GTSAM uses no TBB. Anything
    else (another OS, a caller's threads: a Dask client, a GUI) gets the fork server, a clean
    process that imports the engine once and forks the workers from itself."""
    import multiprocessing
    import sys
    import threading

    if START_METHOD is not None:
        return START_METHOD
    safe = sys.platform.startswith("linux") and threading.current_thread() is threading.main_thread() and threading.active_count() == 1
    return "fork" if safe and "fork" in multiprocessing.get_all_start_methods() else "forkserver"


def _executor(workers: int, method: str):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload(list(PRELOAD))
    else:
        warm()  # what the workers import, imported once here, before the fork
    return ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_pool_worker)


@contextlib.contextmanager
def _interrupts_deferred():
    """Ctrl-C and the termination signals take effect when the block ends, not inside it.

    Python raises KeyboardInterrupt (and the command line's Terminated) between any two
    bytecodes, also inside the locks of concurrent.futures, queue and multiprocessing; a
    lock left held there blocks the pool's own thread for ever, and the shutdown with it
    (seen: the pool's manager thread waiting on the work-id queue's lock that a Ctrl-C in
    submit() had left taken). Around the calls into the pool this process records the
    signal instead and, on the way out of the block, hands it to the handler that was there
    (outside every lock). In another thread than the main one nothing changes (only the
    main thread gets these)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if caught:
            handler = previous[caught[0]]
            if callable(handler):
                handler(caught[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(caught[0])


def _launch(executor) -> None:
    """Fork the workers now, from this thread, before the pool starts a thread of its own
    (ProcessPoolExecutor forks them all at its first submit). Python >= 3.12 warns on any
    fork of a process with other OS threads: here those are OpenBLAS's and Arrow's, which
    handle a fork (:func:`start_method`)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*is multi-threaded, use of fork\(\) may lead to deadlocks", category=DeprecationWarning)
        executor.submit(int).result()


def pool(tasks, n: int, workers: int):
    """The local process pool (module docstring). Every call into concurrent.futures from
    this thread runs with interrupts deferred (:func:`_interrupts_deferred`); finished
    groups arrive through a queue the pool's thread fills (a Ctrl-C in its C get() leaves
    no lock held)."""
    import queue
    import threading
    from concurrent.futures import Future

    method = start_method()
    with _interrupts_deferred():
        executor = _executor(workers, method)
        if method == "fork":
            _launch(executor)
    # the fork server's first submit waits until it has imported the engine: there a thread
    # of its own submits, so that this one runs projects meanwhile (see _groups); forked
    # workers are up already and take groups at once
    jobs, stopping, finished = queue.SimpleQueue(), threading.Event(), queue.SimpleQueue()

    def copy(done, proxy):
        if done.exception() is not None:
            proxy.set_exception(done.exception())
        else:
            proxy.set_result(done.result())
        finished.put(proxy)

    def send(group, proxy):
        try:
            executor.submit(run_tasks, group).add_done_callback(lambda done, proxy=proxy: copy(done, proxy))
        except Exception as exc:  # noqa: BLE001 - the pool is shut down or broken
            proxy.set_exception(exc)
            finished.put(proxy)

    def submitter():
        while (job := jobs.get()) is not None:
            if not stopping.is_set():
                send(*job)

    thread = threading.Thread(target=submitter, name="dgeo-batch-submit", daemon=True)
    if method != "fork":
        thread.start()

    def submit(group):
        with _interrupts_deferred():
            proxy = Future()
            proxy.set_running_or_notify_cancel()
            if method == "fork":
                send(group, proxy)
            else:
                jobs.put((group, proxy))
        return proxy

    def first_done(pending, block):
        # from a queue that the pool's thread fills, not concurrent.futures.wait: a Ctrl-C
        # while wait() takes the futures' locks one by one leaves some held, and the pool's
        # thread, finishing a future while it was stopped, then blocked on them for ever
        # (the batch hung after Ctrl-C about once in 50 runs)
        done, waiting = [], set(pending)
        with contextlib.suppress(queue.Empty):
            done.append(finished.get(block=block))
            while True:
                done.append(finished.get_nowait())
        return [f for f in done if f in waiting]  # late ones of groups run here are dropped

    try:
        yield from _groups(tasks, n, workers, submit, first_done, started=method == "fork")
    finally:
        with _interrupts_deferred():
            stopping.set()
            jobs.put(None)
            if thread.is_alive():
                # waited for even when this process ran every project: a worker still
                # starting when its parent exits prints a traceback (its semaphores are gone)
                thread.join()
            _stop(executor)


#: how long a terminated worker may take to exit before it is killed [s] (it removes its
#: temporary folder first; a worker inside a long call of compiled code acts on SIGTERM
#: only when the call returns)
STOP_WAIT_S = 10.0


def _stop(executor) -> None:
    """Stop the pool's workers (idle, running or still starting: terminated, not left to finish).

    A worker terminated while it sends a result leaves the first part of a message in the
    result pipe, and the pool's manager thread then waits for the rest forever (seen: Ctrl-C
    hung the batch in about one run of 25). This process holds a write end of that pipe too;
    closing it once the workers are gone turns that wait into end of file, which the pool
    handles as a broken pool (private attributes of CPython's ProcessPoolExecutor, as
    ``_processes``; absent ones are skipped). A worker that has not ended within
    :data:`STOP_WAIT_S` is killed (it would keep the pipe open)."""
    processes = list((getattr(executor, "_processes", None) or {}).values())
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(STOP_WAIT_S)
        if process.is_alive():
            process.kill()
            process.join()
    writer = getattr(getattr(executor, "_result_queue", None), "_writer", None)
    if writer is not None:
        writer.close()
    executor.shutdown(wait=True, cancel_futures=True)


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


def dask(tasks, n: int, address: str):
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
        yield from _groups(tasks, n, max(1, threads), submit, first_done)
    finally:
        running = [f for f in futures if not f.done()]
        if running:
            client.cancel(running)
        client.close()
