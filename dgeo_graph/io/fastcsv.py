"""Big CSV tables fast: reading with pyarrow's multi-threaded C++ CSV reader (the writer:
:mod:`dgeo_graph.io.csvwrite`).

pyarrow rather than numpy's ``loadtxt``: on 1 M INS rows pyarrow read the ids as text
and the seven numbers as float64 in 0.24 s on two cores, where ``loadtxt`` took 0.52 s for
the numbers alone and 0.38 s more for the ids (one dtype per call, one thread, and no row
of a bad cell).

The reader serves only *plain* files and declines (returns None) everything else, which
:mod:`dgeo_graph.io.tables` then reads with its exact line-by-line reader: so every
message stays that reader's. Plain: UTF-8, a comma, semicolon or tab separator, no quote
in the data rows, and every line after the header a data row of as many cells as the
header (no blank lines, no short rows). A column pyarrow cannot read as numbers is read
again as text (its bad cell then found by :func:`first_refused`). Comment lines and blank
rows are found afterwards (:func:`comment_rows`; the tables re-check a row by the exact
rules). A row with more cells than the header is located by a second, single-threaded
read: its message comes without reading the file line by line.
"""

from __future__ import annotations

import csv
import io
import itertools
import os
import re

import numpy as np

from dgeo_graph.io import limits
from dgeo_graph.io.csvwrite import CsvWriter, write_csv  # noqa: F401 (the writer, where its users have found it)

try:  # an optional speed-up: without pyarrow every table takes the exact reader
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pa_csv
except ImportError:  # pragma: no cover
    pa = pc = pa_csv = None

#: bytes read at once when scanning a file's line ends
_SCAN_BYTES = 1 << 24
#: bytes searched for the header line (comment lines before it included)
_HEAD_BYTES = 1 << 16
_BOM = b"\xef\xbb\xbf"
_LINE_END_BYTES = re.compile(rb"\r\n|\r|\n")


class PlainTable:
    """A plain file read by pyarrow: its columns (one per header cell, :meth:`column`:
    float64 where every cell is a number pyarrow reads, else text), ``first_line`` (the
    line of data row 0; data row k is on line ``first_line + k``), ``separator``;
    ``too_long``: (line, cell count, text) of the rows with more cells than the header, in
    file order (pyarrow skipped them)."""

    def __init__(self, path: str, offset: int, columns, first_line: int, separator: str, too_long: list, data=None, exact=None):
        self.path = path
        self.offset = offset
        self.data = data  # a chunk's bytes (csvchunks): its cells are read again from these, not from the file
        self.exact = exact  # a chunk's (line, cells) rows by the exact reader, on demand, or None
        self.columns = columns  # pyarrow Table, columns named c0, c1, ...
        self.names = list(columns.schema.names)
        self.text = [columns.schema.field(c).type == pa.string() for c in self.names]
        self.num_rows = columns.num_rows
        self.first_line = first_line
        self.separator = separator
        self.too_long = too_long
        self._numbers = {}

    def is_text(self, i: int) -> bool:
        return self.text[i]

    def column(self, i: int):
        return self.columns.column(self.names[i])

    def numbers(self, i: int) -> np.ndarray:
        """Number column ``i`` as a float64 array; pyarrow's copy is let go (the array is
        kept for the next call)."""
        if i not in self._numbers:
            column = self.column(i)
            self._numbers[i] = column.to_numpy()
            if column.num_chunks > 1:  # (a copy was made: pyarrow's goes; one chunk is shared)
                self.columns = self.columns.drop_columns([self.names[i]])
        return self._numbers[i]

    def text_column(self, i: int):
        """Column ``i`` as the cells' text (read again when pyarrow read it as numbers)."""
        if self.is_text(i):
            return self.column(i)
        source = self.path if self.data is None else self.data
        return _read(source, self.offset, self.names, self.separator, {self.names[i]: pa.string()}, include=[self.names[i]]).column(0)

    def row_cells(self, k: int) -> list:
        """The cells of data row ``k``, from its line in the file (no quotes in a plain file)."""
        if self.data is not None:
            fh = io.TextIOWrapper(io.BytesIO(self.data), encoding="utf-8", newline=None)
        else:
            fh = open(self.path, encoding="utf-8", newline=None)
        with fh:
            fh.seek(self.offset)
            text = next(itertools.islice(fh, k, k + 1))
        return text.rstrip("\r\n").split(self.separator)


#: Python's whitespace (str.strip), for pyarrow's regular expressions (RE2's \s is ASCII)
_WHITESPACE = "[\\t\\n\\x0b\\x0c\\r\\x1c-\\x1f \\x{85}\\x{a0}\\x{1680}\\x{2000}-\\x{200a}\\x{2028}\\x{2029}\\x{202f}\\x{205f}\\x{3000}]"


def _may_hold_whitespace(column) -> bool:
    """Whether a byte of the column's text could belong to a whitespace character: one
    below '!' or a lead byte of the non-ASCII ones (0xC2: U+0085, U+00A0; 0xE1-0xE3); the
    regular expression runs only then (it costs 0.3 s on 1 M ids, this 10 ms)."""
    for chunk in column.chunks:
        offsets = np.frombuffer(chunk.buffers()[1], dtype=np.int32, count=len(chunk) + 1, offset=chunk.offset * 4)
        data = np.frombuffer(chunk.buffers()[2], dtype=np.uint8)[offsets[0] : offsets[-1]]
        if np.any((data <= 0x20) | (data == 0xC2) | ((data >= 0xE1) & (data <= 0xE3))):
            return True
    return False


def stripped_nonempty(column) -> bool:
    """Whether every cell of the text ``column`` is non-empty with no blank at either end
    (then its cells are the ids as read; whether they are unique the caller checks)."""
    if len(column) == 0 or pc.min(pc.utf8_length(column)).as_py() == 0:
        return False
    return not (_may_hold_whitespace(column) and pc.any(pc.match_substring_regex(column, f"^{_WHITESPACE}|{_WHITESPACE}$")).as_py())


def text_codes(column) -> tuple | None:
    """(codes (N,) int64, values (U,) object array of str) of a text column, ``values[codes]``
    its cells, each distinct text one str object: a row costs the 8 bytes of its code, not
    a string of its own. None unless every cell is non-empty, without blanks at either end
    and without a control character (the caller then checks each cell)."""
    if not stripped_nonempty(column) or limits.column_may_hold_control(column):
        return None
    # one array, one dictionary (a chunked column's dictionaries unified cost 8x the encoding)
    encoded = pc.dictionary_encode(column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column)
    codes = np.asarray(encoded.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    values = np.empty(len(encoded.dictionary), dtype=object)
    values[:] = encoded.dictionary.to_pylist()
    return codes, values


def unique_texts(values) -> tuple:
    """(names (U,) str, inverse (N,) intp): ``np.unique(np.asarray(values).astype(str),
    return_inverse=True)``, the same arrays, by a hash of the texts (pyarrow's dictionary
    encoding) and a sort of the distinct ones only (:func:`sorted_codes`). Written for speed:
    1 916 701 point ids of 582 941 points in 0.39 s against numpy's 1.31 s (its sort of every
    cell). Values that are not all text (numbers, None) go numpy's way."""
    arr = np.asarray(values)
    encoded = None
    if pa is not None:
        try:
            encoded = pc.dictionary_encode(pa.array(arr.ravel(), type=pa.string()))
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            encoded = None
        if encoded is not None and encoded.null_count:  # a None among them: numpy's text of it
            encoded = None
    if encoded is None:
        names, inverse = np.unique(arr.astype(str), return_inverse=True)
        return names, inverse.ravel()
    return sorted_codes(encoded.dictionary.to_pylist(), encoded.indices.to_numpy(zero_copy_only=False))


def sorted_codes(distinct, codes) -> tuple:
    """(names (U,) str, inverse (N,) intp) of the texts ``distinct[codes]`` whose distinct
    values are ``distinct`` (each text once, any order; ``codes`` (N,) ints into them): the
    arrays of :func:`unique_texts` of those texts, by a sort of the distinct ones only."""
    distinct = np.asarray(distinct, dtype=str)
    order = np.argsort(distinct, kind="stable")
    rank = np.empty(len(order), dtype=np.intp)
    rank[order] = np.arange(len(order))
    return distinct[order], rank[np.asarray(codes, dtype=np.intp)]


def _read(
    source, offset: int, names: list, separator: str, types: dict, threads: bool = True, handler=None, include=None, opener=None, skip_empty: bool = True
):
    """pyarrow's table of the file ``source`` (a path, opened by ``opener``: default
    pyarrow.OSFile) from byte ``offset`` on, or of bytes."""
    with (opener or pa.OSFile)(source) if isinstance(source, str) else pa.BufferReader(source) as fh:
        fh.seek(offset)
        return pa_csv.read_csv(
            fh,
            read_options=pa_csv.ReadOptions(column_names=names, use_threads=threads),
            parse_options=pa_csv.ParseOptions(
                delimiter=separator, quote_char=False, newlines_in_values=False, ignore_empty_lines=skip_empty, invalid_row_handler=handler
            ),
            convert_options=pa_csv.ConvertOptions(column_types=types, null_values=[], strings_can_be_null=False, include_columns=include),
            memory_pool=pa.system_memory_pool(),  # freed columns go back to malloc, for numpy to reuse
        )


_CONVERSION_COLUMN = re.compile(r"In CSV column #(\d+): CSV conversion error")


def refused_column(exc, n: int):
    """The column (index below ``n``) of a cell pyarrow could not convert, from its error
    ``exc``; None for any other error (a row of another cell count, say)."""
    m = _CONVERSION_COLUMN.search(str(exc))
    return int(m.group(1)) if m is not None and int(m.group(1)) < n else None


def column_types(names: list, header) -> dict:
    """pyarrow's column types for a table of ``header``: the ids (``id``, ``<name>_id``) as
    text, every other column as float64 (numbers where pyarrow reads every cell of a column:
    half the memory of text and no conversion after; a column it refuses is read again as
    text). An id column read as numbers would be read again as text: twice the work."""
    return {c: (pa.string() if h.strip().lower() == "id" or h.strip().lower().endswith("_id") else pa.float64()) for c, h in zip(names, header)}


def available() -> bool:
    return pa is not None


def header_of(path: str, split_lines):
    """(header line number, header cells, byte offset after the header line, separator)
    of ``path``, or None when the header is not within the first 64 KiB, the file is not
    UTF-8 there, or the separator is blanks. ``split_lines``: the exact splitter of
    :mod:`dgeo_graph.io.tables` (its rules decide which line is the header)."""
    with open(path, "rb") as fh:
        head = fh.read(_HEAD_BYTES)
    start = len(_BOM) if head.startswith(_BOM) else 0
    pos, line = start, 0
    for m in _LINE_END_BYTES.finditer(head, start):
        line += 1
        text = head[pos : m.start()]
        end, pos = pos, m.end()
        if text.strip() and not text.lstrip().startswith(b"#"):
            try:
                numbered = split_lines(path, head[start : m.end()].decode("utf-8"))
            except (UnicodeDecodeError, ValueError, csv.Error):  # (InputError is a ValueError)
                return None
            if len(numbered) != 1 or numbered[0][0] != line:
                return None
            separator = next((s for s in (",", ";", "\t") if s in head[end : m.start()].decode("utf-8")), None)
            if separator is None:
                return None
            return line, numbered[0][1], pos, separator
    return None


def _scan(path: str, offset: int) -> tuple | None:
    """(lines after ``offset``, a '#' among them) counting trailing line ends once; None if
    a quote is among them. A line longer than :data:`~dgeo_graph.io.limits.MAX_ROW_BYTES`
    is an InputError (:class:`~dgeo_graph.io.limits.LineLengths`)."""
    size = os.path.getsize(path)
    lines, has_hash, last, prev_cr = 0, False, b"", False
    lengths = limits.LineLengths(path, offset)
    with open(path, "rb") as fh:
        fh.seek(offset)
        while True:
            chunk = fh.read(_SCAN_BYTES)
            if not chunk:
                break
            lengths.feed(chunk)
            if b'"' in chunk:
                return None
            has_hash = has_hash or b"#" in chunk
            lines += chunk.count(b"\n") - (prev_cr and chunk[:1] == b"\n")
            if b"\r" in chunk:
                lines += chunk.count(b"\r") - chunk.count(b"\r\n")
            prev_cr = chunk[-1:] == b"\r"
            last = chunk[-4096:] if len(chunk) >= 4096 else last[-4096:] + chunk
    if size <= offset:
        return 0, False
    tail = last.rstrip(b"\r\n")
    if not tail:  # nothing but line ends after the header
        return 0, has_hash
    # line ends after the last cell do not end data rows
    trailing = last[len(tail) :]
    lines -= trailing.count(b"\n") + trailing.count(b"\r") - trailing.count(b"\r\n")
    return lines + 1, has_hash


def read_plain(path: str, split_lines, opener=None) -> tuple | None:
    """(header line, header cells, PlainTable) of a plain file, else None (module docstring);
    ``opener(path)``: the file pyarrow reads the rows from (default pyarrow.OSFile)."""
    if pa is None:
        return None
    found = header_of(path, split_lines)
    if found is None:
        return None
    line, header, offset, separator = found
    n = len(header)
    scanned = _scan(path, offset)
    if scanned is None or n < 2 or scanned[0] == 0:
        return None
    lines, has_hash = scanned
    names = [f"c{i}" for i in range(n)]
    # a column pyarrow refuses is read as text (a column of names, or the column of a bad
    # cell, which tables then finds), the others stay numbers
    types = column_types(names, header)
    invalid = []
    columns = None
    for _ in range(4):
        try:
            columns = _read(path, offset, names, separator, types, opener=opener)
            break
        except pa.ArrowInvalid as exc:
            i = refused_column(exc, n)
            if i is None:
                break  # a row of another cell count (or worse)
            types[names[i]] = pa.string()
    if columns is None:
        types = {c: pa.string() for c in names}
        try:  # rows of another cell count: which, and on which lines (the row numbers need one thread)
            columns = _read(path, offset, names, separator, types, threads=False, handler=lambda row: (invalid.append(row), "skip")[1])
        except pa.ArrowInvalid:
            return None
    if columns.num_rows + len(invalid) != lines:  # blank lines were skipped: rows are not lines
        return None
    too_long = []
    for row in invalid:  # (number counts the lines after the header)
        if row.actual_columns < n or row.number is None:
            return None  # a short row (legal), a blank or comment line: the exact reader
        too_long.append((line + row.number, row.actual_columns, row.text))
    table = PlainTable(path, offset, columns, line + 1, separator, too_long)
    if has_hash and comment_rows(table):
        return None
    return line, header, table


def comment_rows(table: PlainTable) -> bool:
    """Whether a row of ``table`` is a comment line by the exact rules: its line (the cells
    joined by the separator: a plain file has no quotes) starts with '#' after blanks. A
    number column's cells are never blank and never hold '#'."""
    text = [i for i in range(len(table.names)) if table.is_text(i)]
    mask = None
    for i in text:
        m = pc.match_substring(table.column(i), "#")
        mask = m if mask is None else pc.or_(mask, m)
    rows = np.flatnonzero(mask.to_numpy(zero_copy_only=False)) if mask is not None else np.empty(0, int)
    if not rows.size:
        return False
    picked = table.columns.take(pa.array(rows))
    cells = [picked.column(c).to_pylist() if t else None for c, t in zip(table.names, table.text)]
    for r in range(len(rows)):
        for col in cells:
            if col is None:
                break  # a number first: no comment
            if table.separator == "\t" and not col[r].strip():
                continue  # blanks and tabs before the first cell
            if col[r].lstrip().startswith("#"):
                return True
            break
    return False


def to_floats(column) -> np.ndarray | None:
    """A string column as float64, or None when pyarrow refuses a cell (the caller then
    finds it with :func:`first_refused`). Cells with blanks around them are trimmed first."""
    try:
        return pc.cast(column, pa.float64()).to_numpy()
    except pa.ArrowInvalid:
        pass
    try:
        return pc.cast(pc.utf8_trim_whitespace(column), pa.float64()).to_numpy()
    except pa.ArrowInvalid:
        return None


def first_refused(column) -> int:
    """Index of the first cell pyarrow cannot read as a number (trimmed); bisection, each
    step converting the half that holds it (about two conversions of the column in all)."""
    column = pc.utf8_trim_whitespace(column)
    lo, hi = 0, len(column)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            pc.cast(column.slice(lo, mid - lo), pa.float64())
            lo = mid
        except pa.ArrowInvalid:
            hi = mid
    return lo
