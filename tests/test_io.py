"""Readers and writers: columns by name, every position CRS kind, sigmas, exact write-back."""

import numpy as np
import pyproj
import pytest

from dgeo_graph import cli
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.errors import InputError
from dgeo_graph.georef.eo import exterior_orientation
from dgeo_graph.io.files import read_ins_csv, read_photo_csv, write_eo_csv
from dgeo_graph.project.toml import load_project
from dgeo_graph.units import to_rad

PAPER = DATA_DIR / "paper"
ATOL_RAD = 1e-12  # angles
ATOL_DEG_POS = 1e-10  # lat/lon in degrees (~10 µm)


def paper_ins():
    return read_ins_csv(PAPER / "table4_ins.csv", "EPSG:31466", "deg")


def test_columns_by_name_any_order_extra_ignored(tmp_path):
    ins = paper_ins()
    lines = (PAPER / "table4_ins.csv").read_text().splitlines()
    header = lines[0].split(",")
    order = [6, 3, 0, 5, 1, 4, 2]
    shuffled = ["# a comment line", ",".join(["Extra"] + [header[i].upper() for i in order])]
    for line in lines[1:]:
        cells = line.split(",")
        shuffled.append(",".join(["x"] + [cells[i] for i in order]))
    path = tmp_path / "shuffled.csv"
    path.write_text("\ufeff" + "\n".join(shuffled) + "\n")
    other = read_ins_csv(path, "EPSG:31466", "deg")
    assert other.ids == ins.ids
    np.testing.assert_array_equal(other.positions, ins.positions)
    np.testing.assert_array_equal(other.heading, ins.heading)


def test_geographic_and_ecef_inputs_agree_with_projected(tmp_path):
    ins = paper_ins()
    to_geo = pyproj.Transformer.from_crs("EPSG:31466", "EPSG:4314", always_xy=True)  # DHDN geographic
    lon, lat = to_geo.transform(ins.positions[:, 0], ins.positions[:, 1])
    geo = tmp_path / "geo.csv"
    rows = ["id,lat,lon,height,roll,pitch,heading"]
    for pid, la, lo, p, r, pi, h in zip(ins.ids, lat, lon, ins.positions, np.degrees(ins.roll), np.degrees(ins.pitch), np.degrees(ins.heading)):
        rows.append(",".join([pid] + [repr(float(v)) for v in (la, lo, p[2], r, pi, h)]))
    geo.write_text("\n".join(rows) + "\n")
    g = read_ins_csv(geo, "EPSG:4314", "deg")
    np.testing.assert_allclose(np.degrees(g.lat), np.degrees(ins.lat), atol=ATOL_DEG_POS, rtol=0)
    np.testing.assert_allclose(np.degrees(g.lon), np.degrees(ins.lon), atol=ATOL_DEG_POS, rtol=0)
    # WGS84 ECEF of WGS84 geographic points: x, y, z read back to the same lat/lon/h
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x, y, z = to_ecef.transform(lon, lat, ins.positions[:, 2])
    ecef = tmp_path / "ecef.csv"
    rows = ["id,x,y,z,roll,pitch,heading"]
    for pid, a, b, c in zip(ins.ids, x, y, z):
        rows.append(",".join([pid] + [repr(float(v)) for v in (a, b, c)] + ["0", "0", "0"]))
    ecef.write_text("\n".join(rows) + "\n")
    e = read_ins_csv(ecef, "EPSG:4978", "deg")
    np.testing.assert_allclose(np.degrees(e.lat), lat, atol=ATOL_DEG_POS, rtol=0)
    np.testing.assert_allclose(np.degrees(e.lon), lon, atol=ATOL_DEG_POS, rtol=0)
    np.testing.assert_allclose(e.height, ins.positions[:, 2], atol=1e-6, rtol=0)


def test_sigma_columns(tmp_path):
    path = tmp_path / "photo.csv"
    path.write_text("id,phi,omega,kappa,sigma_phi,sigma_omega,sigma_kappa\n1,0.1,0.2,10,0.003,0.003,0.011\n")
    photo = read_photo_csv(path, "gon")
    np.testing.assert_allclose(photo.sigma[0], to_rad([0.003, 0.003, 0.011], "gon"), atol=1e-15)
    path.write_text("id,phi,omega,kappa,sigma_phi\n1,0.1,0.2,10,0.003\n")
    with pytest.raises(InputError, match="sigma_omega"):
        read_photo_csv(path, "gon")
    path.write_text("id,phi,omega,kappa,sigma_phi,sigma_omega,sigma_kappa\n1,0.1,0.2,10,0.003,0,0.011\n")
    with pytest.raises(InputError, match="line 2.*sigma_omega.*> 0"):
        read_photo_csv(path, "gon")


def test_eo_written_and_read_back_exactly(tmp_path):
    ins = paper_ins()
    eo = exterior_orientation(ins, "bluh", "tangent", (2580116.0, 5700085.0, 107.0), to_rad([0.2, 0.3, 0.1], "deg"))
    for unit, tol in (("gon", 1e-10), ("deg", 1e-10), ("rad", 1e-12)):
        path = tmp_path / f"eo_{unit}.csv"
        write_eo_csv(path, eo, unit)
        back = read_photo_csv(path, unit)
        assert back.ids == eo.ids
        np.testing.assert_allclose(back.angles, eo.angles, atol=to_rad(tol, unit), rtol=0)
        table = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8", skip_header=1)  # the units' comment
        np.testing.assert_array_equal(np.stack([table["easting"], table["northing"], table["height"]], -1), ins.positions)


def test_compound_crs_without_geoid_is_refused(tmp_path, capsys):
    path = tmp_path / "ins.csv"
    path.write_text("id,easting,northing,height,roll,pitch,heading\n1,400000,5700000,100,0,0,0\n")
    code = cli.main(["convert", str(path), "--crs", "EPSG:25832+7837", "--system", "bluh", "-o", str(tmp_path / "eo.csv")])
    err = capsys.readouterr().err
    assert code == 1 and "ballpark" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "eo.csv").exists()


def test_project_file_types(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('ins = "a.csv"\norigin = [1, 2, 3]\nexclude_blunders = true\nrobust_threshold = 2\n')
    data = load_project(p)
    assert data["ins"] == str(tmp_path / "a.csv")
    assert data["origin"] == (1.0, 2.0, 3.0)
    assert data["exclude_blunders"] is True and data["robust_threshold"] == 2.0
    p.write_text('frame = "utm"\n')
    with pytest.raises(InputError, match="'frame'.*tangent"):
        load_project(p)
    p.write_text("exclude_blunders = 1\n")
    with pytest.raises(InputError, match="'exclude_blunders'.*true or false"):
        load_project(p)
    p.write_text("ins = \n")
    with pytest.raises(InputError, match="not a valid TOML"):
        load_project(p)


def test_bundle_covariance_columns(tmp_path):
    path = tmp_path / "photo.csv"
    head = "id,phi,omega,kappa,sigma_phi,sigma_omega,sigma_kappa,corr_phi_omega,corr_phi_kappa,corr_omega_kappa\n"
    path.write_text(head + "1,0.1,0.2,10,0.003,0.004,0.011,0.5,-0.2,0.1\n")
    photo = read_photo_csv(path, "gon")
    s = to_rad([0.003, 0.004, 0.011], "gon")
    expected = np.array([[1, 0.5, -0.2], [0.5, 1, 0.1], [-0.2, 0.1, 1]]) * np.outer(s, s)
    np.testing.assert_allclose(photo.cov[0], expected, rtol=1e-15, atol=0)
    path.write_text(head + "1,0.1,0.2,10,0.003,0.004,0.011,0.9,-0.9,0.9\n")
    with pytest.raises(InputError, match="line 2.*positive-definite"):
        read_photo_csv(path, "gon")
    path.write_text(head + "1,0.1,0.2,10,0.003,0.004,0.011,1.5,0,0\n")
    with pytest.raises(InputError, match="corr_phi_omega.*correlation"):
        read_photo_csv(path, "gon")
    path.write_text("id,phi,omega,kappa,corr_phi_omega,corr_phi_kappa,corr_omega_kappa\n1,0.1,0.2,10,0.5,0,0\n")
    with pytest.raises(InputError, match="need sigma_phi"):
        read_photo_csv(path, "gon")


def test_blanks_around_cells_and_short_rows(tmp_path):
    path = tmp_path / "photo.csv"
    path.write_text(" id , phi ,omega, kappa\n 7 , 0.5 ,\t0.25 , 100\n   \n8,1,2\n")
    with pytest.raises(InputError, match="line 4: column 'kappa' is empty"):
        read_photo_csv(path, "gon")
    path.write_text(" id , phi ,omega, kappa\n 7 , 0.5 ,\t0.25 , 100\n 8,1,2,3\n")
    photo = read_photo_csv(path, "gon")
    assert photo.ids == ("7", "8")
    np.testing.assert_allclose(photo.angles[0], to_rad([0.5, 0.25, 100], "gon"), rtol=0, atol=1e-15)
    path.write_text("id,phi,omega,kappa\n7,0,0,0\n 7 ,1,1,1\n")
    with pytest.raises(InputError, match="line 3: duplicate id '7' \\(first on line 2\\)"):
        read_photo_csv(path, "gon")


@pytest.mark.parametrize(
    "crs,header,row",
    [
        ("EPSG:25832", "id,easting,northing,height,roll,pitch,heading", "2,500010,5500000,1e7,0,0,0"),
        ("EPSG:4979", "id,lat,lon,height,roll,pitch,heading", "2,50,10,-2e5,0,0,0"),
        ("EPSG:4978", "id,x,y,z,roll,pitch,heading", "2,4e7,7e5,4.9e6,0,0,0"),
    ],
)
def test_a_height_no_survey_flight_has_is_refused(tmp_path, crs, header, row):
    """Defect 10: a height of 1e7 m (the trajectory readers' limit is 100 km) was accepted."""
    ok = {"EPSG:25832": "1,500000,5500000,1000,0,0,0", "EPSG:4979": "1,50,10,1000,0,0,0", "EPSG:4978": "1,4e6,7e5,4.9e6,0,0,0"}[crs]
    path = tmp_path / "INS.csv"
    path.write_text(f"{header}\n{ok}\n{row}\n")
    with pytest.raises(InputError, match=r"INS.csv: line 3: .*not a height of a survey flight \(beyond \+-100000 m\)"):
        read_ins_csv(path, crs, "deg")
    path.write_text(f"{header}\n{ok}\n")
    read_ins_csv(path, crs, "deg")
