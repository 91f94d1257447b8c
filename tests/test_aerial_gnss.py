"""The simulated calibration flight of issue 20 (datasets/aerial_gnss.py): GNSS shifts of 0.3 m
per strip, a 3 ms time offset and EGM96 control heights. Noise-free the bundle recovers them
exactly; with the simulated noise within 3 σ; without the GNSS bias or without the time offset
the same block fails the global test of the quality verdict, with both it passes."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
from helpers import problem_from_sim, run_json

from dgeo_graph import cli
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.datasets import aerial_gnss as ag
from dgeo_graph.estimate.bundle.gnss_bias import GnssBias
from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
from dgeo_graph.estimate.bundle.latency import Latency
from dgeo_graph.estimate.quality import bundle_quality

STATED = dict(ins_sigma=np.radians(ag.INS_SIGMA_DEG), position_sigma=ag.GNSS_SIGMA_M, pixel_sigma=ag.PIXEL_SIGMA_PX, control_sigma=ag.CONTROL_SIGMA_M)
FILES = ("INS.csv", "observations.csv", "points.csv", "project.toml", "truth.json")


def _problem(seed, noise=True, bias=True, latency=True, **kw):
    """(simulation, flight, BundleProblem with the surveyed lever arm held fixed)."""
    sim, flight = ag.simulate_gnss_flight(np.random.default_rng(seed), noise=noise)
    p = problem_from_sim(sim, estimate=("misalignment",), lever_arm=ag.LEVER_ARM_M, **({} if noise else STATED), **kw)
    extra = {}
    if bias:
        extra["gnss_bias"] = GnssBias("strip", flight.strip, flight.strip_names)
    if latency:
        velocity = np.einsum("nij,nj->ni", np.asarray(p.object_from_nav), flight.velocity_ned)
        extra["latency"] = Latency(velocity, -flight.rate_body, "simulated")
    return sim, flight, dataclasses.replace(p, **extra)


def _point_truth(sim, res):
    where = {str(p): k for k, p in enumerate(sim.truth.point_ids)}
    rows = [k for k, p in enumerate(res.point_ids) if str(p) in where and np.all(np.isfinite(res.points[k]))]
    return np.array(rows), sim.truth.points_object[[where[str(res.point_ids[k])] for k in rows]]


def test_noise_free_flight_recovers_shifts_offset_and_heights_exactly():
    sim, flight, p = _problem(3, noise=False)
    res = adjust_bundle(p)
    assert res.converged
    assert abs(res.latency["latency_s"] - ag.LATENCY_S) < 1e-9
    np.testing.assert_allclose([g["shift_m"] for g in res.gnss_bias], flight.shifts_m, atol=1e-6)
    assert [g["strip"] for g in res.gnss_bias] == list(flight.strip_names)
    rows, truth = _point_truth(sim, res)
    assert len(rows) > 900
    np.testing.assert_allclose(res.points[rows], truth, atol=1e-6)
    np.testing.assert_allclose(res.misalignment, sim.truth.misalignment, atol=1e-10)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_noisy_flight_within_3_sigma_and_the_parameters_make_the_global_test_pass(seed):
    sim, flight, p = _problem(seed)
    res = adjust_bundle(p, BundleOptions(precision=True, points_precision=True))
    assert res.global_test.passed and bundle_quality(res, p.estimate).status == "ok", res.global_test
    lat = res.latency
    assert abs(lat["latency_s"] - ag.LATENCY_S) < 3 * lat["latency_std_s"], lat
    assert 2e-5 < lat["latency_std_s"] < 3e-4  # the turbulence's rates determine it to ~0.1 ms
    z = (np.array([g["shift_m"] for g in res.gnss_bias]) - flight.shifts_m) / np.array([g["shift_std_m"] for g in res.gnss_bias])
    assert np.all(np.abs(z) < 3.0) and 0.4 < np.sqrt(np.mean(z**2)) < 1.7, z  # 21 shifts: their σ neither too small nor too large
    rows, truth = _point_truth(sim, res)
    tie = np.asarray(res.point_role)[rows] == "tie"  # check points are not in the adjustment
    zh = (res.points[rows[tie], 2] - truth[tie, 2]) / np.sqrt(res.precision.point_cov[rows[tie], 2, 2])
    assert tie.sum() > 900 and 0.8 < np.sqrt(np.mean(zh**2)) < 1.25  # the heights' errors as their σ say
    assert np.max(np.abs(zh)) < 4.5  # of about 1 100 heights
    for missing in ("gnss_bias", "latency", "both"):
        drop = dict(gnss_bias=None, latency=None) if missing == "both" else {missing: None}
        q = adjust_bundle(dataclasses.replace(p, **drop))
        verdict = bundle_quality(q, p.estimate)
        assert not q.global_test.passed and q.global_test.s0_squared > q.global_test.interval[1], (missing, q.global_test)
        assert verdict.status == "suspect" and any(r.startswith("global test failed") for r in verdict.reasons), (missing, verdict)


def _bundle(project, out, *extra):
    assert cli.main(["bundle", str(project), "-o", str(out), *map(str, extra)]) == 0
    return json.loads(out.read_text())


def test_the_shipped_project_is_the_writers_output_and_recovers_its_truth(tmp_path):
    """datasets/aerial_gnss is what the seeded writer writes; its bundle (strip shifts and time
    offset from the project, rates from the INS file's columns, EGM96 control through PROJ's grid)
    is ok with the truth within 3 σ; without either parameter the global test fails."""
    ag.write_aerial_gnss_project(tmp_path / "w")
    for name in FILES:
        assert (tmp_path / "w" / name).read_bytes() == (DATA_DIR / "aerial_gnss" / name).read_bytes(), name
    project = DATA_DIR / "aerial_gnss" / "project.toml"
    truth = json.loads((DATA_DIR / "aerial_gnss" / "truth.json").read_text())
    report = _bundle(project, tmp_path / "B.json")
    assert report["quality"]["status"] == "ok" and report["quality"]["global_test"]["passed"], report["quality"]
    assert report["gnss_bias_strips"].startswith("7 strip(s) from the INS file's strip column")
    assert report["latency_motion"].endswith("angular rates from the INS file's rate_x, rate_y, rate_z columns (body frame)")
    assert abs(report["latency_s"] - truth["latency_s"]) < 3 * report["latency_std_s"] < 3e-4
    for g in report["gnss_bias"]:
        z = (np.asarray(g["shift_m"]) - truth["gnss_shifts_m"][g["strip"]]) / np.asarray(g["shift_std_m"])
        assert np.all(np.abs(z) < 3.0), (g, z)
    assert report["settings"]["heights"]["points"][0]["crs"] == "EPSG:25832+5773"
    for extra in (["--gnss-bias", "none"], ["--estimate", "misalignment"]):
        plain = _bundle(project, tmp_path / "P.json", *extra)
        q = plain["quality"]
        assert q["status"] == "suspect" and not q["global_test"]["passed"] and q["global_test"]["s0"] > 1.05, (extra, q)
        assert any(r.startswith("global test failed") for r in q["reasons"])


def test_noise_free_project_files_recover_the_truth_through_the_egm96_heights(tmp_path):
    """The writer's noise-free project through the command line: the EGM96 control heights go
    through PROJ's geoid, the rates through the INS file's deg/s columns; the truth to the files'
    rounding (0.1 mm positions, 1e-6 deg/s rates)."""
    ag.write_aerial_gnss_project(tmp_path / "w", noise=False)
    truth = json.loads((tmp_path / "w" / "truth.json").read_text())
    report = run_json(["bundle", tmp_path / "w" / "project.toml", "-o", tmp_path / "B.json", "--points-out", tmp_path / "P.csv"])
    assert abs(report["latency_s"] - ag.LATENCY_S) < 1e-7
    for g in report["gnss_bias"]:
        np.testing.assert_allclose(g["shift_m"], truth["gnss_shifts_m"][g["strip"]], atol=2e-4)
    with open(tmp_path / "P.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 900
    for row in rows:
        np.testing.assert_allclose([float(row[c]) for c in ("easting", "northing", "height")], truth["points"][row["point_id"]], atol=3e-4)


def test_noise_free_self_calibration_with_strip_shifts_and_offset_recovers_everything():
    """Strip shifts and the time offset with the camera self-calibrated (focal length, principal
    point, radial distortion from a wrong start camera): every parameter exactly (issue 20's
    parameters once were refused with self-calibration)."""
    from dgeo_graph.datasets.bundle_sim import wrong_start_camera

    sim, flight, p = _problem(3, noise=False)
    start = dataclasses.replace(wrong_start_camera(sim.camera), model="radial")
    res = adjust_bundle(dataclasses.replace(p, estimate=frozenset({"misalignment", "focal", "principal-point", "radial"}), camera=start))
    assert res.converged
    assert abs(res.latency["latency_s"] - ag.LATENCY_S) < 1e-9
    np.testing.assert_allclose([g["shift_m"] for g in res.gnss_bias], flight.shifts_m, atol=1e-6)
    np.testing.assert_allclose([res.camera.focal, res.camera.cx, res.camera.cy], [sim.camera.focal, sim.camera.cx, sim.camera.cy], atol=1e-6)
    np.testing.assert_allclose([res.camera.k1, res.camera.k2], 0.0, atol=1e-9)
    rows, truth = _point_truth(sim, res)
    np.testing.assert_allclose(res.points[rows], truth, atol=1e-6)
