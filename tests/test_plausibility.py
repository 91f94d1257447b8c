"""Plausibility of what a user gives: an empty setting 'estimate' is refused (``none`` is the
way to estimate nothing); a misalignment beyond the mounting's neighbourhood (10 deg) and a
lever arm longer than 50 m draw one warning wherever they are given (dgeo convert's settings
and --calibration file, streamed or not; the bundle's start values; dgeo georef's
calibration); a misalignment that is a turn about the camera axis names the mounting that
expresses it, and that mounting gives the same EO."""

import json

import numpy as np
import pytest

from dgeo_graph import cli
from dgeo_graph.datasets import DATA_DIR, PAPER_DIR
from dgeo_graph.errors import InputError
from dgeo_graph.estimate.result import IMPLAUSIBLE_LEVER_ARM_M, IMPLAUSIBLE_MISALIGNMENT_DEG, lever_arm_warning, misalignment_size_warning
from dgeo_graph.project.settings import check_value

LAB = DATA_DIR / "lab_bundle"
PAPER = PAPER_DIR / "project.toml"
CHOICES = ("misalignment", "lever-arm", "focal", "principal-point", "radial", "tangential")


def eo_table(path):
    """(ids, positions (N, 3), angles (N, 3) [gon]) of an EO CSV (its comment line skipped)."""
    rows = [line.split(",") for line in path.read_text().splitlines()[2:]]
    return [r[0] for r in rows], np.array([[float(v) for v in r[1:4]] for r in rows]), np.array([[float(v) for v in r[4:7]] for r in rows])


def run_ok(argv, capsys, output):
    """Exit 0, the output written; the warning lines of stderr."""
    assert cli.main([str(a) for a in argv]) == 0
    err = capsys.readouterr().err
    assert output.exists() and "Traceback" not in err, err
    return [line for line in err.splitlines() if line.startswith("dgeo: warning: ")]


def run_failing(argv, capsys, *outputs):
    assert cli.main([str(a) for a in argv]) == 1
    err = capsys.readouterr().err
    assert err.startswith("dgeo: error: ") and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not any(out.exists() for out in outputs)
    return err


# --------------------------------------------------------------------------------------
# setting 'estimate'
# --------------------------------------------------------------------------------------


def test_an_empty_estimate_is_refused_on_the_command_line(tmp_path, capsys):
    """The defect: --estimate "" was taken as none, and BUNDLE.json showed sigma 0 as if the
    fixed start values had been estimated."""
    out = tmp_path / "B.json"
    err = run_failing(["bundle", LAB / "project.toml", "--estimate", "", "-o", out], capsys, out)
    assert "'estimate'" in err and "empty" in err and all(c in err for c in CHOICES) and "none" in err, err


def test_an_empty_estimate_is_refused_in_a_project_file(tmp_path, capsys):
    import shutil

    folder = tmp_path / "lab"
    shutil.copytree(LAB, folder)
    text = (folder / "project.toml").read_text().replace("[bundle]\n", '[bundle]\nestimate = ""\n')
    (folder / "project.toml").write_text(text)
    out = tmp_path / "B.json"
    err = run_failing(["bundle", folder / "project.toml", "-o", out], capsys, out)
    assert "project.toml" in err and "'estimate'" in err and "empty" in err


@pytest.mark.parametrize("value", ["", " ", ",", [], [""], "misalignment,", "misalignment,,lever-arm", "none,misalignment", ["none", "focal"]])
def test_estimate_values_that_say_nothing_clearly_are_refused(value):
    with pytest.raises(InputError) as info:
        check_value("p.toml", "estimate", value)
    assert info.value.key == "estimate" and "none to estimate nothing" in str(info.value) and "misalignment, lever-arm" in str(info.value)


def test_none_still_estimates_nothing():
    assert check_value("p.toml", "estimate", "none") == () == check_value("p.toml", "estimate", ["none"])
    assert check_value("p.toml", "estimate", " lever-arm , misalignment ") == ("misalignment", "lever-arm")


# --------------------------------------------------------------------------------------
# the checks
# --------------------------------------------------------------------------------------


def test_misalignment_size_bound():
    assert misalignment_size_warning(np.radians([0, 0, IMPLAUSIBLE_MISALIGNMENT_DEG * 0.999]), "s") is None
    w = misalignment_size_warning(np.radians([IMPLAUSIBLE_MISALIGNMENT_DEG * 1.001, 0, 0]), "setting 'misalignment'")
    assert w.startswith("setting 'misalignment': ") and "beyond the mounting's neighbourhood (10 deg)" in w and "turn" not in w
    # a turn about the camera axis (INS body z in every system): without a system, the setting only
    for e_deg, turn in (((0, 0, 90), 90), ((0, 0, -90), 90), ((0.5, -0.3, 180), 180), ((2, 0, 265), 90)):
        w = misalignment_size_warning(np.radians(e_deg), "s")
        assert f"a turn by {turn} deg about the camera axis" in w and "setting 'mounting' (0|90|180|270 deg)" in w, (e_deg, w)
    # a turn about another axis is no mounting
    for e_deg in ((90, 0, 0), (0, 90, 0), (0, 45, 45)):
        assert "turn" not in misalignment_size_warning(np.radians(e_deg), "s")


def test_lever_arm_bound():
    assert lever_arm_warning([IMPLAUSIBLE_LEVER_ARM_M * 0.999, 0, 0], "s") is None
    w = lever_arm_warning([0, 0, -IMPLAUSIBLE_LEVER_ARM_M * 1.001], "setting 'lever_arm'")
    assert w.startswith("setting 'lever_arm': ") and "50 m" in w and "metres" in w


# --------------------------------------------------------------------------------------
# dgeo convert
# --------------------------------------------------------------------------------------


def test_convert_warns_on_a_misalignment_beyond_the_mounting(tmp_path, capsys):
    """The streamed path (an INS file to an EO CSV, no lever arm, no mounting): one warning, exit
    0, the EO written; a plausible misalignment draws none."""
    out = tmp_path / "EO.csv"
    warnings = run_ok(["convert", PAPER, "--misalignment", "90,0,0", "-o", out], capsys, out)
    assert len(warnings) == 1 and "--misalignment" in warnings[0] and "|e| = 90 deg" in warnings[0] and "10 deg" in warnings[0], warnings
    out.unlink()
    assert run_ok(["convert", PAPER, "--misalignment", "0.5,-0.4,1.2", "-o", out], capsys, out) == []


@pytest.mark.parametrize(
    "project, system, e_deg",
    [
        (PAPER, "bluh", (0, 0, 90)),
        (PAPER, "patb", (0, 0, -90)),
        (PAPER, "bluh", (0, 0, 180)),
        (LAB / "project.toml", "bluh", (0, 0, 90)),
        (LAB / "project.toml", "patb", (0, 0, -90)),
        (LAB / "project.toml", "opk", (0, 0, 180)),
    ],
)
def test_a_turn_about_the_camera_axis_names_the_mounting_that_expresses_it(tmp_path, capsys, project, system, e_deg):
    """The warning names a mounting; converting with that mounting and no misalignment gives the
    same angles (to 1e-9 gon) as converting with the misalignment: the mounting it names is the
    right one (the lab project is mounted at 90 deg already: streamed and unstreamed paths)."""
    out, again = tmp_path / "EO.csv", tmp_path / "EO_MOUNTED.csv"
    flags = ["--system", system, "--misalignment-unit", "deg"]
    warnings = run_ok(["convert", project, *flags, "--misalignment", ",".join(map(str, e_deg)), "-o", out], capsys, out)
    assert len(warnings) == 1 and "a turn by" in warnings[0] and "--mounting " in warnings[0], warnings
    mounting = int(warnings[0].split("--mounting ")[1].split()[0])
    assert run_ok(["convert", project, "--system", system, "--mounting", str(mounting), "-o", again], capsys, again) == []
    (ids_a, pos_a, ang_a), (ids_b, pos_b, ang_b) = eo_table(out), eo_table(again)
    assert ids_a == ids_b and len(ids_a) >= 9
    np.testing.assert_array_equal(pos_a, pos_b)
    assert np.max(np.abs((ang_a - ang_b + 200.0) % 400.0 - 200.0)) < 1e-9


def test_convert_warns_on_a_lever_arm_beyond_50_m(tmp_path, capsys):
    out = tmp_path / "EO.csv"
    warnings = run_ok(["convert", PAPER, "--lever-arm", "1e6,0,0", "-o", out], capsys, out)
    assert len(warnings) == 1 and "--lever-arm" in warnings[0] and "|l| = 1e+06 m" in warnings[0] and "50 m" in warnings[0], warnings
    out.unlink()
    assert run_ok(["convert", PAPER, "--lever-arm", "0.5,-0.2,1.5", "-o", out], capsys, out) == []


def test_convert_checks_the_values_of_a_calibration_file(tmp_path, capsys):
    """A RESULT.json's misalignment (streamed path) and a BUNDLE.json's lever arm (projection
    centres: the full path), each named by the file."""
    result = tmp_path / "RESULT.json"
    result.write_text(json.dumps({"misalignment_deg": [25.0, 0.0, 0.0], "misalignment_model": "exact"}))
    out = tmp_path / "EO.csv"
    warnings = run_ok(["convert", PAPER, "--calibration", result, "-o", out], capsys, out)
    assert len(warnings) == 1 and str(result) in warnings[0] and "|e| = 25 deg" in warnings[0], warnings
    bundle = tmp_path / "BUNDLE.json"
    bundle.write_text(json.dumps({"misalignment_deg": [0.1, 0.2, 0.3], "misalignment_model": "exact", "lever_arm_m": [120.0, 0.0, 0.0]}))
    out.unlink()
    warnings = run_ok(["convert", PAPER, "--calibration", bundle, "-o", out], capsys, out)
    assert len(warnings) == 1 and str(bundle) in warnings[0] and "|l| = 120 m" in warnings[0], warnings


def test_convert_to_an_export_warns_too(tmp_path, capsys):
    out = tmp_path / "pix4d.csv"
    warnings = run_ok(["convert", PAPER, "--misalignment", "0,30,0", "--to", "pix4d", "-o", out], capsys, out)
    assert len(warnings) == 1 and "|e| = 30 deg" in warnings[0], warnings


# --------------------------------------------------------------------------------------
# dgeo bundle's start values, dgeo georef's calibration
# --------------------------------------------------------------------------------------


def test_bundle_start_values_are_checked(tmp_path, capsys):
    """A start lever arm of 60 m (the bundle still finds the true one) and a start misalignment
    of 12 deg: one warning each, exit 0, in BUNDLE.json's warnings too."""
    out = tmp_path / "B.json"
    warnings = run_ok(["bundle", LAB / "project.toml", "--lever-arm", "60,0,0", "-o", out, "-q"], capsys, out)
    assert len(warnings) == 1 and "--lever-arm (the bundle's start value)" in warnings[0] and "|l| = 60 m" in warnings[0], warnings
    report = json.loads(out.read_text())
    assert any("|l| = 60 m" in w for w in report["warnings"])
    out.unlink()
    warnings = run_ok(["bundle", LAB / "project.toml", "--misalignment", "12,0,0", "--estimate", "misalignment", "-o", out, "-q"], capsys, out)
    # (the lever arm held at 0 m, 0.12 m from the truth, also makes data snooping flag observations: a warning of its own)
    warnings = [w for w in warnings if "start value" in w]
    assert len(warnings) == 1 and "--misalignment (the bundle's start value)" in warnings[0] and "|e| = 12 deg" in warnings[0], warnings


def test_georef_checks_its_calibration_and_lever_arm(tmp_path, capsys):
    aerial = DATA_DIR / "aerial_georef"
    result = tmp_path / "RESULT.json"
    result.write_text(json.dumps({"misalignment_deg": [0.2126, 0.3138, 0.0989], "misalignment_model": "exact", "settings": {"system": "bluh"}}))
    out = tmp_path / "G.json"
    warnings = run_ok(["georef", aerial / "project.toml", "--calibration", result, "--lever-arm", "0,75,0", "-o", out], capsys, out)
    assert len(warnings) == 1 and "--lever-arm: the lever arm |l| = 75 m" in warnings[0], warnings
