"""CSV tables: reading a user's CSV file into named columns with line numbers, and the
atomic writer every output goes through.

Tables are read by header names (case-insensitive, any column order, extra columns
ignored); the separator, quoting and comment rules are those of :func:`read_table` (the
README's section on files). Every problem with a user's file raises :class:`InputError`
whose one-line message names the file, the line and the column, and what was expected.
Outputs are written through a temporary file in the target folder and renamed: never
half-written.
"""

from __future__ import annotations

import csv
import math
import os
import re
import stat
import tempfile
from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import InputError


@dataclass(frozen=True)
class Table:
    """A CSV file read as text: header names (lower case) and rows with their line numbers."""

    path: str
    header: tuple
    rows: list  # list of (line_number, list_of_cells)

    def column(self, name: str) -> int:
        return self.header.index(name)


def read_table(path) -> Table:
    path = os.fspath(path)
    try:
        if os.path.exists(path) and not os.path.isdir(path) and not stat.S_ISREG(os.stat(path).st_mode):
            raise InputError(f"{path}: not a regular file (a device or pipe); expected a CSV file")
        with open(path, newline="", encoding="utf-8-sig") as fh:
            text = fh.read()
        numbered = _split_lines(path, text)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a CSV file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text (UTF-8) CSV file ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise InputError(f"{path}: not a readable CSV file ({exc})") from None
    if not numbered:
        raise InputError(f"{path}: empty file, expected a header line and data rows")
    _, header = numbered[0]
    header = tuple(h.strip().lower() for h in header)
    seen = {}
    for i, name in enumerate(header):
        if name and name in seen:
            raise InputError(f"{path}: line {numbered[0][0]}: column {shown(name)} appears twice in the header")
        seen[name] = i
    rows = numbered[1:]
    if not rows:
        raise InputError(f"{path}: no data rows after the header")
    n = len(header)
    for line, row in rows:  # a decimal comma or a stray separator would shift the columns
        if len(row) > n and any(c.strip() for c in row[n:]):
            raise InputError(
                f"{path}: line {line}: {len(row)} cells but the header names {n} columns "
                f"(a decimal comma, or a separator inside a value?)"
            )
    return Table(path=path, header=header, rows=rows)


_LINE_END = re.compile(r"\r\n|\r|\n")


def _split_lines(path: str, text: str) -> list:
    """(line number, cells) of every line that is neither blank nor a '#' comment. The
    separator is taken from the header line (the first such line): a comma if it has one,
    else a semicolon, else a tab, else runs of blanks or tabs (the ASCII exports of
    trajectory software). Quotes are honoured within a line ("photo 1" is one cell); a
    quote left open does not run on into the next lines (an InputError naming the line).
    Cells are kept as read (numbers parse with surrounding blanks; ids are stripped by
    id_column): stripping every cell here cost more than the whole chain."""
    # line ends \r\n, \r, \n only (str.splitlines also breaks at form feeds and U+2028 ...)
    keep = [(i + 1, ln) for i, ln in enumerate(_LINE_END.split(text)) if ln.strip() and not ln.lstrip().startswith("#")]
    first = keep[0][1] if keep else ""
    lines = [ln for _, ln in keep]
    # a sentinel line: a quote left open on the last line swallows it, so every open quote
    # shows as a missing row
    for delimiter in (",", ";", "\t"):
        if delimiter in first:
            rows = list(csv.reader(lines + [""], delimiter=delimiter))
            break
    else:  # blanks and tabs alike; a blank delimiter that skips the blanks after it
        rows = list(csv.reader([ln.replace("\t", " ") for ln in lines] + [""], delimiter=" ", skipinitialspace=True))
    if len(rows) != len(keep) + 1:  # a quoted cell ran on over a line end
        k = next((k for k, row in enumerate(rows) if any("\n" in c for c in row)), len(rows) - 1)
        raise InputError(
            f"{path}: line {keep[min(k, len(keep) - 1)][0]}: a quote (\") opened in a cell is not closed on that line "
            f"(cells may not span lines)"
        )
    return [(line, row) for (line, _), row in zip(keep, rows) if any(c.strip() for c in row)]


def shown(text, limit: int = 60) -> str:
    """repr of a cell for a message, cut to ``limit`` characters (a 5000-character cell must
    not make a 5000-character error line)."""
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 5] + "...'" + f" ({len(str(text))} characters)"


def require_columns(table: Table, names, what: str):
    """Raise InputError naming the missing columns of ``table`` (``what``: the expected set)."""
    missing = [n for n in names if n not in table.header]
    if missing:
        raise InputError(
            f"{table.path}: missing column{'s' if len(missing) > 1 else ''} {', '.join(repr(m) for m in missing)} "
            f"(expected {what}; found {', '.join(h for h in table.header if h) or 'none'})"
        )


def _cell(table: Table, line: int, row: list, name: str) -> str:
    i = table.column(name)
    text = row[i].strip() if i < len(row) else ""
    if text == "":
        raise InputError(f"{table.path}: line {line}: column {name!r} is empty")
    return text


def number_column(table: Table, name: str) -> np.ndarray:
    """Column ``name`` as finite floats; an empty, non-numeric or non-finite cell is an
    InputError naming its line."""
    i = table.column(name)
    try:  # fast path: numpy parses the whole column; any problem -> the cell-by-cell check below
        values = np.array([row[i] for _, row in table.rows], dtype=float)
        if np.all(np.isfinite(values)):
            return values
    except (ValueError, IndexError):
        pass
    out = np.empty(len(table.rows))
    for k, (line, row) in enumerate(table.rows):
        text = _cell(table, line, row, name)
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"{table.path}: line {line}: column {name!r}: {shown(text)} is not a number") from None
        if not math.isfinite(value):
            raise InputError(f"{table.path}: line {line}: column {name!r}: {shown(text)} is not a finite number")
        out[k] = value
    return out


def id_column(table: Table, name: str = "id") -> tuple:
    """Column ``name`` as stripped, non-empty, unique text; else an InputError naming the line."""
    i = table.column(name)
    try:
        ids = tuple(row[i].strip() for _, row in table.rows)
        if len(set(ids)) == len(ids) and all(ids):
            return ids
    except IndexError:
        pass
    ids = []
    first = {}
    for line, row in table.rows:
        pid = _cell(table, line, row, name)
        if pid in first:
            raise InputError(f"{table.path}: line {line}: duplicate id {shown(pid)} (first on line {first[pid]})")
        first[pid] = line
        ids.append(pid)
    return tuple(ids)


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def apply_umask(path: str, folder: bool = False) -> None:
    """Give a temporary output (mkstemp/mkdtemp make them 0600/0700) the permissions a plain
    ``open``/``mkdir`` would have under the process's umask, before it is renamed."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if folder else 0o666) & ~mask)


def check_output_file(path: str) -> None:
    """An output is written beside its path and renamed onto it: refuse a path that exists
    and is not a regular file (a device such as /dev/null, a pipe, a socket), which the
    rename would replace -- as root, destroy -- instead of writing to."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(f"{path}: cannot use as an output file ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a device, pipe or socket)"
        raise InputError(f"{path}: is {kind}; expected an output file path")


def atomic_writer(path, mode: str = "w"):
    """Context manager: write to a temporary file beside ``path``; rename on success."""
    return _AtomicWriter(os.fspath(path), mode)


class _AtomicWriter:
    def __init__(self, path: str, mode: str):
        self.path = path
        self.mode = mode

    def __enter__(self):
        folder = os.path.dirname(os.path.abspath(self.path))
        if not os.path.isdir(folder):
            raise InputError(f"{self.path}: the output folder {folder} does not exist")
        check_output_file(self.path)
        fd, self.tmp = tempfile.mkstemp(prefix=".dgeo-", suffix=".tmp", dir=folder)
        apply_umask(self.tmp)
        self.fh = os.fdopen(fd, self.mode, newline="" if "b" not in self.mode else None)
        return self.fh

    def __exit__(self, exc_type, exc, tb):
        try:
            self.fh.close()
            if exc_type is None:
                try:
                    os.replace(self.tmp, self.path)
                except OSError as err:  # (exc is __exit__'s argument)
                    raise InputError(f"{self.path}: cannot write the output file ({err.strerror or err})") from None
        finally:
            if os.path.exists(self.tmp):  # an error, or the rename itself failed
                os.unlink(self.tmp)
        return False


def format_float(value: float) -> str:
    """Shortest text that reads back as exactly the same double."""
    return repr(float(value))




_MOVED_TO_FILES = ("read_ins_csv", "read_photo_csv", "write_eo_csv", "position_crs_from_user")


def __getattr__(name):
    """The INS/photo/EO file functions live in :mod:`dgeo_graph.io.files`; this keeps
    ``from dgeo_graph.io.tables import read_ins_csv`` working for code written before the
    split (a lazy import: files imports this module)."""
    if name in _MOVED_TO_FILES:
        from dgeo_graph.io import files

        return getattr(files, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
