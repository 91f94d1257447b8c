"""The result of a camera rig's bundle (:mod:`.rig`): every camera's e, l and lens with their
covariance, each photo's adjusted EO (its exposure's body pose and its camera's boresight and
lever arm), the image residuals with each photo's own lens, data snooping and check points,
as :class:`~.adjustment.BundleAdjustment` holds them for one camera (its top-level e, l and
camera are the first camera's; ``cameras`` has them all), and the GNSS shift and drift per
strip and the time offset as the one-camera bundle gives them (``latency``'s correlation with
the lever arm is the first camera's, as the top-level l; the correlation warnings name each
camera's lever arm).
"""

from __future__ import annotations

import numpy as np

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate.accuracy import check_point_statistics
from dgeo_graph.estimate.bundle import gnss_bias, so3
from dgeo_graph.estimate.bundle.adjustment import (
    BundleAdjustment,
    CameraResult,
    bias_results,
    latency_result,
    misalignment_of,
    shared_fields,
    snooping_results,
)
from dgeo_graph.estimate.bundle.lens import LENS_PARAMETERS, lens_camera
from dgeo_graph.estimate.bundle.precision import adjustment_precision
from dgeo_graph.estimate.bundle.rig import CAMERA_BLOCK
from dgeo_graph.estimate.bundle.rig_start import UNIT_CAMERA
from dgeo_graph.estimate.intersection import intersect
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
from dgeo_graph.georef.camera import IMAGE_FROM_CAMERA, normalised_from_pixels, project, world_to_camera

__all__ = ["build_rig_adjustment", "camera_results", "rig_pixels", "photo_poses"]

_LABELS = ("e_x [rad]", "e_y [rad]", "e_z [rad]", "l_x [m]", "l_y [m]", "l_z [m]")
_UNITS = {"focal": "focal [px]", "cx": "cx [px]", "cy": "cy [px]", "b1": "b1 [px]", "b2": "b2 [px]"}


def camera_results(rig_start, full, free, q_gg, counts) -> tuple:
    """One :class:`~.adjustment.CameraResult` per camera from the full global vector ``full``,
    the free columns and their covariance ``q_gg`` (e from b by its exact Jacobian)."""
    rig, out = rig_start.rig, []
    free = [int(f) for f in free]
    for k, cam in enumerate(rig.cameras):
        block = np.asarray(full[k * CAMERA_BLOCK : (k + 1) * CAMERA_BLOCK], float)
        e, de_db = misalignment_of(so3.vector_from_matrix(so3.matrix_from_vector(block[:3]) @ np.asarray(cam.tilt, float)), rig_start.m[k])
        if "misalignment" not in cam.estimate:
            e = np.asarray(cam.misalignment, float)
        mine = [(i, f - k * CAMERA_BLOCK) for i, f in enumerate(free) if k * CAMERA_BLOCK <= f < (k + 1) * CAMERA_BLOCK]
        lens = [j for _, j in mine if j >= 6]
        order = list(range(6)) + lens
        q = np.zeros((len(order), len(order)))
        where = [order.index(j) for _, j in mine]
        q[np.ix_(where, where)] = np.asarray(q_gg, float)[np.ix_([i for i, _ in mine], [i for i, _ in mine])]
        jac = np.eye(len(order))
        jac[:3, :3] = de_db
        names = _LABELS + tuple(_UNITS.get(LENS_PARAMETERS[j - 6], LENS_PARAMETERS[j - 6]) for j in lens)
        out.append(
            CameraResult(
                id=cam.id,
                camera=lens_camera(cam.camera, block[6:]),
                camera_start=cam.camera,
                misalignment=e,
                lever_arm=block[3:6].copy(),
                names=names,
                cov=jac @ q @ jac.T,
                estimated=tuple(sorted(cam.estimate)),
                photos=int(counts[k]),
                mounting_deg=int(cam.mounting_deg),
                tilt_deg=tuple(float(np.degrees(a)) for a in roll_pitch_heading_from_nav_from_body(np.asarray(cam.tilt, float))),
            )
        )
    return tuple(out)


def rig_pixels(xyz, cam_rot, cam_t, photo, head, cameras) -> np.ndarray:
    """Pixels (M, 2) of points ``xyz`` (M, 3) in photos ``photo`` (M,) of cameras ``head`` (M,)."""
    out = np.full((len(photo), 2), np.nan)
    for k, cam in enumerate(cameras):
        rows = np.flatnonzero(head == k)
        if rows.size:
            out[rows] = project(world_to_camera(xyz[rows], cam_rot[photo[rows]], cam_t[photo[rows]]), cam)
    return out


def _check_points(problem, sv, cam_rot, cam_t, xyz, warnings, cameras):
    """Check points intersected from the adjusted EO, each ray undistorted with its camera's lens."""
    obs = sv.check_obs
    if not len(obs):
        return None
    head = sv.rig.obs_head[obs]
    xy = np.empty((len(obs), 2))
    sigma = np.asarray(problem.pixel_sigma, float)[obs].copy()
    for k, cam in enumerate(cameras):
        rows = np.flatnonzero(head == k)
        xy[rows] = normalised_from_pixels(problem.pixels[obs[rows]], cam)
        sigma[rows] /= cam.focal
    ids, pidx = np.unique(problem.obs_point[obs], return_inverse=True)
    try:
        inter = intersect(problem.obs_image[obs], pidx, xy, cam_rot, cam_t, UNIT_CAMERA, sigma_px=sigma, point_ids=ids)
        where = np.asarray(inter.point_ids, dtype=np.int64)
        xyz[where] = inter.xyz
        return check_point_statistics(inter.xyz, problem.point_object[where], [problem.point_ids[i] for i in where], inter.rays)
    except (DataError, EstimationError) as exc:
        warnings.append(f"check points: {exc}")
        return None


def photo_poses(rig, cams, blocks) -> tuple:
    """Per photo (N): body_from_object, the reference point, the projection centre and the
    COLMAP pose (R, t) from the exposures' poses ``cams`` (E, 6) and the cameras' ``blocks``."""
    head, exposure = rig.photo_camera, rig.photo_exposure
    body_e = so3.matrix_from_vector(cams[:, :3])
    reference = -np.einsum("nji,nj->ni", body_e, cams[:, 3:6])[exposure]
    body = body_e[exposure]
    centres = reference + np.einsum("nji,nj->ni", body, blocks[head, 3:6])
    cam_rot = so3.matrix_from_vector(blocks[:, :3])[head] @ body
    return body, reference, centres, cam_rot, -np.einsum("nij,nj->ni", cam_rot, centres)


def build_rig_adjustment(problem, options, graph, normals, cams, pts, glob, info, level=None) -> BundleAdjustment:
    """The :class:`~.adjustment.BundleAdjustment` of a rig's ``problem`` at the solution (as
    :func:`.adjustment.build_adjustment`)."""
    sv, rig_start = graph.sv, graph.sv.rig
    rig = rig_start.rig
    normal, snoop = normals
    warnings = list(sv.warnings)
    full = graph.model.full_globals(glob)
    counts = np.bincount(rig.photo_camera, minlength=len(rig.cameras))
    q_all = normal.global_covariance()  # the free entries, then a GNSS bias's and the time offset's
    results = camera_results(rig_start, full, sv.free, q_all, counts)
    bias, nf = problem.gnss_bias, len(sv.free)
    warnings += gnss_bias.correlation_warnings(bias, problem.latency is not None, sv.free, q_all, gnss_bias.rig_levers(rig, sv.free, CAMERA_BLOCK))
    blocks = full.reshape(len(rig.cameras), CAMERA_BLOCK)
    head = rig.photo_camera
    body, reference, centres, cam_rot, cam_t = photo_poses(rig, cams, blocks)
    chi2 = float(2.0 * info["cost"])
    n_image = len(sv.var_obs) + len(sv.fixed_obs)
    unknowns = 6 * len(cams) + 3 * len(pts) + len(glob)  # the free entries and the extra ones
    prior_obs = sum(int(np.prod(p.residuals(cams, glob).shape)) for p in graph.priors if not hasattr(p, "raw_residuals"))
    redundancy = 2 * n_image - unknowns + prior_obs + 3 * len(sv.weighted_slots)
    used = np.concatenate([sv.var_obs, sv.fixed_obs])
    xyz = np.full((len(problem.point_ids), 3), np.nan)
    xyz[sv.variable_points] = pts
    xyz[sv.fixed_points] = sv.fixed_xyz_by_point
    adjusted = tuple(r.camera for r in results)
    pix = rig_pixels(xyz[problem.obs_point[used]], cam_rot, cam_t, problem.obs_image[used], sv.rig.obs_head[used], adjusted)
    residuals_px = problem.pixels[used] - pix
    w_norm, r_num, blunders, level = snooping_results(problem, options, graph, snoop, warnings, level)
    checks = _check_points(problem, sv, cam_rot, cam_t, xyz, warnings, adjusted)
    precision = adjustment_precision(options, problem, sv, normal, cams, full, used, xyz, rig.photo_exposure, head[:, None] * CAMERA_BLOCK + np.arange(6))
    first = results[0]
    ins_body = np.swapaxes(np.asarray(problem.object_from_nav, float) @ nav_from_body(problem.roll, problem.pitch, problem.heading), 1, 2)
    ins_image = IMAGE_FROM_CAMERA @ so3.matrix_from_vector(blocks[:, :3])[head] @ ins_body
    return BundleAdjustment(
        misalignment=first.misalignment,
        misalignment_cov=first.cov[:3, :3],
        lever_arm=first.lever_arm,
        lever_arm_cov=first.cov[3:6, 3:6],
        cross_cov=first.cov[:3, 3:6],
        image_from_object=IMAGE_FROM_CAMERA @ cam_rot,
        projection_centres=centres,
        body_from_object=body,
        reference_object=reference,
        **shared_fields(problem, sv, info, chi2, redundancy, n_image, used, residuals_px, xyz, (w_norm, r_num, blunders), checks, warnings),
        camera=first.camera,
        camera_start=first.camera_start,
        calibration_names=first.names,
        calibration_cov=first.cov,
        snooping_level=level,
        iterations_total=int(info["iterations"]),
        cameras=results,
        photo_cameras=tuple(rig.cameras[h].id for h in head),
        ins_image_from_object=ins_image,
        precision=precision,
        gnss_bias=None if bias is None else bias_results(bias, glob[nf : nf + bias.size], q_all[nf : nf + bias.size, nf : nf + bias.size]),
        latency=None if problem.latency is None else latency_result(sv.free, glob, q_all),
    )
