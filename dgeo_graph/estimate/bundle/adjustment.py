"""The integrated bundle's result (:class:`BundleAdjustment`) and how it is made from the
solution of :mod:`.integrated`: the adjusted EO and camera, e and l with their covariance,
the image residuals, data snooping of the image observations and the check points
(intersected from the adjusted EO, never adjusted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate import statistics
from dgeo_graph.estimate.accuracy import check_point_statistics
from dgeo_graph.estimate.bundle import gnss_bias, selfcal, so3
from dgeo_graph.estimate.bundle.models import left_jacobian_inverse
from dgeo_graph.estimate.bundle.precision import adjustment_precision
from dgeo_graph.estimate.intersection import intersect
from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, project, world_to_camera

__all__ = ["BundleAdjustment", "build_adjustment", "snooping_results", "misalignment_of", "CameraResult"]

#: a normalised-residual component whose redundancy number is below this cannot be tested
UNTESTABLE_REDUNDANCY = 1e-10


@dataclass(frozen=True)
class BundleAdjustment:
    """The integrated bundle's result, radians / metres (contract)."""

    misalignment: np.ndarray
    misalignment_cov: np.ndarray
    lever_arm: np.ndarray
    lever_arm_cov: np.ndarray
    cross_cov: np.ndarray
    s0: float
    redundancy: int
    chi2: float
    global_test: object
    reprojection_rms_px: float
    photo_ids: tuple
    image_from_object: np.ndarray
    projection_centres: np.ndarray
    body_from_object: np.ndarray
    reference_object: np.ndarray
    point_ids: tuple
    points: np.ndarray
    point_role: np.ndarray
    n_observations: int
    tie_points: int
    dropped_single_ray: tuple
    #: the image observations with |w| above the critical value (of snooping_level) in the final
    #: round, kept in the adjustment: {image_id, point_id, w} (w of the larger component, the
    #: sign of normalised_residuals); the excluded ones are in ``excluded``
    blunders: tuple
    #: (M_used, 2) Baarda's normalised residuals of the image observations: observed minus
    #: adjusted, over its standard deviation (the sign of residuals_px); None without snooping
    normalised_residuals: np.ndarray | None
    redundancy_numbers: np.ndarray | None
    iterations: int
    converged: bool
    termination: str
    cost_history: list
    check_points: object | None
    warnings: tuple
    settings: dict
    #: (M_used,) indices into the problem's observations of the image observations in the
    #: adjustment, ascending: the rows of normalised_residuals / redundancy_numbers (an addition
    #: to the contract, so that a writer need not re-derive which observations were used)
    observation_index: np.ndarray | None = None
    #: the camera of the adjustment: with estimated intrinsics the adjusted one (self-calibration,
    #: :mod:`.selfcal`), else the given one; ``camera_start`` the given one
    camera: object | None = None
    camera_start: object | None = None
    #: labels of the rows of calibration_cov: e_x, e_y, e_z [rad], l_x, l_y, l_z [m], then the
    #: estimated intrinsics (focal, cx, cy [px], k1, k2, p1, p2); zero rows for fixed parts
    calibration_names: tuple = ()
    calibration_cov: np.ndarray | None = None
    #: (M_used, 2) [px] per row of observation_index: the observed pixel and its residual,
    #: observed minus the projection of the adjusted point with the adjusted EO (in the
    #: distorted image as observed; reprojection_rms_px = sqrt(mean of their squares))
    observed_px: np.ndarray | None = None
    residuals_px: np.ndarray | None = None
    #: the level the image observations were tested at (a statistics.SnoopingLevel, fixed in the
    #: first round from its m tested components; None without snooping)
    snooping_level: object | None = None
    #: the image observations excluded (option exclude_blunders, :mod:`.snooping`), in the order
    #: removed: {image_id, point_id, w (at its exclusion, as blunders' w), round, residual_px
    #: (observed minus the projection with the final adjustment)}; none is in the rows above
    excluded: tuple = ()
    #: adjustments run (1 + the exclusions) and their LM iterations in all
    rounds: int = 1
    iterations_total: int | None = None
    #: whether flagged observations were to be excluded (option exclude_blunders)
    exclude_blunders: bool = False
    #: a camera rig (:mod:`.rig`): one :class:`CameraResult` per camera (empty for one camera:
    #: then the fields above are the camera's) and the camera id of each photo
    cameras: tuple = ()
    photo_cameras: tuple = ()
    #: a rig: image_from_object (N, 3, 3) of each photo from its measured INS attitude and its
    #: camera's adjusted boresight (the chain the paper's residuals compare with)
    ins_image_from_object: np.ndarray | None = None
    #: the LM's settings: {initial_trust_region_radius, function_tolerance,
    #: parameter_tolerance, gradient_tolerance, max_iterations} (BUNDLE.json's ``optimizer``)
    solver: dict | None = None
    #: the precision of the photos and points (:class:`.precision.Precision`; option precision)
    precision: object | None = None
    #: the GNSS shift (and drift) per strip (problem's gnss_bias, :mod:`.gnss_bias`): one dict per
    #: group {strip, photos, shift_m (3,), shift_std_m (3,), drift_m_per_s, drift_std_m_per_s
    #: (3,) or None}, object-frame axes; None without the bias parameters
    gnss_bias: tuple | None = None
    #: the time offset (problem's latency, :mod:`.latency`): {latency_s, latency_std_s,
    #: correlation_lever_arm (3,) with l_x, l_y, l_z (None where the lever arm is fixed)}; None without
    latency: dict | None = None


@dataclass(frozen=True)
class CameraResult:
    """One camera of a rig after the adjustment: ``id``, ``camera`` (adjusted) and
    ``camera_start``, ``misalignment`` [rad] (eq. 4, exact), ``lever_arm`` [m], ``names`` of
    the rows of ``cov`` (e_x, e_y, e_z [rad], l_x, l_y, l_z [m], then the estimated lens
    parameters, as :data:`.selfcal.CALIBRATION_LABELS`; zero rows for what is fixed),
    ``estimated`` (setting 'estimate' names applied to it) and ``photos`` (how many)."""

    id: str
    camera: object
    camera_start: object
    misalignment: np.ndarray
    lever_arm: np.ndarray
    names: tuple
    cov: np.ndarray
    estimated: tuple
    photos: int
    mounting_deg: int = 0
    #: the head's nominal attitude in the body frame, roll, pitch, heading [deg] (e is about it)
    tilt_deg: tuple = (0.0, 0.0, 0.0)


def misalignment_of(b, m):
    """e = −Log(Mᵀ·R(b)) and de/dδb (3, 3)."""
    e = -so3.vector_from_matrix(m.T @ so3.matrix_from_vector(b))
    return e, -left_jacobian_inverse(-e) @ m.T


def _calibration(sv, glob, q_gg, m, fixed_e):
    """e, l, the intrinsics (7,) or None, and the covariance over [e, l, estimated intrinsics]
    (zero rows for what is fixed) from the free globals and Q_gg (a fixed e as given)."""
    full = sv.globals_full.copy()
    full[sv.free] = glob
    e, de_db = misalignment_of(full[:3], m)
    if 0 not in sv.free:
        e = np.array(fixed_e, dtype=float)
    order = list(range(6)) + [int(g) for g in sv.free if g >= 6]
    where = [order.index(int(g)) for g in sv.free]
    q = np.zeros((len(order), len(order)))
    q[np.ix_(where, where)] = q_gg
    jac = np.eye(len(order))
    jac[:3, :3] = de_db
    cov = jac @ q @ jac.T
    return e, full[3:6], (full[6:] if len(full) > 6 else None), cov, tuple(order)


def _prior_count(sv, bias) -> int:
    """The prior observations: INS attitudes, GNSS positions, weighted control, a bias's σ."""
    count = 3 * len(sv.ins_photos) * (2 if sv.position_sqrt_info is not None else 1) + 3 * len(sv.weighted_slots)
    if bias is not None and bias.prior_sigmas() is not None:
        count += int(np.count_nonzero(np.isfinite(bias.prior_sigmas())))
    return count


def build_adjustment(problem, options, graph, normals, cams, pts, glob, info, level=None) -> BundleAdjustment:
    """The :class:`BundleAdjustment` of ``problem`` at the solution (``cams``, ``pts``, ``glob``) of
    :class:`~.integrated._Graph` ``graph``: ``normals`` (normal, snoop) the normal systems of the
    covariances and of the snooping, ``info`` the solver's (cost, iterations, history, termination);
    ``level`` the snooping level to test at (None: ``options.level`` of this round's tests)."""
    sv = graph.sv
    normal, snoop = normals
    warnings = list(sv.warnings)
    q_all = normal.global_covariance()
    nf = len(sv.free)
    e, lever, intrinsics, cov, order = _calibration(sv, glob[:nf], q_all[:nf, :nf], sv.m, problem.misalignment)
    warnings += gnss_bias.correlation_warnings(problem.gnss_bias, problem.latency is not None, sv.free, q_all)
    camera = problem.camera if intrinsics is None else selfcal.adjusted_camera(problem.camera, intrinsics)
    chi2 = float(2.0 * info["cost"])
    n_image = len(sv.var_obs) + len(sv.fixed_obs)
    bias = problem.gnss_bias
    redundancy = 2 * n_image - (6 * len(cams) + 3 * len(pts) + len(glob)) + _prior_count(sv, bias)
    full = graph.model.full_globals(glob)
    body_from_object = so3.matrix_from_vector(cams[:, :3])
    reference = -np.einsum("nji,nj->ni", body_from_object, cams[:, 3:6])
    centres = reference + np.einsum("nji,j->ni", body_from_object, full[3:6])
    cam_rot = so3.matrix_from_vector(full[:3]) @ body_from_object
    image_from_object = IMAGE_FROM_CAMERA @ cam_rot
    cam_t = -np.einsum("nij,nj->ni", cam_rot, centres)
    used = np.concatenate([sv.var_obs, sv.fixed_obs])
    xyz = np.full((len(problem.point_ids), 3), np.nan)
    xyz[sv.variable_points] = pts
    xyz[sv.fixed_points] = sv.fixed_xyz_by_point
    pix = project(world_to_camera(xyz[problem.obs_point[used]], cam_rot[problem.obs_image[used]], cam_t[problem.obs_image[used]]), camera)
    residuals_px = problem.pixels[used] - pix
    w_norm, r_num, blunders, level = snooping_results(problem, options, graph, snoop, warnings, level)
    checks = _check_points(problem, sv, cam_rot, cam_t, xyz, warnings, camera)
    n = len(cams)
    precision = adjustment_precision(options, problem, sv, normal, cams, full, used, xyz, np.arange(n), np.tile(np.arange(6), (n, 1)))
    return BundleAdjustment(
        misalignment=e,
        misalignment_cov=cov[:3, :3],
        lever_arm=lever,
        lever_arm_cov=cov[3:6, 3:6],
        cross_cov=cov[:3, 3:6],
        image_from_object=image_from_object,
        projection_centres=centres,
        body_from_object=body_from_object,
        reference_object=reference,
        **shared_fields(problem, sv, info, chi2, redundancy, n_image, used, residuals_px, xyz, (w_norm, r_num, blunders), checks, warnings),
        camera=camera,
        camera_start=problem.camera,
        calibration_names=tuple(selfcal.CALIBRATION_LABELS[g] for g in order),
        calibration_cov=cov,
        snooping_level=level,
        iterations_total=int(info["iterations"]),
        precision=precision,
        gnss_bias=None if bias is None else bias_results(bias, glob[nf : nf + bias.size], q_all[nf : nf + bias.size, nf : nf + bias.size]),
        latency=None if problem.latency is None else latency_result(sv.free, glob, q_all),
    )


def latency_result(free, glob, q) -> dict:
    """:attr:`BundleAdjustment.latency` from the globals (Δt the last) and their covariance."""
    std = float(np.sqrt(max(q[-1, -1], 0.0)))
    free = [int(f) for f in free]
    corr = None
    if all(c in free for c in (3, 4, 5)):
        where = [free.index(c) for c in (3, 4, 5)]
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = [float(q[-1, k] / np.sqrt(q[-1, -1] * q[k, k])) for k in where]
    return dict(latency_s=float(glob[-1]), latency_std_s=std, correlation_lever_arm=corr)


def bias_results(bias, values, q) -> tuple:
    """The :attr:`BundleAdjustment.gnss_bias` dicts of ``bias`` (:class:`.gnss_bias.GnssBias`)
    from its estimated entries and their covariance."""
    shifts, drifts = bias.values(values)
    std = np.sqrt(np.maximum(np.diag(q), 0.0)).reshape(len(bias.groups), bias.per_group)
    counts = np.bincount(bias.group_of(), minlength=len(bias.groups))
    out = []
    for k, group in enumerate(bias.groups):
        out.append(
            dict(
                strip=str(group),
                photos=int(counts[k]),
                shift_m=shifts[k].copy(),
                shift_std_m=std[k, :3].copy(),
                drift_m_per_s=None if drifts is None else drifts[k].copy(),
                drift_std_m_per_s=None if drifts is None else std[k, 3:6].copy(),
            )
        )
    return tuple(out)


def shared_fields(problem, sv, info, chi2, redundancy, n_image, used, residuals_px, xyz, snooped, checks, warnings) -> dict:
    """The :class:`BundleAdjustment` fields a one-camera block and a rig fill alike: the
    statistics, the points, the solver's record and the image residuals in the observations'
    order (``used``: the observations' indices as the residuals ``residuals_px`` hold them;
    ``snooped``: (normalised residuals, redundancy numbers, blunders))."""
    w_norm, r_num, blunders = snooped
    by_index = np.argsort(used, kind="stable")
    return dict(
        s0=statistics.unit_weight_std(chi2, redundancy),
        redundancy=int(redundancy),
        chi2=chi2,
        global_test=statistics.global_test(chi2, redundancy),
        reprojection_rms_px=float(np.sqrt(np.mean(residuals_px**2))),
        photo_ids=tuple(problem.photo_ids),
        point_ids=tuple(problem.point_ids),
        points=xyz,
        point_role=np.asarray(problem.point_role),
        n_observations=int(n_image),
        tie_points=int(sv.n_tie),
        dropped_single_ray=tuple(sv.dropped_single_ray),
        blunders=blunders,
        normalised_residuals=w_norm,
        redundancy_numbers=r_num,
        iterations=int(info["iterations"]),
        converged=bool(info["converged"]),
        termination=info["termination"],
        cost_history=info["history"],
        solver=info.get("solver"),
        check_points=checks,
        warnings=tuple(warnings),
        settings=dict(problem.settings),
        observation_index=used[by_index],
        observed_px=problem.pixels[used][by_index],
        residuals_px=residuals_px[by_index],
    )


def snooping_results(problem, options, graph, normal, warnings, level=None):
    """Normalised residuals (observed minus adjusted, over their standard deviation) and
    redundancy numbers (M_used, 2) of the used image observations (ascending problem index),
    the blunders (max |w| of the two components above the critical value) and the level
    (``level``, else ``options.level`` of m = the components with redundancy: a component
    without any cannot be tested, its w is written 0)."""
    if not options.snooping:
        return None, None, (), None
    model_rows = np.flatnonzero(~graph.is_pseudo)
    fixed_rows = np.zeros(0, dtype=np.int64)
    if graph.fixed is not None:
        start = [s for s in normal.prior_slices if s[2] == 2][-1][0]
        fixed_rows = start + 2 * np.arange(len(graph.sv.fixed_obs))
    group = np.concatenate([graph.model.point_index[model_rows], -1 - problem.obs_point[graph.sv.fixed_obs]])
    h = normal.hat_blocks(model_rows, fixed_rows, group)
    # the solver's residuals are adjusted minus observed (whitened); w is observed minus adjusted, as residuals_px
    solver = np.concatenate([normal.residuals_obs[model_rows], normal.residuals[fixed_rows[:, None] + np.arange(2)] if len(fixed_rows) else np.zeros((0, 2))])
    resid = -solver
    r_num = 1.0 - np.einsum("kii->ki", h)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = resid / np.sqrt(np.maximum(r_num, 1e-300))
    testable = r_num >= UNTESTABLE_REDUNDANCY
    w[~testable] = 0.0
    obs = np.concatenate([graph.obs_of_row[model_rows], graph.sv.fixed_obs])  # problem index of each row
    by_index = np.argsort(obs)
    out_w, out_r, order = w[by_index], r_num[by_index], obs[by_index]
    if level is None:
        level = options.level(int(np.count_nonzero(testable)))
    worst = np.max(np.abs(out_w), axis=1)
    blunders = tuple(
        {
            "image_id": str(problem.photo_ids[problem.obs_image[order[k]]]),
            "point_id": str(problem.point_ids[problem.obs_point[order[k]]]),
            "w": float(out_w[k][np.argmax(np.abs(out_w[k]))]),
        }
        for k in np.flatnonzero(worst > level.critical)
    )
    return out_w, out_r, blunders, level


def _check_points(problem, sv, cam_rot, cam_t, xyz, warnings, camera):
    """Check points intersected from the adjusted EO and camera (never adjusted) and their statistics."""
    if not len(sv.check_obs):
        return None
    obs = sv.check_obs
    ids, pidx = np.unique(problem.obs_point[obs], return_inverse=True)
    try:
        inter = intersect(problem.obs_image[obs], pidx, problem.pixels[obs], cam_rot, cam_t, camera, sigma_px=problem.pixel_sigma[obs], point_ids=ids)
        where = np.asarray(inter.point_ids, dtype=np.int64)
        xyz[where] = inter.xyz
        return check_point_statistics(inter.xyz, problem.point_object[where], [problem.point_ids[i] for i in where], inter.rays)
    except (DataError, EstimationError) as exc:
        warnings.append(f"check points: {exc}")
        return None
