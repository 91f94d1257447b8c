"""The `dgeo` command: bad input gives one line naming file/line/column, exit 1, no output."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from dgeo_graph import cli
from dgeo_graph.datasets import PAPER_DIR, PAPER_ORIGIN

PAPER = PAPER_DIR
ORIGIN = ",".join(str(v) for v in PAPER_ORIGIN)


@pytest.fixture()
def paper_copy(tmp_path):
    ins = tmp_path / "INS.csv"
    photo = tmp_path / "PHOTO.csv"
    shutil.copy(PAPER / "table4_ins.csv", ins)
    shutil.copy(PAPER / "table5_photo.csv", photo)
    return ins, photo


def calibrate_argv(ins, photo, out, *extra):
    return [
        "calibrate", "--ins", str(ins), "--photo", str(photo), "--crs", "EPSG:31466", "--system", "bluh",
        "--origin", ORIGIN, "--method", "linear", "-o", str(out), *extra,
    ]  # fmt: skip


def run_failing(argv, capsys, out):
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert len(err.splitlines()) == 1, err
    assert err.startswith("dgeo: error: ")
    assert "Traceback" not in err
    assert not os.path.exists(out)
    leftovers = [f for f in os.listdir(os.path.dirname(out)) if f.startswith(".dgeo-")]
    assert not leftovers
    return err


def edit(path, transform):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(transform(lines)) + "\n")


def test_missing_column(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(ins, lambda ls: [",".join(c for i, c in enumerate(l.split(",")) if i != 6) for l in ls])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(ins) in err and "'heading'" in err


def test_nan_cell(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(photo, lambda ls: ls[:3] + [ls[3].replace("-1.1900", "nan", 1)] + ls[4:])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "line 4" in err and "'phi'" in err


def test_non_numeric_cell(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(ins, lambda ls: ls[:2] + [ls[2].replace("-1.45", "-1,45x", 1).replace(",45x", "x")] + ls[3:])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(ins) in err and "line 3" in err and "'roll'" in err and "not a number" in err


def test_empty_cell(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(photo, lambda ls: ls[:4] + [ls[4].replace("132.1000", "")] + ls[5:])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "line 5" in err and "'kappa'" in err


def test_duplicate_ids(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(photo, lambda ls: ls + [ls[2]])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "duplicate id '102'" in err and "line 3" in err


def test_ids_missing_in_one_file(paper_copy, tmp_path, capsys):
    # with --require-all-ins (the default uses the photos with an INS record: tests/test_ins_matching.py)
    ins, photo = paper_copy
    edit(ins, lambda ls: [l for l in ls if not l.startswith("403,")])
    edit(photo, lambda ls: [l for l in ls if not l.startswith("101,")])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json", "--require-all-ins"), capsys, tmp_path / "R.json")
    assert "'403'" in err and "'101'" in err and str(ins) in err and str(photo) in err


def test_angle_unit_that_cannot_be_right(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    out = tmp_path / "R.json"
    # headings of -28 deg read as radians: beyond 2*pi
    err = run_failing(calibrate_argv(ins, photo, out, "--ins-angle-unit", "rad"), capsys, out)
    assert str(ins) in err and "'heading'" in err and "line 2" in err and "rad" in err
    # kappa of 131 gon read as radians
    err = run_failing(calibrate_argv(ins, photo, out, "--photo-angle-unit", "rad"), capsys, out)
    assert str(photo) in err and "'kappa'" in err and "rad" in err


def test_unknown_crs(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    argv = calibrate_argv(ins, photo, tmp_path / "R.json")
    argv[argv.index("EPSG:31466")] = "EPSG:999999"
    err = run_failing(argv, capsys, tmp_path / "R.json")
    assert "EPSG:999999" in err and "CRS" in err


def test_crs_that_does_not_fit_the_columns(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    argv = calibrate_argv(ins, photo, tmp_path / "R.json")
    argv[argv.index("EPSG:31466")] = "EPSG:4979"
    err = run_failing(argv, capsys, tmp_path / "R.json")
    assert "'lat'" in err and "'lon'" in err and str(ins) in err


def test_empty_file(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    photo.write_text("")
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "empty" in err


def test_header_only(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(photo, lambda ls: ls[:1])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "no data rows" in err


def test_output_path_equal_to_an_input(paper_copy, capsys):
    ins, photo = paper_copy
    before = photo.read_text()
    code = cli.main(calibrate_argv(ins, photo, photo))
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "also an input" in err
    assert photo.read_text() == before
    code = cli.main(["convert", str(ins), "--crs", "EPSG:31466", "--system", "bluh", "-o", str(ins)])
    assert code == 1 and ins.exists()


def test_unknown_system(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    argv = calibrate_argv(ins, photo, tmp_path / "R.json")
    argv[argv.index("bluh")] = "bingo"
    err = run_failing(argv, capsys, tmp_path / "R.json")
    assert "'bingo'" in err and "bluh" in err and "patb" in err


def test_missing_input_file(tmp_path, capsys):
    err = run_failing(calibrate_argv(tmp_path / "nope.csv", PAPER / "table5_photo.csv", tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert "nope.csv" in err and "no such file" in err


def test_project_unknown_key(tmp_path, capsys):
    project = tmp_path / "p.toml"
    project.write_text((PAPER / "project.toml").read_text().replace('method = "linear"', 'method = "linear"\nmisalignmnet = [1, 2, 3]'))
    shutil.copy(PAPER / "table4_ins.csv", tmp_path)
    shutil.copy(PAPER / "table5_photo.csv", tmp_path)
    err = run_failing(["calibrate", project, "-o", tmp_path / "R.json"], capsys, tmp_path / "R.json")
    assert str(project) in err and "'misalignmnet'" in err


def test_project_wrong_type(tmp_path, capsys):
    project = tmp_path / "p.toml"
    project.write_text((PAPER / "project.toml").read_text().replace("origin = [2580116.0, 5700085.0, 107.0]", 'origin = "centre"'))
    err = run_failing(["calibrate", project, "-o", tmp_path / "R.json"], capsys, tmp_path / "R.json")
    assert "'origin'" in err and "3 finite numbers" in err


def test_flags_override_project(tmp_path):
    out_bluh = tmp_path / "bluh.json"
    out_patb = tmp_path / "patb.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(out_bluh)]) == 0
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "--system", "patb", "-o", str(out_patb)]) == 0
    bluh = json.loads(out_bluh.read_text())
    patb = json.loads(out_patb.read_text())
    assert bluh["settings"]["system"] == "bluh" and patb["settings"]["system"] == "patb"
    # the paper's angles are BLUH angles: read as PATB they fit far worse
    assert max(patb["residual_std_gon"]) > 10 * max(bluh["residual_std_gon"])


def test_bad_calibration_file(tmp_path, capsys):
    bad = tmp_path / "RESULT.json"
    bad.write_text(json.dumps({"misalignment_deg": [1, 2]}))
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", PAPER / "project.toml", "--calibration", bad, "-o", out], capsys, out)
    assert str(bad) in err and "misalignment" in err


def test_real_entry_point_prints_no_traceback(tmp_path):
    out = tmp_path / "EO.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dgeo_graph.cli",
            "convert",
            str(PAPER / "table4_ins.csv"),
            "--crs",
            "EPSG:31466",
            "--system",
            "bluh",
            "--ins-angle-unit",
            "rad",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_convert_writes_enough_digits(tmp_path):
    out = tmp_path / "EO.csv"
    assert cli.main(["convert", str(PAPER / "table4_ins.csv"), "--crs", "EPSG:31466", "--system", "patb", "--frame", "grid", "-o", str(out)]) == 0
    comment, *text = out.read_text().splitlines()
    assert comment == "# angles phi, omega, kappa [gon] (PATB, grid frame); positions easting, northing, height as read (DHDN / 3-degree Gauss-Kruger zone 2)"
    assert text[0] == "id,easting,northing,height,phi,omega,kappa"
    # positions are written back exactly as read; angles to 1e-10 gon
    assert text[1].split(",")[1:4] == ["2580117.1066", "5700088.2209", "107.2483"]
    assert all(len(c.split(".")[1]) >= 10 for c in text[1].split(",")[4:])


def test_demo_runs(capsys):
    assert cli.main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "28 photos" in out and "true misalignment" in out and "error [deg]" in out


def test_singular_photo_attitude_names_the_photo(tmp_path, capsys):
    ins = tmp_path / "INS.csv"
    ins.write_text("id,easting,northing,height,roll,pitch,heading\na,2580116,5700085,100,0,0,0\nb,2580117,5700085,100,0,90,0\n")
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", ins, "--crs", "EPSG:31466", "--system", "bluh", "-o", out], capsys, out)
    assert "'b'" in err and "'a'" not in err and "singular" in err


def test_tool_conventions_are_registered_without_importing_them():
    code = "from dgeo_graph import conventions; print(conventions.get('opk').name)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "opk", proc.stderr


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--ins-sigma=-1,0.005,0.025"], "--ins-sigma"),
        (["--photo-sigma=0,0,0", "--photo-sigma-unit", "gon"], "--photo-sigma"),
        (["--robust", "huber", "--robust-threshold", "0"], "--robust-threshold"),
        (["--blunder-threshold", "-2"], "--blunder-threshold"),
    ],
)
def test_nonlinear_settings_checked_in_the_users_units(paper_copy, tmp_path, capsys, extra, needle):
    ins, photo = paper_copy
    out = tmp_path / "R.json"
    argv = calibrate_argv(ins, photo, out, *extra)
    argv[argv.index("linear")] = "nonlinear"
    err = run_failing(argv, capsys, out)
    assert needle in err and "> 0" in err


def test_nonlinear_settings_from_a_project_file(tmp_path, capsys):
    shutil.copy(PAPER / "table4_ins.csv", tmp_path)
    shutil.copy(PAPER / "table5_photo.csv", tmp_path)
    project = tmp_path / "p.toml"
    project.write_text((PAPER / "project.toml").read_text().replace('method = "linear"', 'method = "nonlinear"\nins_sigma = [0.005, 0, 0.025]'))
    err = run_failing(["calibrate", project, "-o", tmp_path / "R.json"], capsys, tmp_path / "R.json")
    assert "'ins_sigma'" in err and "deg" in err


@pytest.mark.parametrize("command", ["calibrate", "compare"])
def test_output_folder_that_does_not_exist(tmp_path, capsys, command):
    out = tmp_path / "no" / "such" / "R.json"
    code = cli.main([command, str(PAPER / "project.toml"), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "does not exist" in err


def test_compare_with_a_bad_truth_file(tmp_path, capsys):
    truth = tmp_path / "truth.json"
    for content in ('{"misalignment_deg": [1, 2]}', '{"e": [1, 2, 3]}', "[1, 2, 3]"):
        truth.write_text(content)
        out = tmp_path / "C.json"
        err = run_failing(["compare", PAPER / "project.toml", "--truth", truth, "-o", out], capsys, out)
        assert str(truth) in err and "misalignment_deg" in err


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["calibrate", str(PAPER / "project.toml"), "--robust", "tukey", "-o", "x.json"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "tukey" in err and err.startswith("dgeo: error:")


def test_implausible_result_warns(tmp_path, capsys):
    """The warning goes to stderr (one 'dgeo: warning:' line) and RESULT.json, not stdout."""
    out = tmp_path / "R.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "--system", "patb", "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.out
    lines = [line for line in captured.err.splitlines() if line.startswith("dgeo: warning: ")]
    assert len(lines) == 1 and "far beyond" in lines[0]
    assert any("far beyond" in w for w in json.loads(out.read_text())["warnings"])
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.out + captured.err
    assert json.loads(out.read_text())["warnings"] == []


def test_system_aliases_of_the_registry_are_accepted(tmp_path):
    """pix4d-opk is an alias of opk (tool_conventions): the same EO file as --system opk."""
    outs = []
    for system in ("opk", "pix4d-opk", "OPK"):
        out = tmp_path / f"{system}.csv"
        assert cli.main(["convert", str(PAPER / "project.toml"), "--system", system, "--frame", "grid", "-o", str(out)]) == 0
        outs.append(out.read_text())
    assert outs[0] == outs[1] == outs[2]


@pytest.mark.parametrize("extra", [["--robust", "huber"], ["--exclude-blunders"], ["--ins-sigma", "0.01,0.01,0.05"], ["--photo-sigma-unit", "deg"]])
def test_nonlinear_flags_with_the_linear_method_are_an_error(paper_copy, tmp_path, capsys, extra):
    ins, photo = paper_copy
    out = tmp_path / "R.json"
    err = run_failing(calibrate_argv(ins, photo, out, *extra), capsys, out)
    assert extra[0] in err and "applies only to --method nonlinear" in err


@pytest.mark.parametrize("extra", [["--misalignment-model", "exact"], ["--misalignment-unit", "gon"]])
def test_calibration_file_and_an_explicit_model_or_unit_conflict(tmp_path, capsys, extra):
    result = tmp_path / "R.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(result)]) == 0
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", PAPER / "project.toml", "--calibration", result, *extra, "-o", out], capsys, out)
    assert extra[0] in err and "conflicts with --calibration" in err
    assert cli.main(["convert", str(PAPER / "project.toml"), "--calibration", str(result), "-o", str(out)]) == 0


@pytest.mark.parametrize("command", ["convert", "calibrate"])
def test_an_output_name_the_system_refuses_is_one_line_and_leaves_nothing(tmp_path, capsys, command):
    out = tmp_path / ("x" * 300 + ".out")
    code = cli.main([command, str(PAPER / "project.toml"), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "File name too long" in err and "Traceback" not in err, err
    assert os.listdir(tmp_path) == []


def test_a_closed_pipe_gives_no_traceback():
    proc = subprocess.run(f"{sys.executable} -m dgeo_graph.cli demo | head -1", shell=True, capture_output=True, text=True)
    assert proc.stdout.startswith("dgeo demo:") and "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


def test_a_row_with_more_cells_than_the_header_is_refused(paper_copy, tmp_path, capsys):
    """A decimal comma in one row shifts every later column of that row: refused, named."""
    ins, photo = paper_copy
    edit(photo, lambda ls: ls[:2] + [ls[2].replace("0.6900", "0,6900", 1)] + ls[3:])
    assert "0,6900" in photo.read_text()
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert str(photo) in err and "line 3" in err and "cells but the header names" in err


@pytest.mark.parametrize("sep", [";", "\t", "   "])
def test_semicolon_tab_and_blank_separated_files_read_like_csv(paper_copy, tmp_path, sep):
    ins, photo = paper_copy
    ref = tmp_path / "ref.json"
    assert cli.main(calibrate_argv(ins, photo, ref)) == 0
    for path in (ins, photo):
        edit(path, lambda ls: [sep.join(c.strip() for c in ln.split(",")) for ln in ls])
    out = tmp_path / "R.json"
    assert cli.main(calibrate_argv(ins, photo, out)) == 0
    assert json.loads(out.read_text())["misalignment_deg"] == json.loads(ref.read_text())["misalignment_deg"]


def test_a_calibration_flag_replaces_the_projects_misalignment(tmp_path, capsys):
    """Flags override the project file: --calibration replaces the project's misalignment,
    its unit and model; --misalignment replaces the project's calibration."""
    for name in ("table4_ins.csv", "table5_photo.csv"):
        shutil.copy(PAPER / name, tmp_path)
    result = tmp_path / "R.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(result)]) == 0
    project = tmp_path / "p.toml"
    project.write_text((PAPER / "project.toml").read_text() + 'misalignment = [1.0, 2.0, 3.0]\nmisalignment_unit = "gon"\nmisalignment_model = "exact"\n')
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert cli.main(["convert", str(project), "--calibration", str(result), "-o", str(a)]) == 0, capsys.readouterr().err
    assert cli.main(["convert", str(PAPER / "project.toml"), "--calibration", str(result), "-o", str(b)]) == 0
    assert a.read_text() == b.read_text()
    project.write_text((PAPER / "project.toml").read_text() + f'calibration = "{result}"\n')
    assert cli.main(["convert", str(project), "--misalignment", "0.2,0.3,0.1", "-o", str(a)]) == 0, capsys.readouterr().err
    assert cli.main(["convert", str(PAPER / "project.toml"), "--misalignment", "0.2,0.3,0.1", "-o", str(b)]) == 0
    assert a.read_text() == b.read_text()
    # both in one project file, or both as flags: a conflict
    project.write_text((PAPER / "project.toml").read_text() + f'calibration = "{result}"\nmisalignment = [1.0, 2.0, 3.0]\n')
    err = run_failing(["convert", project, "-o", tmp_path / "c.csv"], capsys, tmp_path / "c.csv")
    assert "give either --misalignment or --calibration" in err


def test_blank_separated_files_honour_quotes(paper_copy, tmp_path):
    """'"photo 101"' is one cell: quoted ids and headers of a blank-separated export."""
    ins, photo = paper_copy
    ref = tmp_path / "ref.json"
    assert cli.main(calibrate_argv(ins, photo, ref)) == 0
    for path in (ins, photo):
        edit(path, lambda ls: [" ".join(f'"{c.strip()}"' if k == 0 else c.strip() for k, c in enumerate(ln.split(","))) + "  " for ln in ls])
        edit(path, lambda ls: [ls[0]] + [ln.replace('"1', '"photo 1', 1) for ln in ls[1:]])
    assert '"photo 101"' in photo.read_text() and '"id"' in photo.read_text()
    out = tmp_path / "R.json"
    assert cli.main(calibrate_argv(ins, photo, out)) == 0
    doc = json.loads(out.read_text())
    assert doc["misalignment_deg"] == json.loads(ref.read_text())["misalignment_deg"]
    assert doc["photos"][0]["id"].startswith("photo 1")


def test_a_lat_lon_ins_file_read_with_a_projected_crs_says_so(tmp_path, capsys):
    ins = tmp_path / "INS.csv"
    ins.write_text("id,time,lat,lon,height,roll,pitch,heading\na,1,50,10,100,0,0,0\nb,2,50.001,10,100,0,0,0\n")
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", ins, "--crs", "EPSG:25832", "--system", "bluh", "-o", out], capsys, out)
    assert "has lat, lon, height columns (positions in a geographic CRS (EPSG:4979" in err and "expects columns 'easting', 'northing', 'height'" in err


def test_a_quote_in_a_comment_or_an_open_quote_loses_no_rows(paper_copy, tmp_path, capsys):
    """Blank-separated: a comment with a quote is a comment; a quote left open in a data row
    is an error naming that line (it must not swallow the rows after it)."""
    ins, photo = paper_copy
    ref = tmp_path / "ref.json"
    assert cli.main(calibrate_argv(ins, photo, ref)) == 0
    for path in (ins, photo):
        edit(path, lambda ls: [" ".join(c.strip() for c in ln.split(",")) for ln in ls])
    edit(ins, lambda ls: ls[:4] + ['# gap: GNSS outage "RTK lost'] + ls[4:])
    out = tmp_path / "R.json"
    assert cli.main(calibrate_argv(ins, photo, out)) == 0
    assert len(json.loads(out.read_text())["photos"]) == 9
    edit(ins, lambda ls: ls[:6] + [ls[6].replace(" ", ' "', 1)] + ls[7:])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "S.json"), capsys, tmp_path / "S.json")
    assert 'line 7: a quote (") opened in a cell is not closed on that line' in err


def test_tabs_in_a_blank_separated_file(paper_copy, tmp_path):
    ins, photo = paper_copy
    ref = tmp_path / "ref.json"
    assert cli.main(calibrate_argv(ins, photo, ref)) == 0
    for path in (ins, photo):  # header with blanks, rows with tabs
        edit(path, lambda ls: [" ".join(c.strip() for c in ls[0].split(","))] + ["\t".join(c.strip() for c in ln.split(",")) for ln in ls[1:]])
    out = tmp_path / "R.json"
    assert cli.main(calibrate_argv(ins, photo, out)) == 0
    assert json.loads(out.read_text())["misalignment_deg"] == json.loads(ref.read_text())["misalignment_deg"]


def test_line_numbers_count_only_real_line_ends(paper_copy, tmp_path, capsys):
    """A form feed (page break of an ASCII export) is not a line end: the bad cell is named
    on its own line."""
    ins, photo = paper_copy
    lines = photo.read_text().split("\n")
    lines[2] = "\x0c" + lines[2]  # line 3 begins with a page break
    lines[4] = lines[4].replace("132.1000", "x")  # line 5
    photo.write_text("\n".join(lines))
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert "line 5" in err and "'kappa'" in err, err


def test_an_open_quote_on_the_last_line_is_an_error(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(photo, lambda ls: ls[:-1] + [ls[-1].replace(",", ',"', 1)])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert f"line {len(photo.read_text().splitlines())}: a quote" in err, err


def test_a_combined_file_with_ins_sigma_columns_is_read_as_photo_file(paper_copy, tmp_path):
    """sigma_roll, sigma_pitch, sigma_heading of an INS beside phi, omega, kappa: extra
    columns of a photo file, ignored (not taken for the photo's angles' sigmas)."""
    ins, photo = paper_copy
    ref = tmp_path / "ref.json"
    assert cli.main(calibrate_argv(ins, photo, ref)) == 0
    edit(photo, lambda ls: [ls[0] + ",sigma_roll,sigma_pitch,sigma_heading"] + [ln + ",0.005,0.005,0.025" for ln in ls[1:]])
    out = tmp_path / "R.json"
    assert cli.main(calibrate_argv(ins, photo, out)) == 0
    assert json.loads(out.read_text())["misalignment_deg"] == json.loads(ref.read_text())["misalignment_deg"]


def test_a_system_flag_does_not_reuse_a_projects_photo_sigma_of_other_angles(tmp_path, capsys):
    for name in ("table4_ins.csv", "table5_photo.csv"):
        shutil.copy(PAPER / name, tmp_path)
    project = tmp_path / "p.toml"
    project.write_text(
        (PAPER / "project.toml")
        .read_text()
        .replace('system = "bluh"', 'system = "ypr"')
        .replace('frame = "tangent"\n', "")
        .replace("origin = [2580116.0, 5700085.0, 107.0]\n", "")
        + "photo_sigma = [0.011, 0.003, 0.003]\n"
    )
    out = tmp_path / "R.json"
    err = run_failing(["calibrate", project, "--system", "bluh", "--method", "nonlinear", "-o", out], capsys, out)
    assert "'photo_sigma' in the project file is in the order of its system ypr (yaw, pitch, roll)" in err
    assert cli.main(["calibrate", str(project), "--system", "bluh", "--method", "nonlinear", "--photo-sigma", "0.003,0.003,0.011", "-o", str(out)]) == 0
    assert (
        cli.main(
            ["calibrate", str(project), "--system", "patb", "--frame", "tangent", "--photo-sigma", "0.003,0.003,0.011", "--method", "nonlinear", "-o", str(out)]
        )
        == 0
    )


def test_a_project_file_that_is_not_utf8_text(tmp_path, capsys):
    project = tmp_path / "p.toml"
    project.write_bytes((PAPER / "project.toml").read_bytes()[:100] + b"\x80\x81 = 1\n")
    err = run_failing(["calibrate", project, "-o", tmp_path / "R.json"], capsys, tmp_path / "R.json")
    assert "not a text (UTF-8) TOML project file" in err


@pytest.mark.parametrize(
    "doc, message",
    [
        ('{"misalignment_deg": [NaN, 0, 0], "misalignment_model": "exact"}', "'misalignment_deg' must be a list of 3 finite numbers"),
        (
            '{"misalignment_deg": [0.5, -0.4, 1.2], "misalignment_model": "exact", "misalignment_rad": [1e400, 0, 0]}',
            "'misalignment_rad' must be a list of 3 finite numbers",
        ),
        (
            '{"misalignment_deg": [0.5, -0.4, 1.2], "misalignment_model": "exact", "misalignment_rad": [[1], 0, 0]}',
            "'misalignment_rad' must be a list of 3 finite numbers",
        ),
        (
            '{"misalignment_deg": [0.5, -0.4, 1.2], "misalignment_model": "exact", "misalignment_rad": [0.1, 0, 0]}',
            "keys 'misalignment_rad' and 'misalignment_deg' disagree",
        ),
    ],
)
def test_a_calibration_file_with_impossible_values(tmp_path, capsys, doc, message):
    result = tmp_path / "R.json"
    result.write_text(doc)
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", PAPER / "project.toml", "--calibration", result, "-o", out], capsys, out)
    assert message in err, err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--misalignment=1e300,0,0"], "--misalignment: the misalignment has |e| = 1e+300 deg; expected a rotation of at most 180 deg"),
        (["--misalignment=200,0,0"], "|e| = 200 deg"),
        (["--to", "colmap", "--camera=1e300,1e300,1e300"], "camera width and height must be 1..1000000 px"),
        (["--to", "opf", "--frame", "grid", "--camera=inf,1,1"], "--camera: expected 3 comma-separated finite numbers"),
    ],
)
def test_numbers_that_cannot_be_a_misalignment_or_a_camera(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    err = run_failing(["convert", PAPER / "project.toml", *extra, "-o", out], capsys, out)
    assert message in err, err


def test_a_sigma_that_is_zero_in_radians_is_one_line(tmp_path, capsys):
    out = tmp_path / "R.json"
    err = run_failing(["calibrate", PAPER / "project.toml", "--method", "nonlinear", "--ins-sigma=5e-324,5e-324,5e-324", "-o", out], capsys, out)
    assert "nonlinear settings: ins_sigma must be three positive standard deviations" in err, err


def test_a_truth_file_with_infinite_values(tmp_path, capsys):
    truth = tmp_path / "truth.json"
    truth.write_text('{"misalignment_deg": [1e400, 0, 0]}')
    out = tmp_path / "C.json"
    err = run_failing(["compare", PAPER / "project.toml", "--truth", truth, "-o", out], capsys, out)
    assert "'misalignment_deg' must be a list of 3 finite numbers" in err


@pytest.mark.skipif(not os.path.exists("/dev/null") or not os.path.exists("/dev/zero"), reason="needs /dev/null and /dev/zero")
@pytest.mark.parametrize("command", ["convert", "calibrate"])
def test_an_output_that_is_a_device_is_refused_not_replaced(tmp_path, capsys, command):
    """-o /dev/null: the atomic rename would have replaced the device node by a regular file
    (as root): refused before anything is computed, and /dev/null stays a device."""
    import stat

    code = cli.main([command, str(PAPER / "project.toml"), "-o", "/dev/null"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "/dev/null: is not a regular file" in err and len(err.splitlines()) == 1, err
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_an_endless_input_is_refused(tmp_path, capsys):
    out = tmp_path / "EO.csv"
    err = run_failing(["convert", "/dev/zero", "--crs", "EPSG:31466", "--system", "bluh", "-o", out], capsys, out)
    assert "/dev/zero: not a regular file" in err


def test_one_common_photo_is_not_a_calibration(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(ins, lambda ls: ls[:2])
    edit(photo, lambda ls: ls[:2])
    for argv in (calibrate_argv(ins, photo, tmp_path / "R.json"), ["detect", "--ins", ins, "--photo", photo, "--crs", "EPSG:31466", "-o", tmp_path / "R.json"]):
        err = run_failing(argv, capsys, tmp_path / "R.json")
        assert "1 photo in common" in err and "at least 2" in err, err


def test_an_empty_output_path(tmp_path, capsys):
    code = cli.main(["calibrate", str(PAPER / "project.toml"), "-o", ""])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "-o/--output is empty" in err


def test_a_huge_cell_is_cut_in_the_message(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    edit(ins, lambda ls: ls[:2] + [ls[2].replace("-1.45", "x" * 5000, 1)] + ls[3:])
    err = run_failing(calibrate_argv(ins, photo, tmp_path / "R.json"), capsys, tmp_path / "R.json")
    assert "(5000 characters) is not a number" in err and len(err) < 400, err


@pytest.mark.parametrize("level, critical", [("per-test", 3.29), ("block", 4.28)])
def test_snooping_level_flag_and_project_key(tmp_path, capsys, level, critical):
    """--snooping-level (or snooping_level in a project file): RESULT.json and the summary
    give the level, the critical |w| and the false alarms it expects beside those flagged."""
    out = tmp_path / "R.json"
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "--method", "nonlinear", "--snooping-level", level, "-o", str(out)]) == 0
    stdout = capsys.readouterr().out
    snoop = json.loads(out.read_text())["snooping"]
    assert snoop["level"] == level and snoop["tests"] == 54 and snoop["critical_w"] == pytest.approx(critical, abs=0.005)
    assert snoop["flagged_photos"] == 0
    assert snoop["expected_false_alarms"] == pytest.approx(54 * snoop["alpha_test"])
    assert f"data snooping       {level} level, |w| > {critical:.3g} on 54 tests" in stdout and "false alarm(s) expected, 0 photo(s) flagged" in stdout
    project = tmp_path / "p.toml"
    project.write_text(
        (PAPER / "project.toml")
        .read_text()
        .replace('method = "linear"', f'method = "nonlinear"\nsnooping_level = "{level}"')
        .replace('"table', f'"{PAPER}/table')
    )
    assert cli.main(["calibrate", str(project), "-o", str(out)]) == 0
    assert json.loads(out.read_text())["snooping"]["level"] == level


def test_snooping_level_is_checked(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["calibrate", str(PAPER / "project.toml"), "--method", "nonlinear", "--snooping-level", "global", "-o", str(tmp_path / "R.json")])
    assert "--snooping-level" in capsys.readouterr().err
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "--snooping-level", "block", "-o", str(tmp_path / "R.json")]) == 1
    assert "--snooping-level" in capsys.readouterr().err and not (tmp_path / "R.json").exists()


def _leftovers(*folders):
    return [f for folder in folders for f in os.listdir(folder) if f.startswith(".dgeo-")]


@pytest.mark.parametrize("command", ["calibrate", "convert"])
def test_output_symlink_is_written_through(tmp_path, command):
    """-o LINK, a symlink to a file in another folder: the new file replaces the link's
    target (the temporary file is made beside the target), the link stays a link."""
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    target = there / "OUT.real"
    target.write_text("old\n")
    link = here / "OUT"
    link.symlink_to(target)
    if command == "calibrate":
        argv = ["calibrate", str(PAPER / "project.toml"), "-o", str(link)]
    else:
        argv = ["convert", str(PAPER / "table4_ins.csv"), "--crs", "EPSG:31466", "--system", "patb", "-o", str(link)]
    assert cli.main(argv) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    text = target.read_text()
    assert text != "old\n" and (text.startswith("{") if command == "calibrate" else text.split("\n")[1].startswith("id,"))
    assert not _leftovers(here, there)


def test_dangling_output_symlink_creates_its_target(tmp_path):
    target = tmp_path / "R.real.json"
    link = tmp_path / "R.json"
    link.symlink_to(target)
    assert cli.main(["calibrate", str(PAPER / "project.toml"), "-o", str(link)]) == 0
    assert link.is_symlink() and json.loads(target.read_text())["method"] == "linear"


def test_output_symlink_to_an_input_is_refused(paper_copy, tmp_path, capsys):
    ins, photo = paper_copy
    link = tmp_path / "R.json"
    link.symlink_to(photo)
    before = photo.read_bytes()
    assert cli.main([str(a) for a in calibrate_argv(ins, photo, link)]) == 1
    assert "also an input" in capsys.readouterr().err
    assert photo.read_bytes() == before and link.is_symlink()
