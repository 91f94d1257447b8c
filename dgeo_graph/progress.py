"""Progress of long work: a bar on stderr for people, JSON lines for machines.

:class:`Progress` receives events -- ``start``, ``iteration`` (optimisations: iteration and
cost), ``project`` (a batch's project done: its status) and ``finish`` -- and

- draws a tqdm bar on stderr when stderr is a terminal and ``quiet`` is not set (tqdm,
  not hand-written: it handles terminal widths, rates and redraw throttling; it is imported
  only when a bar is drawn);
- appends one JSON object per event to ``log_json`` (a path or an open text file) when
  given, each with ``event`` (start | iteration | project | finish), ``time`` (Unix seconds)
  and the event's fields; written and flushed line by line so a reader can follow it.

Estimators never import this module: they take a plain ``callback(iteration, cost)``
(:meth:`Progress.iteration` is one), so that the engine stays free of display code.
Example::

    with Progress(log_json="events.jsonl") as progress:
        progress.start("batch", total=3)
        progress.project("a.toml", "ok")
        ...
        progress.finish(ok=3, failed=0)
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
import time

__all__ = ["Progress", "EVENTS"]

#: the events of a JSON log, in the order a run emits them
EVENTS = ("start", "iteration", "project", "finish")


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


class Progress:
    """Progress display and event log of one run (see the module docstring).

    ``stream``: where the bar goes (default stderr); ``quiet``: never draw a bar;
    ``bar``: force the bar on (True) or off (False) instead of asking whether ``stream`` is
    a terminal; ``log_json``: a path (created or replaced) or an open text file.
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
        self.counts: dict = {}

    # -- events --------------------------------------------------------------------------

    def start(self, kind: str, total: int | None = None, **fields) -> None:
        """A piece of work begins: ``kind`` (batch, optimisation, ...), ``total`` steps if known."""
        self._kind = kind
        self.counts = {}
        self._emit("start", kind=kind, total=total, **fields)
        if self.draw:
            from tqdm import tqdm

            self._close_bar()
            unit = "project" if kind == "batch" else "it"
            # a terminal that reports no size (a fresh pseudo-terminal) is taken as 80 x 24:
            # with 0 rows tqdm would hide the bar
            sized = _columns(self.stream) >= 20
            self._bar = tqdm(
                total=total, desc=kind, unit=unit, file=self.stream, leave=True, dynamic_ncols=sized, ncols=None if sized else 80, nrows=None if sized else 24
            )

    def iteration(self, iteration: int, cost: float, **fields) -> None:
        """An optimiser's accepted step: usable directly as an estimator's ``callback``."""
        self._emit("iteration", iteration=iteration, cost=cost, **fields)
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(f"iteration {iteration} cost {cost:.6g}", refresh=False)

    def project(self, project: str, status: str, **fields) -> None:
        """A batch's project is done (``status`` ok | failed | skipped)."""
        self.counts[status] = self.counts.get(status, 0) + 1
        self._emit("project", project=project, status=status, **fields)
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())), refresh=False)

    def finish(self, **fields) -> None:
        """The work is over (also after an interruption: ``interrupted=True``)."""
        self._emit("finish", kind=self._kind, **fields)
        self._close_bar()

    # -- plumbing ------------------------------------------------------------------------

    def _emit(self, event: str, **fields) -> None:
        if self.log is None:
            return
        record = {"event": event, "time": time.time(), **{k: _plain(v) for k, v in fields.items()}}
        self.log.write(json.dumps(record, allow_nan=False) + "\n")
        self.log.flush()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        self._close_bar()
        if self._own_log and self.log is not None:
            self.log.close()
            self.log = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
