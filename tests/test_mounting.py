"""The camera's mounting (setting 'mounting': the camera turned by 0/90/180/270 deg about its
axis, image_from_body = rot_z(m)^T T_b^B): detect reports the value that convert and bundle
take; calibrate and compare estimate the small boresight relative to the mounted
image_from_body; a calibration's mounting travels with it to convert and georef; a
calibration without it says which mounting would explain a misalignment of a quarter turn."""

import json
import zlib

import numpy as np
import pytest
from test_detect import TRUE_E, simulate_block

from dgeo_graph import conventions
from dgeo_graph.cli import main as dgeo
from dgeo_graph.estimate.detect import AngleTable, _conventions_to_try
from dgeo_graph.estimate.detect import detect as detect_candidates
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.georef import chain
from dgeo_graph.georef.camera import image_from_body
from dgeo_graph.georef.origin import block_centre
from dgeo_graph.io.files import read_photo_csv
from dgeo_graph.io.results import detection_json
from dgeo_graph.project import pipeline
from dgeo_graph.project.detection import detect_files
from dgeo_graph.units import from_rad, to_rad

MOUNTINGS = (0, 90, 180, 270)
#: every system detect tries (the registry's and the yaw/pitch/roll ones)
DETECT_SYSTEMS = tuple(name for group in _conventions_to_try(None) for name, _ in group)
#: per system: where the block is flown, the INS pitch (DJI gimbal: off nadir, its
#: singularity), the photo angle unit the system's files are written in (test_detect.CASES)
GEOMETRY = {
    "bluh": (51.4, 7.15, 0.0, "gon"),
    "patb": (-33.9, 151.2, 0.0, "gon"),
    "opk": (47.0, 8.0, 0.0, "deg"),
    "ypr": (40.0, -105.0, 0.0, "deg"),
    "dji-gimbal": (35.0, 139.0, -45.0, "deg"),
}
#: photo noise of a bundle (paper §6: 0.003 gon, kappa 0.011 gon) [gon]
PHOTO_NOISE_GON = (0.003, 0.003, 0.011)


def test_detect_tries_the_systems_of_the_round_trip():
    assert {"bluh", "patb"} <= set(DETECT_SYSTEMS) and set(DETECT_SYSTEMS) == set(GEOMETRY)


def _write_ins(path, ins, angles_deg):
    columns = ins.position_crs.position_columns
    rows = "".join(f"{i},{p[0]!r},{p[1]!r},{p[2]!r},{a[0]!r},{a[1]!r},{a[2]!r}\n" for i, p, a in zip(ins.ids, ins.positions.tolist(), angles_deg.tolist()))
    path.write_text(f"id,{','.join(columns)},roll,pitch,heading\n" + rows)
    return path


def _write_photo(path, ids, names, angles_raw):
    rows = "".join(f"{i},{a[0]!r},{a[1]!r},{a[2]!r}\n" for i, a in zip(ids, angles_raw.tolist()))
    path.write_text(f"id,{','.join(names)}\n" + rows)
    return path


def converted_block(tmp_path, system, mounting, crs="EPSG:4979"):
    """A simulated block (test_detect.simulate_block: strips at 30/210 deg, roll and pitch
    within +-3 deg) turned into files the way a user makes them: the true INS attitudes
    through ``dgeo convert --mounting m --misalignment TRUE_E`` to photo angles, plus a
    bundle's noise; beside them the INS file as measured (INS noise 0.005/0.005/0.02 deg).
    Returns (noisy INS CSV, photo CSV, photo unit, the convention)."""
    lat, lon, pitch, unit = GEOMETRY[system]
    rng = np.random.default_rng(zlib.crc32(f"mounting/{system}/{mounting}".encode()))
    ins, _, raw_ins = simulate_block(rng, system, "tangent", crs, lat, lon, 2000.0, ins_unit="deg", pitch_deg=pitch)
    true_ins = _write_ins(tmp_path / "INS_true.csv", ins, np.degrees(np.stack([ins.roll, ins.pitch, ins.heading], -1)))
    eo = tmp_path / f"EO_{mounting}.csv"
    settings = pipeline.settings_for(
        None,
        "convert",
        ins=str(true_ins),
        crs=crs,
        system=system,
        photo_angle_unit=unit,
        mounting=mounting,
        misalignment=tuple(np.degrees(TRUE_E)),
        output=str(eo),
    )
    pipeline.convert(settings)
    conv = conventions.get_any(system)
    photo = read_photo_csv(str(eo), unit, conv.angle_names)
    noisy = photo.angles + rng.standard_normal((len(photo.ids), 3)) * to_rad(np.array(PHOTO_NOISE_GON), "gon")
    photo_csv = _write_photo(tmp_path / "PHOTO.csv", photo.ids, conv.angle_names, from_rad(np.angle(np.exp(1j * noisy)), unit))
    ins_csv = _write_ins(tmp_path / "INS.csv", ins, raw_ins)
    return ins_csv, photo_csv, unit, conv


@pytest.mark.parametrize("mounting", MOUNTINGS)
@pytest.mark.parametrize("system", DETECT_SYSTEMS)
def test_detect_reports_the_mounting_convert_was_given(tmp_path, system, mounting):
    """Round trip: convert --mounting m, a bundle's noise, detect -> m, the system, its frame
    and units, as-given INS, the misalignment; DETECT.json's settings and verdict name
    setting 'mounting' = m. Before, 90 came back as 270 and 270 as 90 (detect turned the
    image axes by rot_z(m), convert by rot_z(m)^T)."""
    ins_csv, photo_csv, unit, conv = converted_block(tmp_path, system, mounting)
    report = detect_files(str(ins_csv), str(photo_csv), "EPSG:4979")
    best = report["best"]
    frame = conv.object_frame or "tangent"
    assert (best["system"], best["frame"], best["ins_angle_unit"], best["photo_angle_unit"]) == (system, frame, "deg", unit), report["verdict"]
    assert (best["mount_deg"], best["ins_variant"]) == (mounting, "as-given"), report["verdict"]
    assert report["fits"] is True and report["ambiguous"] is False, report["verdict"]
    np.testing.assert_allclose(best["misalignment_deg"], np.degrees(TRUE_E), atol=0.02)
    assert report["settings"] == {"system": system, "frame": frame, "ins_angle_unit": "deg", "photo_angle_unit": unit, "mounting": mounting}
    assert (f"setting 'mounting' = {mounting}" in report["verdict"]) == (mounting != 0), report["verdict"]


# the turns written out as the image axes they give (columns: the nominal image axes x, y, z
# in the turned image frame), not through rot_z: mounting 90 puts the image x axis along
# the nominal y axis (georef.camera's definition), so the nominal y axis is the new x
TURNS = {
    90: np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float),
    180: np.array([[-1, 0, 0], [0, -1, 0], [0, 0, 1]], float),
    270: np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),
}


@pytest.mark.parametrize("mounting", sorted(TURNS))
def test_detect_mounting_90_is_the_image_x_axis_along_the_nominal_y_axis(mounting):
    """Independent of convert: BLUH photo angles made with the image axes turned by hand
    (mounting 90: new x = nominal y, new y = -nominal x) are detected as that mounting."""
    turn = TURNS[mounting]
    becomes_x = {90: [0, 1, 0], 180: [-1, 0, 0], 270: [0, -1, 0]}[mounting]  # the nominal axis that is the new image x
    assert np.array_equal(turn @ becomes_x, [1, 0, 0]) and np.isclose(np.linalg.det(turn), 1.0)
    assert np.array_equal(image_from_body(conventions.get("bluh").image_from_body, mounting), turn @ conventions.get("bluh").image_from_body)
    rng = np.random.default_rng(mounting)
    ins, _, raw_ins = simulate_block(rng, "bluh", "tangent", "EPSG:4979", 51.4, 7.15, 2000.0)
    frame = make_object_frame("tangent", ins.position_crs, block_centre(ins))
    conv = conventions.get("bluh")
    body_from_object = chain.body_from_object(ins.roll, ins.pitch, ins.heading, frame.object_from_nav(ins.lat, ins.lon))
    c = turn @ conv.image_from_body @ chain.misalignment_matrix(TRUE_E, "exact") @ body_from_object
    photo = np.stack(conv.angles(c), -1) + rng.standard_normal((len(ins), 3)) * np.radians(0.0027)
    d = detect_candidates(ins, AngleTable(ins.ids, from_rad(np.angle(np.exp(1j * photo)), "gon")), raw_ins, systems=("bluh",))
    assert (d.best.system, d.best.mount_deg, d.best.ins_variant) == ("bluh", mounting, "as-given")
    assert d.fits and not d.ambiguous
    np.testing.assert_allclose(np.degrees(d.best.misalignment), np.degrees(TRUE_E), atol=0.02)
    assert f"setting 'mounting' = {mounting}" in detection_json(d)["verdict"]


def test_cli_detect_prints_the_mounting_flag_to_use(tmp_path, capsys):
    """detect's stdout names the flags that read the files as the winner does (settings
    shown as flags), with --mounting 90, and DETECT.json the settings as project keys."""
    ins_csv, photo_csv, unit, _ = converted_block(tmp_path, "bluh", 90)
    out = tmp_path / "DETECT.json"
    assert dgeo(["detect", "--ins", str(ins_csv), "--photo", str(photo_csv), "--crs", "EPSG:4979", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "camera turned 90 deg: --mounting 90" in text and "setting '" not in text, text
    assert "/ photo gon / mounting 90 deg" in text
    assert "settings for convert, calibrate, compare, bundle: --system bluh --frame tangent --ins-angle-unit deg --photo-angle-unit gon --mounting 90" in text
    doc = json.loads(out.read_text())
    assert doc["settings"]["mounting"] == 90 and doc["best"]["mount_deg"] == 90
    assert "setting 'mounting' = 90" in doc["verdict"]
