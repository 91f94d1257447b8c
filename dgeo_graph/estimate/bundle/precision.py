"""The precision of what the bundle adjusts: each photo's projection centre and attitude, each
point, the control points' residuals (issue 19).

A photo's projection centre C = −Rᵀ·t + Rᵀ·l and its camera rotation R_c = R(b)·R depend on
its pose block (R, t: the INS body pose of its exposure) and on its camera's boresight b and
lever arm l; with the left perturbations of :mod:`.models` (R ← Exp(δw)·R, R(b) ← Exp(δb)·R(b))

    dC/dδw = Rᵀ·[l − t]×,  dC/dt = −Rᵀ,  dC/dl = Rᵀ;   δ_c = δb + R(b)·δw

and the covariance of [δw, t, δb, l] is the block of Q_rr = S⁻¹ that
:func:`.covariance.photo_covariances` returns (dense for small blocks, the selected inverse
for big ones). The attitude's covariance is given for the left tangent δ_i of image_from_object
(= diag(1, −1, −1)·δ_c); angles' σ are its propagation through a system's angle extraction
(:func:`angle_sigmas`). Point covariances: :func:`.covariance.point_covariances`. Everything a
priori (stated sigmas), as every σ of BUNDLE.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.covariance import photo_covariances, point_covariances

__all__ = ["Precision", "precision_of", "angle_sigmas", "adjustment_precision"]

_IFC = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Precision:
    """Per photo ``position_cov`` (N, 3, 3) [m²] of the projection centre (object axes) and
    ``rotation_cov`` (N, 3, 3) [rad²] of the left tangent of image_from_object; per point of the
    problem ``point_cov`` (P, 3, 3) [m²] (NaN: not adjusted, 0: a fixed control point) and
    ``rays``; ``method``: how the blocks of the inverse were had; ``control`` (K,) the
    control points (indices into the problem's points) and ``control_residuals`` (K, 3) [m]
    their given minus adjusted coordinates (object axes; 0 for a fixed one)."""

    position_cov: np.ndarray
    rotation_cov: np.ndarray
    point_cov: np.ndarray
    rays: np.ndarray
    method: str
    control: np.ndarray
    control_residuals: np.ndarray


def precision_of(normal, cams, full, free, photo_block, photo_bl, points, rays, all_points: bool = True) -> Precision:
    """The :class:`Precision` at a solution: ``cams`` (E, 6) the pose blocks, ``full`` the full
    global vector; ``photo_block`` (N,) each photo's pose block, ``photo_bl`` (N, 6) the indices
    into ``full`` of its camera's [b, l]; ``free`` the free entries of ``full``; ``points``
    (number of the problem's points, variable points (the normal system's, in order), fixed
    points, the roles, the given (P, 3) and adjusted (P, 3) coordinates) and ``rays`` (P,);
    ``all_points`` False: the control points only."""
    pose, cross, q_gg, method = photo_covariances(normal)
    photo_bl = np.asarray(photo_bl, dtype=np.int64).reshape(-1, 6)
    table = np.full(int(max(photo_bl.max(initial=0), max((int(f) for f in free), default=0))) + 1, -1, dtype=np.int64)
    table[np.asarray(free, dtype=np.int64)] = np.arange(len(free))
    where = table[photo_bl]  # (N, 6): the entry of each of the photo's [b, l] among the free globals, −1 if fixed
    n = len(photo_block)
    sigma = np.zeros((n, 12, 12))
    sigma[:, :6, :6] = pose[photo_block]
    known = where >= 0
    if np.any(known):  # the camera's b, l free: their covariance and the cross terms with the pose
        safe = np.where(known, where, 0)
        xg = np.take_along_axis(cross[photo_block], safe[:, None, :], axis=2) * known[:, None, :]  # (N, 6, 6)
        sigma[:, :6, 6:] = xg
        sigma[:, 6:, :6] = np.swapaxes(xg, 1, 2)
        sigma[:, 6:, 6:] = q_gg[safe[:, :, None], safe[:, None, :]] * (known[:, :, None] & known[:, None, :])
    r = so3.matrix_from_vector(cams[photo_block, :3])
    t = cams[photo_block, 3:6]
    b = so3.matrix_from_vector(np.asarray(full, float)[np.asarray(photo_bl)[:, :3]].reshape(n, 3)) if n else np.zeros((0, 3, 3))
    lever = np.asarray(full, float)[np.asarray(photo_bl)[:, 3:6]].reshape(n, 3)
    rt = np.swapaxes(r, 1, 2)
    jac = np.zeros((n, 6, 12))
    jac[:, :3, :3] = rt @ so3.skew(lever - t)
    jac[:, :3, 3:6] = -rt
    jac[:, :3, 9:12] = rt
    jac[:, 3:, :3] = _IFC @ b
    jac[:, 3:, 6:9] = _IFC
    cov = jac @ sigma @ np.swapaxes(jac, 1, 2)
    n_points, variable, fixed, role, given, adjusted = points
    variable = np.asarray(variable, dtype=np.int64)
    point_cov = np.full((n_points, 3, 3), np.nan)
    which = np.arange(len(variable)) if all_points else np.flatnonzero(np.asarray(role, dtype=str)[variable] == "control")
    if len(which):
        point_cov[variable[which]], more = point_covariances(normal, which)
        method += f"; points: {more}"
    point_cov[np.asarray(fixed, dtype=np.int64)] = 0.0
    control = np.flatnonzero((np.asarray(role, dtype=str) == "control") & (np.asarray(rays) > 0))
    residuals = np.asarray(given, float)[control] - np.asarray(adjusted, float)[control]
    return Precision(cov[:, :3, :3], cov[:, 3:, 3:], point_cov, np.asarray(rays), method, control, residuals)


def adjustment_precision(options, problem, sv, normal, cams, full, used, xyz, photo_block, photo_bl):
    """The :class:`Precision` of an adjustment when ``options.precision`` asks for it (else None):
    ``used`` the image observations in it, ``xyz`` (P, 3) the adjusted points."""
    if not options.precision:
        return None
    rays = np.bincount(problem.obs_point[used], minlength=len(problem.point_ids))
    points = (len(problem.point_ids), sv.variable_points, sv.fixed_points, problem.point_role, problem.point_object, xyz)
    return precision_of(normal, cams, full, sv.free, photo_block, photo_bl, points, rays, options.points_precision)


def angle_sigmas(angles_of, image_from_frame, rotation_cov, h: float = 1e-6) -> np.ndarray:
    """σ (N, 3) of a system's angles ``angles_of(image_from_frame) -> (N, 3)`` [rad] for the
    covariance ``rotation_cov`` (N, 3, 3) of the left tangent of image_from_frame: the Jacobian
    by central differences of the extraction (any system, any frame on the right)."""
    n = len(image_from_frame)
    jac = np.empty((n, 3, 3))
    for k in range(3):
        d = np.zeros((n, 3))
        d[:, k] = h
        up = angles_of(so3.matrix_from_vector(d) @ image_from_frame)
        down = angles_of(so3.matrix_from_vector(-d) @ image_from_frame)
        jac[:, :, k] = (np.angle(np.exp(1j * (up - down)))) / (2 * h)  # wrapped differences
    cov = jac @ rotation_cov @ np.swapaxes(jac, 1, 2)
    return np.sqrt(np.clip(np.einsum("nii->ni", cov), 0.0, None))
