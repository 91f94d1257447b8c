"""Image-level simulators (datasets/bundle_sim, lab_images, aerial), their project writer,
and direct georeferencing of the paper's §7 flight against its error budget."""

from __future__ import annotations

import csv
import json
from collections import Counter

import numpy as np
import pytest
import scipy.stats
import tomllib

from dgeo_graph import conventions
from dgeo_graph.datasets.aerial import (
    CHECK_SIGMA_M,
    DCS460,
    footprint_m,
    scaled_aerial_parameters,
    simulate_aerial,
)
from dgeo_graph.datasets.bundle_sim import geodetic_from_object, write_bundle_project
from dgeo_graph.datasets.lab_images import (
    IMAGE_SIGMA_PX,
    LAB_CAMERA,
    simulate_lab_images,
)
from dgeo_graph.estimate.accuracy import check_point_statistics, predicted_rmse
from dgeo_graph.estimate.intersection import intersect_observations
from dgeo_graph.estimate.linear import adjust
from dgeo_graph.geometry.rotations import (
    angle_between,
    nav_from_body,
    roll_pitch_heading_from_nav_from_body,
)
from dgeo_graph.georef import chain
from dgeo_graph.georef.camera import (
    image_from_body,
    ins_exterior_orientation,
    project,
    world_to_camera,
)
from dgeo_graph.georef.misalignment import misalignment_matrix

ATOL_M = 1e-6


def _reprojected(sim):
    where = {pid: k for k, pid in enumerate(sim.ins.ids)}
    img = np.array([where[i] for i in sim.observations.image_ids])
    pts = dict(zip(sim.truth.point_ids, sim.truth.points_object))
    xyz = np.array([pts[i] for i in sim.observations.point_ids])
    rot, trans = sim.truth.cam_from_world
    return project(world_to_camera(xyz, rot[img], trans[img]), sim.camera)


@pytest.mark.parametrize("system", ["bluh", "patb"])
def test_lab_block_matches_the_paper(system):
    sim = simulate_lab_images(np.random.default_rng(1), system=system)
    assert len(sim.ins) == 28 and sim.system == system
    assert LAB_CAMERA.focal == pytest.approx(28 / 0.009) and (LAB_CAMERA.width, LAB_CAMERA.height) == (3060, 2036)
    assert IMAGE_SIGMA_PX == pytest.approx(0.2222, abs=1e-4)
    roles = Counter(sim.points.role)
    assert roles["control"] == 40
    per_image = Counter(sim.observations.image_ids)
    assert min(per_image.values()) >= 6 and set(per_image) == set(sim.ins.ids)
    extent = np.ptp(sim.truth.points_object, axis=0)
    assert 8.5 < extent[0] <= 10 and 5 < extent[1] <= 6 and 1.0 < extent[2] < 1.7  # a 3-D field
    above = sim.truth.centres[:, 2]
    assert 3.4 < above.min() and above.max() < 7.2
    lever = np.linalg.norm(sim.truth.lever_arm_body)
    assert 0.01 < lever < 0.2  # a few cm
    # the truth is consistent: noise-free pixels are the true projections, inside the image
    np.testing.assert_allclose(_reprojected(sim), sim.truth.pixels, atol=1e-9)
    res = sim.observations.pixels - sim.truth.pixels
    assert 0.8 * IMAGE_SIGMA_PX < res.std() < 1.2 * IMAGE_SIGMA_PX
    assert np.all((sim.observations.pixels >= 0) & (sim.observations.pixels < [3060, 2036]))


def test_truth_poses_follow_the_camera_conventions():
    """image_from_object = image_from_body R(e) body_from_nav nav_from_object and
    X_pc = X_ref + object_from_body l, checked from the records' own pieces."""
    sim = simulate_lab_images(np.random.default_rng(2), mounting_deg=90, system="patb")
    t, frame = sim.truth, sim.object_frame
    lat, lon, _ = geodetic_from_object(frame, t.reference_object)
    object_from_body = frame.object_from_nav(lat, lon) @ nav_from_body(t.roll, t.pitch, t.heading)
    np.testing.assert_allclose(t.centres, t.reference_object + object_from_body @ t.lever_arm_body, atol=1e-12)
    left = image_from_body(conventions.get("patb").image_from_body, 90) @ misalignment_matrix(t.misalignment)
    assert np.max(angle_between(t.image_from_object, left @ np.swapaxes(object_from_body, -1, -2))) < 1e-12


def test_ins_records_carry_the_stated_noise_and_geodesy_round_trips():
    sims = [simulate_lab_images(np.random.default_rng(10 + k), position_sigma=(0.01, 0.01, 0.02)) for k in range(6)]
    att, pos = [], []
    for sim in sims:
        ins, frame = sim.ins, sim.object_frame
        rph = np.stack(roll_pitch_heading_from_nav_from_body(nav_from_body(sim.truth.roll, sim.truth.pitch, sim.truth.heading)), -1)
        att.append(np.stack([ins.roll, ins.pitch, ins.heading], -1) - rph)
        measured = frame.object_coordinates(ins.lat, ins.lon, ins.height)
        pos.append(measured - sim.truth.reference_object)
        # the CRS positions are the same points as lat, lon, h
        lat, lon, h = ins.position_crs.geodetic_from_positions(*ins.positions.T)
        np.testing.assert_allclose(frame.object_coordinates(lat, lon, h), measured, atol=1e-4)  # 4 decimals written
        # control points: CRS columns and object coordinates agree
        p = sim.points
        np.testing.assert_allclose(frame.object_coordinates(*p.position_crs.geodetic_from_positions(*p.positions.T)), p.object, atol=ATOL_M)
    att, pos = np.concatenate(att), np.concatenate(pos)
    n = len(att)
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([0.0005, 0.9995], n) / n)
    for got, want in ((att.std(axis=0), sims[0].ins.sigma[0]), (np.sqrt(np.mean(pos**2, axis=0)), [0.01, 0.01, 0.02])):
        assert np.all(got > lo * np.asarray(want)) and np.all(got < hi * np.asarray(want))


def test_aerial_block_matches_the_paper():
    sim = simulate_aerial(np.random.default_rng(3))
    assert len(sim.ins) == 70 and sim.mounting_deg == 90
    assert sorted(Counter(s[:2] for s in sim.ins.ids).values()) == [17, 17, 18, 18]
    assert DCS460.focal * 0.0092 == pytest.approx(28.0)
    h = sim.truth.centres[:, 2] - 0.0
    assert 1 / 25000 * 0.98 < 28e-3 / np.mean(h) < 1 / 25000 * 1.02
    across, along = footprint_m()
    assert along == pytest.approx(460.0) and across == pytest.approx(690.0)
    strip = np.array([int(s[:2]) for s in sim.ins.ids])
    c = sim.truth.centres
    base = np.median(np.linalg.norm(np.diff(c[strip == 1][:, :2], axis=0), axis=1))
    assert 0.24 < base / 700 < 0.28  # base/height 0.25
    assert 1 - base / along == pytest.approx(0.60, abs=0.02)
    spacing = np.median(np.diff([c[strip == s, 1].mean() for s in range(1, 5)]))
    assert 1 - spacing / across == pytest.approx(0.25, abs=0.01)
    n_pts = len(sim.truth.point_ids)
    assert 450 <= n_pts <= 560 and Counter(sim.points.role)["control"] == 10
    assert 20 < np.ptp(sim.truth.points_object[:, 2]) < 80  # relief
    # the long image side lies across the track: along-track pixel spread is the short side
    per_point = Counter(sim.observations.point_ids)
    assert np.mean(list(per_point.values())) > 2.5
    np.testing.assert_allclose(_reprojected(sim), sim.truth.pixels, atol=1e-8)
    # UTM 32N at 7.25 deg E: the meridian convergence is about -1.4 deg
    gamma = sim.ins.position_crs.meridian_convergence(sim.ins.lat, sim.ins.lon)
    assert np.all(np.degrees(gamma) < -1.3) and np.all(np.degrees(gamma) > -1.5)


def test_scaled_block_for_the_benchmark():
    p = scaled_aerial_parameters(1600, 480_000)
    n_photos = sum(p["photos_per_strip"])
    assert 1550 <= n_photos <= 1650
    small = scaled_aerial_parameters(120, 24_000)
    sim = simulate_aerial(np.random.default_rng(4), **small)
    assert abs(len(sim.ins) - 120) <= 10
    assert 0.8 * 24_000 < len(sim.observations) < 1.2 * 24_000


def test_write_bundle_project(tmp_path):
    sim = simulate_aerial(np.random.default_rng(5), check_sigma=CHECK_SIGMA_M, photos_per_strip=(5, 5), n_points=80)
    truth = write_bundle_project(sim, tmp_path)
    with open(tmp_path / "project.toml", "rb") as fh:
        project = tomllib.load(fh)
    assert project["observations"] == "observations.csv" and project["points"] == "points.csv" and project["mounting"] == 90
    assert project["camera"]["model"] == "pinhole" and project["camera"]["width"] == 3000
    assert project["crs"] == "EPSG:25832" and project["frame"] == "tangent"
    with open(tmp_path / "observations.csv") as fh:
        obs = list(csv.DictReader(fh))
    assert list(obs[0]) == ["image_id", "point_id", "x", "y", "sigma_x", "sigma_y"] and len(obs) == len(sim.observations)
    assert float(obs[0]["x"]) == pytest.approx(sim.observations.pixels[0, 0], abs=1e-4)
    with open(tmp_path / "points.csv") as fh:
        pts = list(csv.DictReader(fh))
    assert list(pts[0]) == ["point_id", "easting", "northing", "height", "sigma_easting", "sigma_northing", "sigma_height", "role"]
    assert {r["role"] for r in pts} == {"control", "check"}
    with open(tmp_path / "INS.csv") as fh:
        ins = list(csv.DictReader(fh))
    assert len(ins) == 10 and "sigma_heading" in ins[0] and "sigma_easting" in ins[0]
    assert float(ins[0]["heading"]) == pytest.approx(np.degrees(sim.ins.heading[0]), abs=1e-8)
    with open(tmp_path / "truth.json") as fh:
        assert json.load(fh)["lever_arm_m"] == truth["lever_arm_m"] == list(sim.truth.lever_arm_body)


def _direct_georeferencing(sim, reference_sigma):
    eo = ins_exterior_orientation(sim.ins, sim.object_frame, conventions.get(sim.system), sim.truth.misalignment, sim.truth.lever_arm_body, sim.mounting_deg)
    o = sim.observations
    rot, trans = eo.cam_from_world()
    inter = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, sim.camera, sigma_px=sim.image_sigma_px)
    check = sim.points.role == "check"
    ref = dict(zip(sim.points.ids[check], sim.points.object[check]))
    k = np.array([i for i, pid in enumerate(inter.point_ids) if pid in ref])
    ids = inter.point_ids[k]
    stats = check_point_statistics(inter.xyz[k], np.array([ref[i] for i in ids]), ids, inter.rays[k])
    budget = predicted_rmse(inter, eo, attitude_sigma=sim.ins.sigma, position_sigma=sim.position_sigma, reference_sigma=reference_sigma, points=ids)
    return stats, budget


def test_direct_georeferencing_of_the_paper_flight_matches_the_paper_and_the_budget():
    """§7: EO from INS/GNSS + the true calibration, no adjustment; check points with the
    paper's reference accuracy. Each run's RMSE lies in the budget's 99.9 % band, and the
    pooled MSE of 8 runs in the band of their summed effective n; all of the paper's order
    (0.30 / 0.43 / 1.50 m)."""
    mse, pred, nu = [], [], []
    for seed in range(8):
        sim = simulate_aerial(np.random.default_rng(200 + seed), check_sigma=CHECK_SIGMA_M)
        stats, budget = _direct_georeferencing(sim, CHECK_SIGMA_M)
        assert stats.n > 400 and stats.warning is None
        lo, hi = budget.band(0.999)
        assert np.all(stats.rmse_m > lo) and np.all(stats.rmse_m < hi), (stats.rmse_m, lo, hi)
        lo_h, hi_h = budget.band_horizontal(0.999)
        assert lo_h < stats.rmse_horizontal_m < hi_h
        assert np.all(stats.rmse_m > [0.15, 0.2, 0.75]) and np.all(stats.rmse_m < [0.6, 0.86, 3.0])
        assert np.all(budget.effective_n > 30) and np.all(budget.effective_n < stats.n)
        total = np.sqrt(sum(v**2 for v in budget.components.values()))
        np.testing.assert_allclose(total, budget.rmse_m, rtol=1e-9)
        mse.append(stats.rmse_m**2)
        pred.append(budget.rmse_m**2)
        nu.append(budget.effective_n)
    ratio = np.sum(mse, axis=0) / np.sum(pred, axis=0)
    nu = np.sum(nu, axis=0)
    lo, hi = scipy.stats.chi2.ppf(0.0005, nu) / nu, scipy.stats.chi2.ppf(0.9995, nu) / nu
    assert np.all(ratio > lo) and np.all(ratio < hi), (ratio, lo, hi)


def test_budget_counts_the_calibration_and_is_honest_for_it():
    """A wrong calibration drawn from its stated covariance: the calibration's share of the
    budget predicts the extra error (e 0.02 deg, l 0.1 m; no other noise but the image)."""
    cov = np.diag(np.r_[np.full(3, np.radians(0.02)) ** 2, np.full(3, 0.1**2)])
    ratios = []
    for seed in range(12):
        rng = np.random.default_rng(300 + seed)
        sim = simulate_aerial(rng, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0.0, 0.0, 0.0), image_sigma_px=0.05)
        err = rng.multivariate_normal(np.zeros(6), cov)
        eo = ins_exterior_orientation(
            sim.ins, sim.object_frame, conventions.get(sim.system), sim.truth.misalignment + err[:3], sim.truth.lever_arm_body + err[3:], sim.mounting_deg
        )
        o = sim.observations
        rot, trans = eo.cam_from_world()
        inter = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, sim.camera, sigma_px=0.05)
        truth = dict(zip(sim.truth.point_ids, sim.truth.points_object))
        e = inter.xyz - np.array([truth[i] for i in inter.point_ids])
        budget = predicted_rmse(inter, eo, attitude_sigma=0.0, position_sigma=0.0, calibration_covariance=cov)
        assert np.all(budget.components["calibration"] > 5 * budget.components["image"])
        ratios.append(np.mean(e**2, axis=0) / budget.rmse_m**2)
    # one calibration draw per block: the MSE ratio over 12 blocks averages to 1 (a loose
    # band: each block is essentially one draw of a 6-dimensional error)
    assert np.all(np.mean(ratios, axis=0) > 0.3) and np.all(np.mean(ratios, axis=0) < 2.5)


@pytest.mark.parametrize("mounting", [0, 90])
def test_angle_level_calibration_of_the_true_eo_finds_e_to_first_order(mounting):
    """The paper's linear adjustment (eq. 5) of the simulator's true EO against its true INS
    attitude recovers e to first order (|error| <= |e|^2), the mounting taken out with the
    camera's image_from_body."""
    sim = simulate_lab_images(np.random.default_rng(7), mounting_deg=mounting)
    t, frame = sim.truth, sim.object_frame
    lat, lon, _ = geodetic_from_object(frame, t.reference_object)
    d = chain.body_from_object(t.roll, t.pitch, t.heading, frame.object_from_nav(lat, lon))
    b = image_from_body(conventions.get(sim.system).image_from_body, mounting).T @ t.image_from_object
    e = adjust(b, d).misalignment
    assert np.max(np.abs(e - t.misalignment)) <= np.sum(t.misalignment**2)
    assert np.max(np.abs(e - t.misalignment)) > 0  # first order, not exact


def test_demo_project_writers(tmp_path):
    from dgeo_graph.datasets.aerial import write_aerial_project
    from dgeo_graph.datasets.lab_images import write_lab_images_project

    lab = write_lab_images_project(tmp_path / "lab")
    aerial = write_aerial_project(tmp_path / "aerial")
    for folder, sim in ((tmp_path / "lab", lab), (tmp_path / "aerial", aerial)):
        names = sorted(p.name for p in folder.iterdir())
        assert names == ["INS.csv", "observations.csv", "points.csv", "project.toml", "truth.json"]
        with open(folder / "observations.csv") as fh:
            assert sum(1 for _ in fh) == len(sim.observations) + 1
    assert np.all(aerial.points.sigma[aerial.points.role == "check"] == CHECK_SIGMA_M)
