"""INS orientation files of a photogrammetric system's angles (``--ins-system opk|patb|bluh``):
the result equals the roll/pitch/heading route on the same data, and the angles' covariance
is carried over to first order (against a numerical derivative)."""

import json

import numpy as np
import pytest

from dgeo_graph import conventions
from dgeo_graph.cli import main as dgeo
from dgeo_graph.datasets.lab import simulate_lab, write_lab
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.georef import chain
from dgeo_graph.georef.ins_orientation import nav_from_body_of_orientation, roll_pitch_heading_covariance
from dgeo_graph.georef.origin import resolve_origin
from dgeo_graph.units import from_rad

ATOL_RAD = 1e-10


def _write_orientation(sim, path, system: str, frame_name: str, origin, unit: str = "deg"):
    """The INS attitude as ``system``'s angles with its nominal mounting (no misalignment),
    in the object frame the calibration uses."""
    conv = conventions.get(system)
    frame = make_object_frame(frame_name, sim.ins.position_crs, resolve_origin(sim.ins, origin))
    a = chain.photo_angles_from_ins(sim.ins.roll, sim.ins.pitch, sim.ins.heading, sim.ins.lat, sim.ins.lon, frame, conv)
    cols = sim.ins.position_crs.position_columns
    with open(path, "w") as fh:
        fh.write(",".join(("id", *cols, *conv.angle_names)) + "\n")
        for pid, p, row in zip(sim.ins.ids, sim.ins.positions, from_rad(np.stack(a, -1), unit)):
            fh.write(",".join((pid, *(repr(float(v)) for v in p), *(repr(float(v)) for v in row))) + "\n")


@pytest.mark.parametrize("ins_system", ["opk", "patb", "bluh"])
@pytest.mark.parametrize("method, frame", [("linear", "tangent"), ("nonlinear", "tangent"), ("linear", "grid")])
def test_an_ins_orientation_file_calibrates_like_roll_pitch_heading(tmp_path, ins_system, method, frame):
    sim = simulate_lab(np.random.default_rng(11), frame=frame)
    write_lab(sim, tmp_path)
    # write the INS records back exactly (write_lab rounds to 1e-9 deg), then the orientation file
    rph = tmp_path / "INS_exact.csv"
    cols = sim.ins.position_crs.position_columns
    with open(rph, "w") as fh:
        fh.write(",".join(("id", *cols, "roll", "pitch", "heading")) + "\n")
        for pid, p, a in zip(sim.ins.ids, sim.ins.positions, np.degrees(np.stack([sim.ins.roll, sim.ins.pitch, sim.ins.heading], -1))):
            fh.write(",".join((pid, *(repr(float(v)) for v in p), *(repr(float(v)) for v in a))) + "\n")
    opk = tmp_path / "INS_opk.csv"
    _write_orientation(sim, opk, ins_system, frame, sim.origin)
    common = [
        "--photo",
        str(tmp_path / "PHOTO.csv"),
        "--crs",
        "EPSG:31466",
        "--system",
        "bluh",
        "--frame",
        frame,
        "--origin",
        ",".join(repr(v) for v in sim.origin),
        "--method",
        method,
    ]
    if method == "nonlinear":
        common += ["--ins-sigma", "0.005,0.005,0.025"]
    assert dgeo(["calibrate", "--ins", str(rph), *common, "-o", str(tmp_path / "A.json")]) == 0
    assert dgeo(["calibrate", "--ins", str(opk), "--ins-system", ins_system, *common, "-o", str(tmp_path / "B.json")]) == 0
    a = json.loads((tmp_path / "A.json").read_text())
    b = json.loads((tmp_path / "B.json").read_text())
    np.testing.assert_allclose(b["misalignment_rad"], a["misalignment_rad"], rtol=0, atol=ATOL_RAD)
    np.testing.assert_allclose(b["misalignment_std_deg"], a["misalignment_std_deg"], rtol=1e-8)


def test_the_orientation_covariance_is_the_numerical_derivative_of_the_conversion():
    """Σ_rph = K Σ Kᵀ with K the derivative of (roll, pitch, heading) by the angles: checked
    column by column against central differences of the conversion itself."""
    rng = np.random.default_rng(5)
    n = 12
    conv = conventions.get("opk")
    angles = np.column_stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n), rng.uniform(-3, 3, n)])
    object_from_nav = np.broadcast_to(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]]), (n, 3, 3))
    roll, pitch, heading, _ = nav_from_body_of_orientation(angles, object_from_nav, conv)
    h = 1e-6
    k = np.empty((n, 3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        plus = np.stack(nav_from_body_of_orientation(angles + d, object_from_nav, conv)[:3], -1)
        minus = np.stack(nav_from_body_of_orientation(angles - d, object_from_nav, conv)[:3], -1)
        diff = plus - minus
        diff[:, 2] = (diff[:, 2] + np.pi) % (2 * np.pi) - np.pi
        k[:, :, j] = diff / (2 * h)
    sigma = np.radians([0.003, 0.004, 0.02])
    cov = np.diag(sigma**2)
    expected = k @ cov @ np.swapaxes(k, -1, -2)
    got = roll_pitch_heading_covariance(angles, np.broadcast_to(cov, (n, 3, 3)), roll, pitch, heading, conv)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-18)


def test_ins_system_mistakes_are_one_line(tmp_path, capsys):
    sim = simulate_lab(np.random.default_rng(2))
    write_lab(sim, tmp_path)
    out = tmp_path / "R.json"
    base = ["calibrate", "--photo", str(tmp_path / "PHOTO.csv"), "--crs", "EPSG:31466", "--system", "bluh", "-o", str(out)]
    assert dgeo([*base, "--ins", str(tmp_path / "INS.csv"), "--ins-system", "ypr"]) == 1
    err = capsys.readouterr().err
    assert "--ins-system" in err and "unknown system" in err and len(err.strip().splitlines()) == 1
    assert dgeo([*base, "--ins", str(tmp_path / "INS.csv"), "--ins-system", "opk"]) == 1  # roll/pitch/heading columns
    err = capsys.readouterr().err
    assert "phi" in err and "omega" in err and not out.exists()
