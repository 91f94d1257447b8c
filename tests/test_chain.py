"""dgeo_graph.georef.chain: the INS -> image chain (paper §4-5).

References: the straightforward matrix product of the paper's eq. (2)-(4) (built here from
the verified pieces), GTSAM's Rot3.Expmap, the paper's printed matrix (1), and the paper's
own Tables 4-5 for the sign of kappa.
"""

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dgeo_graph import conventions
from dgeo_graph.conventions import BLUH, PATB, PhotoConvention
from dgeo_graph.datasets import PAPER_ORIGIN
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import OBJECT_FROM_NAV_AXES, make_object_frame
from dgeo_graph.geometry.geodesy import nav_from_ecef
from dgeo_graph.geometry.rotations import angle_between, nav_from_body, orthonormality_error, rot_z
from dgeo_graph.georef import chain
from dgeo_graph.units import from_rad, to_rad, wrap

ATOL_RAD = 1e-12  # [rad] the same chain evaluated two ways
ATOL = 1e-13  # matrix elements
DEG = np.pi / 180.0
CRS = PositionCRS.from_user("EPSG:31466")
ORIGIN_EN = PAPER_ORIGIN[:2]  # the paper's point 0 (Table 4)
ORIGIN = tuple(float(v) for v in CRS.geodetic_from_positions(*PAPER_ORIGIN))


def epochs(n=50, seed=0, spread_m=20e3):
    rng = np.random.default_rng(seed)
    e = ORIGIN_EN[0] + rng.uniform(-spread_m, spread_m, n)
    nn = ORIGIN_EN[1] + rng.uniform(-spread_m, spread_m, n)
    lat, lon, _ = CRS.geodetic_from_positions(e, nn, np.full(n, 500.0))
    roll = rng.uniform(-30, 30, n) * DEG
    pitch = rng.uniform(-30, 30, n) * DEG
    heading = rng.uniform(-180, 180, n) * DEG
    heading[:3] = [np.pi, -np.pi, np.pi - 1e-9]  # the wrap
    return roll, pitch, heading, lat, lon


def frame_of(name):
    return make_object_frame(name, CRS, ORIGIN)


E = np.radians([0.2126, 0.3138, 0.0989])  # the paper's misalignment
#: a convention no table knows: all matrix elements are computed, and its image_from_body is
#: not diagonal, so the chain takes the general (non-sign) path
OPK_TEST = PhotoConvention(
    name="rotated-patb-test",
    description="PATB angles with the image axes turned 90 deg about z (test only)",
    image_from_body=rot_z(np.pi / 2) @ PATB.image_from_body,
    image_from_object=PATB.image_from_object,
    angles=PATB.angles,
)


# -- misalignment matrices -------------------------------------------------------------------


@settings(deadline=None, max_examples=100)
@given(st.tuples(*[st.floats(-0.1, 0.1)] * 3).map(np.array))
def test_exact_misalignment_is_gtsam_expmap_of_minus_e(e):
    np.testing.assert_allclose(chain.misalignment_matrix(e, "exact"), gtsam.Rot3.Expmap(-e).matrix(), atol=ATOL)


def test_first_order_misalignment_is_the_papers_matrix_1():
    ex, ey, ez = 0.01, -0.02, 0.03
    printed = np.array([[1, ez, -ey], [-ez, 1, ex], [ey, -ex, 1]])
    np.testing.assert_array_equal(chain.misalignment_matrix([ex, ey, ez], "first-order"), printed)
    # the first-order form of the exact rotation: they differ by O(|e|^2)
    exact = chain.misalignment_matrix([ex, ey, ez], "exact")
    diff = np.abs(exact - printed).max()
    assert 0.1 * 0.03**2 < diff < np.linalg.norm([ex, ey, ez]) ** 2


def test_misalignment_models_vectorise_and_unknown_models_fail():
    e = np.array([[0.01, 0.0, 0.0], [0.0, 0.02, -0.01]])
    for model in chain.MISALIGNMENT_MODELS:
        m = chain.misalignment_matrix(e, model)
        assert m.shape == (2, 3, 3)
        np.testing.assert_allclose(m[1], chain.misalignment_matrix(e[1], model), atol=0)
    with pytest.raises(ValueError, match="'linear'"):
        chain.misalignment_matrix(E, "linear")


# -- the chain as printed -------------------------------------------------------------------


def test_body_from_object_is_the_papers_d():
    roll, pitch, heading, lat, lon = epochs(10)
    frame = frame_of("tangent")
    d = chain.body_from_object(roll, pitch, heading, frame.object_from_nav(lat, lon))
    # D = (C_b^ni)^T C_e^ni (T_n^E C_e^n0)^T  (paper eq. 3, tangent plane: C_n0^n' = I)
    c_bn = nav_from_body(roll, pitch, heading)
    ref = np.swapaxes(c_bn, -1, -2) @ nav_from_ecef(lat, lon) @ (OBJECT_FROM_NAV_AXES @ nav_from_ecef(ORIGIN[0], ORIGIN[1])).T
    np.testing.assert_allclose(d, ref, atol=ATOL)


@pytest.mark.parametrize("system", ["bluh", "patb"])
def test_image_from_object_is_the_papers_eq_2(system):
    roll, pitch, heading, lat, lon = epochs(10, seed=1)
    conv = conventions.get(system)
    frame = frame_of("tangent")
    m = chain.image_from_object_from_ins(roll, pitch, heading, frame.object_from_nav(lat, lon), system, E, "first-order")
    # C_E^B = T_b^B (C_e^n0 (C_e^ni)^T C_b^ni (T_b*^b)^T)^T (T_n^E)^T, T_b*^b^T = M(e) per eq. (4)
    m_e = chain.misalignment_matrix(E, "first-order")
    inner = nav_from_ecef(ORIGIN[0], ORIGIN[1]) @ np.swapaxes(nav_from_ecef(lat, lon), -1, -2) @ nav_from_body(roll, pitch, heading) @ m_e.T
    ref = conv.image_from_body @ np.swapaxes(inner, -1, -2) @ OBJECT_FROM_NAV_AXES.T
    np.testing.assert_allclose(m, ref, atol=ATOL)


# -- physical signs, and the paper's data -------------------------------------------------------


@pytest.mark.parametrize(
    "system, rph_deg, expected_gon",
    [
        # BLUH: kappa = 100 gon - heading; phi follows roll, omega follows pitch (heading 0)
        ("bluh", (0, 0, 0), (0, 0, 100)),
        ("bluh", (0, 0, 90), (0, 0, 0)),
        ("bluh", (0, 0, -28.8), (0, 0, 132.0)),
        ("bluh", (4.5, 0, 0), (5, 0, 100)),
        ("bluh", (0, 4.5, 0), (0, 5, 100)),
        # PATB (image x backwards): kappa = 100 gon + heading; omega follows roll, phi = -pitch
        ("patb", (0, 0, 0), (0, 0, 100)),
        ("patb", (0, 0, 90), (0, 0, 200)),
        ("patb", (4.5, 0, 0), (0, 5, 100)),
        ("patb", (0, 4.5, 0), (-5, 0, 100)),
    ],
)
def test_single_axis_chain_signs_at_the_origin(system, rph_deg, expected_gon):
    frame = frame_of("tangent")
    r, p, h = (to_rad(v, "deg") for v in rph_deg)
    got = chain.photo_angles_from_ins(r, p, h, ORIGIN[0], ORIGIN[1], frame, system)
    np.testing.assert_allclose(wrap(from_rad(np.array(got), "gon") - np.array(expected_gon), "gon"), 0.0, atol=1e-9)


def test_bluh_kappa_of_the_papers_photos_follows_their_heading():
    """Table 4 headings -28.4 .. -29.2 deg against Table 5 kappa 131.5 .. 132.3 gon: with the
    paper's misalignment the chain reproduces kappa to the tables' rounding (0.01 deg)."""
    heading_deg = np.array([-28.68, -28.81, -29.08, -28.99, -28.43, -28.47, -28.56, -28.55, -29.16])
    roll_deg = np.array([-1.45, -1.45, -1.45, -1.45, -1.37, -1.45, -1.55, -1.39, -1.43])
    pitch_deg = np.array([-0.32, -0.29, -0.29, -0.27, -0.71, -0.57, -0.45, -0.44, -0.49])
    kappa_gon = np.array([131.77, 131.90, 132.20, 132.10, 131.50, 131.51, 131.63, 131.61, 132.28])
    dkappa_gon = np.array([0.0117, -0.0022, -0.0022, -0.0018, 0.0117, -0.0199, 0.0027, -0.0063, -0.0149])
    _, _, kappa = chain.photo_angles_from_ins(
        roll_deg * DEG, pitch_deg * DEG, heading_deg * DEG, ORIGIN[0], ORIGIN[1], frame_of("tangent"), "bluh", E, "first-order"
    )
    computed_gon = from_rad(kappa, "gon")
    rounding_gon = 0.005 * 400 / 360 * 2  # INS angles printed to 0.01 deg
    np.testing.assert_allclose(computed_gon, kappa_gon - dkappa_gon, atol=rounding_gon)


# -- the element-wise chunked chain equals the matrix product ------------------------------------------


@pytest.mark.parametrize("frame_name", ["tangent", "grid", "grid-differential"])
@pytest.mark.parametrize("system", ["bluh", "patb", OPK_TEST], ids=["bluh", "patb", "non-diagonal"])
@pytest.mark.parametrize("model", [None, "exact", "first-order"])
@pytest.mark.parametrize("chunk", [1, 7, 13, 64])
def test_chunked_chain_equals_the_matrix_product(frame_name, system, model, chunk):
    roll, pitch, heading, lat, lon = epochs(50, seed=2)
    frame = frame_of(frame_name)
    conv = system if isinstance(system, PhotoConvention) else conventions.get(system)
    e = None if model is None else E
    kw = {} if model is None else {"misalignment": e, "model": model}
    got = np.array(chain.photo_angles_from_ins(roll, pitch, heading, lat, lon, frame, system, chunk=chunk, **kw))
    m = chain.image_from_object_from_ins(roll, pitch, heading, frame.object_from_nav(lat, lon), conv, **kw)
    want = np.array(conv.angles(m))
    assert got.shape == (3, 50)
    np.testing.assert_allclose(wrap(got - want), 0.0, atol=ATOL_RAD)
    if model != "first-order" and frame_name != "grid-differential":  # rotations: compare as such too
        assert angle_between(conv.image_from_object(*got), m).max() < ATOL_RAD


def test_chunked_chain_keeps_the_input_shape_and_broadcasts_positions():
    roll, pitch, heading, lat, lon = epochs(6, seed=3)
    frame = frame_of("grid")
    got = chain.photo_angles_from_ins(roll.reshape(2, 3), pitch.reshape(2, 3), heading.reshape(2, 3), lat[0], lon[0], frame, "bluh", chunk=4)
    assert all(a.shape == (2, 3) for a in got)
    flat = chain.photo_angles_from_ins(roll, pitch, heading, np.full(6, lat[0]), np.full(6, lon[0]), frame, "bluh")
    for a, b in zip(got, flat):
        np.testing.assert_allclose(a.ravel(), b, atol=0)
    scalar = chain.photo_angles_from_ins(roll[0], pitch[0], heading[0], lat[0], lon[0], frame, "patb")
    assert all(np.shape(a) == () for a in scalar)


def test_chunked_chain_reports_singular_epochs_by_global_index():
    roll, pitch, heading, lat, lon = epochs(20, seed=4)
    # BLUH omega = 100 gon: a level INS pitched to 90 deg
    roll[[3, 17]] = 0.0
    pitch[[3, 17]] = np.pi / 2
    heading[[3, 17]] = 0.0
    with pytest.raises(SingularAttitudeError) as info:
        chain.photo_angles_from_ins(roll, pitch, heading, np.full(20, ORIGIN[0]), np.full(20, ORIGIN[1]), frame_of("tangent"), "bluh", chunk=8)
    # every singular epoch, in every chunk, as the unchunked extraction reports them
    assert list(info.value.indices) == [3, 17]
    m = chain.image_from_object_from_ins(roll, pitch, heading, frame_of("tangent").object_from_nav(np.full(20, ORIGIN[0]), np.full(20, ORIGIN[1])), "bluh")
    with pytest.raises(SingularAttitudeError) as info_unchunked:
        BLUH.angles(m)
    assert list(info_unchunked.value.indices) == [3, 17]


# -- the inverse chain ---------------------------------------------------------------------------


@pytest.mark.parametrize("frame_name", ["tangent", "grid", "grid-differential"])
@pytest.mark.parametrize("system", ["bluh", "patb"])
@pytest.mark.parametrize("model", [None, "exact", "first-order"])
def test_nav_from_body_from_photo_inverts_the_chain(frame_name, system, model):
    roll, pitch, heading, lat, lon = epochs(30, seed=5)
    frame = frame_of(frame_name)
    onav = frame.object_from_nav(lat, lon)
    conv = conventions.get(system)
    kw = {} if model is None else {"misalignment": E, "model": model}
    m = chain.image_from_object_from_ins(roll, pitch, heading, onav, system, **kw)
    if model == "first-order":
        # a camera attitude is a rotation: invert the matrix the chain produced, not its angles
        b = np.linalg.inv(chain.misalignment_matrix(E, model)) @ conv.image_from_body.T @ m
        back = np.swapaxes(b @ onav, -1, -2)
        assert angle_between(back, nav_from_body(roll, pitch, heading)).max() < ATOL_RAD
        return
    phi, omega, kappa = conv.angles(m)
    back = chain.nav_from_body_from_photo(phi, omega, kappa, onav, system, **kw)
    err = angle_between(back, nav_from_body(roll, pitch, heading))
    if frame_name == "grid-differential":
        # its object_from_nav is a first-order matrix, and the chain (as the paper's) uses its
        # transpose as the inverse: the round trip holds to the matrix's non-orthonormality
        assert err.max() < orthonormality_error(onav).max()
    else:
        assert err.max() < 1e-11


def test_camera_body_from_object_photogrammetric_is_the_papers_b():
    phi, omega, kappa = 0.01, -0.02, 2.3
    for conv in (BLUH, PATB):
        b = chain.camera_body_from_object_photogrammetric(phi, omega, kappa, conv.name)
        np.testing.assert_allclose(b, conv.image_from_body.T @ conv.image_from_object(phi, omega, kappa), atol=0)


@pytest.mark.parametrize("frame_name", ["tangent", "grid"])
@pytest.mark.parametrize("system", ["bluh", "patb"])
def test_the_chain_produces_rotations(frame_name, system):
    roll, pitch, heading, lat, lon = epochs(40, seed=6)
    onav = frame_of(frame_name).object_from_nav(lat, lon)
    assert orthonormality_error(onav).max() < 1e-14
    for kw in ({}, {"misalignment": E, "model": "exact"}):
        m = chain.image_from_object_from_ins(roll, pitch, heading, onav, system, **kw)
        assert orthonormality_error(m).max() < 1e-14
        assert np.all(np.abs(np.linalg.det(m) - 1.0) < 1e-13)
