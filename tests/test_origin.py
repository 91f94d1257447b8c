"""--origin: a tangent-plane origin P0 that is not near the block is refused in one line.

References: the paper's own block (Tables 4-5, EPSG:31466) and its published misalignment;
distances and offset points from pyproj's geodesic on the CRS's ellipsoid (Bessel 1841),
not from the library's chord.
"""

import json
import re
import warnings

import numpy as np
import pyproj
import pytest

from dgeo_graph.cli import main as dgeo
from dgeo_graph.datasets import DATA_DIR, PAPER_ORIGIN

PAPER = DATA_DIR / "paper"
PROJECT = str(PAPER / "project.toml")
PUBLISHED = json.loads((PAPER / "published.json").read_text())
CRS = "EPSG:31466"  # DHDN / Gauss-Krueger zone 2: axes northing, easting; columns easting, northing
MISALIGNMENT_TOL_DEG = 0.005  # as tests/test_paper.py: 9 printed photos against the paper's 28


def fmt(origin):
    return ",".join(repr(float(v)) for v in origin)


def block_lonlat():
    rows = np.genfromtxt(PAPER / "table4_ins.csv", delimiter=",", names=True)
    to_geo = pyproj.Transformer.from_crs(CRS, pyproj.CRS(CRS).geodetic_crs, always_xy=True)
    lon, lat = to_geo.transform(rows["easting"], rows["northing"])
    return np.asarray(lon), np.asarray(lat)


GEOD = pyproj.Geod(ellps="bessel")


def offset_origin(distance_m, azimuth_deg=90.0):
    """The paper's origin moved ``distance_m`` along a geodesic, in the CRS's columns."""
    to_geo = pyproj.Transformer.from_crs(CRS, pyproj.CRS(CRS).geodetic_crs, always_xy=True)
    lon0, lat0 = to_geo.transform(PAPER_ORIGIN[0], PAPER_ORIGIN[1])
    lon, lat, _ = GEOD.fwd(lon0, lat0, azimuth_deg, distance_m)
    e, n = to_geo.transform(lon, lat, direction="INVERSE")
    return e, n, PAPER_ORIGIN[2]


def run(argv, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarnings on the way
        code = dgeo([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


def assert_refused(code, err, out):
    assert code == 1
    assert len(err.splitlines()) == 1, err
    assert err.startswith("dgeo: error: --origin ")
    assert "Traceback" not in err and "np.float64" not in err and "SVD" not in err
    assert not out.exists()


SWAPPED = (PAPER_ORIGIN[1], PAPER_ORIGIN[0], PAPER_ORIGIN[2])  # northing and easting swapped


@pytest.mark.parametrize("command, suffix", [("convert", "EO.csv"), ("calibrate", "RESULT.json")])
def test_swapped_origin_is_refused_with_its_distance(command, suffix, tmp_path, capsys):
    out = tmp_path / suffix
    code, err = run([command, PROJECT, "--origin", fmt(SWAPPED), "-o", out], capsys)
    assert_refused(code, err, out)
    assert "5700085,2580116,107" in err and "expected a point near the block (default: its centre)" in err
    km = float(re.search(r"is (\d+) km from the nearest photo", err).group(1))
    # the swapped point converts (to about 26 deg N, 17 deg W): its geodesic distance to the
    # nearest photo, by pyproj
    to_geo = pyproj.Transformer.from_crs(CRS, pyproj.CRS(CRS).geodetic_crs, always_xy=True)
    lon_o, lat_o = to_geo.transform(SWAPPED[0], SWAPPED[1])
    lon, lat = block_lonlat()
    _, _, dist = GEOD.inv(np.full_like(lon, lon_o), np.full_like(lat, lat_o), lon, lat)
    assert km == pytest.approx(dist.min() / 1e3, rel=0.01)


@pytest.mark.parametrize("command, suffix", [("convert", "EO.csv"), ("calibrate", "RESULT.json")])
def test_origin_off_the_ellipsoid_is_refused(command, suffix, tmp_path, capsys):
    out = tmp_path / suffix
    code, err = run([command, PROJECT, "--origin", "1e12,1e12,0", "-o", out], capsys)
    assert_refused(code, err, out)
    assert f"does not convert to a point on the ellipsoid in CRS {CRS}" in err


def test_origin_height_out_of_range_is_refused(tmp_path, capsys, paper_origin):
    out = tmp_path / "EO.csv"
    code, err = run(["convert", PROJECT, "--origin", fmt((*paper_origin[:2], 1.0e6)), "-o", out], capsys)
    assert_refused(code, err, out)
    assert "height" in err and "100 km" in err


def test_origin_bound_is_100_km_from_the_nearest_photo(tmp_path, capsys):
    """60 km (geodesic, from the paper's origin, which is within a few metres of its photos)
    is accepted; 140 km is refused."""
    near, far = tmp_path / "near.csv", tmp_path / "far.csv"
    code, err = run(["convert", PROJECT, "--origin", fmt(offset_origin(60e3)), "-o", near], capsys)
    assert code == 0 and near.exists(), err
    code, err = run(["convert", PROJECT, "--origin", fmt(offset_origin(140e3, azimuth_deg=200.0)), "-o", far], capsys)
    assert_refused(code, err, far)
    km = float(re.search(r"is (\d+) km from the nearest photo", err).group(1))
    assert 139 <= km <= 141


def test_the_papers_origin_still_reproduces_the_published_misalignment(tmp_path, capsys, paper_origin):
    out = tmp_path / "RESULT.json"
    code, err = run(["calibrate", PROJECT, "--origin", fmt(paper_origin), "--method", "linear", "-o", out], capsys)
    assert code == 0, err
    result = json.loads(out.read_text())
    np.testing.assert_allclose(result["misalignment_deg"], PUBLISHED["misalignment_deg"], atol=MISALIGNMENT_TOL_DEG, rtol=0)
