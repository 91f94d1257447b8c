"""A sigma setting and per-photo sigma columns of the same input: the one not used is named
in a warning (defect: the bundle dropped --position-sigma and --ins-sigma silently where the
INS file has sigma columns; the angle calibration dropped the columns silently where the
settings give sigmas)."""

from __future__ import annotations

import csv
import json
import os
import shutil

import pytest

from dgeo_graph.cli.command import main

DATASETS = os.path.join(os.path.dirname(__file__), os.pardir, "datasets")


def _copy(tmp_path, name):
    folder = tmp_path / name
    shutil.copytree(os.path.join(DATASETS, name), folder)
    return folder


def _bundle(tmp_path, folder, *flags, name="B.json"):
    out = tmp_path / name
    rc = main(["bundle", str(folder / "project.toml"), "-o", str(out), *flags])
    assert rc == 0
    return json.loads(out.read_text())


def test_the_bundle_names_the_sigma_settings_its_ins_columns_override(tmp_path, capsys):
    folder = _copy(tmp_path, "lab_bundle")
    plain = _bundle(tmp_path, folder)
    capsys.readouterr()
    given = _bundle(tmp_path, folder, "--position-sigma", "0.5,0.5,0.5", "--ins-sigma", "0.5,0.5,0.5", name="G.json")
    err = capsys.readouterr().err
    ins = str(folder / "INS.csv")
    position = f"dgeo: warning: --position-sigma (0.5, 0.5, 0.5 m) is not used: {ins} has per-photo sigma_easting, sigma_northing, sigma_height, which win"
    attitude = f"dgeo: warning: --ins-sigma (0.5, 0.5, 0.5 deg) is not used: {ins} has per-photo attitude sigma columns, which win"
    assert position in err.splitlines() and attitude in err.splitlines(), err
    assert sum("is not used" in w for w in given["warnings"]) == 2 and not any("is not used" in w for w in plain["warnings"])
    # the columns were used: sigmas of 0.5 m and 0.5 deg would have moved the result
    assert given["misalignment_deg"] == plain["misalignment_deg"] and given["lever_arm_m"] == plain["lever_arm_m"]


def test_the_bundle_uses_the_settings_without_warning_where_the_file_has_no_sigma_columns(tmp_path, capsys):
    folder = _copy(tmp_path, "lab_bundle")
    ins = folder / "INS.csv"
    with open(ins, newline="") as fh:
        rows = list(csv.DictReader(fh))
    keep = [k for k in rows[0] if not k.startswith("sigma_")]
    with open(ins, "w", newline="") as fh:
        writer = csv.DictWriter(fh, keep, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    a = _bundle(tmp_path, folder, "--position-sigma", "0.002,0.002,0.002", "--ins-sigma", "0.005,0.005,0.01", name="A.json")
    b = _bundle(tmp_path, folder, "--position-sigma", "0.2,0.2,0.2", "--ins-sigma", "0.5,0.5,0.5", name="B.json")
    assert "is not used" not in capsys.readouterr().err
    assert a["misalignment_std_deg"] != b["misalignment_std_deg"]  # the settings are the sigmas now


def _lab_demo_with_ins_sigma_columns(tmp_path):
    folder = _copy(tmp_path, "lab_demo")
    ins = folder / "INS.csv"
    with open(ins, newline="") as fh:
        rows = list(csv.DictReader(fh))
    columns = [*rows[0], "sigma_roll", "sigma_pitch", "sigma_heading"]
    for row in rows:
        row.update(sigma_roll="0.003", sigma_pitch="0.003", sigma_heading="0.006")
    with open(ins, "w", newline="") as fh:
        writer = csv.DictWriter(fh, columns)
        writer.writeheader()
        writer.writerows(rows)
    return folder


@pytest.mark.parametrize("command", ["calibrate", "compare"])
def test_the_angle_calibration_names_the_ins_columns_its_setting_overrides(tmp_path, capsys, command):
    folder = _lab_demo_with_ins_sigma_columns(tmp_path)
    argv = [command, str(folder / "project.toml")] + (["--method", "nonlinear"] if command == "calibrate" else [])
    assert main([*argv, "-o", str(tmp_path / "columns.json")]) == 0
    assert "overrides" not in capsys.readouterr().err
    assert main([*argv, "--ins-sigma", "0.01,0.01,0.02", "-o", str(tmp_path / "setting.json")]) == 0
    err = capsys.readouterr().err
    expected = f"dgeo: warning: --ins-sigma (0.01, 0.01, 0.02 deg) overrides the per-photo attitude sigmas of {folder / 'INS.csv'} (they are not used)"
    assert expected in err.splitlines(), err
    columns, setting = (json.loads((tmp_path / n).read_text()) for n in ("columns.json", "setting.json"))
    assert columns != setting  # the setting's sigmas were used


def test_a_linear_calibration_says_nothing_of_sigmas_it_does_not_use(tmp_path, capsys):
    folder = _lab_demo_with_ins_sigma_columns(tmp_path)
    toml = folder / "project.toml"
    toml.write_text(toml.read_text() + "ins_sigma = [0.01, 0.01, 0.02]\n")
    assert main(["calibrate", str(toml), "-o", str(tmp_path / "R.json")]) == 0
    assert "overrides" not in capsys.readouterr().err


def test_the_angle_calibration_names_the_photo_columns_its_setting_overrides(tmp_path, capsys):
    folder = _copy(tmp_path, "lab_demo")
    photo = folder / "PHOTO.csv"
    with open(photo, newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(photo, "w", newline="") as fh:
        writer = csv.DictWriter(fh, [*rows[0], "sigma_phi", "sigma_omega", "sigma_kappa"])
        writer.writeheader()
        writer.writerows(dict(row, sigma_phi="0.003", sigma_omega="0.003", sigma_kappa="0.011") for row in rows)
    argv = ["calibrate", str(folder / "project.toml"), "--method", "nonlinear", "--photo-sigma", "0.01,0.01,0.02"]
    assert main([*argv, "-o", str(tmp_path / "R.json")]) == 0
    expected = f"dgeo: warning: --photo-sigma (0.01, 0.01, 0.02 gon) overrides the per-photo photo angle sigmas of {photo} (they are not used)"
    assert expected in capsys.readouterr().err.splitlines()
