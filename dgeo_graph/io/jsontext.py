"""Indented JSON text of a result payload, fast: the same characters as
``json.dumps(jsonable(payload), indent=2, ensure_ascii=False)`` (tested on random payloads
and on every shipped result file), in one pass and with long lists of flat records (their
values scalars, or lists of floats of one length per key, as BUNDLE.json's photos) written
column by column.

The standard library writes indented JSON with its pure-Python encoder (its C encoder has
no indent): about 4 µs per value, 0.2-0.4 s for BUNDLE.json's 18 000 residual rows of
eight values each, which was a quarter of a 300-photo bundle project in a batch; written by
hand here for speed (column by column: 15-25 ms for the same rows, measured with
``scripts/bench_bundle_batch.py``). The rules are :func:`dgeo_graph.io.results.jsonable`'s
and :mod:`json`'s: numpy arrays as lists, numpy scalars as Python numbers, non-finite
floats as ``null``, tuples as lists, dict keys as ``str(key)``, floats as ``float.__repr__``,
strings as :func:`json.encoder.encode_basestring` (no ``\\u`` escapes but the controls,
``"`` and ``\\``), anything else a TypeError as :mod:`json` raises it.
"""

from __future__ import annotations

import itertools
import math
from json.encoder import encode_basestring

import numpy as np

__all__ = ["dumps_indented"]

#: a list at least this long whose items are dicts with the same keys and scalar values is
#: written column by column (shorter lists item by item: the check would cost more)
COLUMNS_FROM = 16
#: the Python types of the values a column may hold to be written column by column
_SCALARS = frozenset((str, float, int, bool, type(None)))
#: float.__repr__ of the non-finite floats (written as null)
_NON_FINITE = frozenset(("nan", "inf", "-inf"))
_INDENT = "  "


def dumps_indented(payload) -> str:
    """``json.dumps(jsonable(payload), indent=2, ensure_ascii=False)`` (module docstring)."""
    out: list = []
    _value(payload, 0, out)
    return "".join(out)


def _scalar(value) -> str | None:
    """The JSON text of a scalar after jsonable's conversion; None for a container."""
    if isinstance(value, str):
        return encode_basestring(value)
    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return float.__repr__(v) if math.isfinite(v) else "null"
    if isinstance(value, np.integer):
        return int.__repr__(int(value))
    if isinstance(value, np.bool_):
        return "true" if value else "false"
    if isinstance(value, int):
        return int.__repr__(value)
    return None


def _value(value, level: int, out: list) -> None:
    if isinstance(value, dict):
        _dict(value, level, out)
    elif isinstance(value, (list, tuple)):
        _list(value, level, out)
    elif isinstance(value, np.ndarray):
        _value(value.tolist(), level, out)
    else:
        text = _scalar(value)
        if text is None:
            raise TypeError(f"Object of type {value.__class__.__name__} is not JSON serializable")
        out.append(text)


def _dict(value: dict, level: int, out: list) -> None:
    if not all(type(k) is str for k in value):
        value = {str(k): v for k, v in value.items()}  # jsonable's keys (a later duplicate wins)
    if not value:
        out.append("{}")
        return
    inner = "\n" + _INDENT * (level + 1)
    out.append("{")
    first = True
    for key, item in value.items():
        out.append(inner if first else "," + inner)
        first = False
        out.append(encode_basestring(key))
        out.append(": ")
        _value(item, level + 1, out)
    out.append("\n" + _INDENT * level + "}")


def _list(value, level: int, out: list) -> None:
    if not value:
        out.append("[]")
        return
    inner = "\n" + _INDENT * (level + 1)
    if len(value) >= COLUMNS_FROM and _records(value, level + 1, inner, out):
        return
    out.append("[")
    first = True
    for item in value:
        out.append(inner if first else "," + inner)
        first = False
        _value(item, level + 1, out)
    out.append("\n" + _INDENT * level + "]")


def _float_rows(values: list) -> list | None:
    """The items, row after row, of a column of lists of n >= 1 floats each (one n for the
    column: BUNDLE.json's photos' centres, angles, sigmas); None for any other column."""
    n = len(values[0])
    if not n or not all(len(v) == n for v in values):
        return None
    flat = list(itertools.chain.from_iterable(values))
    return flat if set(map(type, flat)) == {float} else None


def _column(values: list, level: int) -> list | None:
    """The JSON texts of a column of scalars, or of lists of floats of one length written at
    ``level``; None if it holds anything else."""
    types = set(map(type, values))
    if types == {list}:
        flat = _float_rows(values)
        if flat is None:
            return None
        n, texts = len(values[0]), _column(flat, level + 1)
        inner, close = "\n" + _INDENT * (level + 1), "\n" + _INDENT * level + "]"
        sep = "," + inner
        return ["[" + inner + sep.join(texts[k : k + n]) + close for k in range(0, len(texts), n)]
    if not types <= _SCALARS:
        return None
    if types == {float}:
        texts = list(map(float.__repr__, values))
        if not _NON_FINITE.isdisjoint(texts):
            texts = ["null" if t in _NON_FINITE else t for t in texts]
        return texts
    if types == {str}:
        return list(map(encode_basestring, values))
    return list(map(_scalar, values))


def _records(rows, level: int, inner: str, out: list) -> bool:
    """A list of dicts with the same (str) keys and scalar values, written column by column;
    False (nothing written) for any other list."""
    first = rows[0]
    if type(first) is not dict or not first:
        return False
    keys = list(first)
    if not all(type(k) is str for k in keys) or not all(type(r) is dict and len(r) == len(keys) and list(r) == keys for r in rows):
        return False
    columns = []
    for key in keys:
        texts = _column([r[key] for r in rows], level + 1)
        if texts is None:
            return False
        columns.append(texts)
    field = "\n" + _INDENT * (level + 1)
    template = "{" + ",".join(field + encode_basestring(k).replace("%", "%%") + ": %s" for k in keys) + inner + "}"
    out.append("[" + inner)
    out.append(("," + inner).join([template % t for t in zip(*columns)]))
    out.append("\n" + _INDENT * (level - 1) + "]")
    return True


def plain_records(rows) -> list | None:
    """``jsonable(rows)`` of a list of at least :data:`COLUMNS_FROM` dicts with the same str
    keys and values that are already JSON's (str, int, bool, None, finite floats, or lists of
    finite floats of one length per key): new dicts of the same items (such lists copied),
    without a call per value; None for any other list."""
    if len(rows) < COLUMNS_FROM:
        return None
    first = rows[0]
    if type(first) is not dict or not first:
        return None
    keys = list(first)
    if not all(type(k) is str for k in keys) or not all(type(r) is dict and len(r) == len(keys) and list(r) == keys for r in rows):
        return None
    lists = []  # the keys of columns of lists of floats (copied: jsonable's lists are new ones)
    for key in keys:
        values = [r[key] for r in rows]
        types = set(map(type, values))
        if types == {list}:
            flat = _float_rows(values)
            if flat is None or not all(map(math.isfinite, flat)):
                return None
            lists.append(key)
            continue
        if not types <= _SCALARS:
            return None
        if float in types and not all(map(math.isfinite, values if types == {float} else (v for v in values if type(v) is float))):
            return None
    if not lists:
        return [dict(r) for r in rows]
    return [{k: (list(v) if k in lists else v) for k, v in r.items()} for r in rows]
