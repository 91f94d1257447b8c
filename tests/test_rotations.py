"""dgeo_graph.geometry.rotations: elementary rotations, ARINC 705 roll/pitch/heading, SO(3) helpers.

References: the paper's printed matrices (§2), scipy's Rotation (test-only), GTSAM's Rot3.
Rotations are compared by the angle of R1^T R2 (rotations.angle_between).
"""

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry import rotations
from dgeo_graph.geometry.rotations import (
    angle_between,
    exp_so3,
    log_so3,
    nav_from_body,
    orthonormality_error,
    roll_pitch_heading_from_nav_from_body,
    rot_x,
    rot_y,
    rot_z,
    skew,
)

ATOL = 1e-12  # matrix elements / unit vectors (dimensionless)
ATOL_RAD = 1e-9  # round trips through atan2/asin near the singular band [rad]
ATOL_RAD_TIGHT = 1e-12  # [rad]
ORTHO_TOL = 1e-13  # max |R^T R - I|
DEG = np.pi / 180.0

angle = st.floats(-np.pi, np.pi, allow_nan=False)
#: pitch anywhere except the singular band (|sin pitch| > 1 - 1e-8, i.e. within 1.414e-4 rad of 90 deg)
pitch_ok = st.floats(-np.pi / 2 + 2e-4, np.pi / 2 - 2e-4)
near_pi = st.floats(0.0, 1e-6).flatmap(lambda d: st.sampled_from([np.pi - d, -np.pi + d]))
SETTINGS = settings(deadline=None, max_examples=200)

X, Y, Z = np.eye(3)


# -- elementary rotations ------------------------------------------------------------------


def test_elementary_rotations_are_active_and_right_handed():
    q = np.pi / 2
    np.testing.assert_allclose(rot_z(q) @ X, Y, atol=ATOL)
    np.testing.assert_allclose(rot_x(q) @ Y, Z, atol=ATOL)
    np.testing.assert_allclose(rot_y(q) @ Z, X, atol=ATOL)


def test_elementary_rotations_match_scipy_and_stack():
    a = np.array([-2.0, 0.3, 1.1])
    for fn, axis in ((rot_x, "x"), (rot_y, "y"), (rot_z, "z")):
        m = fn(a)
        assert m.shape == (3, 3, 3)
        np.testing.assert_allclose(m, Rotation.from_euler(axis, a[:, None]).as_matrix(), atol=ATOL)
    assert rot_z(0.4).shape == (3, 3)


# -- ARINC 705 nav_from_body ----------------------------------------------------------------


def test_heading_90_maps_body_forward_to_east():
    np.testing.assert_allclose(nav_from_body(0.0, 0.0, 90 * DEG) @ X, Y, atol=ATOL)
    # and body right to south
    np.testing.assert_allclose(nav_from_body(0.0, 0.0, 90 * DEG) @ Y, -X, atol=ATOL)


def test_positive_pitch_raises_the_nose():
    # nav z is down: a nose-up attitude gives the forward axis a negative z
    fwd = nav_from_body(0.0, 30 * DEG, 0.0) @ X
    np.testing.assert_allclose(fwd, [np.cos(30 * DEG), 0.0, -np.sin(30 * DEG)], atol=ATOL)


def test_positive_roll_lowers_the_right_wing():
    right = nav_from_body(30 * DEG, 0.0, 0.0) @ Y
    np.testing.assert_allclose(right, [0.0, np.cos(30 * DEG), np.sin(30 * DEG)], atol=ATOL)


def paper_printed_nav_from_body(r, p, h):
    """The expanded C_b^n exactly as printed in the paper (§2), element by element."""
    cps, sps, cth, sth, cph, sph = np.cos(h), np.sin(h), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    return np.array(
        [
            [cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph],
            [sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph],
            [-sth, cth * sph, cth * cph],
        ]
    )


def paper_printed_factors(r, p, h):
    """R_z(psi) R_y(theta) R_x(phi) from the paper's printed elementary matrices (§2)."""
    rz = np.array([[np.cos(h), -np.sin(h), 0], [np.sin(h), np.cos(h), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return rz @ ry @ rx


@SETTINGS
@given(angle, st.floats(-np.pi / 2, np.pi / 2), angle)
def test_nav_from_body_matches_paper_print_scipy_and_factors(r, p, h):
    c = nav_from_body(r, p, h)
    np.testing.assert_allclose(c, paper_printed_nav_from_body(r, p, h), atol=ATOL)
    np.testing.assert_allclose(c, paper_printed_factors(r, p, h), atol=ATOL)
    np.testing.assert_allclose(c, rot_z(h) @ rot_y(p) @ rot_x(r), atol=ATOL)
    np.testing.assert_allclose(c, Rotation.from_euler("ZYX", [h, p, r]).as_matrix(), atol=ATOL)
    assert orthonormality_error(c) < ORTHO_TOL
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-12)


def test_nav_from_body_vectorises_with_broadcasting():
    r = np.array([0.1, -0.2, 0.3])
    c = nav_from_body(r, 0.05, -2.0)
    assert c.shape == (3, 3, 3)
    for i in range(3):
        np.testing.assert_allclose(c[i], nav_from_body(r[i], 0.05, -2.0), atol=0)


# -- extraction round trips -----------------------------------------------------------------


@SETTINGS
@given(angle, pitch_ok, angle)
def test_roll_pitch_heading_round_trip_over_the_whole_domain(r, p, h):
    c = nav_from_body(r, p, h)
    back = roll_pitch_heading_from_nav_from_body(c)
    assert angle_between(nav_from_body(*back), c) < ATOL_RAD
    rr, pp, hh = (float(v) for v in back)
    assert -np.pi < rr <= np.pi and -np.pi / 2 <= pp <= np.pi / 2 and -np.pi < hh <= np.pi


@SETTINGS
@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), near_pi)
def test_heading_near_180_round_trips(r, p, h):
    c = nav_from_body(r, p, h)
    rr, pp, hh = roll_pitch_heading_from_nav_from_body(c)
    assert angle_between(nav_from_body(rr, pp, hh), c) < ATOL_RAD_TIGHT
    # heading is recovered modulo the wrap, never off by a turn's fraction
    assert abs(np.angle(np.exp(1j * (hh - h)))) < 1e-10


def test_heading_range_is_half_open_minus_pi_excluded():
    # atan2(-0.0 or -tiny, -1) is -pi; the documented range is (-pi, pi]
    for h in (np.pi, -np.pi):
        _, _, hh = roll_pitch_heading_from_nav_from_body(nav_from_body(0.0, 0.0, h))
        assert float(hh) == pytest.approx(np.pi, abs=1e-15)
    _, _, hh = roll_pitch_heading_from_nav_from_body(nav_from_body(np.zeros(2), 0.0, np.array([np.pi, -np.pi])))
    np.testing.assert_allclose(hh, [np.pi, np.pi], atol=1e-15)


@SETTINGS
@given(angle, st.floats(1.5e-4, 2e-2), st.sampled_from([1.0, -1.0]), angle)
def test_pitch_close_to_but_outside_the_singular_band_round_trips(r, delta, sign, h):
    p = sign * (np.pi / 2 - delta)
    c = nav_from_body(r, p, h)
    back = roll_pitch_heading_from_nav_from_body(c)
    assert angle_between(nav_from_body(*back), c) < ATOL_RAD
    assert float(back[1]) == pytest.approx(p, abs=1e-9)


@SETTINGS
@given(angle, st.floats(0.0, 1.3e-4), st.sampled_from([1.0, -1.0]), angle)
def test_pitch_in_the_singular_band_raises(r, delta, sign, h):
    with pytest.raises(SingularAttitudeError):
        roll_pitch_heading_from_nav_from_body(nav_from_body(r, sign * (np.pi / 2 - delta), h))


def test_singular_error_reports_the_offending_indices():
    c = nav_from_body(np.zeros(4), np.array([0.1, np.pi / 2, 0.2, -np.pi / 2]), np.zeros(4))
    with pytest.raises(SingularAttitudeError) as info:
        roll_pitch_heading_from_nav_from_body(c)
    assert list(info.value.indices) == [1, 3]
    assert isinstance(info.value, ValueError)


@SETTINGS
@given(st.integers(0, 2**32 - 1))
def test_any_rotation_round_trips(seed):
    c = Rotation.random(random_state=seed).as_matrix()
    if abs(c[2, 0]) > rotations.SINGULAR_SIN:
        with pytest.raises(SingularAttitudeError):
            roll_pitch_heading_from_nav_from_body(c)
        return
    assert angle_between(nav_from_body(*roll_pitch_heading_from_nav_from_body(c)), c) < ATOL_RAD


# -- SO(3) helpers against GTSAM ---------------------------------------------------------------

rotvec = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array).filter(lambda w: np.linalg.norm(w) < np.pi - 1e-3)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 5, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=ATOL)


@SETTINGS
@given(rotvec)
def test_exp_and_log_match_gtsam(w):
    r = exp_so3(w)
    np.testing.assert_allclose(r, gtsam.Rot3.Expmap(w).matrix(), atol=ATOL)
    assert orthonormality_error(r) < ORTHO_TOL
    np.testing.assert_allclose(log_so3(r), gtsam.Rot3.Logmap(gtsam.Rot3(r)), atol=1e-10)
    np.testing.assert_allclose(log_so3(r), w, atol=1e-10)


@SETTINGS
@given(st.floats(0.0, 1e-6), st.integers(0, 2**32 - 1))
def test_log_near_pi_recovers_the_rotation(d, seed):
    u = np.random.default_rng(seed).standard_normal(3)
    u /= np.linalg.norm(u)
    r = exp_so3((np.pi - d) * u)
    w = log_so3(r)
    assert np.linalg.norm(w) == pytest.approx(np.pi - d, abs=ATOL_RAD_TIGHT)
    assert angle_between(exp_so3(w), r) < ATOL_RAD_TIGHT


def test_small_rotation_vectors_use_the_series_and_stay_exact():
    w = np.array([1e-9, -2e-9, 5e-10])
    np.testing.assert_allclose(exp_so3(w), gtsam.Rot3.Expmap(w).matrix(), atol=1e-18)
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, rtol=1e-6, atol=1e-20)


@pytest.mark.parametrize("theta", [1e-10, 1e-6, 0.3, 3.0, np.pi])
def test_angle_between_is_accurate_for_tiny_and_large_angles(theta):
    u = np.array([0.48, -0.6, 0.64])
    a = Rotation.random(random_state=3).as_matrix()
    b = a @ exp_so3(theta * u)
    assert angle_between(a, b) == pytest.approx(theta, rel=1e-6)
    assert angle_between(b, a) == pytest.approx(theta, rel=1e-6)


def test_angle_between_vectorises():
    a = nav_from_body(np.array([0.1, 0.2]), 0.0, 0.0)
    b = nav_from_body(np.array([0.1, 0.5]), 0.0, 0.0)
    np.testing.assert_allclose(angle_between(a, b), [0.0, 0.3], atol=1e-15)


def test_orthonormality_error_sees_a_non_rotation():
    assert orthonormality_error(np.eye(3)) == 0.0
    m = np.eye(3)
    m[0, 1] = 1e-3
    assert orthonormality_error(m) == pytest.approx(1e-3, rel=1e-9)
