"""The batch's tables: ``summary.csv`` (one row per project) and ``drift.csv`` (boresight
stability per system), written atomically; see :mod:`dgeo_graph.batch` for their columns.

Projects are ordered by time: those with a ``date`` key by that date (ISO 8601; a date or
date-time without a zone is taken as UTC), then those without one by their first INS time
(which is seconds of the trajectory's time scale, not comparable to a calendar date), then
the rest; ties by the project path. Between consecutive calibrations of the same
``system_id`` (ok or skipped, in that order) the change d = e_k - e_(k-1) of each
component is compared with the standard deviation of the difference of two independent
estimates, sigma_d = sqrt(sigma_k^2 + sigma_(k-1)^2); ``drift`` is ``yes`` when any
|d| > 3 sigma_d.
"""

from __future__ import annotations

import csv
import datetime
import math

from dgeo_graph.io.tables import atomic_writer, format_float

__all__ = ["SUMMARY_COLUMNS", "DRIFT_COLUMNS", "DRIFT_SIGMAS", "order", "summary_rows", "drift_rows", "write_csv"]

AXES = ("x", "y", "z")
SUMMARY_COLUMNS = (
    "project",
    "status",
    *(f"misalignment_deg_{a}" for a in AXES),
    *(f"misalignment_std_deg_{a}" for a in AXES),
    "s0",
    "photos",
    "blunders",
    "seconds",
    "error",
)
DRIFT_COLUMNS = (
    "system_id",
    "project",
    "date",
    "ins_time_s",
    *(f"misalignment_deg_{a}" for a in AXES),
    *(f"misalignment_std_deg_{a}" for a in AXES),
    "previous",
    *(f"change_deg_{a}" for a in AXES),
    *(f"change_std_deg_{a}" for a in AXES),
    *(f"change_ratio_{a}" for a in AXES),
    "drift",
)
#: a change beyond this many standard deviations of the difference is flagged
DRIFT_SIGMAS = 3.0


def _timestamp(date: str) -> float:
    value = datetime.datetime.fromisoformat(date)
    if value.tzinfo is None:
        value = value.replace(tzinfo=datetime.timezone.utc)
    return value.timestamp()


def order_key(outcome) -> tuple:
    if outcome.date is not None:
        return (0, _timestamp(outcome.date), outcome.project)
    if outcome.ins_time is not None:
        return (1, outcome.ins_time, outcome.project)
    return (2, 0.0, outcome.project)


def order(outcomes) -> list:
    """``outcomes`` in time order (module docstring)."""
    return sorted(outcomes, key=order_key)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return format_float(value) if math.isfinite(value) else ""
    return str(value)


def _triple(values) -> list:
    return [None] * 3 if values is None else [None if v is None else float(v) for v in values]


def summary_rows(outcomes) -> list:
    """The rows of summary.csv (lists of text) for ``outcomes`` in time order."""
    rows = []
    for o in order(outcomes):
        values = [o.project, o.status, *_triple(o.misalignment_deg), *_triple(o.misalignment_std_deg), o.s0, o.photos, o.blunders, round(o.seconds, 3), o.error]
        rows.append([_cell(v) for v in values])
    return rows


def drift_rows(outcomes) -> list:
    """The rows of drift.csv: every ok or skipped project with a ``system_id`` and a
    misalignment, by system then time, each compared with the one before it."""
    usable = [o for o in order(outcomes) if o.system_id is not None and o.status != "failed" and o.misalignment_deg is not None]
    rows = []
    for system in sorted({o.system_id for o in usable}):
        previous = None
        for o in (o for o in usable if o.system_id == system):
            e, s = _triple(o.misalignment_deg), _triple(o.misalignment_std_deg)
            change = [None] * 3 + [None] * 3 + [None] * 3 + [None]
            if previous is not None:
                change = _change(e, s, _triple(previous.misalignment_deg), _triple(previous.misalignment_std_deg))
            values = [system, o.project, o.date, o.ins_time, *e, *s, None if previous is None else previous.project, *change]
            rows.append([_cell(v) for v in values])
            previous = o
    return rows


def _change(e, s, e0, s0) -> list:
    d = [None if a is None or b is None else a - b for a, b in zip(e, e0)]
    sd = [None if a is None or b is None else math.hypot(a, b) for a, b in zip(s, s0)]
    ratio = [None if x is None or y is None or not y > 0 else abs(x) / y for x, y in zip(d, sd)]
    known = [r for r in ratio if r is not None]
    flag = None if not known else ("yes" if any(r > DRIFT_SIGMAS for r in known) else "no")
    return [*d, *sd, *ratio, flag]


def write_csv(path: str, columns, rows) -> None:
    """A CSV table written atomically (never half-written, even on Ctrl-C)."""
    with atomic_writer(path) as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows(rows)
