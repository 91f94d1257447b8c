"""Each tool's convention against its published definition, single-axis signs, and round
trips through our chain; the ODM longitude problem; grid vs true north through pyproj."""

import numpy as np
import pyproj
import pytest

from dgeo_graph import conventions as C
from dgeo_graph.conventions import tools as tc
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import OBJECT_FROM_NAV_AXES, TangentFrame, make_object_frame
from dgeo_graph.geometry.geodesy import ecef_from_geodetic
from dgeo_graph.geometry.rotations import angle_between, exp_so3, nav_from_body
from dgeo_graph.georef import chain
from dgeo_graph.io.exports import metashape_offset_ypr_from_misalignment, misalignment_from_metashape_offset_ypr

ATOL = 1e-12
D = np.radians


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# -- omega, phi, kappa ------------------------------------------------------------------------


def test_opk_is_opf_published_rotation_from_image_to_crs():
    """OPF: 'a rotation R_x(omega)R_y(phi)R_z(kappa) from the image CS to the processing CRS'."""
    omega, phi, kappa = D(3.3432), D(-5.2849554), D(9.345113)  # OPF spec example camera
    expected = Rx(omega) @ Ry(phi) @ Rz(kappa)
    np.testing.assert_allclose(tc.opk_object_from_image(omega, phi, kappa), expected, atol=ATOL)
    conv = C.get("opk")
    m = conv.image_from_object(phi, omega, kappa)  # registry order
    np.testing.assert_allclose(m, expected.T, atol=ATOL)
    np.testing.assert_allclose(np.degrees(conv.angles(m)), [-5.2849554, 3.3432, 9.345113], atol=1e-10)
    for alias in ("pix4d-opk", "opf-opk", "metashape-opk", "opensfm-opk", "odm-opk"):
        assert C.get(alias) is conv


def test_opk_single_axis_signs():
    conv = C.get("opk")
    a = D(10.0)
    # kappa only: the image y axis (top) turns counter-clockwise seen from above (towards west)
    top = conv.image_from_object(0.0, 0.0, a).T @ [0, 1, 0]
    np.testing.assert_allclose(top, [-np.sin(a), np.cos(a), 0], atol=ATOL)
    # omega only: rotation about object x (east); the viewing direction -z tilts to north
    view = conv.image_from_object(0.0, a, 0.0).T @ [0, 0, -1]
    np.testing.assert_allclose(view, [0, np.sin(a), -np.cos(a)], atol=ATOL)
    # phi only: rotation about object y (north); the viewing direction tilts to west
    view = conv.image_from_object(a, 0.0, 0.0).T @ [0, 0, -1]
    np.testing.assert_allclose(view, [-np.sin(a), 0, -np.cos(a)], atol=ATOL)


def test_opk_matches_opensfm_rotation_from_opk():
    """OpenSfM: R_cam_from_world = Rc Rk Rp Rw with angle-axis rotations (-omega about x,
    -phi about y, -kappa about z) and Rc = diag(1, -1, -1) (OpenCV camera axes)."""
    rng = np.random.default_rng(3)
    for omega, phi, kappa in rng.uniform(-1.2, 1.2, (20, 3)):
        rw = exp_so3(np.array([-omega, 0.0, 0.0]))
        rp = exp_so3(np.array([0.0, -phi, 0.0]))
        rk = exp_so3(np.array([0.0, 0.0, -kappa]))
        opensfm = np.diag([1.0, -1.0, -1.0]) @ rk @ rp @ rw
        np.testing.assert_allclose(tc.CV_FROM_IMAGE @ C.get("opk").image_from_object(phi, omega, kappa), opensfm, atol=ATOL)


# -- yaw, pitch, roll -------------------------------------------------------------------------


def test_ypr_matches_the_pix4d_knowledge_base_examples():
    """Pix4D: yaw 0 + nadir -> image top to north; yaw 90 -> east; yaw 270 -> west;
    pitch 90 -> looking forward (north at yaw 0)."""
    enu = tc.ypr_enu_from_image
    top, view = np.array([0, 1, 0]), np.array([0, 0, -1])
    np.testing.assert_allclose(enu(0, 0, 0) @ top, [0, 1, 0], atol=ATOL)
    np.testing.assert_allclose(enu(0, 0, 0) @ view, [0, 0, -1], atol=ATOL)
    np.testing.assert_allclose(enu(D(90), 0, 0) @ top, [1, 0, 0], atol=ATOL)
    np.testing.assert_allclose(enu(D(270), 0, 0) @ top, [-1, 0, 0], atol=ATOL)
    np.testing.assert_allclose(enu(0, D(90), 0) @ view, [0, 1, 0], atol=ATOL)
    # positive roll lowers the right side of the image (right wing down)
    assert (enu(0, 0, D(10)) @ [1, 0, 0])[2] < 0


def test_ypr_matches_metashape_ypr2mat_published_value():
    """Agisoft forum: Metashape.Utils.ypr2mat((30, 91, 0)) and its equal (210, 89, 180)."""
    published = np.array(
        [
            [0.8660254037844387, -0.008726203218641737, -0.4999238475781956],
            [-0.49999999999999994, -0.01511422733185856, -0.8658935039207541],
            [0.0, 0.9998476951563913, -0.017452406437283477],
        ]
    )
    np.testing.assert_allclose(tc.ypr_enu_from_image(D(30), D(91), 0.0), published, atol=1e-15)
    np.testing.assert_allclose(tc.ypr_enu_from_image(D(210), D(89), D(180)), published, atol=1e-15)


def test_ypr_is_arinc_of_the_camera_body():
    rng = np.random.default_rng(4)
    p = tc.IMAGE_FROM_BODY
    for yaw, pitch, roll in rng.uniform(-1.4, 1.4, (20, 3)):
        np.testing.assert_allclose(tc.ypr_enu_from_image(yaw, pitch, roll), OBJECT_FROM_NAV_AXES @ nav_from_body(roll, pitch, yaw) @ p.T, atol=ATOL)


# -- DJI --------------------------------------------------------------------------------------


def test_dji_gimbal_definition_and_nadir_singularity():
    enu_from_image = lambda y, p, r: tc.dji_image_from_object(y, p, r).T  # noqa: E731
    view, top = np.array([0, 0, -1]), np.array([0, 1, 0])
    # pitch 0, yaw 0: looking north, horizon level, image top up
    np.testing.assert_allclose(enu_from_image(0, 0, 0) @ view, [0, 1, 0], atol=ATOL)
    np.testing.assert_allclose(enu_from_image(0, 0, 0) @ top, [0, 0, 1], atol=ATOL)
    # yaw 90 (clockwise, NED): looking east
    np.testing.assert_allclose(enu_from_image(D(90), 0, 0) @ view, [1, 0, 0], atol=ATOL)
    # pitch -45 looks down at 45 deg; pitch -90 is nadir with the image top to the yaw direction
    np.testing.assert_allclose(enu_from_image(0, D(-45), 0) @ view, [0, np.sqrt(0.5), -np.sqrt(0.5)], atol=ATOL)
    np.testing.assert_allclose(enu_from_image(0, D(-90), 0) @ view, [0, 0, -1], atol=ATOL)
    np.testing.assert_allclose(enu_from_image(0, D(-90), 0) @ top, [0, 1, 0], atol=ATOL)
    with pytest.raises(SingularAttitudeError):
        tc.dji_angles(tc.dji_image_from_object(0.3, D(-90), 0.0))


def test_dji_gimbal_roll_turns_the_right_side_down():
    """Roll (NED, about the viewing direction, aerospace sign): looking north at the
    horizon, roll +r lowers the image's right edge (east goes down by sin r) and leans the
    image top towards east; the angles read back with their signs."""
    enu_from_image = lambda y, p, r: tc.dji_image_from_object(y, p, r).T  # noqa: E731
    right, top, view = np.array([1, 0, 0]), np.array([0, 1, 0]), np.array([0, 0, -1])
    for r in (D(5), D(-20), D(60)):
        np.testing.assert_allclose(enu_from_image(0, 0, r) @ right, [np.cos(r), 0, -np.sin(r)], atol=ATOL)
        np.testing.assert_allclose(enu_from_image(0, 0, r) @ top, [np.sin(r), 0, np.cos(r)], atol=ATOL)
        np.testing.assert_allclose(enu_from_image(0, 0, r) @ view, [0, 1, 0], atol=ATOL)  # still looking north
        yaw, pitch, roll = tc.dji_angles(tc.dji_image_from_object(D(30), D(-40), r))
        np.testing.assert_allclose([yaw, pitch, roll], [D(30), D(-40), r], atol=1e-12)


# -- round trips through the chain ------------------------------------------------------------


@pytest.mark.parametrize("name", ["opk", "ypr", "dji-gimbal", "bluh", "patb"])
def test_round_trip_through_the_chain(name):
    conv = tc.get_any(name)
    rng = np.random.default_rng(7)
    n = 40
    lat, lon = D(47.0) + rng.uniform(-0.01, 0.01, n), D(8.0) + rng.uniform(-0.01, 0.01, n)
    roll, pitch, heading = rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(-np.pi, np.pi, n)
    if name == "dji-gimbal":
        pitch = pitch - D(45)  # oblique: away from the nadir singularity of the gimbal sequence
    frame = tc.LocalLevelFrame() if tc.is_nav_convention(conv) else TangentFrame(D(47.0), D(8.0), 400.0)
    e = D(np.array([0.4, -0.2, 1.1]))
    onav = frame.object_from_nav(lat, lon)
    a = chain.photo_angles_from_ins(roll, pitch, heading, lat, lon, frame, conv, e, "exact")
    m = conv.image_from_object(*a)
    direct = conv.image_from_body @ chain.misalignment_matrix(e, "exact") @ chain.body_from_object(roll, pitch, heading, onav)
    assert np.max(angle_between(m, direct)) < 1e-12
    back = chain.nav_from_body_from_photo(*a, onav, conv, e, "exact")
    assert np.max(angle_between(back, nav_from_body(roll, pitch, heading))) < 1e-12
    np.testing.assert_allclose(np.stack(conv.angles(m)), np.stack(a), atol=1e-12)


# -- grid vs true north; the ODM longitude problem ---------------------------------------------


def _odm_kappa(lat_deg, lon_deg, yaw=0.0, pitch=0.0, roll=0.0):
    """ODM's compute_opk (opendm/photo.py), re-derived here only to show where it differs:
    'north' from an ECEF finite difference and 'down' = ECEF -z, not the local vertical."""
    d = 1e-7
    p1 = np.array(ecef_from_geodetic(D(lat_deg + d), D(lon_deg), 0.0))
    p2 = np.array(ecef_from_geodetic(D(lat_deg - d), D(lon_deg), 0.0))
    x = (p1 - p2) / np.linalg.norm(p1 - p2)
    z = np.array([0.0, 0.0, -1.0])
    cen = np.array([x, np.cross(z, x), z]).T
    ceb = cen @ nav_from_body(D(roll), D(pitch), D(yaw)) @ np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    return np.degrees(np.arctan2(-ceb[0, 1], ceb[0, 0]))


@pytest.mark.parametrize("lat_deg,lon_deg,utm", [(50.0, 10.0, "EPSG:32632"), (50.0, -92.0, "EPSG:32615")])
def test_level_photo_heading_zero_has_the_kappa_the_definition_demands(lat_deg, lon_deg, utm):
    """A level photo with heading 0 has its image top to true north: kappa = 0 against a
    tangent plane (true north), kappa = meridian convergence against a UTM grid (grid
    north lies gamma east of true north, so the image top is at grid bearing -gamma)."""
    conv = C.get("opk")
    lat, lon = np.array([D(lat_deg)]), np.array([D(lon_deg)])
    tangent = TangentFrame(float(lat[0]), float(lon[0]), 300.0)
    phi, omega, kappa = chain.photo_angles_from_ins(0.0 * lat, 0.0 * lat, 0.0 * lat, lat, lon, tangent, conv)
    np.testing.assert_allclose([phi[0], omega[0], kappa[0]], 0.0, atol=1e-12)
    grid = make_object_frame("grid", PositionCRS.from_user(utm))
    _, _, kappa_grid = chain.photo_angles_from_ins(0.0 * lat, 0.0 * lat, 0.0 * lat, lat, lon, grid, conv)
    gamma = pyproj.Proj(utm).get_factors(lon_deg, lat_deg).meridian_convergence
    assert abs(gamma) > 0.5
    np.testing.assert_allclose(np.degrees(kappa_grid[0]), gamma, atol=1e-9)
    # ODM's frame gives kappa = 90 deg + longitude here (100 deg at lon 10, -2 deg at lon -92):
    # neither the true-north value 0 nor the grid value gamma
    odm = _odm_kappa(lat_deg, lon_deg)
    np.testing.assert_allclose(odm, 90.0 + lon_deg, atol=1e-3)
    assert abs(odm - np.degrees(kappa[0])) > 1.0 and abs(odm - gamma) > 1.0


def test_tool_profiles_say_which_tools_mean_grid_north():
    utm, geo = PositionCRS.from_user("EPSG:32632"), PositionCRS.from_user("EPSG:4979")
    assert tc.TOOLS["pix4d"].frame_for(utm) == "grid" and tc.TOOLS["metashape"].frame_for(utm) == "grid"
    assert tc.TOOLS["pix4d"].frame_for(geo) == "tangent"
    assert tc.TOOLS["opensfm"].frame_for(utm) == "tangent"
    for tool in ("pix4d-ypr", "metashape-ypr", "dji"):
        assert tc.TOOLS[tool].frame_for(utm) == "local-level"


# -- COLMAP and Metashape's GNSS/INS offset ---------------------------------------------------


def test_colmap_cam_from_world_of_a_nadir_photo():
    """COLMAP: x_cam = R X_world + t, camera x right, y down, z forward; centre = -R^T t."""
    image_from_world = np.eye(3)[None]  # level, heading 0 in ENU: image right-top-back = E-N-U
    centre = np.array([[10.0, 20.0, 500.0]])
    r, t = tc.colmap_cam_from_world(image_from_world, centre)
    np.testing.assert_allclose(r[0].T @ [0, 0, 1], [0, 0, -1], atol=ATOL)  # looks down
    np.testing.assert_allclose(r[0].T @ [0, -1, 0], [0, 1, 0], atol=ATOL)  # image up = north
    np.testing.assert_allclose(-r[0].T @ t[0], centre[0], atol=1e-9)
    ground = np.array([10.0, 20.0, 0.0])  # the nadir point projects onto the optical axis
    x = r[0] @ ground + t[0]
    np.testing.assert_allclose(x[:2], 0.0, atol=1e-9)
    assert x[2] == pytest.approx(500.0)


def test_metashape_offset_angles_compose_like_metashape():
    """Metashape: camera_from_antenna = diag(1,-1,-1) ypr2mat(offset), the INS attitude is
    ypr2mat(ins ypr): the camera built that way equals our chain with misalignment e."""
    rng = np.random.default_rng(9)
    e = D(np.array([0.7, -0.4, 1.3]))
    off = metashape_offset_ypr_from_misalignment(e)
    np.testing.assert_allclose(misalignment_from_metashape_offset_ypr(*off), e, atol=1e-12)
    for roll, pitch, heading in rng.uniform(-0.5, 0.5, (10, 3)):
        ins_ypr = tc.ypr_angles(tc.ypr_image_from_object(*tc.ypr_angles(np.eye(3))))  # warm-up: identity round trip
        assert np.allclose(ins_ypr, 0.0)
        local_from_antenna = tc.ypr_enu_from_image(heading, pitch, roll)  # INS yaw/pitch/roll as Metashape reads them
        cv_from_antenna = np.diag([1.0, -1.0, -1.0]) @ tc.ypr_enu_from_image(*off)
        local_from_cv = local_from_antenna @ cv_from_antenna.T
        ours = tc.IMAGE_FROM_BODY @ chain.misalignment_matrix(e, "exact") @ nav_from_body(roll, pitch, heading).T @ OBJECT_FROM_NAV_AXES.T
        np.testing.assert_allclose(tc.CV_FROM_IMAGE @ ours, local_from_cv.T, atol=1e-12)
