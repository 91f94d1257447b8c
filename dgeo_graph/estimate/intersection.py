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

Observations are grouped by point with one sparse indicator matrix (scipy) so that every
sum is one sparse product; the 3x3 systems are solved batched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.georef.camera import (
    Camera,
    centres_of_pose,
    distortion_jacobian,
    normalised_from_pixels,
    project,
    world_to_camera,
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


def _grouper(point_index, n_points):
    n = point_index.size
    return scipy.sparse.csr_matrix((np.ones(n), (point_index, np.arange(n))), shape=(n_points, n))


def _ray_solution(group, centres, directions, w):
    """Weighted ray normal equations: (P, 3) points and (P, 3, 3) normal matrices."""
    proj = np.eye(3) - directions[:, :, None] * directions[:, None, :]
    a = (group @ (w[:, None, None] * proj).reshape(-1, 9)).reshape(-1, 3, 3)
    b = group @ (w[:, None] * np.einsum("nij,nj->ni", proj, centres))
    return a, b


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


def intersect(
    image_index, point_index, pixels, rotation, translation, camera: Camera, *, sigma_px=0.5, point_ids=None, min_rays: int = 2, iterations: int = 3
) -> Intersection:
    """Intersect the points of observations given by index; see the module docstring.

    ``image_index`` (N,) into the poses ``rotation`` (M, 3, 3), ``translation`` (M, 3);
    ``point_index`` (N,) in 0..Q-1 (``point_ids`` (Q,) names them, default the index);
    ``pixels`` (N, 2) [px]; ``sigma_px`` scalar, (2,) or (N, 2) [px].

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
    img, pidx, pix, sigma = img[keep], pidx[keep], pix[keep], sigma[keep]
    new_index = np.cumsum(good) - 1
    pidx = new_index[pidx]
    ids_used = ids[good]
    p = len(ids_used)
    group = _grouper(pidx, p)

    normalised = normalised_from_pixels(pix, camera)
    d_cam = np.concatenate([normalised, np.ones((len(pix), 1))], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    directions = np.einsum("nji,nj->ni", rot[img], d_cam)  # R^T d: world from camera
    centres = centres_of_pose(rot, trans)[img]

    a, b = _ray_solution(group, centres, directions, np.ones(len(pix)))
    eig = np.linalg.eigvalsh(a) if p else np.zeros((0, 3))
    ok = eig[:, 0] > MIN_EIGEN_RATIO * eig[:, 2]
    a[~ok] = np.eye(3)
    xyz = np.linalg.solve(a, b[..., None])[..., 0]
    rng_ = np.linalg.norm(xyz[pidx] - centres, axis=1)
    sigma_theta = np.mean(sigma, axis=1) / camera.focal
    a, b = _ray_solution(group, centres, directions, 1.0 / (rng_ * sigma_theta) ** 2)
    a[~ok] = np.eye(3)
    xyz = np.linalg.solve(a, b[..., None])[..., 0]
    normal = a

    weight = observation_weights(normalised, camera, sigma)
    for _ in range(iterations):
        pc = world_to_camera(xyz[pidx], rot[img], trans[img])
        j = point_jacobian(pc, rot[img])
        r = normalised - pc[:, :2] / pc[:, 2:3]
        jw = np.einsum("nki,nkl->nil", j, weight)
        normal = (group @ (jw @ j).reshape(-1, 9)).reshape(-1, 3, 3)
        g = group @ np.einsum("nil,nl->ni", jw, r)
        normal[~ok] = np.eye(3)
        xyz = xyz + np.linalg.solve(normal, g[..., None])[..., 0]
    cov = np.linalg.inv(normal)

    pc = world_to_camera(xyz[pidx], rot[img], trans[img])
    ok &= np.bincount(pidx, weights=(pc[:, 2] <= 0).astype(float), minlength=p) == 0
    res = project(pc, camera) - pix
    rms = np.sqrt((group @ np.sum(res * res, axis=1)) / np.maximum(rays[good], 1) / 2)
    dropped = np.concatenate([ids[~good], ids_used[~ok]])
    # drop ill-conditioned points and renumber once more
    keep = ok[pidx]
    renum = np.cumsum(ok) - 1
    return Intersection(
        point_ids=ids_used[ok],
        xyz=xyz[ok],
        covariance=cov[ok],
        rays=rays[good][ok],
        reprojection_rms_px=rms[ok],
        dropped_ids=dropped,
        image_index=img[keep],
        point_index=renum[pidx[keep]],
        normalised=normalised[keep],
        weight=weight[keep],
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
