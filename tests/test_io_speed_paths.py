"""The fast CSV paths (pyarrow reading, vectorised writing) against the exact ones: the same
cells, the same line numbers, the same messages, the same bytes."""

import csv
import io

import numpy as np
import pytest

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


def big_ins(tmp_path, n=120_000, seed=3, name="big.csv"):
    rng = np.random.default_rng(seed)
    e = np.round(480000 + rng.uniform(0, 40000, n), 3)
    north = np.round(5500000 + rng.uniform(0, 40000, n), 3)
    h = np.round(1000 + rng.normal(0, 20, n), 3)
    r, p, hd = np.round(rng.normal(0, 1.5, (2, n)), 6).tolist() + [np.round(rng.uniform(0, 360, n), 6).tolist()]
    lines = [HEADER] + [
        f"{k + 1},{400000 + 0.5 * k},{a},{b},{c},{x},{y},{z}" for k, (a, b, c, x, y, z) in enumerate(zip(e.tolist(), north.tolist(), h.tolist(), r, p, hd))
    ]
    return write(tmp_path, lines, name)


SETTINGS = [
    ("bluh", None, None, None, "exact", "gon"),
    ("patb", "grid", None, (0.003, -0.002, 0.001), "first-order", "deg"),
    ("bluh", "tangent", (500000.0, 5520000.0, 1000.0), (0.003, -0.002, 0.001), "exact", "rad"),
    ("ypr", None, None, None, "exact", "deg"),
]


@pytest.mark.parametrize("setting", SETTINGS, ids=[s[0] + "-" + str(s[1]) for s in SETTINGS])
def test_the_chunked_conversion_writes_the_same_bytes(tmp_path, setting, monkeypatch):
    from dgeo_graph.io import stream

    system, frame, origin, e, model, unit = setting
    path = big_ins(tmp_path)
    whole, chunked = tmp_path / "whole.csv", tmp_path / "chunked.csv"
    ins = read_ins_csv(path, CRS, "deg")
    write_eo_csv(whole, exterior_orientation(ins, system, frame, origin, e, model), unit)
    monkeypatch.setattr(stream, "read_ins_csv", lambda *a: pytest.fail("the chunked conversion read the whole file"))
    assert stream.convert_ins_csv(path, CRS, "deg", system, frame, origin, e, model, chunked, unit, chunk_bytes=1 << 20) == len(ins)
    assert chunked.read_bytes() == whole.read_bytes()


CHUNKED_BAD = {
    "a bad cell in a later chunk": lambda ls: ls[:90_000] + [ls[90_000].rsplit(",", 1)[0] + ",x"] + ls[90_001:],
    "a duplicate id across chunks": lambda ls: ls[:100_000] + [ls[5].split(",", 1)[0] + "," + ls[100_000].split(",", 1)[1]] + ls[100_001:],
    "a blank line": lambda ls: ls[:70_000] + [""] + ls[70_000:],
    "a comment line": lambda ls: ls[:70_000] + ["# turn"] + ls[70_000:],
    "an id with blanks equal to another": lambda ls: ls[:100_000] + [" 7 ," + ls[100_000].split(",", 1)[1]] + ls[100_001:],
    "a height beyond 100 km": lambda ls: ls[:80_000] + [",".join(c if j != 4 else "1e7" for j, c in enumerate(ls[80_000].split(",")))] + ls[80_001:],
}


@pytest.mark.parametrize("case", sorted(CHUNKED_BAD))
def test_the_chunked_conversion_gives_the_whole_files_message_and_no_file(tmp_path, case):
    from dgeo_graph.io import stream

    path = big_ins(tmp_path)
    path.write_text("\n".join(CHUNKED_BAD[case](path.read_text().split("\n"))))
    out = tmp_path / "EO.csv"
    try:
        write_eo_csv(out, exterior_orientation(read_ins_csv(path, CRS, "deg"), "bluh"), "gon")
        expected = None
    except InputError as exc:
        expected = str(exc)
    out.unlink(missing_ok=True)
    try:
        stream.convert_ins_csv(path, CRS, "deg", "bluh", None, None, None, "exact", out, "gon", chunk_bytes=1 << 20)
        got = None
    except InputError as exc:
        got = str(exc)
    assert got == expected
    assert out.exists() == (expected is None)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".dgeo-")] == []
