"""The integrated bundle as a GTSAM factor graph (the check of :mod:`.integrated`: same cost,
same marginals).

Built from GTSAM's own C++ factors: ``gtsam_unstable.ProjectionFactorPPPCal3_S2`` (the body
pose world_P_body composed with the camera offset body_P_camera = (R(b)ᵀ, l) and the point),
``PoseRotationPrior3D`` (INS attitude, tangent covariance J·S·Jᵀ), ``GPSFactor`` (the
reference point is the body origin, so no arm: the lever arm is the offset's translation),
``PriorFactorPoint3`` (weighted control). Noise models carry the same square-root
information as our whitening (ideal pinhole pixels; fixed intrinsics), so the graph's
``error`` equals our cost ½Σr². Only for blocks where every part is a GTSAM variable: no
fixed control points, both misalignment and lever arm estimated.

Tangent of the offset pose in GTSAM (right perturbation [ω, v]) against ours (δb on the left
of R(b) = cam_from_body, dl): δb = −ω, dl = R(b)ᵀ·v (:func:`offset_tangent_map`).
"""

from __future__ import annotations

import gtsam
import gtsam_unstable
import numpy as np

from . import so3

__all__ = ["gtsam_graph", "offset_tangent_map", "pose_key", "point_key", "OFFSET_KEY"]

OFFSET_KEY = gtsam.symbol("o", 0)


def pose_key(k: int) -> int:
    return gtsam.symbol("x", int(k))


def point_key(k: int) -> int:
    return gtsam.symbol("p", int(k))


def offset_tangent_map(globals_full) -> np.ndarray:
    """A (6, 6) with [δb; dl] = A·[ω; v] (GTSAM's offset tangent to ours)."""
    a = np.zeros((6, 6))
    a[:3, :3] = -np.eye(3)
    a[3:, 3:] = so3.matrix_from_vector(np.asarray(globals_full[:3], float)).T
    return a


def gtsam_graph(graph, problem, cameras, points, globals_):
    """(NonlinearFactorGraph, Values) of an :class:`.integrated._Graph` at the given parameters."""
    sv, model = graph.sv, graph.model
    if graph.fixed is not None or model.global_dim != 6 or problem.camera.model != "pinhole":
        raise ValueError("the GTSAM check needs weighted control, both calibration blocks free and a pinhole camera")
    fx, fy, cx, cy = sv.intrinsics
    k = gtsam.Cal3_S2(fx, fy, 0.0, cx, cy)
    g = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    full = model.full_globals(globals_)
    values.insert(OFFSET_KEY, gtsam.Pose3(gtsam.Rot3(so3.matrix_from_vector(full[:3]).T), full[3:]))
    r_bw = so3.matrix_from_vector(cameras[:, :3])
    for c in range(len(cameras)):
        r_wb = r_bw[c].T
        values.insert(pose_key(c), gtsam.Pose3(gtsam.Rot3(r_wb), -r_wb @ cameras[c, 3:6]))
    for p in range(len(points)):
        values.insert(point_key(p), np.asarray(points[p], float))
    rows = np.flatnonzero(~graph.is_pseudo)
    for j in rows:
        noise = gtsam.noiseModel.Gaussian.SqrtInformation(model.sqrt_information[j], False)
        g.add(gtsam_unstable.ProjectionFactorPPPCal3_S2(graph.ideal[j], noise, pose_key(model.camera_index[j]), OFFSET_KEY, point_key(model.point_index[j]), k))
    att_cov = np.linalg.inv(np.swapaxes(sv.attitude_sqrt_info, 1, 2) @ sv.attitude_sqrt_info)
    for c in range(len(cameras)):
        g.add(gtsam.PoseRotationPrior3D(pose_key(c), gtsam.Rot3(sv.ins_body_from_object[c].T), gtsam.noiseModel.Gaussian.Covariance(att_cov[c], False)))
    if sv.position_sqrt_info is not None:
        pos_cov = np.linalg.inv(np.swapaxes(sv.position_sqrt_info, 1, 2) @ sv.position_sqrt_info)
        for c in range(len(cameras)):
            g.add(gtsam.GPSFactor(pose_key(c), np.asarray(problem.reference_object[c], float), gtsam.noiseModel.Gaussian.Covariance(pos_cov[c], False)))
    for slot, cov in zip(sv.weighted_slots, sv.weighted_cov):
        x0 = problem.point_object[sv.variable_points[slot]]
        g.add(gtsam.PriorFactorPoint3(point_key(slot), np.asarray(x0, float), gtsam.noiseModel.Gaussian.Covariance(cov, False)))
    return g, values
