"""Defects of issue 8 found by trying the command as a new user would (5, 7, 8, 9).

5: positions outside their CRS's area of use (easting and northing swapped) are refused;
8: an SBET's times must increase strictly in every window the reader reads;
9: what ``dgeo interpolate`` writes is what its help and the README say;
7: ``detect`` compares residuals in one unit and noise model (tests/test_detect.py has the
   whole matrix of unit pairs).
"""

import math
import re

import numpy as np
import pyproj
import pytest

from dgeo_graph.cli import main as dgeo
from dgeo_graph.errors import InputError
from dgeo_graph.geometry.crs import AREA_OF_USE_MARGIN_DEG, PositionCRS, area_of_use_text, outside_area_of_use
from dgeo_graph.georef.interpolate import interpolate, seconds_text
from dgeo_graph.io import trajectory as T
from dgeo_graph.io.files import read_ins_csv

# -- defect 5: positions against the CRS's area of use ------------------------------------------

UTM32 = pyproj.Transformer.from_crs("EPSG:4258", "EPSG:25832", always_xy=True)


def _utm32(lat_deg, lon_deg):
    e, n = UTM32.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
    return np.atleast_1d(e), np.atleast_1d(n)


def _ins_csv(path, header, rows):
    path.write_text(header + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    return path


def _block(n=4, lat=50.0, lon=9.0):
    e, n_ = _utm32(np.full(n, lat) + 1e-3 * np.arange(n), np.full(n, lon))
    return [(f"P{i}", repr(float(e[i])), repr(float(n_[i])), 1200.0, 1.0, 2.0, 30.0) for i in range(n)]


def test_easting_and_northing_swapped_in_the_header_are_refused(tmp_path, capsys):
    rows = _block()
    path = _ins_csv(tmp_path / "INS.csv", "id,northing,easting,height,roll,pitch,heading", rows)  # the header swapped
    with pytest.raises(InputError) as info:
        read_ins_csv(path, "EPSG:25832", "deg")
    msg = str(info.value)
    assert msg.startswith(f"{path}: 4 of 4 positions fall outside the area of use of EPSG:25832 (ETRS89 / UTM zone 32N: 6°E–12.01°E"), msg
    assert "(columns easting, northing): first at line 2 (easting 55" in msg and "lon 5" in msg, msg
    assert msg.endswith("are easting and northing swapped (in the header or the data)?"), msg
    assert info.value.file == str(path)
    # the same file with its header right is read
    good = _ins_csv(tmp_path / "good.csv", "id,easting,northing,height,roll,pitch,heading", rows)
    ins = read_ins_csv(good, "EPSG:25832", "deg")
    np.testing.assert_allclose(np.degrees(ins.lon), 9.0, atol=1e-9)
    # through the command: one line, exit 1, nothing written (before: exit 0, angles 0.1 gon off)
    out = tmp_path / "EO.csv"
    rc = dgeo(["convert", str(path), "--crs", "EPSG:25832", "--system", "bluh", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "are easting and northing swapped" in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_positions_in_another_crs_are_refused_without_the_swap_hint(tmp_path):
    """Gauss-Krueger zone 3 positions (EPSG:31467: easting 3 500 000 m) read as UTM 32N's
    land far outside zone 32, and swapped they do too: the message asks for the CRS."""
    e, n = pyproj.Transformer.from_crs("EPSG:4314", "EPSG:31467", always_xy=True).transform([9.0, 9.01], [50.0, 50.0])
    path = _ins_csv(tmp_path / "INS.csv", "id,easting,northing,height,roll,pitch,heading", [("a", e[0], n[0], 900, 0, 0, 0), ("b", e[1], n[1], 900, 0, 0, 0)])
    with pytest.raises(InputError, match=r"first at line 2 \(easting 35\d+.*\); is CRS EPSG:25832 \(ETRS89 / UTM zone 32N\) the CRS of these positions\?$"):
        read_ins_csv(path, "EPSG:25832", "deg")
    assert read_ins_csv(path, "EPSG:31467", "deg").lon[0] == pytest.approx(math.radians(9.0), abs=1e-5)  # its own CRS: read


def test_margin_beyond_the_area_of_use(tmp_path):
    """Positions up to AREA_OF_USE_MARGIN_DEG beyond the area of use (a block across a zone
    boundary) are read; farther ones are refused, naming the line of the first one."""
    assert 1.0 <= AREA_OF_USE_MARGIN_DEG <= 2.0
    inside = 6.0 - 0.9 * AREA_OF_USE_MARGIN_DEG
    outside = 6.0 - 1.1 * AREA_OF_USE_MARGIN_DEG
    e, n = _utm32([50.0, 50.0, 50.0], [9.0, inside, outside])
    header = "id,easting,northing,height,roll,pitch,heading"
    rows = [(f"P{i}", repr(float(e[i])), repr(float(n[i])), 900, 0, 0, 0) for i in range(3)]
    read_ins_csv(_ins_csv(tmp_path / "in.csv", header, rows[:2]), "EPSG:25832", "deg")
    with pytest.raises(
        InputError,
        match=r"1 of 3 positions fall outside .* first at line 4 \(easting .* is lat 50°, lon 3.8°\); is CRS EPSG:25832 \(ETRS89 / UTM zone 32N\) the CRS of these positions\?",
    ):
        read_ins_csv(_ins_csv(tmp_path / "out.csv", header, rows), "EPSG:25832", "deg")


def test_crs_without_an_area_of_use_and_world_crss_pass():
    """A custom PROJ string has no area of use: nothing to check, positions pass; geographic
    and geocentric CRSs cover the world; an antimeridian zone wraps."""
    custom = PositionCRS.from_user("+proj=utm +zone=32 +ellps=GRS80 +units=m +no_defs")
    assert not outside_area_of_use(custom, np.radians([2.0]), np.radians([51.0])).any()
    for text in ("EPSG:4979", "EPSG:4978"):
        assert not outside_area_of_use(PositionCRS.from_user(text), np.radians([-60.0, 80.0]), np.radians([-179.0, 179.0])).any()
    zone1 = PositionCRS.from_user("EPSG:32601")  # 180 W .. 174 W
    got = outside_area_of_use(zone1, np.radians([10.0] * 4), np.radians([179.0, -179.0, -172.5, -170.0]))
    assert got.tolist() == [False, False, False, True]
    assert area_of_use_text(zone1) == "EPSG:32601 (WGS 84 / UTM zone 1N: 180°W–174°W, 0°N–84°N)"


def test_csv_trajectory_with_swapped_columns_is_refused(tmp_path):
    t = np.arange(0.0, 2.0, 0.5)
    e, n = _utm32(50.0 + 1e-5 * t, np.full(t.size, 9.0))
    rows = [(repr(float(t[i])), repr(float(n[i])), repr(float(e[i])), 900, 0, 0, 0) for i in range(t.size)]
    path = _ins_csv(tmp_path / "traj.csv", "time,easting,northing,height,roll,pitch,heading", rows)
    with pytest.raises(
        InputError, match=r"traj.csv: 4 of 4 positions fall outside the area of use of EPSG:25832 .* first at line 2 .* are easting and northing swapped"
    ):
        T.read_trajectory_csv(path, "EPSG:25832")
    rows = [(repr(float(t[i])), repr(float(e[i])), repr(float(n[i])), 900, 0, 0, 0) for i in range(t.size)]
    T.read_trajectory_csv(_ins_csv(tmp_path / "ok.csv", "time,easting,northing,height,roll,pitch,heading", rows), "EPSG:25832")


# -- defect 8: an SBET's times around the events ------------------------------------------------

LAT0, LON0, H0 = math.radians(50.0), math.radians(10.0), 800.0


def _moving_sbet(path, t):
    """An SBET flying north-east at 40 m/s (positions from the times as written)."""
    n = t.size
    lat = LAT0 + (28.0 / 6.37e6) * np.arange(n) * 0.005
    lon = LON0 + (28.0 / (6.37e6 * math.cos(LAT0))) * np.arange(n) * 0.005
    T.write_sbet(path, dict(time=t, lat=lat, lon=lon, height=np.full(n, H0), v_x=np.full(n, 28.0), v_y=np.full(n, 28.0)))
    return path


@pytest.mark.parametrize("shift, word", [(0.0, "repeats"), (-0.001, "is before")])
def test_sbet_with_a_repeated_or_decreasing_time_next_to_an_event_is_refused(tmp_path, capsys, shift, word):
    """Record 301 stamped with record 300's time (or 1 ms before it): before, the event at
    1.503 s was bracketed by records 301..302 and placed 0.14 m from where it was flown."""
    t = np.arange(600) * 0.005
    t[301] = t[300] + shift
    path = _moving_sbet(tmp_path / "m.out", t)
    traj = T.read_sbet(path)
    interpolate(traj, ["far"], [2.5])  # the damaged record is not near this event: fine
    pattern = (
        rf"m.out: record 301: time {re.escape(seconds_text(1.5 + shift))} s {word} the time of record 300 \(1.5 s\); an SBET's times must increase strictly"
    )
    with pytest.raises(InputError, match=pattern):
        interpolate(traj, ["P1"], [1.503])
    out = tmp_path / "INS.csv"
    events = tmp_path / "e.csv"
    events.write_text("id,time\nP1,1.503\n")
    rc = dgeo(["interpolate", "--trajectory", str(path), "--events", str(events), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and re.search(pattern, err) and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_sbet_times_next_to_the_bracket_are_checked_outside_the_search_window(tmp_path, monkeypatch):
    """With a search window of one record either side, record k + 2 of the event's bracket
    k, k + 1 lies outside every window read; its repeated time is refused all the same."""
    monkeypatch.setattr(T, "SEARCH_WINDOW", 1)
    t = np.arange(600) * 0.005
    t[302] = t[301]
    traj = T.read_sbet(_moving_sbet(tmp_path / "m.out", t))
    with pytest.raises(
        InputError,
        match=r"m.out: epoch 302: time 1.505 s does not follow epoch 301's 1.505 s \(next to event 'P1'\); a trajectory's times must increase strictly",
    ):
        interpolate(traj, ["P1"], [1.5012])


# -- defect 9: what interpolate writes is what its help says ------------------------------------


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit):
        dgeo(argv)
    return " ".join(capsys.readouterr().out.split())  # argparse's line breaks undone


@pytest.mark.parametrize("crs", ["EPSG:32632", "EPSG:25832", "EPSG:4979", "EPSG:4978"])
def test_interpolate_writes_what_its_help_and_the_readme_say(tmp_path, capsys, crs):
    """SBET -> lat,lon,height in EPSG:4979; CSV -> the columns of its --crs, in that CRS (before:
    a CSV in a WGS 84 based projected CRS such as EPSG:32632 came out as lat,lon,height)."""
    from pathlib import Path

    from dgeo_graph.cli.interpolate import WRITES

    top = _help(["--help"], capsys)
    own = _help(["interpolate", "--help"], capsys)
    assert "per-photo INS file (SBET: lat,lon,height EPSG:4979; CSV: the columns of its --crs)" in top
    assert " ".join(WRITES.split()) in own
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "from an SBET the INS file holds lat, lon, ellipsoidal height: EPSG:4979; from a CSV trajectory, the columns of its --crs" in readme

    t = np.arange(600) * 0.005
    sbet = _moving_sbet(tmp_path / "m.out", t)
    events = tmp_path / "e.csv"
    events.write_text("id,time\nP1,1.0\nP2,2.0\n")
    out = tmp_path / "INS_sbet.csv"
    assert dgeo(["interpolate", "--trajectory", str(sbet), "--events", str(events), "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == "id,time,lat,lon,height,roll,pitch,heading"
    assert "EPSG:4979" in WRITES and "WGS 84" in capsys.readouterr().out
    from_sbet = read_ins_csv(out, "EPSG:4979", "deg")

    # the same flight as a CSV trajectory in ``crs``: written in that CRS's columns
    pcrs = PositionCRS.from_user(crs)
    rec = T.sbet_records(sbet)
    p = np.stack(pcrs.positions_from_geodetic(np.array(rec["lat"]), np.array(rec["lon"]), np.array(rec["height"])), -1)
    cols = pcrs.position_columns
    rows = "".join(f"{float(t[i])!r},{float(p[i, 0])!r},{float(p[i, 1])!r},{float(p[i, 2])!r},0,0,45\n" for i in range(t.size))
    traj = tmp_path / "traj.csv"
    traj.write_text(f"time,{','.join(cols)},roll,pitch,heading\n" + rows)
    out = tmp_path / "INS_csv.csv"
    assert dgeo(["interpolate", "--trajectory", str(traj), "--crs", crs, "--events", str(events), "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == f"id,time,{','.join(cols)},roll,pitch,heading"
    assert pcrs.name in capsys.readouterr().out
    from_csv = read_ins_csv(out, crs, "deg")  # read back with the same --crs
    np.testing.assert_allclose(from_csv.lat, from_sbet.lat, rtol=0, atol=1e-10)  # 0.6 mm
    np.testing.assert_allclose(from_csv.lon, from_sbet.lon, rtol=0, atol=1e-10)
    np.testing.assert_allclose(from_csv.height, from_sbet.height, rtol=0, atol=1e-3)


def test_one_point_such_as_an_origin_is_checked_against_the_area_of_use():
    """check_area_of_use on one point (what an origin check calls): swapped easting and
    northing are named; a point inside passes."""
    from dgeo_graph.errors import GeodesyError
    from dgeo_graph.geometry.crs import check_area_of_use

    pcrs = PositionCRS.from_user("EPSG:25832")
    for p, fails in (((5600000.0, 500000.0, 1200.0), True), ((500000.0, 5600000.0, 1200.0), False)):
        lat, lon, _ = pcrs.geodetic_from_positions(*p)
        if fails:
            with pytest.raises(
                GeodesyError,
                match=r"^the position falls outside the area of use of EPSG:25832 .*: \(easting 5600000, northing 500000 is lat 3.37\d+°, lon 50.6\d+°\); are easting and northing swapped\?$",
            ):
                check_area_of_use(pcrs, p, lat, lon)
        else:
            check_area_of_use(pcrs, p, lat, lon)
