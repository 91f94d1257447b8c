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
