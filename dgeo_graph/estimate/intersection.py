"""Least-squares multi-ray forward intersection, vectorised over points.

Given fixed EO (COLMAP poses ``cam_from_world``: :mod:`dgeo_graph.georef.camera`) and a
camera, every point seen in at least ``min_rays`` photos is intersected in two stages:

1. **rays**: the point nearest to its rays in the least-squares sense,
   ``X = (sum w (I - d d^T))^-1 sum w (I - d d^T) C`` over its rays (centre C, unit
   direction d), first with w = 1, then with ``w = 1 / (rho sigma_theta)^2`` (rho the range,
   sigma_theta = sigma_px / focal the angular image sigma): linear, needs no start value;
2. **reprojection** (``iterations`` Gauss-Newton steps from there): the maximum-likelihood
   point for Gaussian pixel noise. Residuals are taken in undistorted normalised
   coordinates m = (X_c / Z_c, Y_c / Z_c), with the weight ``W = (f J_d)^T S^-1 (f J_d)``
   that the pixel covariance S maps to through the distortion's Jacobian J_d (exact to
   first order), so that the normal matrix ``N = sum J^T W J`` is the inverse covariance of
   the point from the image sigmas (J = dm/dX).

Per-observation work runs on contiguous (k, N) rows, sums per point by bincount, and the
symmetric 3x3 systems are solved in closed form (cofactors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.georef.camera import (
    Camera,
    centres_of_pose,
    distortion_jacobian,
    normalised_from_pixels,
    project,
)

#: smallest ratio of the ray normal matrix's eigenvalues accepted (rays closer to
#: parallel than about 1e-5 rad are not an intersection)
MIN_EIGEN_RATIO = 1e-10


@dataclass(frozen=True)
class Intersection:
    """Intersected points and what the error budget needs of them.

    ``point_ids`` (P,), ``xyz`` (P, 3) [m], ``covariance`` (P, 3, 3) [m^2] from the image
    sigmas, ``rays`` (P,), ``reprojection_rms_px`` (P,); ``dropped_ids``: points with fewer
    than ``min_rays`` rays or rays too close to parallel. Per used observation:
    ``image_index`` (into the poses), ``point_index`` (into ``xyz``), ``normalised`` (N, 2)
    the undistorted normalised measurement and ``weight`` (N, 2, 2) its weight.
    """

    point_ids: np.ndarray
    xyz: np.ndarray
    covariance: np.ndarray
    rays: np.ndarray
    reprojection_rms_px: np.ndarray
    dropped_ids: np.ndarray
    image_index: np.ndarray
    point_index: np.ndarray
    normalised: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return len(self.point_ids)


_SYM3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # unique entries of a symmetric 3x3


def _sums(point_index, rows, n_points):
    """Sums per point of per-observation rows (k, N) -> (k, P)."""
    return np.stack([np.bincount(point_index, weights=row, minlength=n_points) for row in rows])


def _full(sym):
    """Symmetric 3x3 blocks (P, 3, 3) from their unique entries (6, P)."""
    out = np.empty((sym.shape[1], 3, 3))
    for k, (i, j) in enumerate(_SYM3):
        out[:, i, j] = out[:, j, i] = sym[k]
    return out


def _inverse(sym):
    """Inverses of symmetric 3x3 blocks by their cofactors: unique entries (6, P) -> (6, P)."""
    a00, a01, a02, a11, a12, a22 = sym
    c = np.stack([a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11, a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01])
    return c / (a00 * c[0] + a01 * c[1] + a02 * c[2])


def _apply(sym, b):
    """Symmetric 3x3 blocks (6, P) times vectors (3, P)."""
    s00, s01, s02, s11, s12, s22 = sym
    return np.stack([s00 * b[0] + s01 * b[1] + s02 * b[2], s01 * b[0] + s11 * b[1] + s12 * b[2], s02 * b[0] + s12 * b[1] + s22 * b[2]])


def _well_conditioned(sym):
    """λmin > MIN_EIGEN_RATIO·λmax of symmetric positive semi-definite 3x3 blocks (6, P).

    λmax ≤ trace and λmin ≥ det/λmax², so det > ratio·trace³ decides most blocks; the
    eigenvalues only of the others."""
    trace = sym[0] + sym[3] + sym[5]
    det = sym[0] * (sym[3] * sym[5] - sym[4] ** 2) - sym[1] * (sym[1] * sym[5] - sym[2] * sym[4]) + sym[2] * (sym[1] * sym[4] - sym[2] * sym[3])
    ok = det > MIN_EIGEN_RATIO * trace**3
    doubtful = np.flatnonzero(~ok)
    if doubtful.size:
        eig = np.linalg.eigvalsh(_full(sym[:, doubtful]))
        ok[doubtful] = eig[:, 0] > MIN_EIGEN_RATIO * eig[:, 2]
    return ok


def _ray_solution(pidx, p, centres, directions, w=None):
    """Weighted ray normal equations: unique entries (6, P) of Σ w (I - d dᵀ) and (3, P) of
    Σ w (I - d dᵀ) C; centres, directions (3, N) rows; ``w`` None: unit weights (the same
    sums as ones, 1·x being x, without the products)."""
    dc = directions[0] * centres[0] + directions[1] * centres[1] + directions[2] * centres[2]
    rows = [(i == j) - directions[i] * directions[j] for i, j in _SYM3]
    rows += [centres[i] - directions[i] * dc for i in range(3)]
    if w is not None:
        rows = [w * row for row in rows]
    sums = _sums(pidx, rows, p)
    return sums[:6], sums[6:]


def _rotate(rotation, x):
    """R·x per observation: R row-major (9, N), x (3, N) -> (3, N)."""
    return np.stack([rotation[3 * i] * x[0] + rotation[3 * i + 1] * x[1] + rotation[3 * i + 2] * x[2] for i in range(3)])


def point_jacobian(points_camera, rotation):
    """dm/dX (N, 2, 3) of the normalised projection m = (x/z, y/z), x_c = R X + t."""
    z = points_camera[:, 2]
    mx, my = points_camera[:, 0] / z, points_camera[:, 1] / z
    j_c = np.zeros((len(z), 2, 3))
    j_c[:, 0, 0] = 1.0 / z
    j_c[:, 0, 2] = -mx / z
    j_c[:, 1, 1] = 1.0 / z
    j_c[:, 1, 2] = -my / z
    return j_c @ rotation


def observation_weights(normalised, camera: Camera, sigma_px):
    """W (N, 2, 2) of normalised measurements for pixel sigmas (N, 2) [px]: see the module
    docstring."""
    fj = camera.focal * distortion_jacobian(normalised, camera)
    s_inv = 1.0 / np.asarray(sigma_px, float) ** 2
    return np.einsum("nki,nk,nkj->nij", fj, s_inv, fj)


def _weight_rows(normalised, camera: Camera, sigma_px):
    """The unique entries w00, w01, w11 (3, N) of :func:`observation_weights`."""
    if camera.model == "pinhole":
        fj = np.zeros((2, 2, len(normalised)))
        fj[0, 0] = fj[1, 1] = camera.focal
    else:
        fj = camera.focal * distortion_jacobian(normalised, camera).transpose(1, 2, 0)
    s_inv = 1.0 / np.asarray(sigma_px, float).T ** 2  # (2, N)
    return np.stack([s_inv[0] * fj[0, i] * fj[0, j] + s_inv[1] * fj[1, i] * fj[1, j] for i, j in ((0, 0), (0, 1), (1, 1))])


def _full2(rows):
    """(N, 2, 2) symmetric blocks from the unique entries (3, N)."""
    out = np.empty((rows.shape[1], 2, 2))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = rows[0], rows[1], rows[1], rows[2]
    return out


def _reprojection_step(pidx, p, xyz, rotation, translation, normalised, weight):
    """One Gauss-Newton step of the points on the weighted normalised residuals: the new
    points (3, P) and the normal matrices' unique entries (6, P) at the old ones.

    rotation (9, N) row-major, translation (3, N), normalised (2, N), weight (3, N) the
    unique entries w00, w01, w11."""
    pc = _rotate(rotation, np.take(xyz, pidx, axis=1)) + translation
    inv_z = 1.0 / pc[2]
    m = pc[:2] * inv_z
    r = normalised - m
    # J = dm/dX: row k = (R_k - m_k R_2) / z
    j = [np.stack([(rotation[3 * k + i] - m[k] * rotation[6 + i]) * inv_z for i in range(3)]) for k in range(2)]
    w00, w01, w11 = weight
    jw0 = w00 * j[0] + w01 * j[1]  # (JᵀW) column 0 as rows (3, N)
    jw1 = w01 * j[0] + w11 * j[1]
    rows = [jw0[a] * j[0][b] + jw1[a] * j[1][b] for a, b in _SYM3]
    rows += [jw0[a] * r[0] + jw1[a] * r[1] for a in range(3)]
    sums = _sums(pidx, rows, p)
    return sums[:6], sums[6:]


def intersect(
    image_index, point_index, pixels, rotation, translation, camera: Camera, *, sigma_px=0.5, point_ids=None, min_rays: int = 2, iterations: int = 3
) -> Intersection:
    """Intersect the points of observations given by index; see the module docstring.

    ``image_index`` (N,) into the poses ``rotation`` (M, 3, 3), ``translation`` (M, 3);
    ``point_index`` (N,) in 0..Q-1 (``point_ids`` (Q,) names them, default the index);
    ``pixels`` (N, 2) [px]; ``sigma_px`` scalar, (2,) or (N, 2) [px]. The per-observation
    work runs on (k, N) rows and the 3x3 systems in closed form (a batched LAPACK solve and
    (N, 3, 3) einsums took 3 s of the 1 608-photo block's start values, this ~0.6 s).

    Long because the plain ray solution, the weighted one and the Gauss-Newton passes share
    the same grouped arrays; split, a dozen arrays would be passed between the pieces.
    """
    img = np.asarray(image_index, dtype=int)
    pix = np.asarray(pixels, dtype=float)
    pidx = np.asarray(point_index, dtype=int)
    q = int(pidx.max()) + 1 if pidx.size else 0
    ids = np.arange(q).astype(object) if point_ids is None else np.asarray(point_ids, dtype=object)
    rays = np.bincount(pidx, minlength=len(ids))
    sigma = np.broadcast_to(np.asarray(sigma_px, float), pix.shape)
    if not np.all(np.isfinite(pix)) or not np.all(sigma > 0):
        raise DataError("intersection needs finite pixels and positive pixel sigmas")
    rot = np.asarray(rotation, dtype=float)
    trans = np.asarray(translation, dtype=float)

    # keep points with enough rays; renumber them 0..P-1
    good = rays >= min_rays
    keep = good[pidx]
    if not keep.all():  # else every observation stays, uncopied (0.03 s at 480 000 observations)
        img, pidx, pix, sigma = img[keep], pidx[keep], pix[keep], sigma[keep]
    pidx = (np.cumsum(good) - 1)[pidx]
    ids_used = ids[good]
    p = len(ids_used)

    normalised = normalised_from_pixels(pix, camera)
    r_obs = np.take(np.ascontiguousarray(rot.reshape(-1, 9).T), img, axis=1)  # (9, N) row-major R
    t_obs = np.take(np.ascontiguousarray(trans.T), img, axis=1)  # (3, N)
    d_cam = np.concatenate([normalised.T, np.ones((1, len(pix)))])
    d_cam /= np.sqrt(np.sum(d_cam * d_cam, axis=0))
    directions = np.stack([r_obs[i] * d_cam[0] + r_obs[3 + i] * d_cam[1] + r_obs[6 + i] * d_cam[2] for i in range(3)])  # Rᵀ d
    centres = np.take(np.ascontiguousarray(centres_of_pose(rot, trans).T), img, axis=1)

    a, b = _ray_solution(pidx, p, centres, directions)
    ok = _well_conditioned(a) if p else np.zeros(0, bool)
    identity = np.array([1.0, 0, 0, 1.0, 0, 1.0])[:, None]
    a[:, ~ok] = identity
    xyz = _apply(_inverse(a), b)
    diff = np.take(xyz, pidx, axis=1) - centres
    rng_ = np.sqrt(np.sum(diff * diff, axis=0))
    sigma_theta = np.mean(sigma, axis=1) / camera.focal
    a, b = _ray_solution(pidx, p, centres, directions, 1.0 / (rng_ * sigma_theta) ** 2)
    a[:, ~ok] = identity
    xyz = _apply(_inverse(a), b)
    normal = a

    w_rows = _weight_rows(normalised, camera, sigma)
    m_obs = np.ascontiguousarray(normalised.T)
    for _ in range(iterations):
        normal, g = _reprojection_step(pidx, p, xyz, r_obs, t_obs, m_obs, w_rows)
        normal[:, ~ok] = identity
        xyz = xyz + _apply(_inverse(normal), g)
    cov = _full(_inverse(normal))
    xyz = np.ascontiguousarray(xyz.T)

    pc = _rotate(r_obs, np.take(xyz.T, pidx, axis=1)) + t_obs
    ok &= np.bincount(pidx, weights=(pc[2] <= 0).astype(float), minlength=p) == 0
    res = project(pc.T, camera) - pix
    rms = np.sqrt(np.bincount(pidx, weights=np.sum(res * res, axis=1), minlength=p) / np.maximum(rays[good], 1) / 2)
    dropped = np.concatenate([ids[~good], ids_used[~ok]])
    # drop ill-conditioned points and renumber once more
    if ok.all():  # nothing to drop: the arrays as they are (0.03 s of copies at 480 000 observations)
        keep, obs_image, obs_point = slice(None), img.copy(), pidx.copy()
    else:
        keep = ok[pidx]
        obs_image, obs_point = img[keep], (np.cumsum(ok) - 1)[pidx[keep]]
    return Intersection(
        point_ids=ids_used[ok],
        xyz=xyz[ok],
        covariance=cov[ok],
        rays=rays[good][ok],
        reprojection_rms_px=rms[ok],
        dropped_ids=dropped,
        image_index=obs_image,
        point_index=obs_point,
        normalised=normalised[keep],
        weight=_full2(w_rows[:, keep]),
    )


def intersect_observations(
    image_ids, point_ids, pixels, photo_ids, rotation, translation, camera: Camera, *, sigma_px=0.5, min_rays: int = 2, iterations: int = 3
) -> Intersection:
    """:func:`intersect` of observations named by ids: ``image_ids``, ``point_ids`` (N,);
    ``photo_ids`` (M,) name the poses. An observation of an unknown photo is an error
    naming it."""
    where = {str(pid): k for k, pid in enumerate(photo_ids)}
    try:
        img = np.fromiter((where[str(i)] for i in image_ids), dtype=int, count=len(image_ids))
    except KeyError as exc:
        raise DataError(f"observation of image {exc.args[0]!r}, which has no exterior orientation") from None
    names, pidx = np.unique(np.asarray(point_ids, dtype=str), return_inverse=True)
    if len(names) == 0:
        raise EstimationError("no observations to intersect")
    return intersect(
        img, pidx, pixels, rotation, translation, camera, sigma_px=sigma_px, point_ids=names.astype(object), min_rays=min_rays, iterations=iterations
    )
