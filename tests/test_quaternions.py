"""Quaternions and SLERP (dgeo_graph.geometry.quaternions, on scipy) against GTSAM's Rot3:
its quaternions are (w, x, y, z), as ours; its slerp is an independent implementation."""

import gtsam
import numpy as np

from dgeo_graph.geometry.quaternions import matrix_from_quat_wxyz, quat_wxyz_from_matrix, slerp_matrix, slerp_wxyz
from dgeo_graph.geometry.rotations import angle_between, exp_so3

ATOL_RAD = 1e-12


def _rotations(rng, n, max_angle=np.pi):
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    return exp_so3(axes * rng.uniform(0.0, max_angle, size=(n, 1)))


def test_quaternions_are_gtsams_wxyz_with_w_non_negative():
    rng = np.random.default_rng(7)
    r = _rotations(rng, 50)
    q = quat_wxyz_from_matrix(r)
    assert q.shape == (50, 4) and np.all(q[:, 0] >= 0)
    for k in range(50):
        g = gtsam.Rot3(r[k]).toQuaternion()
        ref = np.array([g.w(), g.x(), g.y(), g.z()])
        np.testing.assert_allclose(q[k], ref * np.sign(ref[0]), atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat_wxyz(q), r, atol=1e-12)
    assert quat_wxyz_from_matrix(r[0]).shape == (4,) and matrix_from_quat_wxyz(q[0]).shape == (3, 3)


def test_slerp_matches_gtsam_and_takes_the_shorter_arc():
    rng = np.random.default_rng(8)
    r0, r1 = _rotations(rng, 40), _rotations(rng, 40)
    u = rng.uniform(0.0, 1.0, size=40)
    got = slerp_matrix(r0, r1, u)
    q = slerp_wxyz(quat_wxyz_from_matrix(r0), -quat_wxyz_from_matrix(r1), u)  # sign of q1 does not matter
    for k in range(40):
        ref = gtsam.Rot3(r0[k]).slerp(float(u[k]), gtsam.Rot3(r1[k])).matrix()
        assert angle_between(got[k], ref) < ATOL_RAD
        assert angle_between(matrix_from_quat_wxyz(q[k]), ref) < ATOL_RAD
    # the ends, and the angle grows linearly along the shorter arc
    np.testing.assert_allclose(slerp_matrix(r0, r1, np.zeros(40)), r0, atol=1e-12)
    np.testing.assert_allclose(slerp_matrix(r0, r1, np.ones(40)), r1, atol=1e-12)
    total = angle_between(r0, r1)
    assert np.all(total <= np.pi) and np.allclose(angle_between(r0, got), u * total, atol=1e-9)
