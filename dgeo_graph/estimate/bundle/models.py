"""Camera models and prior blocks for the Schur bundle solver, with analytic Jacobians.

A *projection model* predicts every observation at once. The solver calls

* ``project(cameras, points, globals_, camera_index, point_index) -> (pixels (2,N), depth (N,))``
* ``linearize(...) -> (pixels, depth, J_camera (2,dc,N), J_point (2,3,N), J_global (2,dg,N) | None)``
* ``retract_cameras(cameras, delta (C,dc))`` and ``retract_globals(globals_, delta (dg,))``

Per-observation arrays are "structure of arrays" (observation index last): every row is a
contiguous (N,) vector, which made the element-wise work 2–3× faster than (N, 2, dc) here.
Parameters stay one row per camera / point: cameras (C, k), points (P, 3).

with ``camera_dim`` (dc) and ``global_dim`` (dg, 0 when there is no shared block). Optional:
``chunkable = True`` when project and linearize may be called on any subset of the
observations (each observation's values do not depend on the others): the solver then calls
them chunk by chunk of observations (with ``chunk_rows = True`` too, a model whose rows carry
per-observation data of its own, it passes ``rows=(start, end)``, the chunk's place among the
observations it was built with); ``camera_rotations(cameras)`` (as
:func:`camera_rotations`): then project and linearize take ``rotations=`` that table, which
the solver makes once for all its chunks;
``global_from_camera(cameras, globals_) -> M (C, dc, dg) | None`` when J_global_j =
J_camera_j·M_{c_j} for every observation (the global block acts only through the camera's
pose, as the rig's [b, l]); the solver then builds the global parts of its reduced system
from the camera blocks. Points are
Euclidean (3) and retracted by addition. ``depth`` is positive in front of the camera.
Rotations are perturbed on the left: R ← Exp(δ)·R, so d(R·X)/dδ = −[R·X]×.

A *prior block* adds residuals that involve cameras and/or the global block but no points:
``linearize(cameras, globals_) -> (camera_index (M,) | None, r (M,m), J_camera (M,m,dc) | None,
J_global (M,m,dg) | None)`` and ``residuals(cameras, globals_) -> r (M,m)``.
"""

from __future__ import annotations

import numpy as np

from . import so3

__all__ = [
    "BalModel",
    "PinholePoseModel",
    "PosePrior",
    "GlobalPrior",
    "left_jacobian_inverse",
    "cross_rows",
    "rotate_rows",
    "retract_pose_columns",
    "row_times_rotation",
    "world_to_camera",
    "camera_rotations",
    "gather_rows",
]


def retract_pose_columns(cameras: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Columns 0:3 are a rotation vector (left perturbation), the rest are Euclidean."""
    out = np.array(cameras, dtype=np.float64, copy=True)
    out[:, :3] = so3.compose_left(delta[:, :3], cameras[:, :3])
    out[:, 3:] += delta[:, 3:]
    return out


def camera_rotations(cameras) -> np.ndarray:
    """R of every camera block's rotation vector (columns 0:3), row-major (C, 9), Fortran-ordered
    so that the per-observation gathers read it as (9, C) rows without a copy: made once for
    all the chunks of observations of one evaluation (:func:`world_to_camera`'s ``rotations``)."""
    return np.asfortranarray(so3.matrix_from_vector(np.asarray(cameras)[:, :3]).reshape(-1, 9))


def world_to_camera(cameras, points, camera_index, point_index, rotations=None):
    """Per observation: R row-major (9, N), R·X (3, N) and P = R·X + t (3, N). ``rotations``:
    :func:`camera_rotations` of ``cameras``, or None to make the matrices here."""
    if rotations is None:
        rotations = so3.matrix_from_vector(cameras[:, :3]).reshape(-1, 9)
    rotation = _rows(rotations, camera_index)
    x = _rows(points, point_index)
    rotated = np.empty_like(x)
    for i in range(3):
        rotated[i] = rotation[3 * i] * x[0] + rotation[3 * i + 1] * x[1] + rotation[3 * i + 2] * x[2]
    return rotation, rotated, rotated + _rows(cameras[:, 3:6], camera_index)


def _rows(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """table (K, m) gathered at ``index`` as C-contiguous rows (m, N).

    np.take along axis 1 of the transposed (small) table: ``a[:, index]`` comes back
    Fortran-ordered (numpy puts the indexed axis first, then transposes), which made the
    later row arithmetic several times slower. A Fortran-ordered table is not copied (the
    solver passes the points so when it calls the model chunk by chunk)."""
    return np.take(np.ascontiguousarray(table.T), index, axis=1)


def gather_rows(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """table (K, m) gathered at ``index`` as C-contiguous rows (m, N) (see :func:`_rows`)."""
    return _rows(table, index)


def rotate_rows(m: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """m (3, 3) · rows (3, n), by BLAS; one column as two: numpy's product of one column (a
    GEMV) rounds differently from the GEMM of many, and a model called on a chunk of one
    observation must give the values of its call on all of them (:mod:`._observations`)."""
    if rows.shape[1] == 1:
        return (m @ np.concatenate([rows, rows], axis=1))[:, :1]
    return m @ rows


def cross_rows(a, b, out):
    """Row-wise a × b for (3, N) rows into ``out`` (3, N)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


def row_times_rotation(g, rotation, out):
    """gᵀ·R per observation: g (3, N), R row-major (9, N) -> out (3, N)."""
    for i in range(3):
        out[i] = g[0] * rotation[i] + g[1] * rotation[3 + i] + g[2] * rotation[6 + i]


class BalModel:
    """BAL / Snavely radial camera: 9 parameters [w, t, f, k1, k2] per camera, no globals.

    P = R(w)·X + t, p = −P.xy/P.z, pixel = f·(1 + k1|p|² + k2|p|⁴)·p; the camera looks down
    −z, so depth = −P.z. Tangent of a camera: [δw (left, rad), δt, δf, δk1, δk2].
    """

    camera_dim = 9
    global_dim = 0
    chunkable = True
    camera_rotations = staticmethod(camera_rotations)

    @staticmethod
    def _image(cameras, p_cam, camera_index):
        """Normalised point p (2, N), 1/z, intrinsics and distortion terms, pixel (2, N)."""
        f, k1, k2 = _rows(cameras[:, 6:9], camera_index)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / p_cam[2]
        p = -p_cam[:2] * inv_z
        r2 = p[0] * p[0] + p[1] * p[1]
        d = 1.0 + r2 * (k1 + k2 * r2)
        return p, inv_z, f, k1, k2, r2, d, (f * d) * p

    def project(self, cameras, points, globals_, camera_index, point_index, rotations=None):
        """Pixels (2, N) and depths (N,) of the observations (see the module docstring);
        ``rotations``: :func:`camera_rotations` of ``cameras`` or None."""
        _, _, p_cam = world_to_camera(cameras, points, camera_index, point_index, rotations)
        return self._image(cameras, p_cam, camera_index)[-1], -p_cam[2]

    def linearize(self, cameras, points, globals_, camera_index, point_index, rotations=None):
        """Pixels, depths and the Jacobians (2, dc, N), (2, 3, N), (2, dg, N) or None."""
        rotation, rotated, p_cam = world_to_camera(cameras, points, camera_index, point_index, rotations)
        p, inv_z, f, k1, k2, r2, d, pixels = self._image(cameras, p_cam, camera_index)
        n = len(camera_index)
        # d pixel / d p = a·I + c·p·pᵀ with a = f·d, c = 2f(k1 + 2 k2 r²);
        # d p / d P = −(1/z)·[I | p]; so row k of d pixel / d P is −(1/z)·[m_k0, m_k1, m_k·p].
        a = f * d
        c = 2.0 * f * (k1 + 2.0 * k2 * r2)
        m01 = c * p[0] * p[1]
        m00 = a + c * p[0] * p[0]
        m11 = a + c * p[1] * p[1]
        j_camera = np.empty((2, 9, n))
        j_point = np.empty((2, 3, n))
        fr2 = f * r2
        for k, (mk0, mk1) in enumerate(((m00, m01), (m01, m11))):
            g = np.stack([-inv_z * mk0, -inv_z * mk1, -inv_z * (mk0 * p[0] + mk1 * p[1])])
            cross_rows(rotated, g, j_camera[k, 0:3])  # −gᵀ[R·X]× = (R·X × g)ᵀ
            j_camera[k, 3:6] = g
            j_camera[k, 6] = d * p[k]
            j_camera[k, 7] = fr2 * p[k]
            j_camera[k, 8] = fr2 * r2 * p[k]
            row_times_rotation(g, rotation, j_point[k])
        return pixels, -p_cam[2], j_camera, j_point, None

    def retract_cameras(self, cameras, delta):
        """Cameras moved by the tangent step delta (C, dc): rotation on the left, rest added."""
        return retract_pose_columns(cameras, delta)

    def retract_globals(self, globals_, delta):
        """The global block moved by delta (dg,) (unchanged when there is none)."""
        return globals_


class PinholePoseModel:
    """Pinhole camera (COLMAP/OpenCV: x right, y down, z forward), fixed fx, fy, cx, cy.

    Without a rig (``rig=False``) a camera block is cam_from_world [w, t] (6) and
    P = R·X + t. With ``rig=True`` a camera block is body_from_world [w, t] (the INS pose
    per photo) and the global block is [b, l] (6): b the rotation vector of cam_from_body
    (boresight), l the lever arm (body frame, from the body origin to the projection centre),
    so P = R(b)·(R·X + t − l). pixel = (fx·P.x/P.z + cx, fy·P.y/P.z + cy); depth = P.z.

    intrinsics: (C, 4) or (4,) [fx, fy, cx, cy] in pixels.
    """

    camera_dim = 6
    chunkable = True
    camera_rotations = staticmethod(camera_rotations)

    def __init__(self, intrinsics: np.ndarray, rig: bool = False):
        self.intrinsics = np.atleast_2d(np.asarray(intrinsics, dtype=np.float64))
        if self.intrinsics.shape[-1] != 4:
            raise ValueError(f"intrinsics must be (C, 4) or (4,) [fx, fy, cx, cy], got {self.intrinsics.shape}")
        self.rig = bool(rig)
        self.global_dim = 6 if self.rig else 0

    def _camera_frame(self, cameras, points, globals_, camera_index, point_index, rotations=None):
        rotation, rotated, p_body = world_to_camera(cameras, points, camera_index, point_index, rotations)
        if not self.rig:
            return rotation, rotated, None, p_body
        boresight = so3.matrix_from_vector(globals_[:3])
        return rotation, rotated, boresight, rotate_rows(boresight, p_body - globals_[3:6, None])

    def _pixels(self, p_cam, camera_index):
        k = self.intrinsics[0] if len(self.intrinsics) == 1 else _rows(self.intrinsics, camera_index)  # (4,) or (4, N)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / p_cam[2]
        pixels = np.stack([k[0] * p_cam[0] * inv_z + k[2], k[1] * p_cam[1] * inv_z + k[3]])
        return pixels, inv_z, k

    def project(self, cameras, points, globals_, camera_index, point_index, rotations=None):
        """Pixels (2, N) and depths (N,) of the observations (see the module docstring);
        ``rotations``: :func:`camera_rotations` of ``cameras`` or None."""
        p_cam = self._camera_frame(cameras, points, globals_, camera_index, point_index, rotations)[3]
        return self._pixels(p_cam, camera_index)[0], p_cam[2]

    def linearize(self, cameras, points, globals_, camera_index, point_index, rotations=None):
        """Pixels, depths and the Jacobians (2, dc, N), (2, 3, N), (2, dg, N) or None."""
        rotation, rotated, boresight, p_cam = self._camera_frame(cameras, points, globals_, camera_index, point_index, rotations)
        pixels, inv_z, k = self._pixels(p_cam, camera_index)
        n = len(camera_index)
        zero = np.zeros(n)
        fx_z, fy_z = k[0] * inv_z, k[1] * inv_z
        dpix_dp = (
            np.stack([fx_z + zero, zero, -fx_z * p_cam[0] * inv_z]),  # rows of d pixel / d P
            np.stack([zero, fy_z + zero, -fy_z * p_cam[1] * inv_z]),
        )
        j_camera = np.empty((2, 6, n))
        j_point = np.empty((2, 3, n))
        j_global = None if boresight is None else np.empty((2, 6, n))
        for row, h in enumerate(dpix_dp):
            g = h if boresight is None else rotate_rows(boresight.T, h)  # d pixel / d P_body
            cross_rows(rotated, g, j_camera[row, 0:3])
            j_camera[row, 3:6] = g
            row_times_rotation(g, rotation, j_point[row])
            if j_global is not None:
                cross_rows(p_cam, h, j_global[row, 0:3])  # −hᵀ[P]×
                j_global[row, 3:6] = -g
        return pixels, p_cam[2], j_camera, j_point, j_global

    def global_from_camera(self, cameras, globals_):
        """The rig's M_c (C, 6, 6) with J_global = J_camera·M_c (None without a rig):
        P = R(b)·q, q = R·X + t − l, so dP/dδb = −[P]× = (dP/dδw)·R(b)ᵀ − (dP/dt)·[t − l]×·R(b)ᵀ
        and dP/dl = −dP/dt: M_c = [[R(b)ᵀ, 0], [−[t_c − l]×·R(b)ᵀ, −I]]."""
        if not self.rig:
            return None
        bt = so3.matrix_from_vector(np.asarray(globals_[:3], dtype=np.float64)).T
        out = np.zeros((len(cameras), 6, 6))
        out[:, :3, :3] = bt
        out[:, 3:, :3] = -so3.skew(cameras[:, 3:6] - globals_[3:6]) @ bt
        out[:, 3:, 3:] = -np.eye(3)
        return out

    def retract_cameras(self, cameras, delta):
        """Cameras moved by the tangent step delta (C, dc): rotation on the left, rest added."""
        return retract_pose_columns(cameras, delta)

    def retract_globals(self, globals_, delta):
        """The global block moved by delta (dg,) (unchanged when there is none)."""
        if not self.rig:
            return globals_
        return retract_pose_columns(np.asarray(globals_)[None, :], np.asarray(delta)[None, :])[0]


def left_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """J_l⁻¹(φ) of SO(3), (..., 3) -> (..., 3, 3): Log(Exp(δ)·Exp(φ)) ≈ φ + J_l⁻¹(φ)·δ."""
    phi = np.asarray(phi, dtype=np.float64)
    theta2 = np.einsum("...i,...i->...", phi, phi)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    coeff = np.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / (safe * safe) - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    k = skew_phi = so3.skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - 0.5 * skew_phi + coeff[..., None, None] * (k @ k)


class PosePrior:
    """Prior on the pose part [w, t] (the first 6 parameters) of some camera blocks.

    Residual r = sqrt_information · [Log(R·R₀ᵀ); t − t₀] (dimensionless when the square-root
    information is 1/σ with σ in rad and metres). camera_index: (M,) cameras; prior: (M, 6)
    [w₀, t₀]; sqrt_information: (6, 6) or (M, 6, 6).
    """

    def __init__(self, camera_index, prior, sqrt_information):
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.prior = np.asarray(prior, dtype=np.float64).reshape(-1, 6)
        info = np.asarray(sqrt_information, dtype=np.float64)
        self.sqrt_information = np.broadcast_to(info, (len(self.camera_index), 6, 6))
        self._prior_rotation_inverse = so3.quaternion_from_vector(-self.prior[:, :3])

    def _error(self, cameras):
        cams = cameras[self.camera_index]
        q = so3.quaternion_multiply(so3.quaternion_from_vector(cams[:, :3]), self._prior_rotation_inverse)
        return np.hstack([so3.vector_from_quaternion(q), cams[:, 3:6] - self.prior[:, 3:6]]), cams.shape[1]

    def residuals(self, cameras, globals_):
        """Whitened prior residuals (M, m)."""
        error, _ = self._error(cameras)
        return np.einsum("mij,mj->mi", self.sqrt_information, error)

    def linearize(self, cameras, globals_):
        """(camera_index | None, residuals (M, m), J_camera | None, J_global | None)."""
        error, dc = self._error(cameras)
        m = len(self.camera_index)
        d_error = np.zeros((m, 6, dc))
        d_error[:, :3, :3] = left_jacobian_inverse(error[:, :3])
        d_error[:, 3:, 3:6] = np.eye(3)
        r = np.einsum("mij,mj->mi", self.sqrt_information, error)
        return self.camera_index, r, self.sqrt_information @ d_error, None


class GlobalPrior:
    """Prior on the global block g: r = sqrt_information · (g ⊖ g₀).

    With ``rotation_first=True`` (the rig's [b, l]) the first 3 entries are a rotation vector
    compared by Log(R(b)·R(b₀)ᵀ); the others are Euclidean differences.
    """

    def __init__(self, prior, sqrt_information, rotation_first: bool = True):
        self.prior = np.asarray(prior, dtype=np.float64)
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)
        self.rotation_first = bool(rotation_first)

    def _error(self, globals_):
        error = np.asarray(globals_, dtype=np.float64) - self.prior
        if self.rotation_first:
            q = so3.quaternion_multiply(so3.quaternion_from_vector(globals_[:3]), so3.quaternion_from_vector(-self.prior[:3]))
            error[:3] = so3.vector_from_quaternion(q)
        return error

    def residuals(self, cameras, globals_):
        """Whitened prior residuals (M, m)."""
        return (self.sqrt_information @ self._error(globals_))[None, :]

    def linearize(self, cameras, globals_):
        """(camera_index | None, residuals (M, m), J_camera | None, J_global | None)."""
        error = self._error(globals_)
        d_error = np.eye(len(error))
        if self.rotation_first:
            d_error[:3, :3] = left_jacobian_inverse(error[:3])
        r = self.sqrt_information @ error
        return None, r[None, :], None, (self.sqrt_information @ d_error)[None, :, :]
