"""The local process pool: worker processes that may die, hang or run out of memory without
costing more than the project they were running.

Each worker is a process of its own with a pipe to this one (no pool thread, no shared
queue: a worker that dies leaves nothing locked or half-read; a message cut short by its
death reads as end of file). This process sends a worker a group of projects and the
worker answers each one twice: "started" and its result. So this process always knows
which project each worker runs, and since when:

- a worker that dies (killed, the kernel's out-of-memory killer, a crash in compiled code)
  costs only the project it was running: that project is run again (``retries`` times, on
  a new worker), then failed with "worker died (signal 9: out of memory?)"; the rest of its
  group goes back to the queue, and a new worker takes its place;
- a project running longer than ``timeout`` seconds is stopped with its worker (SIGTERM,
  then SIGKILL after :data:`STOP_WAIT_S`) and failed with "timed out after N s" (an input
  that blocks, such as a FIFO, is covered too);
- ``memory_limit`` [MB]: each worker limits its address space (``RLIMIT_AS``) to its size
  after start-up plus that much, so a project that would exceed it fails with a
  MemoryError, reported as such, instead of taking the machine's memory.

Closing the generator early (Ctrl-C, SIGTERM in this process) stops every worker; a worker
whose parent ends gets SIGTERM (Linux's PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import collections
import itertools
import os
import signal
import time
from dataclasses import dataclass, field

from dgeo_graph.batch.worker import TaskResult, init_pool_worker, run_tasks_streamed, warm
from dgeo_graph.errors import InputError
from dgeo_graph.signals import deferred

__all__ = ["run_pool", "STOP_WAIT_S", "death_message"]

#: how long a stopped worker may take to exit before it is killed [s] (it removes its
#: temporary folder first; a worker inside a long call of compiled code acts on SIGTERM
#: only when the call returns)
STOP_WAIT_S = 5.0
#: what a project's failure says when its worker's address space ran out (numpy's and the C++
#: libraries' words, and a library that could not be mapped)
OUT_OF_MEMORY = ("MemoryError", "bad_alloc", "Cannot allocate memory", "failed to map segment")
#: workers that die before they answer at all, in a row, before the pool gives up (a broken
#: environment, not a project)
MAX_DEAD_AT_START = 3


def death_message(exitcode) -> str:
    """What a worker's exit status says: "worker died (signal 9: out of memory?)"."""
    if exitcode is None:
        return "worker died"
    if exitcode < 0:
        signum = -exitcode
        if signum == signal.SIGKILL:
            return f"worker died (signal {signum}: out of memory?)"
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = "unknown"
        return f"worker died (signal {signum}: {name})"
    return f"worker died (exit status {exitcode})"


@dataclass
class _Worker:
    process: object
    conn: object
    group: collections.deque = field(default_factory=collections.deque)  # (index, Task) sent, not yet started
    running: tuple | None = None  # (index, Task, monotonic start) of the project it runs now
    answered: bool = False  # it has sent anything at all


class _Pool:
    """The workers and their bookkeeping (module docstring)."""

    def __init__(self, context, workers: int, memory_limit: float | None):
        self.context, self.size, self.memory_limit = context, workers, memory_limit
        self.workers: list = []
        self.dead_at_start = 0

    def start(self) -> _Worker:
        """A new worker. Python >= 3.12 warns on any fork of a process with other OS threads:
        here those are OpenBLAS's and Arrow's, which handle a fork (:func:`dgeo_graph.batch.backends.start_method`)."""
        import warnings

        parent, child = self.context.Pipe(duplex=True)
        process = self.context.Process(target=_worker_main, args=(child, parent, self.memory_limit), daemon=True, name="dgeo-batch-worker")
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*is multi-threaded, use of fork\(\) may lead to deadlocks", category=DeprecationWarning)
            process.start()
        child.close()
        worker = _Worker(process, parent)
        self.workers.append(worker)
        return worker

    def fill(self) -> None:
        while len(self.workers) < self.size:
            self.start()

    def remove(self, worker: _Worker, stop: bool = False) -> int | None:
        """Forget ``worker`` (ended, or to be stopped: ``stop``); its exit status once it has ended."""
        self.workers.remove(worker)
        worker.conn.close()
        if stop:
            worker.process.terminate()
        return _end(worker.process)

    def stop(self) -> None:
        """Stop every worker (a second Ctrl-C meanwhile takes effect once they are gone)."""
        with deferred():
            for worker in self.workers:
                if worker.process.is_alive():
                    worker.process.terminate()
            for worker in list(self.workers):
                self.remove(worker)


def _end(process) -> int | None:
    """Wait for ``process`` to end: SIGKILL if it has not within :data:`STOP_WAIT_S` of
    its SIGTERM (an ended worker's exit status is there at once)."""
    process.join(STOP_WAIT_S)
    if process.is_alive():
        process.kill()
        process.join()
    return process.exitcode


def _memory_limit(limit_mb: float | None) -> None:
    """Limit this process's address space to its size now plus ``limit_mb`` MB."""
    if limit_mb is None:
        return
    import resource

    size = 0
    try:
        with open("/proc/self/status") as fh:
            size = next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))
    except (OSError, StopIteration, ValueError):
        pass
    limit = size + int(limit_mb * 1024 * 1024)
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


class _ClientGone(Exception):
    """The client closed its end of the pipe (it was interrupted or died): the worker stops."""


def _send(conn, message) -> None:
    try:
        conn.send(message)
    except (EOFError, OSError):  # BrokenPipeError, ConnectionResetError: nobody listens any more
        raise _ClientGone from None


def _worker_main(conn, client_end, memory_limit) -> None:
    """A worker: groups of (index, Task) in, ("started", index) and ("done", index, result) out,
    until None or end of file (``client_end``, the client's end of the pipe, closed here: the
    client's death is then an end of file). A client that stops listening (Ctrl-C while this
    worker finishes a project) ends the worker quietly: its result has nowhere to go."""
    client_end.close()
    init_pool_worker()
    _memory_limit(memory_limit)
    try:
        _send(conn, ("ready", os.getpid()))
        while True:
            try:
                group = conn.recv()
            except (EOFError, OSError):
                return
            if group is None:
                return
            for index, result in run_tasks_streamed(group, lambda index: _send(conn, ("started", index))):
                if memory_limit is not None and result.error and any(word in result.error for word in OUT_OF_MEMORY):
                    result = TaskResult("failed", result.seconds, error=f"exceeded the memory limit of {memory_limit:g} MB ({result.error})")
                _send(conn, ("done", index, result))
    except _ClientGone:
        return


def run_pool(tasks, n: int, workers: int, context, *, group_size, retries: int = 1, timeout: float | None = None, memory_limit: float | None = None):
    """Run ``tasks`` (an iterable of at most ``n`` (index, Task), taken as needed) on
    ``workers`` processes of the multiprocessing ``context``; ``group_size(seconds, n,
    workers)``: how many projects the next group takes (from the measured times so far).
    Yields (index, TaskResult) as projects finish (module docstring)."""
    tasks = iter(tasks)
    queue: collections.deque = collections.deque()  # (index, Task) to run first (from dead or stopped workers)
    attempts: collections.Counter = collections.Counter()
    seconds: list = []
    exhausted = False
    pool = _Pool(context, workers, memory_limit)
    if context.get_start_method() == "fork":
        warm()  # what the workers import, imported once here, before the fork
    try:
        pool.fill()
        while True:
            for worker in pool.workers:  # idle workers take the next group
                if worker.running is not None or worker.group or not worker.answered:
                    continue
                size = group_size(seconds, n, workers)
                group = [queue.popleft() for _ in range(min(size, len(queue)))]
                if len(group) < size and not exhausted:
                    more = list(itertools.islice(tasks, size - len(group)))
                    exhausted = len(more) < size - len(group)
                    group += more
                if group:
                    worker.group.extend(group)
                    worker.conn.send(group)
            if exhausted and not queue and not any(w.running or w.group for w in pool.workers):
                return
            yield from _wait(pool, queue, attempts, seconds, retries, timeout)
    finally:
        pool.stop()


def _wait(pool: _Pool, queue, attempts, seconds, retries, timeout):
    """Wait for the workers' next answers (or the next overrun); yield the finished projects."""
    from multiprocessing.connection import wait

    deadlines = [w.running[2] + timeout for w in pool.workers if w.running is not None and timeout is not None]
    by_handle = {w.conn: w for w in pool.workers} | {w.process.sentinel: w for w in pool.workers}
    ready = wait(list(by_handle), max(0.0, min(deadlines) - time.monotonic()) if deadlines else None)
    seen, gone = set(), []
    for worker in (by_handle[item] for item in ready):
        if id(worker) in seen:
            continue
        seen.add(id(worker))
        try:
            while worker.conn.poll():  # every whole message it sent (end of file: it has ended)
                finished = _answer(worker, worker.conn.recv())
                if finished is not None:
                    seconds.append(finished[1].seconds)
                    yield finished
        except (EOFError, OSError):
            gone.append(worker)
            continue
        if not worker.process.is_alive():
            gone.append(worker)
    for worker in gone:
        yield from _lost(pool, worker, queue, attempts, retries, pool.remove(worker))
    now = time.monotonic()
    for worker in [w for w in pool.workers if timeout is not None and w.running is not None and now - w.running[2] >= timeout]:
        index = worker.running[0]
        queue.extendleft(reversed(worker.group))
        pool.remove(worker, stop=True)
        yield index, TaskResult("failed", float(timeout), error=f"timed out after {timeout:g} s")
    pool.fill()


def _answer(worker: _Worker, message):
    """Book one message of ``worker``; (index, TaskResult) when a project finished."""
    kind = message[0]
    worker.answered = True
    if kind == "started":
        index = message[1]
        task = next(t for i, t in worker.group if i == index)
        worker.group = collections.deque((i, t) for i, t in worker.group if i != index)
        worker.running = (index, task, time.monotonic())
        return None
    if kind == "done":
        worker.running = None
        return message[1], message[2]
    return None  # "ready"


def _lost(pool: _Pool, worker: _Worker, queue, attempts, retries, exitcode):
    """A worker that ended: its project run again or failed, the rest of its group queued."""
    if not worker.answered:
        pool.dead_at_start += 1
        if pool.dead_at_start >= MAX_DEAD_AT_START:
            raise InputError(f"workers: the pool's worker processes end as they start ({death_message(exitcode)}); no project could be run")
    else:
        pool.dead_at_start = 0
    queue.extendleft(reversed(worker.group))
    if worker.running is not None:
        index, task, started = worker.running
        attempts[index] += 1
        if attempts[index] <= retries:
            queue.appendleft((index, task))
        else:
            tries = f"; run {attempts[index]} times" if attempts[index] > 1 else ""
            yield index, TaskResult("failed", time.monotonic() - started, error=death_message(exitcode) + tries)
