"""dgeo_graph.conventions: BLUH and PATB against the paper's printed matrices (§3, Table 1).

Rotations are compared by rotations.angle_between; extracted angles by their wrapped difference.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dgeo_graph import conventions
from dgeo_graph.conventions import BLUH, PATB
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.rotations import SINGULAR_SIN, angle_between, orthonormality_error
from dgeo_graph.units import to_rad, wrap

ATOL = 1e-12  # matrix elements (dimensionless)
ATOL_RAD = 1e-9  # angle round trips [rad]
ORTHO_TOL = 1e-13
GON = np.pi / 200.0
SETTINGS = settings(deadline=None, max_examples=200)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
middle_ok = st.floats(-np.pi / 2 + 2e-4, np.pi / 2 - 2e-4)  # omega (BLUH) / phi (PATB)
near_200_gon = st.floats(0.0, 1e-6).flatmap(lambda d: st.sampled_from([np.pi - d, -np.pi + d]))


def printed_bluh(phi, omega, kappa):
    """The expanded C_E^B of BLUH as printed in the paper (§3)."""
    cf, sf, co, so, ck, sk = np.cos(phi), np.sin(phi), np.cos(omega), np.sin(omega), np.cos(kappa), np.sin(kappa)
    return np.array(
        [
            [ck * cf + sk * so * sf, sk * co, -ck * sf + sk * so * cf],
            [-sk * cf + ck * so * sf, ck * co, sk * sf + ck * so * cf],
            [co * sf, -so, co * cf],
        ]
    )


def printed_bluh_factors(phi, omega, kappa):
    """R_z(kappa) R_x(omega) R_y(phi) from the paper's printed (passive) elementary matrices."""
    rz = np.array([[np.cos(kappa), np.sin(kappa), 0], [-np.sin(kappa), np.cos(kappa), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(omega), np.sin(omega)], [0, -np.sin(omega), np.cos(omega)]])
    ry = np.array([[np.cos(phi), 0, -np.sin(phi)], [0, 1, 0], [np.sin(phi), 0, np.cos(phi)]])
    return rz @ rx @ ry


def printed_patb(phi, omega, kappa):
    """The expanded C_E^B of PATB as printed in the paper (§3)."""
    cf, sf, co, so, ck, sk = np.cos(phi), np.sin(phi), np.cos(omega), np.sin(omega), np.cos(kappa), np.sin(kappa)
    return np.array(
        [
            [cf * ck, -cf * sk, sf],
            [co * sk + so * sf * ck, co * ck - so * sf * sk, -so * cf],
            [so * sk - co * sf * ck, so * ck + co * sf * sk, co * cf],
        ]
    )


def printed_patb_factors(phi, omega, kappa):
    """R_x(omega) R_y(phi) R_z(kappa) from the paper's printed (active) elementary matrices."""
    rx = np.array([[1, 0, 0], [0, np.cos(omega), -np.sin(omega)], [0, np.sin(omega), np.cos(omega)]])
    ry = np.array([[np.cos(phi), 0, np.sin(phi)], [0, 1, 0], [-np.sin(phi), 0, np.cos(phi)]])
    rz = np.array([[np.cos(kappa), -np.sin(kappa), 0], [np.sin(kappa), np.cos(kappa), 0], [0, 0, 1]])
    return rx @ ry @ rz


def table1_bluh(c):
    """Paper Table 1, BLUH column, with arcsin for omega (independent of the code's atan2 form)."""
    return np.arctan2(c[2, 0], c[2, 2]), np.arcsin(-c[2, 1]), np.arctan2(c[0, 1], c[1, 1])


def table1_patb(c):
    """Paper Table 1, PATB column."""
    return np.arcsin(c[0, 2]), np.arctan2(-c[1, 2], c[2, 2]), np.arctan2(-c[0, 1], c[0, 0])


CASES = [(BLUH, printed_bluh, printed_bluh_factors, table1_bluh), (PATB, printed_patb, printed_patb_factors, table1_patb)]


@pytest.mark.parametrize("conv, printed, factors, table1", CASES, ids=["bluh", "patb"])
@SETTINGS
@given(phi=angle, omega=angle, kappa=angle)
def test_matrix_equals_the_paper_print_and_its_factors(conv, printed, factors, table1, phi, omega, kappa):
    c = conv.image_from_object(phi, omega, kappa)
    np.testing.assert_allclose(c, printed(phi, omega, kappa), atol=ATOL)
    np.testing.assert_allclose(c, factors(phi, omega, kappa), atol=ATOL)
    assert orthonormality_error(c) < ORTHO_TOL
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-12)


def _middle(conv, phi, omega):
    return omega if conv is BLUH else phi


@pytest.mark.parametrize("conv, printed, factors, table1", CASES, ids=["bluh", "patb"])
@SETTINGS
@given(a=angle, m=middle_ok, kappa=angle)
def test_angles_round_trip_and_follow_table_1(conv, printed, factors, table1, a, m, kappa):
    phi, omega = (a, m) if conv is BLUH else (m, a)
    c = conv.image_from_object(phi, omega, kappa)
    back = conv.angles(c)
    assert angle_between(conv.image_from_object(*back), c) < ATOL_RAD
    ref = table1(c)
    for got, want in zip(back, ref):
        assert abs(float(wrap(got - want))) < 1e-7  # arcsin in the reference loses digits near +-90 deg


@pytest.mark.parametrize("conv", [BLUH, PATB], ids=["bluh", "patb"])
@SETTINGS
@given(a=st.floats(-1.5, 1.5), m=st.floats(-1.5, 1.5), kappa=near_200_gon)
def test_kappa_near_200_gon_round_trips(conv, a, m, kappa):
    phi, omega = (a, m) if conv is BLUH else (m, a)
    c = conv.image_from_object(phi, omega, kappa)
    back = conv.angles(c)
    assert angle_between(conv.image_from_object(*back), c) < 1e-12
    assert abs(float(wrap(back[2] - kappa))) < 1e-10


@pytest.mark.parametrize("conv", [BLUH, PATB], ids=["bluh", "patb"])
@SETTINGS
@given(a=angle, delta=st.floats(0.0, 1.3e-4), sign=st.sampled_from([1.0, -1.0]), kappa=angle)
def test_singular_configuration_raises(conv, a, delta, sign, kappa):
    m = sign * (np.pi / 2 - delta)  # omega (BLUH) or phi (PATB) at +-100 gon
    phi, omega = (a, m) if conv is BLUH else (m, a)
    with pytest.raises(SingularAttitudeError):
        conv.angles(conv.image_from_object(phi, omega, kappa))


@pytest.mark.parametrize("conv", [BLUH, PATB], ids=["bluh", "patb"])
def test_singular_error_names_the_photo_indices(conv):
    m = np.array([0.1, np.pi / 2, -0.2])
    z = np.zeros(3)
    phi, omega = (z, m) if conv is BLUH else (m, z)
    with pytest.raises(SingularAttitudeError) as info:
        conv.angles(conv.image_from_object(phi, omega, z))
    assert list(info.value.indices) == [1]


@pytest.mark.parametrize("conv", [BLUH, PATB], ids=["bluh", "patb"])
def test_just_outside_the_singular_band_is_recovered(conv):
    delta = 1.6e-4
    assert np.sin(np.pi / 2 - delta) < SINGULAR_SIN
    m = np.pi / 2 - delta
    phi, omega = (0.3, m) if conv is BLUH else (m, 0.3)
    c = conv.image_from_object(phi, omega, -1.0)
    assert angle_between(conv.image_from_object(*conv.angles(c)), c) < ATOL_RAD


# -- single-axis signs: r^B = C_E^B r^E, object x east, y north, z up -----------------------

E_, N_, U_ = np.eye(3)


def test_bluh_single_axis_signs():
    q = to_rad(100.0, "gon")
    # kappa: image x points north, image y west (rows of C_E^B are the image axes in object terms)
    c = BLUH.image_from_object(0.0, 0.0, q)
    np.testing.assert_allclose(c @ N_, [1, 0, 0], atol=ATOL)
    np.testing.assert_allclose(c @ E_, [0, -1, 0], atol=ATOL)
    s = to_rad(10.0, "gon")
    # omega: image y rotates from north towards up
    c = BLUH.image_from_object(0.0, s, 0.0)
    np.testing.assert_allclose(c[1], [0, np.cos(s), np.sin(s)], atol=ATOL)
    # phi: image z (up in a nadir photo) tilts towards east
    c = BLUH.image_from_object(s, 0.0, 0.0)
    np.testing.assert_allclose(c[2], [np.sin(s), 0, np.cos(s)], atol=ATOL)


def test_patb_single_axis_signs():
    q = to_rad(100.0, "gon")
    # kappa (active R_z): east maps onto image y, image x points south
    c = PATB.image_from_object(0.0, 0.0, q)
    np.testing.assert_allclose(c @ E_, [0, 1, 0], atol=ATOL)
    np.testing.assert_allclose(c[0], [0, -1, 0], atol=ATOL)
    s = to_rad(10.0, "gon")
    c = PATB.image_from_object(0.0, s, 0.0)  # omega, active R_x
    np.testing.assert_allclose(c @ N_, [0, np.cos(s), np.sin(s)], atol=ATOL)
    c = PATB.image_from_object(s, 0.0, 0.0)  # phi, active R_y
    np.testing.assert_allclose(c @ U_, [np.sin(s), 0, np.cos(s)], atol=ATOL)


def test_image_from_body_axis_changes_as_printed():
    np.testing.assert_array_equal(BLUH.image_from_body, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_array_equal(PATB.image_from_body, np.diag([-1.0, 1.0, -1.0]))
    x, y, z = np.eye(3)
    # BLUH: image x = body forward, image y = body left, image z = body up
    np.testing.assert_array_equal(BLUH.image_from_body @ x, x)
    np.testing.assert_array_equal(BLUH.image_from_body @ y, -y)
    # PATB: image x = body backward, image y = body right, image z = body up
    np.testing.assert_array_equal(PATB.image_from_body @ x, -x)
    np.testing.assert_array_equal(PATB.image_from_body @ y, y)
    for t in (BLUH.image_from_body, PATB.image_from_body):
        assert np.linalg.det(t) == 1.0  # proper rotations: right-handed image systems
        np.testing.assert_array_equal(t @ z, -z)


def test_vectorised_shapes():
    a = np.linspace(-1, 1, 5)
    for conv in (BLUH, PATB):
        c = conv.image_from_object(a, 0.5 * a, -a)
        assert c.shape == (5, 3, 3)
        back = conv.angles(c)
        assert all(np.shape(v) == (5,) for v in back)
        assert conv.image_from_object(0.1, 0.2, 0.3).shape == (3, 3)


# -- registry --------------------------------------------------------------------------------


def test_registry_lookup_is_case_insensitive_and_unknown_names_fail_helpfully():
    assert conventions.get("BLUH") is BLUH
    assert conventions.get("patb") is PATB
    assert {"bluh", "patb"} <= set(conventions.names())
    with pytest.raises(KeyError, match="'nope'.*bluh"):
        conventions.get("nope")


def test_registering_a_taken_name_is_refused():
    clone = conventions.PhotoConvention(name="bluh", description="", image_from_body=np.eye(3), image_from_object=BLUH.image_from_object, angles=BLUH.angles)
    with pytest.raises(ValueError, match="registered already"):
        conventions.register(clone)
    assert conventions.get("bluh") is BLUH
    assert conventions.register(BLUH) is BLUH  # re-registering the same object is harmless
