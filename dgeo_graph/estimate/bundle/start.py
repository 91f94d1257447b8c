"""Start values and bookkeeping of the integrated bundle (:mod:`.integrated`).

* Poses from the INS/GNSS chain with the given misalignment and lever arm: body_from_object
  = (object_from_nav·nav_from_body)ᵀ, t = −R·X_ref (the body origin is the reference point).
* Given poses (the problem's ``start_poses``: R (N, 3, 3), t (N, 3) cam_from_object, NaN rows
  where none; e.g. an SfM model brought into the object frame): the photos without GNSS/INS
  terms (``ins_photos`` (N,) False: tied by their image observations alone, their INS rows
  ignored) always start from them; with ``start = "given"`` every photo that has one
  (:func:`given_start`): body_from_object = cam_from_bodyᵀ·cam_from_object with cam_from_body of the start
  misalignment, X_ref = C − body_from_objectᵀ·l.
* Tie points by multi-ray triangulation (:func:`dgeo_graph.estimate.intersection.intersect`:
  the weighted ray solution and one reprojection step) from the start EO; tie points seen in
  one photo are dropped and listed, those whose rays are too close to parallel dropped with a
  warning. With ``start = "given"`` a kept tie point starts at its given coordinates
  (``start_points`` (P, 3), NaN where none) where it has them.
* Control points: fixed (covariance 0: no variable) or weighted (variable with a prior,
  started at the known coordinates). Check points: never in the adjustment.
* Pixels undistorted to the ideal pinhole, with the whitening L = diag(1/σ)·J_d; with an
  estimated intrinsic (self-calibration, :mod:`.selfcal`) the measured pixels, L = diag(1/σ),
  and the global block [b, l] grows by the camera's intrinsics (the estimated ones free).
* INS attitude and GNSS position priors only for the photos with GNSS/INS terms
  (``ins_photos``); the rows of the others are NaN.
* Errors: no control and no GNSS (no gauge); a photo with fewer than 3 observations; a photo
  without GNSS/INS terms and without a start pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate.bundle import selfcal, so3
from dgeo_graph.estimate.intersection import intersect
from dgeo_graph.geometry.jacobians import nav_from_body_tangent_from_angles, tangent_covariance
from dgeo_graph.geometry.rotations import nav_from_body
from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, distortion_jacobian, image_from_body, normalised_from_pixels
from dgeo_graph.georef.misalignment import misalignment_matrix

#: fewest observations a photo needs
MIN_PHOTO_OBSERVATIONS = 3


@dataclass
class StartValues:
    """Everything :class:`.integrated._Graph` needs; indices are into the problem's arrays."""

    cameras: np.ndarray
    ins_body_from_object: np.ndarray
    attitude_sqrt_info: np.ndarray
    position_sqrt_info: np.ndarray | None
    intrinsics: np.ndarray
    m: np.ndarray
    globals_full: np.ndarray
    free: np.ndarray
    points: np.ndarray
    variable_points: np.ndarray
    point_slot: np.ndarray
    var_obs: np.ndarray
    fixed_obs: np.ndarray
    fixed_xyz: np.ndarray
    fixed_points: np.ndarray
    fixed_xyz_by_point: np.ndarray
    check_obs: np.ndarray
    weighted_slots: np.ndarray
    weighted_cov: np.ndarray
    weighted_camera: np.ndarray
    #: (N, 2) ideal pixels and (N, 2, 2) their L, in the problem's order; :class:`.integrated._Graph`
    #: takes them into the solver's order and sets both to None
    ideal: np.ndarray | None
    whitening: np.ndarray | None
    dropped_single_ray: tuple
    n_tie: int
    warnings: list
    #: (N_ins,) the photos with GNSS/INS terms (attitude and position priors), ascending
    ins_photos: np.ndarray | None = None
    #: a camera rig (:mod:`.rig_start`): the solver's pose block of each observation (its
    #: photo's exposure; None: the photo), the reference points of the pose blocks (None: the
    #: problem's), and the rig's bookkeeping (:class:`.rig_start.RigStart`)
    obs_block: np.ndarray | None = None
    reference: np.ndarray | None = None
    rig: object | None = None


def _inverse_cholesky(cov, what, key):
    try:
        return np.linalg.inv(np.linalg.cholesky(cov))
    except np.linalg.LinAlgError:
        raise DataError(f"the {what} covariance is not positive definite", key=key) from None


def _pixels(problem, calibrated=False):
    """Ideal pinhole pixels (M, 2) and the whitening L (M, 2, 2); with ``calibrated`` (an
    intrinsic estimated) or a pinhole camera (J_d = I) the measured pixels and L = diag(1/σ)."""
    cam = problem.camera
    sigma = np.asarray(problem.pixel_sigma, float)
    if not np.all(sigma > 0) or not np.all(np.isfinite(problem.pixels)):
        raise DataError("image observations need finite pixels and positive sigmas", key="image_sigma")
    if calibrated or cam.model == "pinhole":
        whitening = np.zeros((len(sigma), 2, 2))
        whitening[:, 0, 0], whitening[:, 1, 1] = 1.0 / sigma[:, 0], 1.0 / sigma[:, 1]
        return np.array(problem.pixels, dtype=float), whitening
    xy = normalised_from_pixels(problem.pixels, cam)
    ideal = np.stack([cam.focal * xy[:, 0] + cam.cx, cam.focal * xy[:, 1] + cam.cy], axis=1)
    whitening = distortion_jacobian(xy, cam) / sigma[:, :, None]
    return ideal, whitening


def _poses(problem, m, e, lever):
    """Start cameras (N, 6), the INS body_from_object and the COLMAP poses of the start EO."""
    object_from_body = np.asarray(problem.object_from_nav, float) @ nav_from_body(problem.roll, problem.pitch, problem.heading)
    r_bw = np.swapaxes(object_from_body, 1, 2)
    t = -np.einsum("nij,nj->ni", r_bw, problem.reference_object)
    cam_rot = (m @ misalignment_matrix(e, "exact")) @ r_bw
    centres = problem.reference_object + object_from_body @ lever
    cam_t = -np.einsum("nij,nj->ni", cam_rot, centres)
    return np.hstack([so3.vector_from_matrix(r_bw), t]), r_bw, cam_rot, cam_t


def roles(problem):
    role = np.asarray(problem.point_role).astype(str)
    observed_role = role[problem.obs_point]
    has_control = np.any(observed_role == "control")
    if not has_control and problem.position_cov is None:
        raise EstimationError("no gauge: the block has neither control points nor GNSS positions", key="points")
    return role, observed_role


def _photo_counts(problem, used):
    counts = np.bincount(problem.obs_image[used], minlength=len(problem.photo_ids))
    low = np.flatnonzero(counts < MIN_PHOTO_OBSERVATIONS)
    if low.size:
        pid = problem.photo_ids[low[0]]
        raise DataError(
            f"photo {pid} has {counts[low[0]]} usable image observations; it needs at least {MIN_PHOTO_OBSERVATIONS} ({low.size} photo(s) in all)",
            photo_id=str(pid),
        )


def start_values(problem) -> StartValues:
    """Start values (see the module docstring).

    The poses here, the points by :func:`point_values`.
    """
    warnings = []
    if problem.start not in ("ins", "given"):
        raise DataError(f"unknown start {problem.start!r}; expected ins or given", key="start")
    role, observed_role = roles(problem)
    m = IMAGE_FROM_CAMERA @ image_from_body(problem.convention.image_from_body, problem.mounting_deg)
    e0 = np.asarray(problem.misalignment, float)
    l0 = np.asarray(problem.lever_arm, float)
    cameras, r_bw, cam_rot, cam_t = _poses(problem, m, e0, l0)
    ins = ins_photos(problem)
    rows, given = given_start(problem, m @ misalignment_matrix(e0, "exact"), l0, ins)
    cameras[rows], cam_rot[rows], cam_t[rows] = given
    intrinsic_free = selfcal.intrinsic_columns(problem.estimate)
    ideal, whitening = _pixels(problem, bool(intrinsic_free))
    pts = point_values(problem, cam_rot, cam_t, problem.camera, problem.pixels, problem.pixel_sigma, role, observed_role, warnings)
    att_info, pos = prior_information(problem, ins)
    free = sorted(({0, 1, 2} if "misalignment" in problem.estimate else set()) | ({3, 4, 5} if "lever-arm" in problem.estimate else set()))
    free += [6 + i for i in intrinsic_free]
    fx = float(problem.camera.focal)
    with np.errstate(divide="ignore"):  # so3's unselected small-angle branch divides by w = 0 at 180 deg (PATB's M)
        b0 = so3.vector_from_matrix(m @ misalignment_matrix(e0, "exact"))
    return StartValues(
        cameras=cameras,
        ins_body_from_object=r_bw,
        attitude_sqrt_info=att_info,
        position_sqrt_info=pos,
        intrinsics=np.array([fx, fx, problem.camera.cx, problem.camera.cy], float),
        m=m,
        globals_full=np.concatenate([b0, l0] + ([selfcal.camera_vector(problem.camera)] if intrinsic_free else [])),
        free=np.asarray(free, dtype=np.int64),
        **{k: v for k, v in pts.items() if k not in ("first_camera", "w_points")},
        weighted_camera=np.array([pts["first_camera"][int(i)] for i in pts["w_points"]], dtype=np.int64),
        ideal=ideal,
        whitening=whitening,
        warnings=warnings,
        ins_photos=ins,
    )


def point_values(problem, cam_rot, cam_t, camera, pixels, pixel_sigma, role, observed_role, warnings) -> dict:
    """The points' start values and bookkeeping (the StartValues fields of the points, and
    ``first_camera``: the first photo seeing each weighted control point): tie points
    intersected with the start poses ``cam_rot``, ``cam_t`` (per photo) from ``pixels`` of
    ``camera`` with ``pixel_sigma``; control points fixed or weighted (module docstring).

    Long because the roles, the intersection and the slots of the variable points are built
    from one another in sequence, each step's arrays feeding the next.
    """
    n_points = len(problem.point_ids)

    cov = np.asarray(problem.point_cov, float)
    fixed_pt = (role == "control") & np.all(cov.reshape(n_points, -1) == 0, axis=1)
    weighted_pt = (role == "control") & ~fixed_pt & (np.bincount(problem.obs_point, minlength=n_points) > 0)
    tie_obs = np.flatnonzero(observed_role == "tie")
    rays = np.bincount(problem.obs_point[tie_obs], minlength=n_points)
    single = (role == "tie") & (rays == 1)
    dropped_single = tuple(str(problem.point_ids[i]) for i in np.flatnonzero(single))
    tie_obs = tie_obs[rays[problem.obs_point[tie_obs]] >= 2]
    is_tie = np.zeros(n_points, bool)  # intersected tie points and their start coordinates
    tie_xyz = np.zeros((n_points, 3))
    if tie_obs.size:
        inter = intersect(
            problem.obs_image[tie_obs],
            problem.obs_point[tie_obs],
            pixels[tie_obs],
            cam_rot,
            cam_t,
            camera,
            sigma_px=pixel_sigma[tie_obs],
            point_ids=np.arange(n_points),
            iterations=1,  # start values: one reprojection step (the LM refines; 3 gave the same LM iterations and cost)
        )
        ids = np.asarray(inter.point_ids, dtype=np.int64)
        is_tie[ids], tie_xyz[ids] = True, inter.xyz
        if problem.start == "given" and problem.start_points is not None:
            given = is_tie & np.all(np.isfinite(np.asarray(problem.start_points, float)), axis=1)
            tie_xyz[given] = np.asarray(problem.start_points, float)[given]
        bad = [int(i) for i in inter.dropped_ids if rays[int(i)] >= 2]
        if bad:
            warnings.append(
                f"{len(bad)} tie point(s) dropped: rays too close to parallel at the start ({', '.join(str(problem.point_ids[i]) for i in bad[:5])})"
            )
        tie_obs = tie_obs[is_tie[problem.obs_point[tie_obs]]]
    variable = np.flatnonzero(is_tie | weighted_pt)
    slot = np.full(n_points, -1, dtype=np.int64)
    slot[variable] = np.arange(len(variable))
    points = np.where(is_tie[variable, None], tie_xyz[variable], np.asarray(problem.point_object, float)[variable]).reshape(-1, 3)

    weighted_obs = np.flatnonzero(weighted_pt[problem.obs_point])
    var_obs = np.sort(np.concatenate([tie_obs, weighted_obs]))
    fixed_obs = np.flatnonzero(fixed_pt[problem.obs_point])
    check_obs = np.flatnonzero(observed_role == "check")
    _photo_counts(problem, np.concatenate([var_obs, fixed_obs]))

    w_points = np.flatnonzero(weighted_pt & np.isin(np.arange(n_points), problem.obs_point))
    first_camera = {}
    for k in weighted_obs[::-1]:
        first_camera[int(problem.obs_point[k])] = int(problem.obs_image[k])
    return dict(
        points=points,
        variable_points=variable,
        point_slot=slot,
        var_obs=var_obs,
        fixed_obs=fixed_obs,
        fixed_xyz=np.asarray(problem.point_object, float)[problem.obs_point[fixed_obs]],
        fixed_points=np.flatnonzero(fixed_pt),
        fixed_xyz_by_point=np.asarray(problem.point_object, float)[fixed_pt],
        check_obs=check_obs,
        weighted_slots=slot[w_points],
        weighted_cov=cov[w_points],
        first_camera=first_camera,
        w_points=w_points,
        dropped_single_ray=dropped_single,
        n_tie=int(np.count_nonzero(is_tie)),
    )


def ins_photos(problem) -> np.ndarray:
    """(N_ins,) indices of the photos with GNSS/INS terms (the problem's ``ins_photos`` mask; None: all)."""
    n = len(problem.photo_ids)
    return np.arange(n) if problem.ins_photos is None else np.flatnonzero(np.asarray(problem.ins_photos, bool))


def prior_information(problem, ins):
    """(attitude L (N, 3, 3), position L (N, 3, 3) or None), NaN in the rows of photos without GNSS/INS terms."""
    n = len(problem.photo_ids)
    jac = nav_from_body_tangent_from_angles(problem.roll[ins], problem.pitch[ins], problem.heading[ins])
    att = np.full((n, 3, 3), np.nan)
    att[ins] = _inverse_cholesky(tangent_covariance(jac, np.asarray(problem.ins_angle_cov, float)[ins]), "INS attitude", "ins_sigma")
    if problem.position_cov is None:
        return att, None
    pos = np.full((n, 3, 3), np.nan)
    pos[ins] = _inverse_cholesky(np.asarray(problem.position_cov, float)[ins], "GNSS position", "position_sigma")
    return att, pos


def given_start(problem, cam_from_body, lever, ins) -> tuple:
    """(rows, (cameras (R, 6), cam_rot (R, 3, 3), cam_t (R, 3))): the photos that start from
    the problem's ``start_poses`` (module docstring) and their start values; a DataError
    naming a photo without GNSS/INS terms that has no start pose."""
    n = len(problem.photo_ids)
    without = np.ones(n, bool)
    without[ins] = False
    if problem.start_poses is None:
        rot, trans, finite = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros(n, bool)
    else:
        rot, trans = (np.asarray(a, float) for a in problem.start_poses)
        finite = np.all(np.isfinite(rot.reshape(n, 9)), axis=1) & np.all(np.isfinite(trans), axis=1)
    missing = np.flatnonzero(without & ~finite)
    if missing.size:
        pid = problem.photo_ids[missing[0]]
        raise DataError(f"photo {pid} has no GNSS/INS terms and no start pose ({missing.size} photo(s) in all)", photo_id=str(pid))
    rows = np.flatnonzero(without | (finite & (problem.start == "given")))
    r_bw = np.asarray(cam_from_body, float).T @ rot[rows]
    centres = -np.einsum("nji,nj->ni", rot[rows], trans[rows])
    reference = centres - np.einsum("nji,j->ni", r_bw, np.asarray(lever, float))
    cameras = np.hstack([so3.vector_from_matrix(r_bw), -np.einsum("nij,nj->ni", r_bw, reference)]).reshape(-1, 6)
    return rows, (cameras, rot[rows], trans[rows])


def misalignment_from_start_poses(problem) -> np.ndarray:
    """The misalignment e (3,) [rad] (exact, eq. 4 sign) of the chordal mean of cam_from_body
    = cam_from_object·(INS body_from_object)ᵀ over the photos with GNSS/INS terms and a given
    start pose: the boresight that the given attitudes and the INS attitudes imply, a start
    value for ``start = "given"`` (then the body poses agree with the INS on average);
    e = −Log(Mᵀ·R̄), M = diag(1, −1, −1)·image_from_body."""
    m = IMAGE_FROM_CAMERA @ image_from_body(problem.convention.image_from_body, problem.mounting_deg)
    ins = ins_photos(problem)
    rot = np.asarray(problem.start_poses[0], float)[ins]
    ok = np.all(np.isfinite(rot.reshape(len(ins), 9)), axis=1)
    if not np.any(ok):
        raise DataError("no photo with GNSS/INS terms has a start pose: no misalignment start from the given poses", key="start")
    r_bw = np.swapaxes(
        np.asarray(problem.object_from_nav, float)[ins[ok]] @ nav_from_body(problem.roll[ins[ok]], problem.pitch[ins[ok]], problem.heading[ins[ok]]), 1, 2
    )
    u, _, vt = np.linalg.svd(np.sum(rot[ok] @ np.swapaxes(r_bw, 1, 2), axis=0))
    mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return -so3.vector_from_matrix(m.T @ mean)
