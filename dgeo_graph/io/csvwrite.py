"""CSV files written fast: the bytes of Python's csv writer (QUOTE_MINIMAL, '\\n' line
ends) with ``repr`` or ``f"{v:.Nf}"`` numbers, formatted many rows at a time.

Numbers with a fixed count of decimals are written from the integers round(|v| * 10**d):
numpy puts their digits, two at a time, into a byte matrix (one row per number) and
pyarrow trims it to text. The shortest ``repr`` comes from pyarrow's float-to-text cast,
fixed up where ``repr`` differs. Cells are joined into lines by pyarrow, two chunks at a
time in two threads.
"""

from __future__ import annotations

import csv
import io
from collections import deque
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

try:
    import pyarrow as pa
    import pyarrow.compute as pc
except ImportError:  # pragma: no cover
    pa = pc = None

#: rows formatted and written at once
WRITE_CHUNK_ROWS = 1 << 16

_POW10 = 10 ** np.arange(19, dtype=np.int64)
#: "00", "01", ... "99" as two-byte units
_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint16)


class TextColumn(Sequence):
    """Text cells held as a pyarrow string array, as a sequence of ``str`` (made when
    asked for; the writer takes the array itself)."""

    def __init__(self, column):
        self.column = column

    def __len__(self) -> int:
        return len(self.column)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return TextColumn(self.column[k])
        return self.column[k].as_py()


def _replace_where(strings, mask: np.ndarray, values: np.ndarray, fmt):
    """``strings`` with the elements at ``mask`` formatted by Python's ``fmt``."""
    if not mask.any():
        return strings
    return pc.replace_with_mask(strings, pa.array(mask), pa.array([fmt(v) for v in values[mask].tolist()], pa.string()))


def _digits(x: np.ndarray, width: int) -> np.ndarray:
    """(n, width) bytes: the decimal digits of x >= 0 (int64, below 10**width), leading zeros."""
    pairs = (width + 1) // 2
    out = np.empty((len(x), pairs), np.uint16)
    for j in range(pairs):
        y = x // 100
        out[:, pairs - 1 - j] = _PAIRS[x - 100 * y]
        x = y
    return out.view(np.uint8)[:, 2 * pairs - width :]


def _decimal_rows(q: np.ndarray, decimals: int, negative: np.ndarray, suffix: bytes = b""):
    """Text (a pyarrow string array) of the numbers q * 10**-decimals, q >= 0 (int64):
    '-' where ``negative``, the integer part (no leading zero but the units'), '.', the
    ``decimals`` (>= 1) digits of the fraction, ``suffix``. Each number is a row of a byte
    matrix, NUL bytes before its text."""
    n = len(q)
    ip, fp = np.divmod(q, _POW10[decimals])
    int_w = len(str(int(ip.max()))) if n else 1
    point = 1 + int_w
    m = np.empty((n, point + 1 + decimals + len(suffix)), np.uint8)
    m[:, 0] = 0
    m[:, 1:point] = _digits(ip, int_w)
    places = np.ones(n, np.int64)  # digits of the integer part
    for k in range(1, int_w):  # no leading zeros
        shown = ip >= _POW10[k]
        m[:, point - 1 - k] *= shown
        places += shown
    m[:, point] = ord(".")
    m[:, point + 1 : point + 1 + decimals] = _digits(fp, decimals)
    if suffix:
        m[:, point + 1 + decimals :] = np.frombuffer(suffix, np.uint8)
    rows = np.flatnonzero(negative)
    if rows.size:
        m[rows, point - 1 - places[rows]] = ord("-")
    text = pa.FixedSizeBinaryArray.from_buffers(pa.binary(m.shape[1]), n, [None, pa.py_buffer(m)])
    return pc.ascii_ltrim(text.cast(pa.binary()).cast(pa.string()), "\x00")


def shortest_strings(values: np.ndarray):
    """``repr(float(v))`` of every value as a pyarrow string array (the text that reads
    back as exactly the same double). pyarrow writes the same shortest digits where both
    write them positionally (1e-4 <= |v| < 1e16, no exponent), only without the '.0' of a
    whole number; whole numbers come from integers (from Python where they are few), the
    rest (exponents, NaN) from Python. (Measured: faster than choosing the fewest decimals
    and writing their digits as :func:`fixed_strings` does.)"""
    values = np.ascontiguousarray(values, dtype=float)
    text = pc.cast(pa.array(values), pa.string())
    with np.errstate(invalid="ignore"):
        mag = np.abs(values)
        whole = (values == np.floor(values)) & (mag < 2.0**53) & ~((values == 0) & np.signbit(values))
        positional = (mag >= 1e-4) & (mag < 1e16) & ~whole
    has_e = pc.match_substring(text, "e").to_numpy(zero_copy_only=False)
    python = ~whole & ~(positional & ~has_e)
    if 16 * np.count_nonzero(whole) < len(values):  # a few: one pass of Python's text for them
        python |= whole
    elif whole.any():
        ints = pc.binary_join_element_wise(pc.cast(pa.array(np.where(whole, values, 0).astype(np.int64)), pa.string()), ".0", "")
        text = pc.if_else(pa.array(whole), ints, text)
    return _replace_where(text, python, values, lambda v: repr(float(v)))


def fixed_strings(values: np.ndarray, digits: int, suffix: str = ""):
    """``f"{v:.{digits}f}"`` of every value (``digits`` >= 1, then ``suffix``) as a pyarrow
    string array, from the integers round(|v| * 10**digits) (:func:`_decimal_rows`). The
    product p = |v| * 10**digits is rounded, but below 2**52 every k + 1/2 is a double, so
    that p lies on the same side of it as the exact product, or on it: those values (a
    tie, or the product's rounding made one), values beyond 2**52 units and values not
    finite go through Python."""
    values = np.ascontiguousarray(values, dtype=float)
    scale = 10.0**digits
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.abs(values) * scale
        q = np.rint(p)
        python = (p - np.floor(p) == 0.5) | ~(p < 2.0**52)
    q = np.where(python, 0, q).astype(np.int64)
    text = _decimal_rows(q, digits, np.signbit(values), suffix.encode())
    return _replace_where(text, python, values, lambda v: f"{v:.{digits}f}{suffix}")


def _may_need_quotes(arr) -> bool:
    """Whether a cell of the text ``arr`` may hold ',', '"', '\\r' or '\\n' (a look at its
    bytes; the regular expression runs only then)."""
    for chunk in arr.chunks if isinstance(arr, pa.ChunkedArray) else (arr,):
        offsets = np.frombuffer(chunk.buffers()[1], dtype=np.int32, count=len(chunk) + 1, offset=chunk.offset * 4)
        data = np.frombuffer(chunk.buffers()[2], dtype=np.uint8)[offsets[0] : offsets[-1]] if len(chunk) else np.empty(0, np.uint8)
        if np.any((data == 44) | (data == 34) | (data == 13) | (data == 10)):
            return True
    return False


def csv_cells(texts) -> object:
    """Text cells as Python's csv writer (QUOTE_MINIMAL, '"' doubled) writes them."""
    arr = pa.array(list(texts), pa.string()) if not isinstance(texts, (pa.Array, pa.ChunkedArray)) else texts
    if not _may_need_quotes(arr):
        return arr
    needs = pc.match_substring_regex(arr, '[,"\r\n]').to_numpy(zero_copy_only=False)
    if not needs.any():
        return arr

    def quoted(s):
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([s, "x"])
        return buf.getvalue()[:-3]

    out = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=object)
    out[needs] = [quoted(s) for s in out[needs].tolist()]
    return pa.array(out, pa.string())


def _lines(columns, ended: bool = False):
    """Rows of pyarrow string ``columns`` (already CSV cells) joined by ',' and ended by
    '\\n' (``ended``: the last column's cells end with it), as one bytes-like object."""
    lines = pc.binary_join_element_wise(*columns, ",")
    if not ended:
        lines = pc.binary_join_element_wise(lines, "", "\n")
    if isinstance(lines, pa.ChunkedArray):
        lines = lines.combine_chunks()
    offsets = np.frombuffer(lines.buffers()[1], dtype=np.int32, count=len(lines) + 1, offset=lines.offset * 4)
    return memoryview(lines.buffers()[2])[offsets[0] : offsets[-1]]


def _cells(column, start: int, stop: int, suffix: str = ""):
    kind, values = column[0], column[1]
    if kind == "text":
        return csv_cells(values.column.slice(start, stop - start) if isinstance(values, TextColumn) else list(values[start:stop]))
    if kind == "shortest":
        return shortest_strings(values[start:stop])
    return fixed_strings(values[start:stop], column[2], suffix)


def _python_cells(column) -> list:
    kind, values = column[0], column[1]
    if kind == "text":
        return list(values)
    if kind == "shortest":
        return [repr(float(v)) for v in np.asarray(values, float).tolist()]
    return [f"{v:.{column[2]}f}" for v in np.asarray(values, float).tolist()]


class CsvWriter:
    """Rows written to the binary file ``fh`` as they come (see :func:`write_csv`): the
    ``header`` first (None: none), then :meth:`write` of column chunks, formatted
    ``WRITE_CHUNK_ROWS`` rows at a time by two threads (pyarrow's kernels release the GIL),
    in order, with no more than two chunks waiting (the output is never in memory whole)."""

    def __init__(self, fh, header):
        self.fh = fh
        if header is not None:
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerow(header)
            fh.write(buf.getvalue().encode("utf-8"))
        self._pool = ThreadPoolExecutor(max_workers=2)
        self._pending = deque()

    def write(self, columns) -> None:
        n = len(columns[0][1]) if columns else 0
        if pa is None:  # pragma: no cover
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerows(zip(*(_python_cells(c) for c in columns)))
            self.fh.write(buf.getvalue().encode("utf-8"))
            return
        for start in range(0, n, WRITE_CHUNK_ROWS):
            self._pending.append(self._pool.submit(_chunk_lines, columns, start, min(n, start + WRITE_CHUNK_ROWS)))
            if len(self._pending) > 2:
                self.fh.write(self._pending.popleft().result())

    def close(self) -> None:
        try:
            while self._pending:
                self.fh.write(self._pending.popleft().result())
        finally:
            self._pool.shutdown(cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _chunk_lines(columns, start: int, stop: int):
    ended = columns[-1][0] == "fixed"  # (its cells take the line end)
    return _lines([_cells(c, start, stop, "\n" if ended and c is columns[-1] else "") for c in columns], ended)


def write_csv(fh, header, columns) -> None:
    """Write a CSV file to the binary file ``fh``: the ``header`` names, then the rows of
    ``columns``, each ``("text", strings)``, ``("shortest", floats)`` (``repr`` of each) or
    ``("fixed", floats, digits)`` (``f"{v:.{digits}f}"``), ``WRITE_CHUNK_ROWS`` rows at a
    time; ``header`` None: no header row. The bytes are those of Python's csv writer
    (QUOTE_MINIMAL, '\\n' line ends)."""
    with CsvWriter(fh, header) as writer:
        writer.write(columns)
