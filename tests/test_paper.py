"""The paper's own numbers (Baeumker & Heimes 2001, Tables 4 and 5): a reference no one here wrote.

Table 5 prints the misalignments adjusted from all 28 photos and, for 9 of them, the
residuals delta = photogrammetric - computed. With the printed misalignments and the
first-order model the paper used, the chain must reproduce every printed residual to
2e-4 gon (the print has 4 decimals: 5e-5 gon rounding, plus the INS angles' 0.01 deg
rounding that the paper's computation did not have). The linear adjustment of the 9
printed photos must land within 0.005 deg of the printed values (which came from 28).
"""

import json

import numpy as np
import pytest

from dgeo_graph import cli
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.estimate.problem import calibrate_linear, make_problem
from dgeo_graph.io.files import read_ins_csv, read_photo_csv
from dgeo_graph.units import from_rad, to_rad

PAPER = DATA_DIR / "paper"
PUBLISHED = json.loads((PAPER / "published.json").read_text())
ORIGIN = tuple(PUBLISHED["origin"][k] for k in ("easting", "northing", "height"))
RESIDUAL_TOL_GON = 2e-4
MISALIGNMENT_TOL_DEG = 0.005


def printed_residuals_gon():
    rows = np.genfromtxt(PAPER / "table5_photo.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    return {str(r["id"]): np.array([r["dphi"], r["domega"], r["dkappa"]]) for r in rows}


@pytest.fixture(scope="module")
def problem():
    ins = read_ins_csv(PAPER / "table4_ins.csv", "EPSG:31466", "deg")
    photo = read_photo_csv(PAPER / "table5_photo.csv", "gon")
    return make_problem(ins, photo, "bluh", "tangent", ORIGIN)


def test_table5_residuals_reproduced_with_printed_misalignment(problem):
    e = to_rad(PUBLISHED["misalignment_deg"], "deg")
    residuals = from_rad(problem.residuals(e, "first-order"), "gon")
    printed = printed_residuals_gon()
    assert len(problem.ids) == 9
    for pid, r in zip(problem.ids, residuals):
        np.testing.assert_allclose(r, printed[pid], atol=RESIDUAL_TOL_GON, rtol=0, err_msg=f"photo {pid}")


def test_table5_needs_the_first_order_model(problem):
    """The exact rotation gives residuals up to ~6e-4 gon off the print: the model matters."""
    e = to_rad(PUBLISHED["misalignment_deg"], "deg")
    residuals = from_rad(problem.residuals(e, "exact"), "gon")
    printed = printed_residuals_gon()
    worst = max(np.max(np.abs(r - printed[pid])) for pid, r in zip(problem.ids, residuals))
    assert 3e-4 < worst < 1e-3


def test_table5_needs_the_tangent_frame_at_point_0(problem):
    """A frame or sign mix-up shows: without the misalignment the residuals are ~0.3 gon."""
    residuals = from_rad(problem.residuals(np.zeros(3), "first-order"), "gon")
    assert np.max(np.abs(residuals)) > 0.1


def test_linear_adjustment_of_the_nine_photos(problem):
    result = calibrate_linear(problem)
    e_deg = from_rad(result.misalignment, "deg")
    np.testing.assert_allclose(e_deg, PUBLISHED["misalignment_deg"], atol=MISALIGNMENT_TOL_DEG, rtol=0)
    # the 9-photo residual level matches the paper's 28-photo Std.dev. row within 15 %
    np.testing.assert_allclose(from_rad(result.residual_std, "gon"), PUBLISHED["residual_std_gon"], rtol=0.15)


def test_paper_through_the_cli_flags(tmp_path, capsys):
    out = tmp_path / "RESULT.json"
    argv = [
        "calibrate",
        "--ins", str(PAPER / "table4_ins.csv"),
        "--photo", str(PAPER / "table5_photo.csv"),
        "--crs", "EPSG:31466", "--system", "bluh", "--frame", "tangent",
        "--origin", ",".join(str(v) for v in ORIGIN),
        "--method", "linear", "--ins-angle-unit", "deg", "--photo-angle-unit", "gon",
        "-o", str(out),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    result = json.loads(out.read_text())
    np.testing.assert_allclose(result["misalignment_deg"], PUBLISHED["misalignment_deg"], atol=MISALIGNMENT_TOL_DEG, rtol=0)
    assert result["method"] == "linear" and result["misalignment_model"] == "first-order"
    assert {p["id"] for p in result["photos"]} == set(printed_residuals_gon())
    for key in ("misalignment_gon", "misalignment_std_deg", "s0", "residual_std_gon"):
        assert key in result


def test_paper_through_the_project_file_and_convert_with_calibration(tmp_path):
    result_path = tmp_path / "RESULT.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(result_path)]) == 0
    # convert with the printed misalignment, first-order: the EO angles + printed residuals = photo angles
    eo_path = tmp_path / "EO.csv"
    argv = [
        "convert", str(PAPER / "table4_ins.csv"), "--crs", "EPSG:31466", "--system", "bluh",
        "--origin", ",".join(str(v) for v in ORIGIN),
        "--misalignment", ",".join(str(v) for v in PUBLISHED["misalignment_deg"]),
        "--misalignment-unit", "deg", "--misalignment-model", "first-order",
        "--photo-angle-unit", "gon", "-o", str(eo_path),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    eo = np.genfromtxt(eo_path, delimiter=",", names=True, dtype=None, encoding="utf-8", skip_header=1)  # the units' comment
    photo = np.genfromtxt(PAPER / "table5_photo.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert list(eo.dtype.names) == ["id", "easting", "northing", "height", "phi", "omega", "kappa"]
    for row_eo, row_photo in zip(eo, photo):
        assert row_eo["id"] == row_photo["id"]
        computed = np.array([row_eo["phi"], row_eo["omega"], row_eo["kappa"]])
        observed = np.array([row_photo["phi"], row_photo["omega"], row_photo["kappa"]])
        printed = np.array([row_photo["dphi"], row_photo["domega"], row_photo["dkappa"]])
        np.testing.assert_allclose(observed - computed, printed, atol=RESIDUAL_TOL_GON, rtol=0)
    # and with --calibration: the adjusted misalignment and its model come from RESULT.json
    eo2_path = tmp_path / "EO2.csv"
    argv = [
        "convert", str(PAPER / "project.toml"), "--calibration", str(result_path), "-o", str(eo2_path),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    eo2 = np.genfromtxt(eo2_path, delimiter=",", names=True, dtype=None, encoding="utf-8", skip_header=1)
    result = json.loads(result_path.read_text())
    for row_eo, rec in zip(eo2, result["photos"]):
        observed = photo[photo["id"] == row_eo["id"]][0]
        d = np.array([observed["phi"] - row_eo["phi"], observed["omega"] - row_eo["omega"], observed["kappa"] - row_eo["kappa"]])
        np.testing.assert_allclose(d, rec["residual_gon"], atol=1e-9, rtol=0)
