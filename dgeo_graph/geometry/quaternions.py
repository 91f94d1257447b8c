"""Unit quaternions and SLERP, on scipy's ``Rotation``.

Conventions: the spec in :mod:`dgeo_graph.geometry.rotations`. Quaternions here are
(w, x, y, z), GTSAM's order, with w >= 0; scipy's ``Rotation`` takes and gives
(x, y, z, w): the order is converted at each call into scipy, nowhere else. Shapes:
matrices (..., 3, 3), quaternions (..., 4), fractions (...).

``scipy.spatial.transform`` is imported on use: it takes about 0.3 s to import, which every
command of the CLI would pay otherwise.
"""

from __future__ import annotations

import numpy as np

#: (x, y, z, w) indices of a (w, x, y, z) quaternion, and back
_XYZW_FROM_WXYZ = [1, 2, 3, 0]
_WXYZ_FROM_XYZW = [3, 0, 1, 2]


def _rotation():
    from scipy.spatial.transform import Rotation

    return Rotation


def _flat_matrices(rotation):
    r = np.asarray(rotation, float)
    return r.reshape(-1, 3, 3), r.shape[:-2]


def quat_wxyz_from_matrix(rotation) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3)."""
    r, shape = _flat_matrices(rotation)
    q = _rotation().from_matrix(r).as_quat()[:, _WXYZ_FROM_XYZW]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(shape + (4,))


def matrix_from_quat_wxyz(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (w, x, y, z) (normalised first)."""
    q = np.asarray(q, float)
    shape = q.shape[:-1]
    return _rotation().from_quat(q.reshape(-1, 4)[:, _XYZW_FROM_WXYZ]).as_matrix().reshape(shape + (3, 3))


def _slerp(rotation_0, rotation_1, u):
    """scipy Rotations r0 * exp(u * log(r0^-1 r1)): SLERP along the shorter arc (the rotation
    vector of r0^-1 r1 has an angle <= pi), one pair per fraction."""
    rotation = _rotation()
    rel = rotation_0.inv() * rotation_1
    return rotation_0 * rotation.from_rotvec(np.asarray(u, float).reshape(-1, 1) * rel.as_rotvec())


def slerp_wxyz(q0, q1, u) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (w, x, y, z) (..., 4) at fractions
    u (...) in [0, 1] along the shorter arc; w >= 0 in the result."""
    q0, q1 = np.broadcast_arrays(np.asarray(q0, float), np.asarray(q1, float))
    u = np.broadcast_to(np.asarray(u, float), q0.shape[:-1])
    rotation = _rotation()
    r0 = rotation.from_quat(q0.reshape(-1, 4)[:, _XYZW_FROM_WXYZ])
    r1 = rotation.from_quat(q1.reshape(-1, 4)[:, _XYZW_FROM_WXYZ])
    q = _slerp(r0, r1, u).as_quat()[:, _WXYZ_FROM_XYZW]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(q0.shape)


def slerp_matrix(rotation_0, rotation_1, u) -> np.ndarray:
    """SLERP between rotation matrices (..., 3, 3) at fractions u (...) in [0, 1] along the
    shorter arc: ``rotation_0 @ exp(u log(rotation_0^T rotation_1))``; (..., 3, 3)."""
    r0, shape = _flat_matrices(rotation_0)
    r1, _ = _flat_matrices(rotation_1)
    u = np.broadcast_to(np.asarray(u, float), shape).reshape(-1)
    rotation = _rotation()
    return _slerp(rotation.from_matrix(r0), rotation.from_matrix(r1), u).as_matrix().reshape(shape + (3, 3))
