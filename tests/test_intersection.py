"""Camera conventions and models (georef/camera.py), forward intersection and check-point
statistics (estimate/intersection.py, estimate/accuracy.py)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import scipy.optimize

from dgeo_graph import conventions
from dgeo_graph.conventions.tools import colmap_cam_from_world
from dgeo_graph.datasets.lab_images import simulate_lab_images
from dgeo_graph.errors import DataError, InputError
from dgeo_graph.estimate.accuracy import check_point_statistics
from dgeo_graph.estimate.intersection import intersect, intersect_observations
from dgeo_graph.geometry.rotations import exp_so3, nav_from_body, rot_z
from dgeo_graph.georef import chain
from dgeo_graph.georef.camera import (
    IMAGE_FROM_CAMERA,
    Camera,
    InsExteriorOrientation,
    cam_from_world,
    centres_of_pose,
    distort,
    distortion_jacobian,
    image_from_body,
    image_from_object_of_pose,
    in_image,
    pixel_index,
    project,
    rays_camera,
    undistort,
    world_to_camera,
)
from dgeo_graph.georef.misalignment import misalignment_matrix

ATOL_M = 1e-6  # 1 µm
ATOL_PX = 1e-9


def _random_poses(rng, n):
    rot = exp_so3(rng.normal(0, 0.5, (n, 3)))
    centres = rng.normal(0, 5, (n, 3))
    return rot, -np.einsum("nij,nj->ni", rot, centres), centres


def _points_in_front(rng, rot, trans, depth=(5, 20)):
    """One point per pose in front of it, inside a +-0.3 normalised field."""
    n = len(rot)
    xc = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.ones(n)]) * rng.uniform(*depth, (n, 1))
    return np.einsum("nji,nj->ni", rot, xc - trans)


# -- conventions --------------------------------------------------------------------------


def test_pixel_convention_corner_origin_and_pixel_centres():
    cam = Camera(width=3000, height=2000, focal=3000.0)
    assert (cam.cx, cam.cy) == (1500.0, 1000.0)
    np.testing.assert_allclose(project([0.0, 0.0, 7.0], cam), [1500.0, 1000.0])
    corner = np.array([-cam.cx / cam.focal, -cam.cy / cam.focal, 1.0]) * 3.0
    np.testing.assert_allclose(project(corner, cam), [0.0, 0.0], atol=1e-12)
    assert tuple(pixel_index([0.5, 0.5])) == (0, 0)
    assert tuple(pixel_index([2999.5, 1999.5])) == (2999, 1999)
    inside = in_image(np.array([[0.0, 0.0], [2999.99, 1999.99], [3000.0, 10.0], [10.0, 2000.0], [-1e-9, 5.0]]), cam)
    assert inside.tolist() == [True, True, False, False, False]


def test_camera_frame_x_right_y_down_z_forward():
    cam = Camera(width=100, height=80, focal=100.0)
    right, down = project(np.array([[1.0, 0.0, 10.0], [0.0, 1.0, 10.0]]), cam)
    assert right[0] > cam.cx and right[1] == pytest.approx(cam.cy)
    assert down[1] > cam.cy and down[0] == pytest.approx(cam.cx)
    assert np.all(np.isnan(project([0.0, 0.0, -1.0], cam)))


def test_image_from_camera_and_pose_of_a_nadir_photo():
    # image frame = object frame (ENU), centre at the origin: the camera looks down
    np.testing.assert_array_equal(IMAGE_FROM_CAMERA, np.diag([1.0, -1.0, -1.0]))
    r, t = cam_from_world(np.eye(3), np.zeros(3))
    cam = Camera(width=100, height=80, focal=100.0)
    below = world_to_camera(np.array([[0, 0, -10.0], [1, 0, -10.0], [0, 1, -10.0]]), r, t)
    assert below[0, 2] == 10.0
    uv = project(below, cam)
    assert uv[1, 0] > cam.cx  # image x right
    assert uv[2, 1] < cam.cy  # image y up: higher rows are smaller y


def test_cam_from_world_round_trip_and_colmap_helper():
    rng = np.random.default_rng(3)
    image_from_object = exp_so3(rng.normal(0, 1, (5, 3)))
    centres = rng.normal(0, 100, (5, 3))
    r, t = cam_from_world(image_from_object, centres)
    r2, t2 = colmap_cam_from_world(image_from_object, centres)
    np.testing.assert_allclose(r, r2)
    np.testing.assert_allclose(t, t2)
    np.testing.assert_allclose(centres_of_pose(r, t), centres, atol=1e-9)
    np.testing.assert_allclose(image_from_object_of_pose(r), image_from_object, atol=1e-15)


def test_mounting_turns_about_the_camera_axis():
    t_bb = conventions.get("bluh").image_from_body
    np.testing.assert_array_equal(image_from_body(t_bb, 0), t_bb)
    m90 = image_from_body(np.eye(3), 90)
    np.testing.assert_array_equal(m90 @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])  # image x along nominal image y
    for deg in (90, 180, 270):
        np.testing.assert_allclose(image_from_body(t_bb, deg), rot_z(np.radians(deg)).T @ t_bb, atol=1e-15)
    # BLUH's image axes turned by 180 deg are PATB's
    assert np.array_equal(image_from_body(t_bb, 180), conventions.get("patb").image_from_body)
    with pytest.raises(InputError) as info:
        image_from_body(t_bb, 45)
    assert info.value.key == "mounting"


def test_misalignment_keeps_the_sign_of_eq4():
    """(T_b^B)^T image_from_object = R(e) D, and the first-order M(e) agrees to O(e^2)."""
    rng = np.random.default_rng(5)
    conv = conventions.get("patb")
    n = 6
    e = np.radians([0.2, -0.3, 0.1])
    onav = exp_so3(rng.normal(0, 0.01, (n, 3))) @ np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    eo = InsExteriorOrientation(
        reference_object=rng.normal(0, 10, (n, 3)),
        roll=rng.normal(0, 0.02, n),
        pitch=rng.normal(0, 0.02, n),
        heading=rng.uniform(-3, 3, n),
        object_from_nav=onav,
        image_from_body=image_from_body(conv.image_from_body, 0),
        misalignment=e,
        lever_arm_body=np.zeros(3),
    )
    d = chain.body_from_object(eo.roll, eo.pitch, eo.heading, onav)
    b = conv.image_from_body.T @ eo.image_from_object
    np.testing.assert_allclose(b, misalignment_matrix(e, "exact") @ d, atol=1e-15)
    np.testing.assert_allclose(eo.image_from_object, chain.image_from_object_from_ins(eo.roll, eo.pitch, eo.heading, onav, conv, e), atol=1e-15)
    assert np.max(np.abs(b - misalignment_matrix(e, "first-order") @ d)) < np.sum(e**2)


def test_lever_arm_sign_and_frame():
    """l = 1 m forward with heading 90 deg (east) moves the projection centre 1 m east."""
    onav = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])[None]  # T_n^E: ENU from NED
    eo = InsExteriorOrientation(
        reference_object=np.array([[10.0, 20.0, 30.0]]),
        roll=np.zeros(1),
        pitch=np.zeros(1),
        heading=np.array([np.pi / 2]),
        object_from_nav=onav,
        image_from_body=np.eye(3),
        misalignment=np.zeros(3),
        lever_arm_body=np.array([1.0, 0.0, 0.5]),
    )
    np.testing.assert_allclose(eo.centres, [[11.0, 20.0, 29.5]], atol=1e-12)  # body z down: 0.5 m lower
    np.testing.assert_allclose(eo.object_from_body, onav @ nav_from_body(0.0, 0.0, np.pi / 2))


def test_unknown_camera_model_and_bad_intrinsics():
    with pytest.raises(InputError) as info:
        Camera(width=10, height=10, focal=10.0, model="fisheye")
    assert info.value.key == "camera.model"
    with pytest.raises(InputError):
        Camera(width=10, height=10, focal=0.0)
    with pytest.raises(InputError):
        Camera(width=10, height=10, focal=10.0, k1=0.1)  # pinhole with a coefficient


# -- camera models against GTSAM and the published formulas --------------------------------


def test_pinhole_against_gtsam():
    rng = np.random.default_rng(11)
    cam = Camera(width=3060, height=2036, focal=3111.1, cx=1529.2, cy=1019.7)
    rot, trans, centres = _random_poses(rng, 20)
    pts = _points_in_front(rng, rot, trans)
    ours = project(world_to_camera(pts, rot, trans), cam)
    k = gtsam.Cal3_S2(cam.focal, cam.focal, 0.0, cam.cx, cam.cy)
    for i in range(20):
        world_from_camera = gtsam.Pose3(gtsam.Rot3(rot[i].T), centres[i])
        np.testing.assert_allclose(gtsam.PinholeCameraCal3_S2(world_from_camera, k).project(pts[i]), ours[i], atol=ATOL_PX * 1e3)


def _published_opencv(x, y, k1, k2, p1, p2):
    """OpenCV docs (calib3d, camera model), written out independently of the module."""
    r2 = x**2 + y**2
    radial = 1 + k1 * r2 + k2 * r2**2
    return x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x**2), y * radial + p1 * (r2 + 2 * y**2) + 2 * p2 * x * y


@pytest.mark.parametrize("model, coeffs", [("radial", (-0.08, 0.015, 0.0, 0.0)), ("opencv", (-0.08, 0.015, 4e-4, -3e-4))])
def test_distortion_against_published_formula_and_gtsam(model, coeffs):
    rng = np.random.default_rng(12)
    k1, k2, p1, p2 = coeffs
    cam = Camera(width=3000, height=2000, focal=3043.5, cx=1502.0, cy=998.5, model=model, k1=k1, k2=k2, p1=p1, p2=p2)
    xy = rng.uniform(-0.5, 0.5, (50, 2))
    np.testing.assert_allclose(distort(xy, cam), np.column_stack(_published_opencv(xy[:, 0], xy[:, 1], k1, k2, p1, p2)), atol=1e-15)
    k = gtsam.Cal3DS2(cam.focal, cam.focal, 0.0, cam.cx, cam.cy, k1, k2, p1, p2)
    d = distort(xy, cam)
    for i in range(len(xy)):
        np.testing.assert_allclose(k.uncalibrate(xy[i]), [cam.focal * d[i, 0] + cam.cx, cam.focal * d[i, 1] + cam.cy], atol=1e-9)
    rot, trans, centres = _random_poses(rng, 20)
    pts = _points_in_front(rng, rot, trans)
    ours = project(world_to_camera(pts, rot, trans), cam)
    for i in range(20):
        camera = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(gtsam.Rot3(rot[i].T), centres[i]), k)
        np.testing.assert_allclose(camera.project(pts[i]), ours[i], atol=1e-8)


def test_undistort_inverts_distort_and_jacobian_is_the_derivative():
    rng = np.random.default_rng(13)
    cam = Camera(width=3000, height=2000, focal=3000.0, model="opencv", k1=-0.1, k2=0.02, p1=5e-4, p2=-4e-4)
    xy = rng.uniform(-0.5, 0.5, (200, 2))
    np.testing.assert_allclose(undistort(distort(xy, cam), cam), xy, atol=1e-14)
    h = 1e-6
    num = np.stack(
        [(distort(xy + [h, 0], cam) - distort(xy - [h, 0], cam)) / (2 * h), (distort(xy + [0, h], cam) - distort(xy - [0, h], cam)) / (2 * h)], axis=-1
    )
    np.testing.assert_allclose(distortion_jacobian(xy, cam), num, atol=1e-8)
    d = rays_camera(project(np.column_stack([xy, np.ones(len(xy))]), cam), cam)
    np.testing.assert_allclose(d[:, :2] / d[:, 2:], xy, atol=1e-12)


# -- intersection ---------------------------------------------------------------------------


def _lab(rng, **kw):
    return simulate_lab_images(rng, **kw)


@pytest.mark.parametrize("model", ["pinhole", "opencv"])
def test_noise_free_rays_meet_at_the_truth(model):
    cam = Camera(width=3060, height=2036, focal=28 / 0.009, model=model, **({"k1": -0.05, "k2": 0.01, "p1": 2e-4, "p2": -1e-4} if model == "opencv" else {}))
    sim = _lab(np.random.default_rng(21), camera=cam, image_sigma_px=0.0)
    o = sim.observations
    rot, trans = sim.truth.cam_from_world
    res = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, cam, sigma_px=0.22)
    truth = dict(zip(sim.truth.point_ids, sim.truth.points_object))
    np.testing.assert_allclose(res.xyz, [truth[i] for i in res.point_ids], atol=ATOL_M)
    seen = np.unique(o.point_ids, return_counts=True)
    assert sorted(res.point_ids) == sorted(seen[0][seen[1] >= 2])  # every point with two rays
    assert np.all(res.reprojection_rms_px < 1e-6)
    # the ray solution alone (no reprojection steps) is exact without noise, too
    ray_only = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, cam, iterations=0)
    np.testing.assert_allclose(ray_only.xyz, res.xyz, atol=ATOL_M)


def test_noisy_intersection_errors_match_the_covariance():
    """Mahalanobis errors over all points and 5 blocks: their mean lies in the 99.9 % band
    of chi-square with 3 P degrees of freedom (scaled by 1 / P)."""
    chis = []
    for seed in range(5):
        sim = _lab(np.random.default_rng(100 + seed), image_sigma_px=0.5)
        o = sim.observations
        rot, trans = sim.truth.cam_from_world
        res = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, sim.camera, sigma_px=0.5)
        truth = dict(zip(sim.truth.point_ids, sim.truth.points_object))
        e = res.xyz - np.array([truth[i] for i in res.point_ids])
        chis.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.covariance), e))
        rms = np.sqrt(np.mean(e**2))
        assert 0.2e-3 < rms < 5e-3  # metres: sub-pixel noise at 3.5-7 m
    chi = np.concatenate(chis)
    import scipy.stats

    lo, hi = scipy.stats.chi2.ppf([0.0005, 0.9995], 3 * chi.size) / chi.size
    assert lo < chi.mean() < hi


def test_against_scipy_least_squares_on_reprojection():
    cam = Camera(width=3060, height=2036, focal=3111.1, model="radial", k1=-0.04, k2=0.01)
    sim = _lab(np.random.default_rng(31), camera=cam, image_sigma_px=0.4)
    o = sim.observations
    rot, trans = sim.truth.cam_from_world
    res = intersect_observations(o.image_ids, o.point_ids, o.pixels, sim.ins.ids, rot, trans, cam, sigma_px=0.4, iterations=6)
    where = {pid: k for k, pid in enumerate(sim.ins.ids)}
    for pid in res.point_ids[:5]:
        mask = o.point_ids == pid
        img = np.array([where[i] for i in o.image_ids[mask]])

        def residual(x, img=img, mask=mask):
            return (project(world_to_camera(x, rot[img], trans[img]), cam) - o.pixels[mask]).ravel()

        k = int(np.flatnonzero(res.point_ids == pid)[0])
        ref = scipy.optimize.least_squares(residual, res.xyz[k] + 0.05, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
        np.testing.assert_allclose(res.xyz[k], ref, atol=1e-7)


def test_single_rays_and_parallel_rays_are_dropped_and_unknown_images_named():
    cam = Camera(width=100, height=100, focal=100.0)
    rot = np.stack([np.eye(3)] * 3)
    trans = np.array([[0.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]])  # photos 1 and 2 share a centre
    x = np.array([[0.5, 0.2, 10.0]])
    uv = [project(world_to_camera(x[0], rot[i], trans[i]), cam) for i in range(3)]
    # point a: photos 0, 1 (good); point b: photo 0 only; point c: photos 1, 2 (parallel rays)
    res = intersect(
        np.array([0, 1, 0, 1, 2]),
        np.array([0, 0, 1, 2, 2]),
        np.array([uv[0], uv[1], uv[0], uv[1], uv[2]]),
        rot,
        trans,
        cam,
        sigma_px=1.0,
        point_ids=np.array(["a", "b", "c"], dtype=object),
    )
    assert list(res.point_ids) == ["a"] and sorted(res.dropped_ids) == ["b", "c"]
    np.testing.assert_allclose(res.xyz[0], x[0], atol=ATOL_M)
    with pytest.raises(DataError, match="'9'"):
        intersect_observations(["9"], ["a"], [[1.0, 1.0]], ["1"], rot[:1], trans[:1], cam)


# -- check-point statistics -----------------------------------------------------------------


def test_check_point_statistics_asprs():
    est = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -1.0]])
    st = check_point_statistics(est, ref, ["p", "q"], [2, 5])
    np.testing.assert_allclose(st.rmse_m, [1.0, np.sqrt(2.0), np.sqrt(5.0)])
    assert st.rmse_horizontal_m == pytest.approx(np.sqrt(3.0))
    np.testing.assert_allclose(st.mean_m, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(st.max_abs_m, [1.0, 2.0, 3.0])
    assert "30" in st.warning and st.n == 2
    d = st.as_dict()
    assert d["points"][1] == {"id": "q", "error_m": [-1.0, 0.0, 1.0], "rays": 5, "position_m": [1.0, 0.0, -1.0]}  # the reference
    assert set(d) == {"n", "rmse_m", "rmse_horizontal_m", "mean_m", "max_abs_m", "points", "warning"}
    many = check_point_statistics(np.zeros((30, 3)), np.zeros((30, 3)), [str(i) for i in range(30)], [2] * 30)
    assert many.warning is None
    with pytest.raises(DataError):
        check_point_statistics(np.zeros((0, 3)), np.zeros((0, 3)), [], [])


def test_dropping_other_points_leaves_the_kept_points_bit_for_bit():
    """The observations of single-ray and unobserved points, dropped first, and of a point with
    parallel rays, dropped last, change nothing of the others: the path that keeps every
    observation uncopied gives the same bits as the one that drops some."""
    sim = _lab(np.random.default_rng(41), image_sigma_px=0.5)
    o = sim.observations
    rot, trans = sim.truth.cam_from_world
    where = {pid: k for k, pid in enumerate(sim.ins.ids)}
    img = np.array([where[i] for i in o.image_ids])
    names, pidx = np.unique(o.point_ids, return_inverse=True)
    counts = np.bincount(pidx)
    sel = counts[pidx] >= 2  # only points of two rays or more: nothing dropped
    clean = intersect(img[sel], pidx[sel], o.pixels[sel], rot, trans, sim.camera, sigma_px=0.5)
    assert len(clean.dropped_ids) == np.count_nonzero(counts < 2)  # unobserved ids only
    q = len(names)
    # one single-ray point and one of two rays from one photo (parallel: dropped at the end)
    extra_img = np.array([img[0], img[0], img[0]])
    extra_pt = np.array([q, q + 1, q + 1])
    messy = intersect(
        np.concatenate([img[sel], extra_img]),
        np.concatenate([pidx[sel], extra_pt]),
        np.concatenate([o.pixels[sel], o.pixels[[0, 1, 1]]]),  # the same ray twice
        rot,
        trans,
        sim.camera,
        sigma_px=0.5,
    )
    assert {q, q + 1} <= set(messy.dropped_ids.tolist())
    assert list(messy.point_ids) == list(clean.point_ids)
    for field in ("xyz", "covariance", "reprojection_rms_px", "image_index", "point_index", "normalised", "weight"):
        a, b = getattr(clean, field), getattr(messy, field)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field
