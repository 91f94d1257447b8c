"""BUNDLE.json's and GEOREF.json's image residuals and check-point positions: the residuals
equal GTSAM's own projection of the adjusted (or intersected) points with the adjusted (or
direct) EO, their RMS is the file's reprojection_rms_px, and each check point's position is
its reference position in the object frame (pyproj and the tangent-plane formula)."""

import csv
import json

import gtsam
import numpy as np
import pytest

from dgeo_graph.commands import bundle as B
from dgeo_graph.commands import georef as G
from dgeo_graph.datasets import DATA_DIR
from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, Camera
from dgeo_graph.io import bundle_results
from dgeo_graph.project.toml import settings_for

#: residuals are written to 1e-6 px
ATOL_PX = 1e-6


def gtsam_camera(camera: Camera):
    return gtsam.Cal3DS2(camera.focal, camera.focal, 0.0, camera.cx, camera.cy, *camera.distortion)


def gtsam_projection(calibration, cam_from_world_rotation, centre, point):
    """GTSAM's PinholeCameraCal3DS2 (its pose: world_from_camera) projecting ``point``."""
    pose = gtsam.Pose3(gtsam.Rot3(np.asarray(cam_from_world_rotation).T), np.asarray(centre, float))
    return gtsam.PinholeCameraCal3DS2(pose, calibration).project(np.asarray(point, float))


def observation_file(path) -> dict:
    """{(image_id, point_id): (x, y)} read with the csv module."""
    with open(path, newline="") as fh:
        return {(r["image_id"], r["point_id"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}


@pytest.fixture(scope="module")
def distorted_lab(tmp_path_factory):
    """A lab block with an OpenCV-distorted camera and 8 check points, adjusted by ``dgeo bundle``'s pipeline."""
    from dgeo_graph.datasets.lab_images import LAB_CAMERA, write_lab_images_project

    folder = tmp_path_factory.mktemp("distorted_lab")
    camera = Camera(LAB_CAMERA.width, LAB_CAMERA.height, LAB_CAMERA.focal, model="opencv", k1=-0.06, k2=0.01, p1=3e-4, p2=-2e-4)
    sim = write_lab_images_project(folder, seed=11, camera=camera, n_check=8)
    run = B.run(settings_for(folder / "project.toml", "bundle", output=str(folder / "BUNDLE.json")))
    return folder, sim, run, json.loads((folder / "BUNDLE.json").read_text())


def test_bundle_residuals_are_gtsams_reprojection_of_the_adjusted_block(distorted_lab):
    folder, sim, run, payload = distorted_lab
    a, camera = run.adjustment, run.block.camera
    assert camera.model == "opencv" and camera.k1 == -0.06
    obs = payload["observations"]
    rows = obs["residuals"]
    listed = obs["residuals_listed"]
    assert listed["rows"] == listed["of"] == len(rows) == obs["n"] and listed["step"] == 1
    # every observation of a tie or control point, none of a check point, each once
    measured = observation_file(folder / "observations.csv")
    check = {p for p, r in zip(sim.points.ids, sim.points.role) if r == "check"}
    keys = [(r["image_id"], r["point_id"]) for r in rows]
    assert len(set(keys)) == len(keys) and set(keys) == {k for k in measured if k[1] not in check}
    k_gtsam = gtsam_camera(camera)
    photo = {pid: i for i, pid in enumerate(a.photo_ids)}
    point = {pid: i for i, pid in enumerate(a.point_ids)}
    cam_rot = IMAGE_FROM_CAMERA @ a.image_from_object
    for r in rows:
        i, j = photo[r["image_id"]], point[r["point_id"]]
        projected = gtsam_projection(k_gtsam, cam_rot[i], a.projection_centres[i], a.points[j])
        assert (r["x_px"], r["y_px"]) == measured[(r["image_id"], r["point_id"])]  # the pixel as observed (distorted)
        np.testing.assert_allclose([r["dx_px"], r["dy_px"]], np.array(measured[(r["image_id"], r["point_id"])]) - projected, atol=ATOL_PX)
    d = np.array([[r["dx_px"], r["dy_px"]] for r in rows])
    np.testing.assert_allclose(np.sqrt(np.sum(d**2) / d.size), payload["reprojection_rms_px"], rtol=1e-5)
    # the noise is the simulation's: the RMS lies in a band about the image sigma times sqrt(redundancy share)
    assert 0.5 * sim.image_sigma_px < payload["reprojection_rms_px"] < 1.1 * sim.image_sigma_px


def test_bundle_normalised_residuals_per_row_have_the_residuals_sign(distorted_lab):
    """wx, wy = dx / (σ sqrt(r)) with the redundancy numbers of the file's largest-|w| list
    (to first order: the solver whitens the undistorted residual through the distortion's
    Jacobian at the observation, 1e-4 relative from the pixel residual here)."""
    _, sim, _, payload = distorted_lab
    rows = {(r["image_id"], r["point_id"]): r for r in payload["observations"]["residuals"]}
    assert all(np.sign(r["wx"]) == np.sign(r["dx_px"]) and np.sign(r["wy"]) == np.sign(r["dy_px"]) for r in rows.values())
    listed = payload["normalised_residuals"]
    assert len(listed) == bundle_results.MAX_RESIDUALS_LISTED
    for item in listed:
        r = rows[(item["image_id"], item["point_id"])]
        expected = np.array([r["dx_px"], r["dy_px"]]) / (sim.image_sigma_px * np.sqrt(item["redundancy"]))
        np.testing.assert_allclose([r["wx"], r["wy"]], expected, rtol=1e-3, atol=1e-5)


def test_bundle_check_points_carry_their_reference_position(distorted_lab):
    _, sim, run, payload = distorted_lab
    cp = payload["check_points"]
    assert cp["n"] == 8 and cp["position_frame"].startswith("object: x east, y north, z up of the tangent plane")
    reference = {pid: xyz for pid, xyz in zip(sim.points.ids, sim.points.object)}
    point = {pid: i for i, pid in enumerate(run.adjustment.point_ids)}
    for p in cp["points"]:
        np.testing.assert_allclose(p["position_m"], reference[p["id"]], atol=1e-3)  # points.csv holds 0.1 mm
        # error = intersected (from the adjusted EO) minus this reference
        np.testing.assert_allclose(np.add(p["position_m"], p["error_m"]), run.adjustment.points[point[p["id"]]], atol=1e-9)


@pytest.fixture(scope="module")
def aerial_georef(tmp_path_factory):
    folder = tmp_path_factory.mktemp("aerial_georef")
    settings = settings_for(DATA_DIR / "aerial_georef" / "project.toml", "georef", output=str(folder / "GEOREF.json"), points_out=str(folder / "POINTS.csv"))
    run = G.run(settings)
    return run, json.loads((folder / "GEOREF.json").read_text())


def test_georef_residuals_are_gtsams_reprojection_of_the_intersected_points(aerial_georef):
    run, payload = aerial_georef
    rows = payload["observations"]["residuals"]
    measured = observation_file(DATA_DIR / "aerial_georef" / "observations.csv")
    assert payload["observations"]["n"] == len(rows) == len(measured)  # every point was intersected here
    rot, trans = run.eo.cam_from_world()
    centres = -np.einsum("nji,nj->ni", rot, trans)
    k_gtsam = gtsam_camera(run.block.camera)
    photo = {str(pid): i for i, pid in enumerate(run.block.ins.ids)}
    point = {str(pid): i for i, pid in enumerate(run.intersection.point_ids)}
    for r in rows:
        i, j = photo[r["image_id"]], point[r["point_id"]]
        projected = gtsam_projection(k_gtsam, rot[i], centres[i], run.intersection.xyz[j])
        np.testing.assert_allclose([r["dx_px"], r["dy_px"]], np.array(measured[(r["image_id"], r["point_id"])]) - projected, atol=ATOL_PX)
    d = np.array([[r["dx_px"], r["dy_px"]] for r in rows])
    np.testing.assert_allclose(np.sqrt(np.mean(d**2)), payload["reprojection_rms_px"], rtol=1e-5)


def test_georef_check_point_positions_are_the_reference_in_the_tangent_plane(aerial_georef):
    """position_m against pyproj (EPSG:25832 + ellipsoidal height -> ECEF) and the ENU
    rotation at the origin written out here."""
    import pyproj

    run, payload = aerial_georef
    with open(DATA_DIR / "aerial_georef" / "points.csv", newline="") as fh:
        rows = {r["point_id"]: r for r in csv.DictReader(fh)}
    lat0, lon0, h0 = np.radians(payload["settings"]["origin_geodetic_deg"][:2]).tolist() + [payload["settings"]["origin_geodetic_deg"][2]]
    to_geo = pyproj.Transformer.from_crs("EPSG:25832", "EPSG:4326", always_xy=True)
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x0 = np.array(to_ecef.transform(np.degrees(lon0), np.degrees(lat0), h0))
    sl, cl, sp, cp = np.sin(lon0), np.cos(lon0), np.sin(lat0), np.cos(lat0)
    enu_from_ecef = np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])
    cps = payload["check_points"]
    assert cps["position_frame"].startswith("object: ") and cps["n"] == len(cps["points"]) > 30
    intersected = {str(pid): xyz for pid, xyz in zip(run.intersection.point_ids, run.intersection.xyz)}
    for p in cps["points"]:
        r = rows[p["id"]]
        assert r["role"] == "check"
        lon, lat = to_geo.transform(float(r["easting"]), float(r["northing"]))
        enu = enu_from_ecef @ (np.array(to_ecef.transform(lon, lat, float(r["height"]))) - x0)
        np.testing.assert_allclose(p["position_m"], enu, atol=1e-4)
        np.testing.assert_allclose(np.add(p["position_m"], p["error_m"]), intersected[p["id"]], atol=1e-9)


def test_georef_calibration_applied_carries_its_sigmas(aerial_georef):
    _, payload = aerial_georef
    cal = payload["calibration"]
    with open(cal["file"]) as fh:
        source = json.load(fh)
    np.testing.assert_allclose(cal["misalignment_std_deg"], source["misalignment_std_deg"], rtol=1e-12)
    np.testing.assert_allclose(cal["lever_arm_std_m"], source["lever_arm_std_m"], rtol=1e-12)
    assert cal["covariance"]["order"] == source["calibration_covariance"]["order"]
    np.testing.assert_array_equal(cal["covariance"]["matrix"], source["calibration_covariance"]["matrix"])


def test_a_large_block_lists_every_kth_residual_and_says_so():
    m = 2 * bundle_results.MAX_RESIDUAL_ROWS + 3
    rng = np.random.default_rng(5)
    observed, residuals = rng.uniform(0, 3000, (m, 2)), rng.normal(0, 0.3, (m, 2))
    ids = [(f"img{k // 500}", f"pt{k}") for k in range(m)]
    out = bundle_results.residuals_json(ids, observed, residuals, "observed minus model")
    listed, rows = out["residuals_listed"], out["residuals"]
    assert listed["step"] == 3 and listed["of"] == m and listed["rows"] == len(rows) == -(-m // 3) <= bundle_results.MAX_RESIDUAL_ROWS
    assert listed["rule"].startswith(f"one in 3 of the {m} image observations")
    for row, k in zip(rows, range(0, m, 3)):
        assert row["point_id"] == f"pt{k}" and [row["x_px"], row["y_px"]] == observed[k].tolist()
        np.testing.assert_allclose([row["dx_px"], row["dy_px"]], residuals[k], atol=ATOL_PX)
    small = bundle_results.residuals_json(ids[:10], observed[:10], residuals[:10], "observed minus model")
    assert small["residuals_listed"]["step"] == 1 and small["residuals_listed"]["rule"].startswith("all image observations")


def test_self_calibrated_residuals_are_of_the_adjusted_camera(distorted_lab, tmp_path):
    """With the focal length and k1, k2 estimated from a start 1 % off, the residuals are the
    projection with the adjusted camera (the start camera would leave pixels of misfit)."""
    import dataclasses
    import shutil

    folder, _, _, _ = distorted_lab
    copy = tmp_path / "lab"
    shutil.copytree(folder, copy)
    toml = (copy / "project.toml").read_text()
    focal = float(next(line for line in toml.splitlines() if line.startswith("focal")).split("=")[1])
    (copy / "project.toml").write_text(toml.replace(f"focal = {focal!r}", f"focal = {1.01 * focal!r}"))
    settings = settings_for(copy / "project.toml", "bundle", output=str(copy / "BUNDLE.json"))
    run = B.run(dataclasses.replace(settings, estimate=("misalignment", "lever-arm", "focal", "radial")))
    a, payload = run.adjustment, json.loads((copy / "BUNDLE.json").read_text())
    assert payload["camera"]["estimated"] == ["focal_px", "k1", "k2"] and abs(a.camera.focal - focal) < 0.002 * focal
    photo = {pid: i for i, pid in enumerate(a.photo_ids)}
    point = {pid: i for i, pid in enumerate(a.point_ids)}
    cam_rot = IMAGE_FROM_CAMERA @ a.image_from_object
    adjusted, start = gtsam_camera(a.camera), gtsam_camera(run.block.camera)
    worst_start = 0.0
    for r in payload["observations"]["residuals"]:
        i, j = photo[r["image_id"]], point[r["point_id"]]
        observed = np.array([r["x_px"], r["y_px"]])
        np.testing.assert_allclose(
            [r["dx_px"], r["dy_px"]], observed - gtsam_projection(adjusted, cam_rot[i], a.projection_centres[i], a.points[j]), atol=ATOL_PX
        )
        worst_start = max(worst_start, float(np.max(np.abs(observed - gtsam_projection(start, cam_rot[i], a.projection_centres[i], a.points[j])))))
    assert worst_start > 1.0  # px: the test tells the two cameras apart
    d = np.array([[r["dx_px"], r["dy_px"]] for r in payload["observations"]["residuals"]])
    np.testing.assert_allclose(np.sqrt(np.mean(d**2)), payload["reprojection_rms_px"], rtol=1e-5)


def test_observation_ids_are_the_pairs_of_the_problems_arrays():
    """ObservationIds (made when asked for) holds the (image_id, point_id) the list of pairs
    held: the photo id as given, the point id as text, in the adjustment's order."""
    from dgeo_graph.io.bundle_results import ObservationIds

    photo_ids, point_ids = ("a", "b", "c"), np.array([7, "P2", "x"], dtype=object)
    photo_of, point_of = np.array([2, 0, 0, 1]), np.array([0, 1, 2, 1])
    ids = ObservationIds(photo_ids, point_ids, photo_of, point_of)
    want = [(photo_ids[i], str(point_ids[j])) for i, j in zip(photo_of, point_of)]
    assert len(ids) == 4 and list(ids) == want and [ids[k] for k in np.int64([3, 0])] == [want[3], want[0]]
    with pytest.raises(ValueError, match="same length"):
        ObservationIds(photo_ids, point_ids, photo_of, point_of[:2])
