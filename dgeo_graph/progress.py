"""Progress of long work: a bar on stderr for people, JSON lines for machines.

:class:`Progress` receives events -- ``start``, ``iteration`` (optimisations: iteration and
cost), ``project`` (a batch's project done: its status), ``step`` (an amount of work done
so far: bytes read, runs done) and ``finish`` -- and

- draws a tqdm bar on stderr when stderr is a terminal and ``quiet`` is not set (tqdm,
  not hand-written: it handles terminal widths, rates and redraw throttling; it is imported
  only when a bar is drawn, and its monitor thread is not started);
- appends one JSON object per event to ``log_json`` (a path or an open text file) when
  given, each with ``event`` (start | iteration | project | step | finish), ``time`` (Unix
  seconds) and the event's fields (``kind`` on start, step and finish); written and flushed
  line by line so a reader can follow it.

Work inside a larger piece (a trajectory read inside a calibration) is a *task*:
:meth:`Progress.task` gives a context manager with ``step(done)``, drawn as a second bar
below the first while it runs, logged as its own start, steps and finish.

Estimators never import this module: they take a plain ``callback(iteration, cost)``
(:meth:`Progress.iteration` is one), so that the engine stays free of display code.
Readers deep below a command (the trajectory readers of :mod:`dgeo_graph.io.trajectory`)
report through :func:`task`, which finds the Progress a command set with :func:`reporting`
(a context variable; none set, as in batch workers and library calls: nothing happens), so
that no layer between the command and the reader passes a display object on.

Example::

    with Progress(log_json="events.jsonl") as progress:
        progress.start("batch", total=3)
        progress.project("a.toml", "ok")
        ...
        progress.finish(ok=3, failed=0)

    with Progress() as progress, reporting(progress):
        ins = read_ins(settings)  # a big trajectory shows a bar of the bytes read
"""

from __future__ import annotations

import contextlib
import contextvars
import io
import json
import math
import os
import sys
import threading
import time

__all__ = ["Progress", "EVENTS", "reporting", "task", "read_task", "current", "READ_MIN_BYTES"]

#: the events of a JSON log (a run emits start first and finish last)
EVENTS = ("start", "iteration", "project", "step", "finish")

#: how a bar counts each kind of unit: (tqdm unit, scale the numbers as 1.2 MB, k, ...)
_UNITS = {"B": ("B", True), "project": ("project", False), "run": ("run", False), "event": ("event", False)}

_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("dgeo_graph.progress", default=None)

#: a file at least this big reports its read (:func:`read_task`): 1 MiB is ~12 000 rows of a
#: CSV trajectory, a minute at 200 Hz; smaller reads are over before a bar is worth drawing
READ_MIN_BYTES = 1 << 20
#: a task with a known total logs a step when another this much of it is done (and at its end)
STEP_FRACTION = 0.01


def _plain(value):
    """JSON-safe scalars (numpy numbers become Python numbers; anything else its text)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    try:
        return _plain(value.item())  # numpy scalar
    except AttributeError:
        return str(value)


def _columns(stream) -> int:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return 0


def _tqdm():
    """tqdm without its monitor thread (it only nudges stalled bars; a thread of its own
    would also keep a batch's pool from forking: dgeo_graph.batch.backends.start_method)."""
    from tqdm import tqdm

    class Bar(tqdm):
        monitor_interval = 0

    return Bar


class Progress:
    """Progress display and event log of one run (see the module docstring).

    ``stream``: where the bar goes (default stderr); ``quiet``: never draw a bar;
    ``bar``: force the bar on (True) or off (False) instead of asking whether ``stream`` is
    a terminal; ``log_json``: a path (created or replaced) or an open text file.
    Events may come from another thread (a reader's I/O thread): they are serialised.
    """

    def __init__(self, *, stream=None, quiet: bool = False, bar: bool | None = None, log_json=None):
        self.stream = sys.stderr if stream is None else stream
        if bar is None:
            isatty = getattr(self.stream, "isatty", None)
            bar = bool(isatty and isatty())
        self.draw = bar and not quiet
        self._own_log = isinstance(log_json, (str, os.PathLike))
        self.log = open(log_json, "w", encoding="utf-8") if self._own_log else log_json
        self._bar = None
        self._kind = None
        self._lock = threading.RLock()
        self._tasks = 0  # tasks open (their bars are drawn below the main one)
        self.counts: dict = {}

    # -- events --------------------------------------------------------------------------

    def start(self, kind: str, total: int | None = None, unit: str | None = None, **fields) -> None:
        """A piece of work begins: ``kind`` (batch, calibrate, monte-carlo, ...), ``total``
        steps if known, ``unit`` of the bar (project, run, B, ...; default: project for a
        batch, iterations otherwise)."""
        with self._lock:
            self._kind = kind
            self.counts = {}
            self._emit("start", kind=kind, total=total, **({"unit": unit} if unit else {}), **fields)
            if self.draw:
                self._close_bar()
                self._bar = self._new_bar(kind, total, unit or ("project" if kind == "batch" else "it"), position=0, leave=True)

    def iteration(self, iteration: int, cost: float, **fields) -> None:
        """An optimiser's accepted step: usable directly as an estimator's ``callback``."""
        with self._lock:
            self._emit("iteration", iteration=iteration, cost=cost, **fields)
            if self._bar is not None:
                self._bar.update(1)
                self._bar.set_postfix_str(f"iteration {iteration} cost {cost:.6g}", refresh=False)

    def project(self, project: str, status: str, **fields) -> None:
        """A batch's project is done (``status`` ok | failed | skipped)."""
        with self._lock:
            self.counts[status] = self.counts.get(status, 0) + 1
            self._emit("project", project=project, status=status, **fields)
            if self._bar is not None:
                self._bar.update(1)
                self._bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())), refresh=False)

    def step(self, done, **fields) -> None:
        """``done`` units of the work started last are done so far (runs, bytes, ...)."""
        with self._lock:
            self._emit("step", kind=self._kind, done=done, **fields)
            _advance(self._bar, done)

    def finish(self, **fields) -> None:
        """The work is over (also after an interruption: ``interrupted=True``)."""
        with self._lock:
            self._emit("finish", kind=self._kind, **fields)
            self._close_bar()

    def task(self, kind: str, total: int | None = None, unit: str = "it", **fields) -> _Task:
        """A piece of work inside the current one (a file read): a context manager whose
        value has ``step(done, **fields)``; logged as start, steps and finish of ``kind``,
        drawn as a bar below the current one while it runs (the only bar: it stays)."""
        return _Task(self, kind, total, unit, fields)

    # -- plumbing ------------------------------------------------------------------------

    def _new_bar(self, kind: str, total, unit: str, position: int, leave: bool):
        unit, scale = _UNITS.get(unit, (unit, False))
        # a terminal that reports no size (a fresh pseudo-terminal) is taken as 80 x 24:
        # with 0 rows tqdm would hide the bar
        sized = _columns(self.stream) >= 20
        return _tqdm()(
            total=total,
            desc=kind,
            unit=unit,
            unit_scale=scale,
            unit_divisor=1024 if unit == "B" else 1000,
            file=self.stream,
            leave=leave,
            position=position,
            dynamic_ncols=sized,
            ncols=None if sized else 80,
            nrows=None if sized else 24,
        )

    def _emit(self, event: str, **fields) -> None:
        if self.log is None:
            return
        with self._lock:
            record = {"event": event, "time": time.time(), **{k: _plain(v) for k, v in fields.items()}}
            self.log.write(json.dumps(record, allow_nan=False) + "\n")
            self.log.flush()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        with self._lock:
            self._close_bar()
            if self._own_log and self.log is not None:
                self.log.close()
                self.log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _advance(bar, done) -> None:
    """Set ``bar`` to ``done`` (an amount so far, not an increment)."""
    if bar is not None and done is not None and done != bar.n:
        bar.update(done - bar.n)


class _Task:
    """A task of a :class:`Progress` (see :meth:`Progress.task`). With a known total it logs
    a step when another :data:`STEP_FRACTION` of it is done (a search reports every event);
    finished without an exception, all of it is done."""

    def __init__(self, progress: Progress, kind: str, total, unit: str, fields: dict):
        self.progress, self.kind, self.total, self.unit, self.fields = progress, kind, total, unit, fields
        self.done = self._logged = 0
        self._bar = None

    def open(self, path: str):
        """``path`` opened for reading as a file that steps this task to its position after
        every read (for pyarrow, which reads from its own I/O thread)."""
        return _CountingFile(path, self.step)

    def __enter__(self):
        p = self.progress
        with p._lock:
            p._emit("start", kind=self.kind, total=self.total, unit=self.unit, **self.fields)
            if p.draw:
                below = p._bar is not None or p._tasks > 0
                desc = f"{self.kind} {self.fields['file']}" if "file" in self.fields else self.kind
                self._bar = p._new_bar(desc, self.total, self.unit, position=p._tasks + (p._bar is not None), leave=not below)
            p._tasks += 1
        return self

    def step(self, done, **fields) -> None:
        """``done`` units of this task are done so far."""
        p = self.progress
        with p._lock:
            self.done = done
            if self.total is None or done >= self.total or abs(done - self._logged) >= STEP_FRACTION * self.total:
                self._logged = done
                p._emit("step", kind=self.kind, done=done, **fields)
            _advance(self._bar, done)

    def __exit__(self, exc_type, exc, tb):
        p = self.progress
        with p._lock:
            p._tasks -= 1
            if exc_type is None and self.total is not None:
                self.done = self.total
                _advance(self._bar, self.total)
            fields = {"interrupted": True} if exc_type is not None else {}
            p._emit("finish", kind=self.kind, done=self.done, **fields)
            if self._bar is not None:
                self._bar.close()
                self._bar = None
        return False


class _CountingFile(io.FileIO):
    """A file opened for reading that calls ``on_position(position)`` after every read."""

    def __init__(self, path: str, on_position):
        super().__init__(path, "rb")
        self._on_position = on_position

    def read(self, size: int = -1) -> bytes:
        data = super().read(size)
        self._on_position(self.tell())
        return data


class _NoTask:
    """What :func:`task` gives when no Progress is set: nothing happens."""

    done = 0
    open = None  # a reader opens its file as it would without progress

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def step(self, done, **fields) -> None:
        pass


@contextlib.contextmanager
def reporting(progress: Progress | None):
    """Within the block, :func:`task` reports to ``progress`` (None: to nothing, e.g. a
    batch's project run inside a caller's block)."""
    token = _ACTIVE.set(progress)
    try:
        yield progress
    finally:
        _ACTIVE.reset(token)


def current() -> Progress | None:
    """The Progress set by the innermost :func:`reporting` block, or None."""
    return _ACTIVE.get()


def task(kind: str, total: int | None = None, unit: str = "it", **fields):
    """:meth:`Progress.task` of :func:`current`, or a task that does nothing when none is set."""
    progress = _ACTIVE.get()
    return _NoTask() if progress is None else progress.task(kind, total, unit, **fields)


def read_task(path, total, unit: str = "B"):
    """:func:`task` ``read`` of the file ``path`` (its name in the events) when the file has
    at least :data:`READ_MIN_BYTES`; ``total`` in ``unit`` s (its size in bytes, or the events
    a search locates); a task that does nothing for a small or missing file."""
    try:
        big = os.path.getsize(path) >= READ_MIN_BYTES
    except (OSError, TypeError, ValueError):
        big = False
    return task("read", total, unit, file=os.path.basename(os.fspath(path))) if big else _NoTask()
