"""The fast CSV paths (pyarrow reading, vectorised writing) against the exact ones: the same
cells, the same line numbers, the same messages, the same bytes."""

import csv
import io
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.errors import InputError
from dgeo_graph.georef.eo import exterior_orientation
from dgeo_graph.io import fastcsv, tables
from dgeo_graph.io.files import read_ins_csv, read_photo_csv, write_eo_csv
from dgeo_graph.units import from_rad

pytestmark = pytest.mark.skipif(not fastcsv.available(), reason="pyarrow is not installed")

HEADER = "id,time,easting,northing,height,roll,pitch,heading"
CRS = "EPSG:25832"


def rows(n, start=1):
    return [f"{k},{400000 + k * 0.5},{500000 + k * 1.25},{5500000 + k * 0.75},{1000 + k % 7},0.{k % 9},-0.{k % 5},{k % 360}.5" for k in range(start, start + n)]


def message(path, exact: bool, monkeypatch, reader=None):
    """The InputError message of reading ``path`` (None if it reads), with the fast reader
    or with the exact one only."""
    reader = reader or (lambda p: read_ins_csv(p, CRS, "deg"))
    with monkeypatch.context() as m:
        if exact:
            m.setattr(fastcsv, "read_plain", lambda *a: None)
        try:
            reader(path)
        except InputError as exc:
            return str(exc)
    return None


def write(tmp_path, lines, name="ins.csv", end="\n"):
    path = tmp_path / name
    path.write_bytes(end.join(lines).encode() + end.encode())
    return path


def test_a_plain_file_is_read_by_pyarrow_with_the_exact_readers_cells(tmp_path, monkeypatch):
    path = write(tmp_path, [HEADER] + rows(50), end="\r\n")
    table = tables.read_table(path)
    assert table._plain is not None
    with monkeypatch.context() as m:
        m.setattr(fastcsv, "read_plain", lambda *a: None)
        exact = tables.read_table(path)
    assert exact._plain is None
    assert table.header == exact.header and len(table) == len(exact) == 50
    assert [(line, list(cells)) for line, cells in table.rows] == [(line, list(cells)) for line, cells in exact.rows]
    assert [line for line, _ in table.rows] == [line for line, _ in exact.rows] and table.rows[-1][0] == exact.rows[-1][0]
    np.testing.assert_array_equal(table.lines, exact.lines)
    for name in ("time", "easting", "roll"):
        np.testing.assert_array_equal(tables.number_column(table, name), tables.number_column(exact, name))
    assert tables.id_column(table) == tables.id_column(exact)


# each case: (description, the lines after the header) -- the messages of both readers must agree
BAD = {
    "bad cell on the last line": rows(199) + ["200,1,2,3,4,5,6,x7"],
    "empty cell": rows(20) + ["21,1,2,3,4,5,,7"] + rows(5, 22),
    "NaN before a bad cell": rows(3) + ["4,1,2,3,4,nan,6,7", "5,1,2,3,4,y,6,7"],
    "bad cell before a NaN": rows(3) + ["4,1,2,3,4,y,6,7", "5,1,2,3,4,nan,6,7"],
    "infinite height": rows(3) + ["4,1,2,3,inf,5,6,7"],
    "duplicate id": rows(30) + ["7,1,2,3,4,5,6,7"],
    "decimal comma on the last line": rows(40) + ["41,1,2,3,4,5,6,7,5"],
    "trailing empty cells are fine": rows(5) + ["6,1,2,3,4,5,6,7,,"],
    "a short row": rows(5) + ["6,1,2,3,4,5,6"],
    "a short row then a bad cell": rows(5) + ["6,1,2,3,4,5"] + ["7,1,2,3,4,5,6,z"],
    "a row of blank cells": rows(5) + [" , , ,,,,,"] + rows(5, 6),
    "comment lines and blank lines": ["# flight 7"] + rows(5) + ["", "  # gap"] + rows(5, 6) + ["8,1,2,3,4,5,6,q"],
    "a comment with as many cells": rows(5) + ["# a,b,c,d,e,f,g,h"] + rows(5, 6),
    "blanks around cells": [" 1 , 1 , 2 , 3 , 4 , 5 , 6 , 7 ", " 2 , 1 , 2 , 3 , 4 , 5 , 6 , w "],
    "underscores Python reads": rows(5) + ["6,1_0,2,3,4,5,6,7"],
    "a quote left open": rows(5) + ['6,1,"2,3,4,5,6,7'] + rows(3, 7),
    "a quoted cell": rows(5) + ['"6",1,2,3,4,5,6,7', '"7"",1,2,3,4,5,6,7'],
    "no data rows": [],
    "trailing blank lines": rows(5) + ["", "", ""],
    "an angle beyond a turn": rows(5) + ["6,1,2,3,4,5,6,700"],
    "a height no one flies": rows(5) + ["6,1,500000,5500000,1e7,5,6,7"],
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_both_readers_give_the_same_message(tmp_path, monkeypatch, case):
    path = write(tmp_path, [HEADER] + BAD[case])
    fast, exact = message(path, False, monkeypatch), message(path, True, monkeypatch)
    assert fast == exact, (fast, exact)


@pytest.mark.parametrize("sep", [";", "\t"])
def test_semicolons_and_tabs(tmp_path, monkeypatch, sep):
    lines = [ln.replace(",", sep) for ln in [HEADER] + rows(10) + ["11,1,2,3,4,5,6,x"]]
    path = write(tmp_path, lines)
    assert message(path, False, monkeypatch) == message(path, True, monkeypatch)
    assert "line 12: column 'heading': 'x' is not a number" in message(path, False, monkeypatch)


def test_a_bad_cell_on_the_last_line_is_found_without_reading_line_by_line(tmp_path, monkeypatch):
    """The message of a bad cell on the last line of a big file comes from the fast reader:
    the exact reader is not run."""
    path = write(tmp_path, [HEADER] + rows(100_000) + ["100001,1,2,3,4,5,6,x"])

    def refuse(*args):
        raise AssertionError("the exact reader read the whole file")

    monkeypatch.setattr(tables, "_exact_table", refuse)
    with pytest.raises(InputError, match=r"line 100002: column 'heading': 'x' is not a number"):
        read_ins_csv(path, CRS, "deg")
    write(tmp_path, [HEADER] + rows(100_000) + ["100001,1,2,3,4,5,6,7,8"])
    with pytest.raises(InputError, match=r"line 100002: 9 cells but the header names 8 columns"):
        read_ins_csv(path, CRS, "deg")


@pytest.mark.parametrize("last", [False, True])
def test_a_quoted_cell_spanning_two_lines_is_named_where_it_opened(tmp_path, last):
    """Defect 6: the cell opened on line 4 (or on the last line) is reported there, not at
    the file's last line."""
    body = rows(6)
    k = len(body) - 1 if last else 2
    body[k] = body[k].replace(",", ',"', 1)
    if not last:
        body[k + 1] = body[k + 1].replace(",", '",', 1)  # closed on the next line
    path = write(tmp_path, [HEADER] + body)
    with pytest.raises(InputError, match=rf"line {k + 2}: a quote \(\"\) opened in a cell is not closed on that line"):
        read_ins_csv(path, CRS, "deg")


def test_a_quote_left_open_in_a_big_file_is_named_where_it_opened(tmp_path):
    """The cell left open runs on past the csv module's 128 KiB field limit: still the line
    where it opened, not 'not a readable CSV file'."""
    body = rows(20_000)
    body[10] = body[10].replace(",", ',"', 1)
    path = write(tmp_path, [HEADER] + body)
    with pytest.raises(InputError, match=r"line 12: a quote \(\"\) opened in a cell is not closed on that line"):
        read_ins_csv(path, CRS, "deg")


def reference_eo_csv(eo, angle_unit):
    """The EO writer as it was: Python's csv writer, repr of positions, fixed angles."""
    angles = from_rad(eo.angles, angle_unit)
    digits = 12 if angle_unit == "rad" else 10
    columns = [list(eo.ids)]
    columns += [[repr(float(v)) for v in col.tolist()] for col in np.asarray(eo.ins.positions, float).T]
    columns += [[f"{v:.{digits}f}" for v in col.tolist()] for col in angles.T]
    buf = io.StringIO()
    buf.write(
        f"# angles {', '.join(eo.convention.angle_names)} [{angle_unit}] ({eo.convention.name.upper()}, {eo.frame_name} frame); "
        f"positions {', '.join(eo.ins.position_crs.position_columns)} as read ({eo.ins.position_crs.name})\n"
    )
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("id", *eo.ins.position_crs.position_columns, *eo.convention.angle_names))
    w.writerows(zip(*columns))
    return buf.getvalue().encode()


@pytest.mark.parametrize("name,crs", [("paper/table4_ins.csv", "EPSG:31466"), ("lab_demo/INS.csv", "EPSG:31466")])
@pytest.mark.parametrize("unit", ["gon", "deg", "rad"])
def test_eo_files_of_the_shipped_data_are_the_same_bytes_and_read_back(tmp_path, name, crs, unit):
    ins = read_ins_csv(DATA_DIR / name, crs, "deg")
    eo = exterior_orientation(ins, "bluh", misalignment=np.array([0.003, -0.002, 0.001]))
    out = tmp_path / "EO.csv"
    write_eo_csv(out, eo, unit)
    assert out.read_bytes() == reference_eo_csv(eo, unit)
    back = read_photo_csv(out, unit)
    assert back.ids == eo.ids
    np.testing.assert_allclose(np.stack([back.phi, back.omega, back.kappa], -1), eo.angles, atol=1e-10 * np.pi)


def test_eo_bytes_for_awkward_ids_and_values(tmp_path):
    """Ids that need quotes, whole, tiny, huge and negative-zero values: byte for byte."""
    n = 200_003  # several chunks and a short last one
    rng = np.random.default_rng(7)
    ids = [f"p{k}" for k in range(n)]
    ids[:5] = ["a,b", 'say "x"', "ü", " pad ", "semi;colon"]
    scale = 10.0 ** rng.integers(0, 5, n)
    e = np.rint(rng.uniform(4e5, 6e5, n) * scale) / scale
    e[:8] = [0.0, -0.0, 1e-5, 123456789012345.6, 1e16, 5e-324, 2.0**53, 500000.0]
    positions = np.stack([e, np.round(rng.uniform(5e6, 6e6, n), 3), rng.normal(1000, 50, n)], -1)
    angles = rng.uniform(-np.pi, np.pi, (n, 3))
    angles[:4, 0] = [0.0, -0.0, -1e-14, np.pi / 2048]
    out = io.BytesIO()
    columns = [("text", ids)] + [("shortest", positions[:, j]) for j in range(3)] + [("fixed", angles[:, j], 10) for j in range(3)]
    fastcsv.write_csv(out, ("id", "easting", "northing", "height", "phi", "omega", "kappa"), columns)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("id", "easting", "northing", "height", "phi", "omega", "kappa"))
    w.writerows(
        zip(ids, *([repr(float(v)) for v in positions[:, j].tolist()] for j in range(3)), *([f"{v:.10f}" for v in angles[:, j].tolist()] for j in range(3)))
    )
    assert out.getvalue() == buf.getvalue().encode()


# -- the chunked conversion -------------------------------------------------------------

#: bytes per chunk in these tests (about 800 rows: the files have dozens of chunks)
CHUNK = 1 << 16


@pytest.fixture(scope="module")
def big_lines():
    rng = np.random.default_rng(3)
    n = 30_000
    e = np.round(480000 + rng.uniform(0, 40000, n), 3)
    north = np.round(5500000 + rng.uniform(0, 40000, n), 3)
    h = np.round(1000 + rng.normal(0, 20, n), 3)
    r, p, hd = np.round(rng.normal(0, 1.5, (2, n)), 6).tolist() + [np.round(rng.uniform(0, 360, n), 6).tolist()]
    return [HEADER] + [
        f"{k + 1},{400000 + 0.5 * k},{a},{b},{c},{x},{y},{z}" for k, (a, b, c, x, y, z) in enumerate(zip(e.tolist(), north.tolist(), h.tolist(), r, p, hd))
    ]


SETTINGS = [
    ("bluh", None, None, None, "exact", "gon"),
    ("patb", "grid", None, (0.003, -0.002, 0.001), "first-order", "deg"),
    ("bluh", "tangent", (500000.0, 5520000.0, 1000.0), (0.003, -0.002, 0.001), "exact", "rad"),
    ("ypr", None, None, None, "exact", "deg"),
]


@pytest.mark.parametrize("passes", [1, 2])
@pytest.mark.parametrize("setting", SETTINGS, ids=[s[0] + "-" + str(s[1]) for s in SETTINGS])
def test_the_chunked_conversion_writes_the_same_bytes(tmp_path, big_lines, setting, passes, monkeypatch):
    from dgeo_graph.io import stream

    if passes == 2:
        monkeypatch.setattr(stream, "ONE_PASS_BYTES", 0)
    system, frame, origin, e, model, unit = setting
    path = write(tmp_path, big_lines, "big.csv")
    whole, chunked = tmp_path / "whole.csv", tmp_path / "chunked.csv"
    ins = read_ins_csv(path, CRS, "deg")
    write_eo_csv(whole, exterior_orientation(ins, system, frame, origin, e, model), unit)
    monkeypatch.setattr(stream, "read_ins_csv", lambda *a: pytest.fail("the chunked conversion read the whole file"))
    assert stream.convert_ins_csv(path, CRS, "deg", system, frame, origin, e, model, chunked, unit, chunk_bytes=CHUNK) == len(ins)
    assert chunked.read_bytes() == whole.read_bytes()


def _cell(line: str, j: int, text: str) -> str:
    return ",".join(c if i != j else text for i, c in enumerate(line.split(",")))


def _at(k: int, *new):
    """The lines with line k replaced by ``new`` (each a function of the old line)."""
    return lambda ls: ls[:k] + [f(ls[k]) for f in new] + ls[k + 1 :]


#: problems in one row (or rows the exact reader reads) of a later chunk: the chunk that
#: holds them reports them, or reads them exactly, without reading the whole file
CHUNKED_LOCAL = {
    "a bad cell in a later chunk": _at(22_000, lambda ln: _cell(ln, 7, "x")),
    "a bad cell on the last line": lambda ls: ls[:-1] + [_cell(ls[-1], 7, "x")],
    "a blank line": _at(17_000, lambda ln: "", lambda ln: ln),
    "a comment line": _at(17_000, lambda ln: "# turn", lambda ln: ln),
    "a height beyond 100 km": _at(20_000, lambda ln: _cell(ln, 4, "1e7")),
    "an angle beyond a turn": _at(20_000, lambda ln: _cell(ln, 7, "700")),
    "an empty cell": _at(20_000, lambda ln: _cell(ln, 5, "")),
    "a row of too many cells": _at(20_000, lambda ln: ln + ",5"),
    "a short row": _at(20_000, lambda ln: ln.rsplit(",", 1)[0]),
    "quoted cells": _at(20_000, lambda ln: _cell(ln, 0, '"' + ln.split(",")[0] + '"')),
    "a quote left open": _at(20_000, lambda ln: _cell(ln, 2, '"1.5')),
    "a quoted cell spanning two lines": lambda ls: ls[:20_000] + [_cell(ls[20_000], 2, '"1.5'), _cell(ls[20_001], 2, '2"')] + ls[20_002:],
    "a row of blank cells": _at(20_000, lambda ln: " , , ,,,,,", lambda ln: ln),
    "trailing blank lines": lambda ls: ls + ["", "", ""],
    "blanks around a number": _at(20_000, lambda ln: _cell(ln, 6, " 0.5 ")),
}
#: problems whose message needs the whole file (it is read for them)
CHUNKED_WHOLE = {
    "a duplicate id across chunks": _at(25_000, lambda ln: "6," + ln.split(",", 1)[1]),
    "an id with blanks equal to another": _at(25_000, lambda ln: " 7 ," + ln.split(",", 1)[1]),
    "positions outside the CRS's area": _at(25_000, lambda ln: _cell(ln, 2, "5500000.0")),
}


def _messages(path, out, **convert):
    """(message of the whole-file path or None, writing ``out.whole.csv``; message of the
    chunked conversion or None, writing ``out``)."""
    from dgeo_graph.io import stream

    whole = out.with_suffix(".whole.csv")
    found = []
    for run in (
        lambda: write_eo_csv(whole, exterior_orientation(read_ins_csv(path, CRS, "deg"), "bluh"), "gon"),
        lambda: stream.convert_ins_csv(path, CRS, "deg", "bluh", None, None, None, "exact", out, "gon", chunk_bytes=CHUNK),
    ):
        try:
            run()
            found.append(None)
        except InputError as exc:
            found.append(str(exc))
        if len(found) == 1 and convert.get("monkeypatch"):
            m = convert["monkeypatch"]
            m.setattr(stream, "read_ins_csv", lambda *a: pytest.fail("the chunked conversion read the whole file"))
            m.setattr(tables, "_exact_table", lambda *a: pytest.fail("the exact reader read the whole file"))
    return found


@pytest.mark.parametrize("case", sorted(CHUNKED_LOCAL))
def test_a_problem_in_a_row_is_reported_by_its_chunk(tmp_path, big_lines, case, monkeypatch):
    """The message (or the bytes) of the whole-file path, from the chunk that holds the row:
    neither the whole-file reader nor the exact reader of the whole file runs."""
    path = write(tmp_path, CHUNKED_LOCAL[case](big_lines))
    out = tmp_path / "EO.csv"
    expected, got = _messages(path, out, monkeypatch=monkeypatch)
    assert got == expected
    if expected is None:
        assert out.read_bytes() == out.with_suffix(".whole.csv").read_bytes()
    assert out.exists() == (expected is None)


@pytest.mark.parametrize(
    "case,passes", [(c, 1) for c in sorted(CHUNKED_WHOLE)] + [(c, 2) for c in ("a bad cell in a later chunk", "a blank line", "a duplicate id across chunks")]
)
def test_the_chunked_conversion_gives_the_whole_files_message_and_no_file(tmp_path, big_lines, case, passes, monkeypatch):
    from dgeo_graph.io import stream

    if passes == 2:
        monkeypatch.setattr(stream, "ONE_PASS_BYTES", 0)
    path = write(tmp_path, {**CHUNKED_LOCAL, **CHUNKED_WHOLE}[case](big_lines))
    out = tmp_path / "EO.csv"
    expected, got = _messages(path, out)
    assert got == expected
    assert out.exists() == (expected is None)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".dgeo-")] == []


# -- the writer's numbers ----------------------------------------------------------------


@pytest.mark.parametrize("digits", [6, 10, 12])
def test_fixed_decimals_are_pythons_at_and_near_every_kind_of_tie(digits):
    """f"{v:.Nf}" from integers: the product |v| * 10**N is rounded, so values on a half
    unit and a few ulps either side of one, exact binary ties (2**-11 at 10 decimals),
    negative values that round to zero, and 2**52 units and beyond, are Python's text."""
    from dgeo_graph.io import csvwrite

    rng = np.random.default_rng(digits)
    halves = (rng.integers(0, 10**5, 2000) + 0.5) / 10.0**digits * rng.choice([-1, 1], 2000)
    near = np.concatenate([np.nextafter(halves, np.inf), np.nextafter(halves, -np.inf), halves])
    special = np.array([0.0, -0.0, 2.0**-11, -(2.0**-11), 0.125, 2.5, -1e-14, 1e-14, 4.5e15 / 10**digits, 2.0**53, 1e300, np.nan, np.inf, -np.inf])
    values = np.concatenate([near, special, rng.uniform(-400, 400, 5000), rng.normal(0, 1e-9, 1000), 10 ** rng.uniform(-3, 9, 2000)])
    assert csvwrite.fixed_strings(values, digits).to_pylist() == [f"{v:.{digits}f}" for v in values.tolist()]
    assert csvwrite.fixed_strings(values[:50], digits, "\n").to_pylist() == [f"{v:.{digits}f}\n" for v in values[:50].tolist()]


def test_shortest_numbers_are_pythons_repr():
    from dgeo_graph.io import csvwrite

    rng = np.random.default_rng(4)
    scale = 10.0 ** rng.integers(0, 8, 20_000)
    values = np.concatenate(
        [
            np.rint(rng.uniform(-4e5, 6e6, 20_000) * scale) / scale,
            rng.normal(0, 1, 5000),
            10 ** rng.uniform(-12, 18, 5000),
            [0.0, -0.0, 1e-4, 9.99e-5, 1e16, 2.0**53, np.nan, -np.inf],
        ]
    )
    assert csvwrite.shortest_strings(values).to_pylist() == [repr(v) for v in values.tolist()]


# -- the pix4d export ----------------------------------------------------------------------


def reference_pix4d(path, eo, orientation=None):
    """The pix4d writer as it was: a Python row loop through the csv module."""
    from dgeo_graph.io import exports

    crs = eo.ins.position_crs
    kind, conv, frame = exports._orientation_for(eo, orientation or "ypr")
    ang = exports._angles_deg(conv, exports.image_from_frame(eo, conv, frame))
    hv, labels = exports._axis_order(eo, np.asarray(eo.ins.positions, float))
    z = np.asarray(eo.ins.positions, float)[:, 2]
    digits = 12 if crs.kind == "geographic" else 6
    names = ("omega", "phi", "kappa") if kind == "opk" else ("yaw", "pitch", "roll")
    north = "grid north" if kind == "opk" else "true north"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(
            f"#imagename,{labels[0]},{labels[1]},z [m],{names[0]} [deg],{names[1]} [deg],{names[2]} [deg]; CRS {crs.crs.to_string()}; angles against {north}\n"
        )
        w = csv.writer(fh, lineterminator="\n")
        for pid, p, zz, a in zip(eo.ids, hv, z, ang):
            if kind == "opk":
                a = (a[1], a[0], a[2])
            w.writerow((pid, f"{p[0]:.{digits}f}", f"{p[1]:.{digits}f}", f"{zz:.6f}", *(f"{v:.10f}" for v in a)))


@pytest.mark.parametrize("crs,orientation", [(CRS, None), (CRS, "opk"), ("EPSG:4979", None)])
def test_the_pix4d_file_is_the_row_loops_bytes(tmp_path, monkeypatch, crs, orientation):
    """The columnar pix4d writer (several chunks of photos and of rows, ids that need
    quotes) writes the bytes of the row loop it replaced."""
    from dgeo_graph.io import csvwrite, exports

    monkeypatch.setattr(exports, "_EXPORT_ROWS", 700)
    monkeypatch.setattr(csvwrite, "WRITE_CHUNK_ROWS", 300)
    rng = np.random.default_rng(11)
    n = 2500
    if crs == CRS:
        header, p1, p2 = HEADER, np.round(480000 + rng.uniform(0, 40000, n), 3), np.round(5500000 + rng.uniform(0, 40000, n), 3)
    else:
        header, p1, p2 = HEADER.replace("easting,northing", "lat,lon"), rng.uniform(50.5, 51.5, n), rng.uniform(6.5, 8.0, n)
    ids = [f"IMG_{k:05d}.jpg" for k in range(n)]
    ids[:4] = ['"quoted" name', "a,b", "ü-photo", "semi;colon"]
    h, r, p, y = (1000 + rng.normal(0, 20, n)).tolist(), rng.normal(0, 2, n).tolist(), rng.normal(0, 2, n).tolist(), rng.uniform(0, 360, n).tolist()
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(zip(ids, [400000 + 0.5 * k for k in range(n)], p1.tolist(), p2.tolist(), h, r, p, y))
    path = write(tmp_path, [header, buf.getvalue().rstrip("\n")])
    ins = read_ins_csv(path, crs, "deg")
    assert ins.ids[:4] == tuple(ids[:4])
    eo = exterior_orientation(ins, "bluh" if orientation == "opk" else "ypr", misalignment=np.array([0.003, -0.002, 0.001]))
    new, old = tmp_path / "new.csv", tmp_path / "old.csv"
    exports.write_export("pix4d", new, eo, orientation=orientation)
    reference_pix4d(old, eo, orientation)
    assert new.read_bytes() == old.read_bytes()


@pytest.mark.parametrize("orientation", [None, "opk"])
def test_the_pix4d_export_is_streamed_with_the_whole_files_bytes(tmp_path, big_lines, monkeypatch, capsys, orientation):
    """``dgeo convert --to pix4d`` goes through the chunked conversion: the bytes of
    write_export on the whole file's EO, without reading the whole file."""
    from dgeo_graph.cli import main as dgeo
    from dgeo_graph.io import exports, stream

    path = write(tmp_path, big_lines, "big.csv")
    e = np.radians([0.2, -0.1, 0.05])
    eo = exterior_orientation(read_ins_csv(path, CRS, "deg"), "bluh", misalignment=e, misalignment_model="first-order")
    whole, out = tmp_path / "whole.csv", tmp_path / "pix4d.csv"
    exports.write_export("pix4d", whole, eo, orientation=orientation)
    monkeypatch.setattr(stream, "read_ins_csv", lambda *a: pytest.fail("the pix4d export read the whole file"))
    monkeypatch.setattr(stream, "CHUNK_BYTES", CHUNK)
    argv = [
        str(path),
        "--crs",
        CRS,
        "--system",
        "bluh",
        "--to",
        "pix4d",
        "--misalignment",
        "0.2,-0.1,0.05",
        "--misalignment-model",
        "first-order",
        "-o",
        str(out),
    ]
    assert dgeo(["convert", *argv, *(["--orientation", orientation] if orientation else [])]) == 0
    assert out.read_bytes() == whole.read_bytes()
    assert "applies the misalignment with model first-order" in capsys.readouterr().err


def test_ids_unique_across_chunks_as_runs_numbers_and_text():
    """The check across chunks (runs of consecutive numbers kept as ranges, other numbers
    and text as arrays) against a set of every id, on random splits."""
    import pyarrow as pa

    from dgeo_graph.io import stream

    rng = np.random.default_rng(8)
    for trial in range(300):
        kind = trial % 4
        n = int(rng.integers(2, 60))
        if kind == 0:  # counting up, maybe with one id repeated or a gap
            ids = list(range(1, n + 1)) + ([int(rng.integers(1, n + 1))] if rng.random() < 0.5 else [])
        elif kind == 1:  # shuffled numbers, some repeated
            ids = rng.integers(1, 3 * n, n).tolist()
        elif kind == 2:  # runs in another order
            ids = list(range(50, 50 + n)) + list(range(int(rng.integers(1, 100)), 120))
        else:  # text among numbers ('07' is not 7)
            ids = [str(v) for v in rng.integers(1, 2 * n, n)] + (["07", "a"] if rng.random() < 0.5 else ["7"])
        ids = [str(v) for v in ids]
        cuts = sorted(set(rng.integers(1, len(ids), int(rng.integers(0, 4))).tolist()))
        chunks = [ids[a:b] for a, b in zip([0, *cuts], [*cuts, len(ids)]) if b > a]
        compact = [stream._compact_ids(pa.array(c, pa.string())) for c in chunks]
        assert stream._unique(compact) == (len(set(ids)) == len(ids)), (ids, chunks)


def test_the_chunked_conversion_reports_the_bytes_it_read(tmp_path, big_lines):
    """A big INS file's read shows on the command's progress display: its bytes, up to the
    file's size."""
    from dgeo_graph import progress as P
    from dgeo_graph.io import stream

    path = write(tmp_path, big_lines, "big.csv")
    size = path.stat().st_size
    assert size >= P.READ_MIN_BYTES
    log = io.StringIO()
    with P.Progress(log_json=log) as progress, P.reporting(progress):
        stream.convert_ins_csv(path, CRS, "deg", "bluh", None, None, None, "exact", tmp_path / "EO.csv", "gon", chunk_bytes=CHUNK)
    events = [json.loads(line) for line in log.getvalue().splitlines()]
    done = [e["done"] for e in events if e["event"] == "step"]
    assert events[0]["event"] == "start" and events[0]["total"] == size and events[0]["unit"] == "B"
    assert len(done) >= 2 and done == sorted(done) and done[-1] == size


@pytest.mark.parametrize("passes", [1, 2])
def test_repeated_ids_are_reported_before_a_far_origin(tmp_path, big_lines, monkeypatch, passes):
    """Reading comes first, as in the whole-file path: an id twice is reported, not the
    origin 500 km away that is checked against the photos after."""
    from dgeo_graph.io import stream

    if passes == 2:
        monkeypatch.setattr(stream, "ONE_PASS_BYTES", 0)
    path = write(tmp_path, CHUNKED_WHOLE["a duplicate id across chunks"](big_lines))
    far = (1000000.0, 5520000.0, 1000.0)
    with pytest.raises(InputError) as whole:
        exterior_orientation(read_ins_csv(path, CRS, "deg"), "bluh", "tangent", far)
    with pytest.raises(InputError) as chunked:
        stream.convert_ins_csv(path, CRS, "deg", "bluh", "tangent", far, None, "exact", tmp_path / "EO.csv", "gon", chunk_bytes=CHUNK)
    assert "duplicate id" in str(whole.value) and str(chunked.value) == str(whole.value)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.text(alphabet="0123456789xXaF+- .e", min_size=0, max_size=21), min_size=1, max_size=6))
def test_plain_whole_numbers_are_the_digits_without_a_leading_zero(ids):
    """The ids kept as numbers (Arrow's cast and a digit count) are exactly those that are
    1 to 18 digits, the first not 0: the text is the number's own, so that two texts are
    the same id exactly when their numbers are."""
    import re

    import pyarrow as pa

    from dgeo_graph.io import stream

    numbers = stream._plain_numbers(pa.array(ids, pa.string()))
    plain = all(re.fullmatch(r"[1-9][0-9]{0,17}", i) for i in ids)
    assert (numbers is not None) == plain
    if plain:
        assert numbers.tolist() == [int(i) for i in ids]


#: a problem of the geodesy (a height, checked from the geodetic height) in an early chunk
#: and one of the cells in a later chunk: the cells' is reported, as by the whole-file
#: reader (which checks every cell of the file first)
CHUNKED_ORDER = {
    "a height beyond 100 km, then a bad cell": lambda ls: _at(25_000, lambda ln: _cell(ln, 7, "x"))(_at(3_000, lambda ln: _cell(ln, 4, "1e7"))(ls)),
    "a height beyond 100 km, then a bad time": lambda ls: _at(25_000, lambda ln: _cell(ln, 1, "noon"))(_at(3_000, lambda ln: _cell(ln, 4, "1e7"))(ls)),
    "a position outside the area, then a bad cell": lambda ls: _at(25_000, lambda ln: _cell(ln, 6, "x"))(_at(3_000, lambda ln: _cell(ln, 2, "5500000.0"))(ls)),
}


@pytest.mark.parametrize("passes", [1, 2])
@pytest.mark.parametrize("case", sorted(CHUNKED_ORDER))
def test_a_bad_cell_is_reported_before_an_earlier_chunks_geodesy(tmp_path, big_lines, case, passes, monkeypatch):
    from dgeo_graph.io import stream

    if passes == 2:
        monkeypatch.setattr(stream, "ONE_PASS_BYTES", 0)
    path = write(tmp_path, CHUNKED_ORDER[case](big_lines))
    out = tmp_path / "EO.csv"
    expected, got = _messages(path, out)
    assert "line 25001:" in expected and "1e+07" not in expected and "area" not in expected
    assert got == expected and not out.exists()


def test_a_bad_cell_on_the_last_line_costs_no_geodesy(tmp_path, big_lines, monkeypatch):
    """A file read once has every chunk's cells checked before any position is converted:
    the bad cell on its last line is reported without one call of the geodesy."""
    from dgeo_graph.io import stream

    path = write(tmp_path, CHUNKED_LOCAL["a bad cell on the last line"](big_lines))
    monkeypatch.setattr(stream, "ins_geodesy", lambda *a, **k: pytest.fail("the geodesy ran before every cell was checked"))
    monkeypatch.setattr(stream, "read_ins_csv", lambda *a: pytest.fail("the chunked conversion read the whole file"))
    with pytest.raises(InputError, match=f"line {len(big_lines)}: column 'heading': 'x' is not a number"):
        stream.convert_ins_csv(path, CRS, "deg", "bluh", None, None, None, "exact", tmp_path / "EO.csv", "gon", chunk_bytes=CHUNK)


IDS = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cc", "Cs")), min_size=1, max_size=5) | st.sampled_from(
    ["P1", "P10", "P2", "é", "Ä", "😀", "a b"]
)


@settings(max_examples=200, deadline=None)
@given(st.lists(IDS, min_size=0, max_size=60), st.booleans())
def test_unique_texts_are_numpys_unique_of_the_texts(ids, as_object):
    """fastcsv.unique_texts (pyarrow's hash, a sort of the distinct texts) gives numpy's sorted
    names and inverse of the same ids, for object and str arrays."""
    values = np.array(ids, dtype=object if as_object else str) if ids else np.array([], dtype=object)
    names, inverse = fastcsv.unique_texts(values)
    want_names, want_inverse = np.unique(values.astype(str), return_inverse=True)
    np.testing.assert_array_equal(names, want_names)
    np.testing.assert_array_equal(inverse, want_inverse.ravel())
    assert names.dtype.kind == "U" and inverse.dtype == np.intp


def test_unique_texts_of_values_that_are_not_all_text_go_numpys_way():
    for values in (np.array([3, "P1", 3, 2.5, "P1"], dtype=object), np.array(["P1", None, "P0", None], dtype=object), np.arange(5)):
        names, inverse = fastcsv.unique_texts(values)
        want_names, want_inverse = np.unique(values.astype(str), return_inverse=True)
        np.testing.assert_array_equal(names, want_names)
        np.testing.assert_array_equal(inverse, want_inverse.ravel())


@settings(max_examples=200, deadline=None)
@given(st.lists(IDS, min_size=1, max_size=40, unique=True), st.lists(st.integers(0, 10**6), max_size=60), st.randoms(use_true_random=False))
def test_sorted_codes_are_numpys_unique_of_the_coded_texts(distinct, extra, rnd):
    """fastcsv.sorted_codes (a reader's distinct texts and codes; a sort of the distinct ones
    only) gives numpy's sorted names and inverse of the texts the codes make."""
    codes = list(range(len(distinct))) + [e % len(distinct) for e in extra]  # every distinct text used, as a reader's are
    rnd.shuffle(codes)
    codes = np.array(codes, dtype=np.int32)
    names, inverse = fastcsv.sorted_codes(np.array(distinct, dtype=object), codes)
    want_names, want_inverse = np.unique(np.array(distinct, dtype=str)[codes], return_inverse=True)
    np.testing.assert_array_equal(names, want_names)
    np.testing.assert_array_equal(inverse, want_inverse.ravel())
    assert names.dtype.kind == "U" and inverse.dtype == np.intp


@pytest.mark.parametrize("blank", ["", " "], ids=["pyarrow's codes", "the exact reader's codes"])
def test_observation_records_index_their_ids_as_numpy_does(tmp_path, blank):
    """read_observations keeps its codes of the ids; image_index and point_index give numpy's
    unique of the ids from them, and from the ids themselves once a replace gave the records
    other arrays (the codes no longer theirs)."""
    import dataclasses

    from dgeo_graph.io.observations import read_observations

    images, points = ["IMG_10", "IMG_2", "é1", "IMG_10", "10", "IMG_2", "é1"], ["P7", "P10", "Ä", "P10", "7", "😀", "P7"]
    lines = ["image_id,point_id,x,y"] + [f"{blank}{i},{p}{blank},{k}.5,{2 * k}.25" for k, (i, p) in enumerate(zip(images, points))]
    obs = read_observations(write(tmp_path, lines, "observations.csv"))
    assert obs.codes is not None
    for got, ids in ((obs.image_index(), images), (obs.point_index(), points)):
        want = np.unique(np.array(ids, dtype=str), return_inverse=True)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1].ravel())
    other = dataclasses.replace(obs, image_ids=obs.image_ids[::-1].copy(), point_ids=obs.point_ids[::-1].copy())
    for got, ids in ((other.image_index(), images[::-1]), (other.point_index(), points[::-1])):
        want = np.unique(np.array(ids, dtype=str), return_inverse=True)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1].ravel())


def test_the_kept_point_index_cannot_be_changed_by_a_caller(tmp_path):
    """point_index is kept and shared (the problem's obs_point): its arrays are read-only, so a
    caller's in-place change fails instead of changing what the next caller gets."""
    from dgeo_graph.io.observations import read_observations

    obs = read_observations(write(tmp_path, ["image_id,point_id,x,y", "1,P2,1.5,2.5", "1,P1,3.5,4.5", "2,P2,5.5,6.5"], "observations.csv"))
    names, inverse = obs.point_index()
    with pytest.raises(ValueError):
        inverse[0] = 1
    with pytest.raises(ValueError):
        names[0] = "Q"
    assert obs.point_index()[1].tolist() == [1, 0, 1] and obs.point_index()[0] is names
