"""The angular rates of the time offset's attitude rows (issue 20): an INS file's ``rate_x,
rate_y, rate_z`` columns (body frame, the file's angle unit per second) against the rates
differenced from the records of a smooth trajectory, and the mix-ups of sign, frame and unit
that the comparison catches."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from helpers import run_failing

from dgeo_graph import cli
from dgeo_graph.commands.bundle import bundle_problem
from dgeo_graph.datasets.aerial_gnss import write_aerial_gnss_project
from dgeo_graph.geometry.geodesy import WGS84
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.project.block import read_block
from dgeo_graph.project.gnss_ins import gnss_ins_parameters
from dgeo_graph.project.toml import settings_for

#: records of the smooth trajectory 0.05 s apart; the differencing error of its central
#: differences is h²/6·|ω''| ≈ 1e-5 rad/s, of the one-sided ones at a strip's ends h/2·|ω'| (left out)
STEP_S = 0.05
TOL_RAD_S = 3e-5
UNIT_PER_RAD = {"deg": 180.0 / np.pi, "gon": 200.0 / np.pi, "rad": 1.0}


def _body_rates(roll, pitch, droll, dpitch, dheading):
    """The body-frame rate of ZYX angles' rates (e.g. Titterton & Weston, eq. 3.34 inverted)."""
    return np.stack(
        [
            droll - dheading * np.sin(pitch),
            dpitch * np.cos(roll) + dheading * np.sin(roll) * np.cos(pitch),
            -dpitch * np.sin(roll) + dheading * np.cos(roll) * np.cos(pitch),
        ],
        -1,
    )


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gnss")
    write_aerial_gnss_project(folder, noise=False)
    with open(folder / "INS.csv") as fh:
        return folder, list(csv.DictReader(fh))


def _smooth(base, folder, unit="deg", rates=True, sign=1.0, drop=()):
    """The project of ``base`` with its INS records on a smooth trajectory: per strip, records
    STEP_S apart at the strip's first position, roll, pitch, heading slow sinusoids (periods
    8-12 s, 3°, 1.5°, 4°) about the strip's heading; rate columns (``sign`` times the body rate)
    in ``unit`` per second, or none."""
    src, rows = base
    folder.mkdir()
    for name in ("observations.csv", "points.csv", "truth.json"):
        (folder / name).write_bytes((src / name).read_bytes())
    (folder / "project.toml").write_text((src / "project.toml").read_text().replace('ins_angle_unit = "deg"', f'ins_angle_unit = "{unit}"'))
    k, first, strip = 0, {}, None
    out = []
    for row in rows:
        if row["strip"] != strip:
            strip, k = row["strip"], 0
            first = dict(row)
        t = STEP_S * k
        k += 1
        h0 = np.radians(float(first["heading"]))
        w = 2 * np.pi / np.array([8.0, 10.0, 12.0])
        amp = np.radians([3.0, 1.5, 4.0])
        ang = np.array([0.0, np.radians(1.5), h0]) + amp * np.sin(w * t + np.array([0.3, 1.1, 2.0]))
        dang = amp * w * np.cos(w * t + np.array([0.3, 1.1, 2.0]))
        omega = sign * _body_rates(ang[0], ang[1], *dang)
        new = dict(row, time=f"{float(first['time']) + t:.6f}")
        new.update({c: first[c] for c in ("easting", "northing", "height")})
        for c, v in zip(("roll", "pitch", "heading"), ang):
            new[c] = f"{v * UNIT_PER_RAD[unit]:.12f}"
        for c in ("sigma_roll", "sigma_pitch", "sigma_heading"):
            new[c] = f"{np.radians(float(row[c])) * UNIT_PER_RAD[unit]:.9f}"
        for c, v in zip(("rate_x", "rate_y", "rate_z"), omega):
            new[c] = f"{v * UNIT_PER_RAD[unit]:.9f}"
        out.append(new)
    header = [c for c in rows[0] if (rates or not c.startswith("rate_")) and c not in drop]
    with open(folder / "INS.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, header, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(out)
    return folder


def _latency(folder):
    settings = settings_for(folder / "project.toml", "bundle")
    block = read_block(settings)
    problem = bundle_problem(block)
    extras = gnss_ins_parameters(block, problem)
    return extras.latency, problem, extras


def _interior(problem):
    """The photos not at a strip's end (where the differences are one-sided)."""
    ids = problem.photo_ids
    return np.array([0 < i < len(ids) - 1 and ids[i - 1][:2] == ids[i][:2] == ids[i + 1][:2] for i in range(len(ids))])


def test_rate_columns_agree_with_the_rates_differenced_from_a_smooth_trajectory(base, tmp_path):
    with_columns, problem, _ = _latency(_smooth(base, tmp_path / "a"))
    differenced, _, _ = _latency(_smooth(base, tmp_path / "b", rates=False))
    assert with_columns.source.endswith("angular rates from the INS file's rate_x, rate_y, rate_z columns (body frame)")
    assert differenced.source.endswith("angular rates differenced from the neighbouring records in time")
    inner = _interior(problem)
    assert inner.sum() > 80
    a, b = with_columns.rate[inner], differenced.rate[inner]
    assert np.max(np.linalg.norm(b, axis=1)) > 0.03  # rad/s: the rates are there to be compared
    np.testing.assert_allclose(a, b, atol=TOL_RAD_S, rtol=0)
    # what a mix-up would give is far outside the differencing error: the sign (the body rate
    # itself taken as the left tangent), the frame (the rate in the object frame), the unit
    body = np.swapaxes(np.asarray(problem.object_from_nav) @ nav_from_body(problem.roll, problem.pitch, problem.heading), 1, 2)[inner]
    in_object = np.einsum("nji,nj->ni", body, a)  # object_from_body @ ω
    for wrong in (-a, in_object, a * 180.0 / np.pi, a * np.pi / 180.0):
        assert np.max(np.abs(wrong - b)) > 30 * TOL_RAD_S


def test_rate_columns_in_gon_per_second_give_the_same_rates(base, tmp_path):
    deg, _, _ = _latency(_smooth(base, tmp_path / "d"))
    gon, _, _ = _latency(_smooth(base, tmp_path / "g", unit="gon"))
    np.testing.assert_allclose(gon.rate, deg.rate, atol=1e-10, rtol=0)


def test_rates_of_the_wrong_sign_do_not_recover_the_offset(tmp_path):
    """The noise-free flight's own files recover Δt from their rate columns (test_aerial_gnss);
    the same files with the rates' sign flipped (a left tangent written where the body rate
    belongs) give another Δt and fail the global test."""
    write_aerial_gnss_project(tmp_path / "w", noise=False)
    path = tmp_path / "w" / "INS.csv"
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        for c in ("rate_x", "rate_y", "rate_z"):
            row[c] = repr(-float(row[c]))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    out = tmp_path / "B.json"
    assert cli.main(["bundle", str(tmp_path / "w" / "project.toml"), "-o", str(out)]) == 0
    report = json.loads(out.read_text())
    assert abs(report["latency_s"] - 0.003) > 1e-3 and not report["quality"]["global_test"]["passed"]


def test_two_of_three_rate_columns_is_an_error_naming_the_missing_one(base, tmp_path, capsys):
    folder = _smooth(base, tmp_path / "m", drop=("rate_z",))
    err = run_failing(["bundle", folder / "project.toml", "-o", tmp_path / "B.json"], capsys, tmp_path / "B.json")
    assert "INS.csv" in err and "rate_x, rate_y without rate_z" in err, err


# ---- from a trajectory: the SBET's fields, a CSV trajectory's differences -------------------------

LAT0, LON0, H0 = np.radians(51.45), np.radians(7.25), 850.0


def _smooth_trajectory(t):
    """An analytic flight: 70 m/s east with a north velocity of 2 sin(0.3 t) m/s; roll, pitch,
    heading sinusoids (3°, 1.5°, 4°; periods 8-12 s); the body rates of their rates."""
    w = 2 * np.pi / np.array([8.0, 10.0, 12.0])
    amp, ph = np.radians([3.0, 1.5, 4.0]), np.array([0.3, 1.1, 2.0])
    ang = np.array([0.0, np.radians(1.5), np.pi / 2]) + amp * np.sin(np.outer(t, w) + ph)
    dang = amp * w * np.cos(np.outer(t, w) + ph)
    vn, ve = 2.0 * np.sin(0.3 * t), np.full(t.shape, 70.0)
    # the velocities' integral with the radii of curvature at LAT0 (the 13 m of latitude change them by 1e-8)
    lat = LAT0 + (2.0 / 0.3) * (1 - np.cos(0.3 * t)) / (WGS84.meridian_radius(LAT0) + H0)
    lon = LON0 + 70.0 * t / ((WGS84.prime_vertical_radius(LAT0) + H0) * np.cos(LAT0))
    rate = _body_rates(ang[:, 0], ang[:, 1], dang[:, 0], dang[:, 1], dang[:, 2])
    return dict(lat=lat, lon=lon, height=np.full(t.shape, H0), roll=ang[:, 0], pitch=ang[:, 1], heading=ang[:, 2], vn=vn, ve=ve, rate=rate)


def test_motion_from_an_sbet_and_from_a_csv_trajectory(tmp_path):
    from dgeo_graph.io.trajectory import write_sbet
    from dgeo_graph.io.trajectory_motion import motion_at

    t = np.arange(0.0, 40.0, 0.01)
    s = _smooth_trajectory(t)
    wander = 0.2
    c, w = np.cos(wander), np.sin(wander)
    cols = dict(
        time=t,
        lat=s["lat"],
        lon=s["lon"],
        height=s["height"],
        roll=s["roll"],
        pitch=s["pitch"],
        platform_heading=s["heading"] + wander,
        wander=np.full(t.shape, wander),
    )
    cols.update(v_x=s["vn"] * c - s["ve"] * w, v_y=s["vn"] * w + s["ve"] * c, v_z=np.zeros_like(t))
    cols.update(rate_x=s["rate"][:, 0], rate_y=s["rate"][:, 1], rate_z=s["rate"][:, 2])
    write_sbet(tmp_path / "f.sbet", cols)
    events = np.sort(np.random.default_rng(0).uniform(1.0, 39.0, 50))
    e = _smooth_trajectory(events)
    velocity, rate, words = motion_at(tmp_path / "f.sbet", events, "sbet")
    assert words == "velocities interpolated from the trajectory's SBET velocity fields, angular rates interpolated from the SBET's body angular rate fields"
    np.testing.assert_allclose(velocity, np.column_stack([e["vn"], e["ve"], np.zeros_like(events)]), atol=1e-4)  # linear: a·h²/8
    np.testing.assert_allclose(rate, e["rate"], atol=1e-6)  # linear interpolation: |ω''|·h²/8 ≈ 3e-7
    with open(tmp_path / "f.csv", "w") as fh:
        fh.write("time,lat,lon,height,roll,pitch,heading\n")
        for k in range(len(t)):
            fh.write(f"{t[k]:.3f},{np.degrees(s['lat'][k]):.12f},{np.degrees(s['lon'][k]):.12f},{H0},")
            fh.write(",".join(f"{np.degrees(s[n][k]):.12f}" for n in ("roll", "pitch", "heading")) + "\n")
    velocity, rate, words = motion_at(tmp_path / "f.csv", events, "csv", "EPSG:4979")
    assert words.startswith("velocities differenced between the trajectory's epochs") and words.endswith(
        "angular rates differenced between the trajectory's epochs around each exposure"
    )
    np.testing.assert_allclose(velocity, np.column_stack([e["vn"], e["ve"], np.zeros_like(events)]), atol=5e-3)  # the mean over 0.01 s: ½·a·h ≈ 3e-3
    np.testing.assert_allclose(rate, e["rate"], atol=2e-4)  # the mean rate over 0.01 s: ½·|ω'|·h ≈ 1.5e-4
    assert np.max(np.abs(-rate - e["rate"])) > 0.02  # the sign is seen


def test_bundle_from_an_sbet_takes_its_rate_fields(tmp_path):
    """The noise-free flight as an SBET (three epochs 10 ms apart at each photo holding its
    record, the rates of its INS file in the rate fields) and an events file: the bundle takes the
    velocities and rates from the SBET and recovers the 3 ms."""
    from dgeo_graph.geometry.crs import PositionCRS
    from dgeo_graph.io.trajectory import write_sbet

    folder = tmp_path / "w"
    write_aerial_gnss_project(folder, noise=False)
    with open(folder / "INS.csv") as fh:
        rows = list(csv.DictReader(fh))
    pcrs = PositionCRS.from_user("EPSG:25832")
    pos = np.array([[float(r[c]) for c in ("easting", "northing", "height")] for r in rows])
    lat, lon, h = pcrs.geodetic_from_positions(pos[:, 0], pos[:, 1], pos[:, 2])
    t = np.array([float(r["time"]) for r in rows])

    def col(name, scale=1.0):
        return np.array([float(r[name]) * scale for r in rows])

    fields = dict(lat=lat, lon=lon, height=h, roll=col("roll", np.pi / 180), pitch=col("pitch", np.pi / 180), platform_heading=col("heading", np.pi / 180))
    fields.update(
        v_x=col("v_north"),
        v_y=col("v_east"),
        v_z=col("v_down"),
        rate_x=col("rate_x", np.pi / 180),
        rate_y=col("rate_y", np.pi / 180),
        rate_z=col("rate_z", np.pi / 180),
    )
    cols = {"time": np.concatenate([t - 0.01, t, t + 0.01])}
    for name, v in fields.items():
        cols[name] = np.tile(np.asarray(v, float), 3)
    order = np.argsort(cols["time"], kind="stable")
    write_sbet(folder / "nav.sbet", {k: v[order] for k, v in cols.items()})
    with open(folder / "events.csv", "w") as fh:
        fh.write("id,time\n" + "".join(f"{r['id']},{r['time']}\n" for r in rows))
    text = (folder / "project.toml").read_text().replace('ins = "INS.csv"\n', 'trajectory = "nav.sbet"\nevents = "events.csv"\nmax_gap = 200.0\n')
    text = text.replace('ins_angle_unit = "deg"\n', "").replace(
        "[bundle]\n", "[bundle]\nins_sigma = [0.003, 0.003, 0.005]\nposition_sigma = [0.05, 0.05, 0.08]\n"
    )
    (folder / "project.toml").write_text(text)
    report = run_json_ok(folder / "project.toml", tmp_path / "B.json")
    assert (
        report["latency_motion"]
        == "velocities interpolated from the trajectory's SBET velocity fields, angular rates interpolated from the SBET's body angular rate fields"
    )
    assert abs(report["latency_s"] - 0.003) < 1e-7, report["latency_s"]
    assert report["gnss_bias_strips"].startswith("7 strip(s) from the times and headings")


def run_json_ok(project, out):
    assert cli.main(["bundle", str(project), "-o", str(out)]) == 0
    return json.loads(out.read_text())


def test_a_non_numeric_rate_cell_is_an_error_naming_the_line(base, tmp_path, capsys):
    folder = _smooth(base, tmp_path / "n")
    lines = (folder / "INS.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[5].split(",")
    cells[header.index("rate_y")] = "fast"
    lines[5] = ",".join(cells)
    (folder / "INS.csv").write_text("\n".join(lines) + "\n")
    err = run_failing(["bundle", folder / "project.toml", "-o", tmp_path / "B.json"], capsys, tmp_path / "B.json")
    assert "INS.csv" in err and "line 6" in err and "rate_y" in err, err


def test_velocity_and_rate_columns_need_no_differencing(tmp_path):
    """With both kinds of column nothing is differenced: a strip of one record (which cannot be
    differenced) is no error then."""
    write_aerial_gnss_project(tmp_path / "w", noise=False)
    path = tmp_path / "w" / "INS.csv"
    lines = path.read_text().splitlines()
    lines[1] = lines[1].replace(",E1,", ",lonely,")
    path.write_text("\n".join(lines) + "\n")
    report = run_json_ok(tmp_path / "w" / "project.toml", tmp_path / "B.json")
    assert report["latency_motion"] == (
        "velocities from the INS file's v_north, v_east, v_down columns, angular rates from the INS file's rate_x, rate_y, rate_z columns (body frame)"
    )
    assert abs(report["latency_s"] - 0.003) < 1e-7 and [g["photos"] for g in report["gnss_bias"]][:2] == [1, 15]
