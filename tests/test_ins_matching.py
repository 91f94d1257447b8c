"""Whole-flight INS files: calibrate, compare and detect use the photos that have an INS
record; INS records without a photo are counted (``ins_records_unused``), photos without an
INS record are left out with one warning (``photos_without_ins``); setting
'require_all_ins' keeps the strict matching. Checked on the paper's own data (Tables 4, 5)."""

import json
import shutil

import pytest

from dgeo_graph import cli
from dgeo_graph.datasets import PAPER_DIR, PAPER_ORIGIN

ORIGIN = ",".join(str(v) for v in PAPER_ORIGIN)
#: other exposures of the flight: before, between and after the photos' rows, 2-5 km away
EXTRA = {
    0: "201,5702085.0,2581116.0,480.0,0.4,-0.2,61.0",
    4: "202,5703085.0,2583116.0,480.0,0.3,0.1,62.0",
    9: "203,5697085.0,2578116.0,480.0,-0.2,0.2,241.0",
}


@pytest.fixture()
def paper(tmp_path):
    ins, photo = tmp_path / "INS.csv", tmp_path / "PHOTO.csv"
    shutil.copy(PAPER_DIR / "table4_ins.csv", ins)
    shutil.copy(PAPER_DIR / "table5_photo.csv", photo)
    return ins, photo


def whole_flight(ins, folder):
    """The paper's INS file with the records of three exposures no photo was oriented of."""
    header, *rows = ins.read_text().splitlines()
    for at in sorted(EXTRA, reverse=True):
        rows.insert(at, EXTRA[at])
    path = folder / "INS_FLIGHT.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def without(path, ids, folder, name):
    header, *rows = path.read_text().splitlines()
    out = folder / name
    out.write_text("\n".join([header, *[r for r in rows if r.split(",")[0] not in ids]]) + "\n")
    return out


def run(argv, capsys, code=0):
    assert cli.main([str(a) for a in argv]) == code
    return capsys.readouterr()


def calibrate(ins, photo, out, capsys, *extra, code=0):
    argv = ["calibrate", "--ins", ins, "--photo", photo, "--crs", "EPSG:31466", "--system", "bluh", "-o", out, *extra]
    return run(argv, capsys, code)


@pytest.mark.parametrize("method", ["linear", "nonlinear"])
@pytest.mark.parametrize("origin", [("--origin", ORIGIN), ()], ids=["origin", "block-centre"])
def test_extra_ins_records_give_the_same_misalignment_and_are_counted(paper, tmp_path, capsys, method, origin):
    ins, photo = paper
    flight = whole_flight(ins, tmp_path)
    calibrate(ins, photo, tmp_path / "A.json", capsys, "--method", method, *origin)
    captured = calibrate(flight, photo, tmp_path / "B.json", capsys, "--method", method, *origin)
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("A.json", "B.json"))
    # the same numbers to the last bit: the extra records take no part (the default origin is the photos' centre)
    for key in ("misalignment_rad", "misalignment_std_deg", "residual_std_gon", "photos", "s0"):
        assert a[key] == b[key], key
    assert a["settings"]["origin_geodetic_deg"] == b["settings"]["origin_geodetic_deg"]
    assert (a["ins_records_unused"], a["photos_without_ins"]) == (0, 0)
    assert (b["ins_records_unused"], b["photos_without_ins"]) == (3, 0)
    assert b["warnings"] == a["warnings"] and not [ln for ln in captured.err.splitlines() if ln.startswith("dgeo: warning: ")]
    assert a["quality"] == b["quality"]  # (nonlinear with the default sigmas: suspect, s0 0.43, the same verdict)
    lines = [ln for ln in captured.out.splitlines() if "INS record(s) without a photo" in ln]
    assert lines == ["3 INS record(s) without a photo not used; 0 photo(s) without an INS record left out"]


def test_compare_and_detect_count_them_too(paper, tmp_path, capsys):
    ins, photo = paper
    flight = whole_flight(ins, tmp_path)
    out = run(
        ["compare", "--ins", flight, "--photo", photo, "--crs", "EPSG:31466", "--system", "bluh", "--origin", ORIGIN, "-o", tmp_path / "C.json"], capsys
    ).out
    report = json.loads((tmp_path / "C.json").read_text())
    assert (report["ins_records_unused"], report["photos_without_ins"], report["n_photos"]) == (3, 0, 9)
    assert "3 INS record(s) without a photo not used" in out
    run(["compare", "--ins", ins, "--photo", photo, "--crs", "EPSG:31466", "--system", "bluh", "--origin", ORIGIN, "-o", tmp_path / "C0.json"], capsys)
    plain = json.loads((tmp_path / "C0.json").read_text())
    assert plain["linear"]["misalignment_deg"] == report["linear"]["misalignment_deg"]
    assert plain["nonlinear"]["misalignment_deg"] == report["nonlinear"]["misalignment_deg"]
    out = run(["detect", "--ins", flight, "--photo", photo, "--crs", "EPSG:31466", "-o", tmp_path / "D.json"], capsys).out
    detect = json.loads((tmp_path / "D.json").read_text())
    run(["detect", "--ins", ins, "--photo", photo, "--crs", "EPSG:31466", "-o", tmp_path / "D0.json"], capsys)
    detect0 = json.loads((tmp_path / "D0.json").read_text())
    assert (detect["ins_records_unused"], detect["photos_without_ins"], detect["warnings"]) == (3, 0, [])
    assert detect["best"] == detect0["best"] and detect["n_photos"] == 9
    assert "3 INS record(s) without a photo not used" in out


@pytest.mark.parametrize("command", ["calibrate", "compare", "detect"])
def test_require_all_ins_refuses_with_the_old_message(paper, tmp_path, capsys, command):
    ins, photo = paper
    flight = whole_flight(ins, tmp_path)
    out = tmp_path / "OUT.json"
    argv = [command, "--ins", flight, "--photo", photo, "--crs", "EPSG:31466", "-o", out, "--require-all-ins"]
    if command != "detect":
        argv += ["--system", "bluh"]
    err = run(argv, capsys, code=1).err.strip()
    # the message of the strict matching before whole-flight files were accepted, then why it was strict
    assert err.startswith(f"dgeo: error: INS id(s) '201', '202', '203' of {flight} are not in {photo} (--require-all-ins")
    assert len(err.splitlines()) == 1 and not out.exists()


def test_require_all_ins_from_a_project_file(paper, tmp_path, capsys):
    ins, photo = paper
    whole_flight(ins, tmp_path)
    project = tmp_path / "project.toml"
    project.write_text(
        'ins = "INS_FLIGHT.csv"\nphoto = "PHOTO.csv"\ncrs = "EPSG:31466"\nsystem = "bluh"\n\n[calibrate]\nrequire_all_ins = true\noutput = "R.json"\n'
    )
    err = run(["calibrate", project], capsys, code=1).err
    assert "'201', '202', '203'" in err and "--require-all-ins" in err and not (tmp_path / "R.json").exists()


def test_photos_without_ins_are_left_out_with_one_warning(paper, tmp_path, capsys):
    ins, photo = paper
    gap = without(whole_flight(ins, tmp_path), {"104", "401"}, tmp_path, "INS_GAP.csv")  # an INS gap over two photos
    captured = calibrate(gap, photo, tmp_path / "R.json", capsys, "--origin", ORIGIN)
    result = json.loads((tmp_path / "R.json").read_text())
    # the same as calibrating the other seven photos alone
    seven = without(photo, {"104", "401"}, tmp_path, "PHOTO7.csv")
    calibrate(ins, seven, tmp_path / "R7.json", capsys, "--origin", ORIGIN)
    alone = json.loads((tmp_path / "R7.json").read_text())
    assert result["misalignment_rad"] == alone["misalignment_rad"] and result["photos"] == alone["photos"]
    assert (result["ins_records_unused"], result["photos_without_ins"], result["n_photos"]) == (3, 2, 7)
    warnings = [ln for ln in captured.err.splitlines() if ln.startswith("dgeo: warning:")]
    assert warnings == [
        f"dgeo: warning: {photo}: 2 photo(s) without an INS record in {gap} left out of the calibration: 104, 401 (--require-all-ins refuses them)"
    ]
    assert result["warnings"] == [w.removeprefix("dgeo: warning: ").replace("--require-all-ins", "setting 'require_all_ins'") for w in warnings]
    assert "3 INS record(s) without a photo not used; 2 photo(s) without an INS record left out" in captured.out
    # with --require-all-ins: refused, naming them
    err = calibrate(gap, photo, tmp_path / "S.json", capsys, "--require-all-ins", code=1).err
    assert "photo id(s) '104', '401'" in err and not (tmp_path / "S.json").exists()


def test_too_few_photos_with_ins_is_an_error_naming_the_others(paper, tmp_path, capsys):
    ins, photo = paper
    one = without(ins, {"102", "103", "104", "401", "402", "403", "404", "405"}, tmp_path, "INS1.csv")
    err = calibrate(one, photo, tmp_path / "R.json", capsys, code=1).err.strip()
    assert "1 photo in common" in err and "'102', '103', '104', '401', '402' and 3 more" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "R.json").exists()
